"""Load: many concurrent sessions in one server process, loopback only, bounded.

    python benchmarks/load.py [--sessions 50] [--rounds 8] [--think 2.0] [--upload-mb 16]
                              [--no-pause-rounds 3] [--max-frame-rate 60]
                              [--encoding int16|float32] [--engines ...]

What it models. Each simulated user creates a session (engines in turn: generate, edit,
retrieve), streams generation 0, then for a fixed number of rounds: thinks, rates every
candidate of the current generation (random scores / levels) and streams the next
generation in full, as the viewer does before it shows anything. The latency measured
is what a person waits after pressing "rate": Rate sent -> last chunk of the next
generation received; and, counted with it in every percentile, what they wait for the
first candidates: CreateSession sent -> last chunk of generation 0 (all users create at
once, so this is the burst).

Think time is the pause between a generation arriving and the user's ratings, drawn
uniformly in 0.5x..1.5x of --think (the users drift apart instead of clicking in step).
A person who actually watches 4-9 clips of 3-8 s and scores each takes far longer than
2 s (tens of seconds); --think 2 is a deliberately impatient crowd, i.e. 50 users
demanding ~25 generations a second. Users start together (all create at once), so the
first rounds are a burst.

Two phases on the same server, each with its own sessions:
- "think": --rounds rounds with think time (the p99 target, <= 200 ms, is for this);
- "no pause": --no-pause-rounds rounds back to back (think 0), every user rating again
  the moment its stream ends, as automatic raters (`iec-motion rate`) do. This measures
  saturation: the latency then is the queue of all users' work, so compare its
  throughput (generations / s, MB/s) rather than its latency with the target.

Heavy work beside the think phase (--upload-mb, default 16; 0 = none): while the users
rate, another client uploads a legal BVH of that size (the library's walk repeated,
~21,000 frames of 38 joints for 16 MB: parsed in the server's worker process), then
creates a retrieve session, which needs the feature index of the grown library (the
"library rebuild", warmed in a worker process after the upload). A health check every
50 ms measures the event loop meanwhile (the issue's bound: 50 ms). The p99 target is
200 ms for up to 50 sessions and 500 ms for more (200).

--max-frame-rate and --encoding ask for the streams the viewer asks for (viewer_rs
client.rs: at most 60 frames a second, int16 positions); `--max-frame-rate 0 --encoding
float32` asks for every frame, exact (what `iec-motion rate` asks: it differentiates
positions), four times the bytes. Printed per phase: p50 / p99 / max latency,
generations per second, candidate bytes per second, and the server's and this client's
CPU seconds during the phase.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import grpc
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

from iec_motion.client import LocalServer  # noqa: E402
from iec_motion.proto import iec_motion_pb2 as pb  # noqa: E402
from iec_motion.proto import iec_motion_pb2_grpc as rpc  # noqa: E402

ENCODINGS = {"int16": pb.POSITION_ENCODING_INT16, "float32": pb.POSITION_ENCODING_FLOAT32}
ENCODING = pb.POSITION_ENCODING_INT16  # set from --encoding

REQUESTS = {
    "generate": lambda seed: pb.CreateSessionRequest(
        engine=pb.ENGINE_GENERATE, seed=seed, generate=pb.GenerateOptions()
    ),
    "edit": lambda seed: pb.CreateSessionRequest(
        engine=pb.ENGINE_EDIT, seed=seed, edit=pb.EditOptions(motion_id="cmu/mb/02_01")
    ),
    "retrieve": lambda seed: pb.CreateSessionRequest(
        engine=pb.ENGINE_RETRIEVE, seed=seed, retrieve=pb.RetrieveOptions()
    ),
}


@dataclass
class Phase:
    name: str
    think: float
    rounds: int
    latencies: list[float] = field(default_factory=list)
    by_engine: dict[str, list[float]] = field(default_factory=dict)
    volume: int = 0
    generations: int = 0
    by_round: dict[int, list[float]] = field(default_factory=dict)


async def stream_bytes(
    stub: rpc.SessionServiceStub, sid: str, secret: str, gen: int, max_rate: float
) -> int:
    total = 0
    req = pb.StreamGenerationRequest(
        session_id=sid,
        secret=secret,
        generation_id=gen,
        max_frame_rate=max_rate,
        position_encoding=ENCODING,
    )
    async for chunk in stub.StreamGeneration(req):
        total += chunk.ByteSize()
    return total


async def user(
    i: int, engine: str, stub: rpc.SessionServiceStub, args: argparse.Namespace, phase: Phase
) -> None:
    rng = np.random.default_rng([args.seed, i, phase.rounds, int(phase.think * 1000)])
    t0 = time.perf_counter()
    created = await stub.CreateSession(REQUESTS[engine](1000 + i))
    sid, secret = created.session.session_id, created.secret
    gen = created.session.generations[0]
    streamed = await stream_bytes(stub, sid, secret, gen.generation_id, args.max_frame_rate)
    # The wait for the first candidates counts like any other (round 0: every user
    # creates at once, the burst).
    record(phase, engine, 0, time.perf_counter() - t0, streamed)
    for round_ in range(1, phase.rounds + 1):
        if phase.think > 0:
            await asyncio.sleep(phase.think * rng.uniform(0.5, 1.5))
        req = pb.RateRequest(session_id=sid, secret=secret, generation_id=gen.generation_id)
        if engine == "retrieve":
            levels = [pb.LEVEL_NORMAL, pb.LEVEL_BAD, pb.LEVEL_GOOD]
            req.levels.extend(levels[int(x)] for x in rng.integers(0, 3, gen.candidate_count))
        else:
            req.scores.extend(int(x) for x in rng.integers(1, 6, gen.candidate_count))
        t0 = time.perf_counter()
        gen = await stub.Rate(req)
        # (Not `phase.volume += await ...`: that reads the total before the await.)
        streamed = await stream_bytes(stub, sid, secret, gen.generation_id, args.max_frame_rate)
        record(phase, engine, round_, time.perf_counter() - t0, streamed)
    await stub.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))


def record(phase: Phase, engine: str, round_: int, seconds: float, streamed: int) -> None:
    phase.volume += streamed
    phase.latencies.append(seconds)
    phase.by_engine.setdefault(engine, []).append(seconds)
    phase.by_round.setdefault(round_, []).append(seconds)
    phase.generations += 1


def _client_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def heavy_upload(megabytes: float) -> bytes:
    """A legal BVH of about `megabytes` MB: the library's walk, repeated."""
    from iec_motion import bvh
    from iec_motion.library import Library

    walk = Library.default(cache_dir=None).get("cmu/mb/02_01").motion
    one = len(bvh.dumps(walk).encode()) / walk.num_frames
    repeats = max(1, int(megabytes * 1e6 / one / walk.num_frames))
    return bvh.dumps(walk.with_values(np.tile(walk.values, (repeats, 1)))).encode()


@dataclass
class Heavy:
    upload_s: float = 0.0
    rebuild_s: float = 0.0
    frames: int = 0
    health: list[float] = field(default_factory=list)
    error: str = ""


async def heavy_work(channel: grpc.aio.Channel, data: bytes, heavy: Heavy) -> None:
    library = rpc.LibraryServiceStub(channel)
    sessions = rpc.SessionServiceStub(channel)
    try:
        t0 = time.perf_counter()
        info = await library.UploadMotion(pb.UploadMotionRequest(name="heavy", bvh=data))
        heavy.upload_s = time.perf_counter() - t0
        heavy.frames = info.num_frames
        t0 = time.perf_counter()
        created = await sessions.CreateSession(REQUESTS["retrieve"](7))
        heavy.rebuild_s = time.perf_counter() - t0
        await sessions.DeleteSession(
            pb.SessionRef(session_id=created.session.session_id, secret=created.secret)
        )
        await library.RemoveMotion(pb.RemoveMotionRequest(motion_id=info.id))
    except grpc.RpcError as exc:
        heavy.error = f"{exc.code().name}: {exc.details()}"


async def probe_health(channel: grpc.aio.Channel, heavy: Heavy, stop: asyncio.Event) -> None:
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    stub = health_pb2_grpc.HealthStub(channel)
    while not stop.is_set():
        t0 = time.perf_counter()
        await stub.Check(health_pb2.HealthCheckRequest())
        heavy.health.append(time.perf_counter() - t0)
        await asyncio.sleep(0.05)


async def run_phase(
    stub: rpc.SessionServiceStub,
    args: argparse.Namespace,
    phase: Phase,
    server_pid: int | None,
    channel: grpc.aio.Channel | None = None,
    upload: bytes = b"",
) -> None:
    cpu0, client0 = _server_cpu(server_pid), _client_cpu()
    heavy = Heavy()
    stop = asyncio.Event()
    side = []
    if channel is not None:
        side.append(asyncio.create_task(probe_health(channel, heavy, stop)))
        if upload:
            side.append(asyncio.create_task(heavy_work(channel, upload, heavy)))
    t0 = time.perf_counter()
    await asyncio.gather(
        *(
            user(i, args.engines[i % len(args.engines)], stub, args, phase)
            for i in range(args.sessions)
        )
    )
    wall = time.perf_counter() - t0
    stop.set()
    await asyncio.gather(*side)
    cpu1, client1 = _server_cpu(server_pid), _client_cpu()
    lat = np.array(phase.latencies) * 1000
    p99 = float(np.percentile(lat, 99))
    verdict = ""
    if phase.think > 0:
        target = 200 if args.sessions <= 50 else 500
        verdict = f" (target p99 <= {target} ms: {'met' if p99 <= target else 'NOT met'})"
    think = f"think {phase.think:.1f} s (uniform {phase.think / 2:.1f}-{phase.think * 1.5:.1f})"
    print(
        f"[{phase.name}] {args.sessions} sessions x {phase.rounds} rounds, "
        f"{think if phase.think > 0 else 'no pause'}, wall {wall:.1f} s"
    )
    print(
        f"  to the last candidate (creation and every Rate): p50 "
        f"{np.percentile(lat, 50):.0f} ms, p99 {p99:.0f} ms, max {lat.max():.0f} ms{verdict}"
    )
    per = ", ".join(
        "{} {:.0f}/{:.0f}".format(e, *np.percentile(np.array(v) * 1000, [50, 99]))
        for e, v in sorted(phase.by_engine.items())
    )
    print(f"  per engine p50/p99 ms: {per}")
    rounds = ", ".join(
        f"{r or 'create'} {np.percentile(np.array(v) * 1000, 99):.0f}"
        for r, v in sorted(phase.by_round.items())
    )
    print(f"  p99 ms by round (create: the burst of creations, to generation 0): {rounds}")
    print(
        f"  {phase.generations / wall:.1f} generations/s, candidates streamed "
        f"{phase.volume / wall / 1e6:.1f} MB/s ({phase.volume / 1e6:.0f} MB, mean generation "
        f"{phase.volume / max(1, phase.generations) / 1e3:.0f} kB)"
    )
    if upload:
        what = heavy.error or (
            f"{len(upload) / 1e6:.1f} MB upload ({heavy.frames} frames) {heavy.upload_s:.1f} s, "
            f"then a retrieve session on the grown library {heavy.rebuild_s:.1f} s"
        )
        print(f"  beside it: {what}")
    if heavy.health:
        h = np.array(heavy.health) * 1000
        print(
            f"  health checks ({len(h)}): p50 {np.percentile(h, 50):.1f} ms, "
            f"p99 {np.percentile(h, 99):.1f} ms, max {h.max():.1f} ms (bound 50 ms)"
        )
    if cpu0 is not None and cpu1 is not None:
        used = {k: v - cpu0.get(k, 0.0) for k, v in cpu1.items()}
        total = sum(used.values())
        engine = used.get("server", 0.0) + used.get("engine hosts", 0.0)
        parts = ", ".join(f"{k} {v:.1f} s" for k, v in used.items() if v > 0.05)
        print(
            f"  CPU: server and workers {total:.1f} s ({total / wall:.2f} cores: {parts}); "
            f"{engine / max(1, phase.generations) * 1000:.0f} ms per generation (server + "
            f"hosts, session creation included), client {client1 - client0:.1f} s"
        )


async def main_async(args: argparse.Namespace, address: str, server_pid: int | None) -> None:
    options = [
        ("grpc.max_receive_message_length", 256 << 20),
        ("grpc.max_send_message_length", 64 << 20),
    ]
    async with grpc.aio.insecure_channel(address, options=options) as channel:
        stub = rpc.SessionServiceStub(channel)
        # Warm each engine once (tables, features, caches), outside the measurement.
        for engine in args.engines:
            created = await stub.CreateSession(REQUESTS[engine](1))
            await stream_bytes(
                stub,
                created.session.session_id,
                created.secret,
                0,
                args.max_frame_rate,
            )
            await stub.DeleteSession(
                pb.SessionRef(session_id=created.session.session_id, secret=created.secret)
            )
        rate_note = (
            f"at most {args.max_frame_rate:g} fps"
            if args.max_frame_rate > 0
            else "every frame (the motion's own rate)"
        )
        print(
            f"engines {', '.join(args.engines)}; streams {rate_note}, {args.encoding} positions; "
            f"{os.cpu_count()} CPUs"
        )
        upload = heavy_upload(args.upload_mb) if args.upload_mb > 0 else b""
        if args.rounds > 0:
            phase = Phase("think", args.think, args.rounds)
            # Its own connection: the health probe measures the server, not this client's
            # queue behind 50 users' streams.
            async with grpc.aio.insecure_channel(address, options=options) as side:
                await run_phase(stub, args, phase, server_pid, side, upload)
        if args.no_pause_rounds > 0:
            phase = Phase("no pause", 0.0, args.no_pause_rounds)
            await run_phase(stub, args, phase, server_pid)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sessions", type=int, default=50)
    p.add_argument("--rounds", type=int, default=8, help="rounds with think time")
    p.add_argument("--think", type=float, default=2.0, help="mean think time, seconds")
    p.add_argument("--no-pause-rounds", type=int, default=3, help="rounds back to back")
    p.add_argument(
        "--max-frame-rate",
        type=float,
        default=60.0,
        help="0 = every frame (default 60: the viewer's)",
    )
    p.add_argument(
        "--encoding",
        choices=list(ENCODINGS),
        default="int16",
        help="positions (default int16: the viewer's)",
    )
    p.add_argument("--engines", nargs="+", default=["generate", "edit", "retrieve"])
    p.add_argument(
        "--upload-mb",
        type=float,
        default=16.0,
        help="size of the upload made during the think phase (0 = none)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--server", default=None, help="HOST:PORT of a running loopback server")
    p.add_argument("--server-pid", type=int, default=None, help="--server's pid, for its CPU")
    p.add_argument("--server-args", default="", help="extra `iec-motion serve` arguments")
    args = p.parse_args()
    global ENCODING
    ENCODING = ENCODINGS[args.encoding]
    if args.think <= 0:
        p.error("--think must be positive; the no-pause phase is --no-pause-rounds")
    local = None if args.server else LocalServer(None, *args.server_args.split())
    address = args.server or local.address  # type: ignore[union-attr]
    if not address.startswith(("127.", "localhost", "[::1]")):
        print("load.py talks to loopback servers only", file=sys.stderr)
        return 2
    try:
        asyncio.run(main_async(args, address, local.proc.pid if local else args.server_pid))
    finally:
        if local is not None:
            local.close()
    return 0


#: Worker processes by their niceness (service/hosts.py, workers.py, preparation.py).
ROLES = {0: "engine hosts", 5: "upload workers", 10: "table builder"}


def _server_cpu(pid: int | None) -> dict[str, float] | None:
    """CPU seconds of the server process and of its worker processes by role."""
    if pid is None:
        return None
    out = {"server": 0.0}
    for p in [pid, *_children(pid)]:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            seconds = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            continue
        role = "server" if p == pid else ROLES.get(int(fields[16]), "other workers")
        out[role] = out.get(role, 0.0) + seconds
    return out


def _children(pid: int) -> list[int]:
    """Child processes started by any of the server's threads."""
    out: list[int] = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            out.extend(int(x) for x in (task / "children").read_text().split())
    except OSError:
        pass
    return out


if __name__ == "__main__":
    sys.exit(main())
