"""Load: many concurrent sessions in one server process, loopback only, bounded.

Each simulated user creates a session (engines in turn: generate, edit, retrieve), then
for a fixed number of rounds: thinks, rates the current generation and streams the next
one. Printed: p50 / p99 of rate-to-last-candidate latency (Rate sent -> last chunk of the
next generation received; target p99 <= 200 ms), candidate bytes per second streamed,
and the server's CPU time.

    python benchmarks/load.py [--sessions 50] [--rounds 6] [--think 2.0] [--engines ...]

--think is a person's pause between seeing a generation and rating it (uniform within
0.5x..1.5x); --think 0 measures saturation instead (every user rating back to back).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path

import grpc
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

from iec_motion import rate  # noqa: E402
from iec_motion.proto import iec_motion_pb2 as pb  # noqa: E402
from iec_motion.proto import iec_motion_pb2_grpc as rpc  # noqa: E402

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


async def stream_bytes(stub: rpc.SessionServiceStub, sid: str, secret: str, gen: int) -> int:
    total = 0
    req = pb.StreamGenerationRequest(session_id=sid, secret=secret, generation_id=gen)
    async for chunk in stub.StreamGeneration(req):
        total += chunk.ByteSize()
    return total


async def user(
    i: int,
    engine: str,
    stub: rpc.SessionServiceStub,
    args: argparse.Namespace,
    latencies: list[float],
    volume: list[int],
) -> None:
    rng = np.random.default_rng([args.seed, i])
    created = await stub.CreateSession(REQUESTS[engine](1000 + i))
    sid, secret = created.session.session_id, created.secret
    gen = created.session.generations[0]
    volume.append(await stream_bytes(stub, sid, secret, gen.generation_id))
    for _ in range(args.rounds):
        if args.think > 0:
            await asyncio.sleep(args.think * rng.uniform(0.5, 1.5))
        req = pb.RateRequest(session_id=sid, secret=secret, generation_id=gen.generation_id)
        if engine == "retrieve":
            req.levels.extend(int(x) for x in rng.integers(0, 3, gen.candidate_count))
        else:
            req.scores.extend(int(x) for x in rng.integers(1, 6, gen.candidate_count))
        t0 = time.perf_counter()
        gen = await stub.Rate(req)
        volume.append(await stream_bytes(stub, sid, secret, gen.generation_id))
        latencies.append(time.perf_counter() - t0)
    await stub.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))


async def main_async(args: argparse.Namespace, address: str) -> None:
    options = [("grpc.max_receive_message_length", 256 << 20)]
    async with grpc.aio.insecure_channel(address, options=options) as channel:
        stub = rpc.SessionServiceStub(channel)
        # Warm each engine once (tables, features, caches), outside the measurement.
        for engine in args.engines:
            created = await stub.CreateSession(REQUESTS[engine](1))
            await stub.DeleteSession(
                pb.SessionRef(session_id=created.session.session_id, secret=created.secret)
            )
        latencies: list[float] = []
        volume: list[int] = []
        t0 = time.perf_counter()
        await asyncio.gather(
            *(
                user(i, args.engines[i % len(args.engines)], stub, args, latencies, volume)
                for i in range(args.sessions)
            )
        )
        wall = time.perf_counter() - t0
    lat = np.array(latencies) * 1000
    print(
        f"{args.sessions} sessions x {args.rounds} rounds ({', '.join(args.engines)}), "
        f"think {args.think:.1f} s, wall {wall:.1f} s"
    )
    print(
        f"rate-to-last-candidate latency: p50 {np.percentile(lat, 50):.0f} ms, "
        f"p99 {np.percentile(lat, 99):.0f} ms, max {lat.max():.0f} ms "
        f"(target p99 <= 200 ms: {'met' if np.percentile(lat, 99) <= 200 else 'NOT met'})"
    )
    print(
        f"candidates streamed: {sum(volume) / wall / 1e6:.2f} MB/s "
        f"({sum(volume) / 1e6:.1f} MB, mean generation {statistics.mean(volume) / 1e3:.0f} kB)"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sessions", type=int, default=50)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--think", type=float, default=2.0)
    p.add_argument("--engines", nargs="+", default=["generate", "edit", "retrieve"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--server", default=None, help="HOST:PORT of a running loopback server")
    args = p.parse_args()
    local = None if args.server else rate.LocalServer()
    address = args.server or local.address  # type: ignore[union-attr]
    if not address.startswith(("127.", "localhost", "[::1]")):
        print("load.py talks to loopback servers only", file=sys.stderr)
        return 2
    try:
        asyncio.run(main_async(args, address))
        if local is not None:
            import resource  # noqa: F401 - unix only; CPU of the child below

            cpu = _child_cpu(local.proc.pid)
            if cpu is not None:
                print(f"server CPU time: {cpu:.1f} s")
    finally:
        if local is not None:
            local.close()
    return 0


def _child_cpu(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        import os

        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


if __name__ == "__main__":
    sys.exit(main())
