"""`iec-motion rate`: a simulated user that rates over gRPC towards a hidden target.

It speaks only the public API, exactly as a remote evaluation server would: it creates a
session, streams each generation's candidates (world positions in metres), scores every
candidate by its similarity to a hidden target, rates, and prints one JSON line per
generation shown:

    {"generation": 3, "best_similarity": 0.81, "ratings": 24, "target_rank": 2}

Similarity is in 0..1, 1 = the target itself:

- generate: a target library clip; similarity of Laban feature profiles (the paper's 18
  features, computed here from the streamed positions), z-scored with the library's own
  spread, exp(-distance / sqrt(18)).
- edit: the result of a hidden band-weight vector on the session's motion (built locally
  by the Edit engine on the motion fetched with ExportMotion); similarity
  exp(-mean joint distance / 5 cm).
- retrieve: a hidden library motion; Laban similarity as for generate, and target_rank is
  the target's place among the results (1 = shown first; absent when not shown).

The rater rates like a person comparing what is on screen side by side: scores spread
1..5 from the least to the most similar candidate of the generation; levels mark the
most similar quarter good and the least similar quarter bad, the rest stays normal.
`ratings` counts rating actions (scores given; levels clicked, i.e. not normal).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import ops
from .motion import Motion

ENGINES = ("generate", "edit", "retrieve")
EDIT_SCALE_M = 0.05


# ------------------------------------------------------------------ wire data


@dataclass
class Shown:
    """One streamed candidate: header fields plus (F, J, 3) float64 positions."""

    index: int
    label: str
    motion_id: str
    start_time: float
    end_time: float
    frame_time: float
    skeleton: Any  # pb.Skeleton
    positions: np.ndarray


def collect(chunks: Iterator[Any]) -> tuple[int, list[Shown]]:
    shown: dict[int, Shown] = {}
    parts: dict[int, list[Any]] = {}
    generation = 0
    for c in chunks:
        generation = c.generation_id
        if c.HasField("header"):
            h = c.header
            shown[c.candidate_index] = Shown(
                c.candidate_index,
                h.label,
                h.motion_id,
                h.start_time,
                h.end_time,
                h.frame_time,
                h.skeleton,
                np.zeros((0,)),
            )
            parts[c.candidate_index] = []
        else:
            parts[c.candidate_index].append(c.frames)
    for index, s in shown.items():
        frames = sorted(parts[index], key=lambda f: f.first_frame)
        joints = len(s.skeleton.joint_names)
        data = b"".join(f.positions for f in frames)
        s.positions = np.frombuffer(data, dtype="<f4").reshape(-1, joints, 3).astype(np.float64)
    return generation, [shown[i] for i in sorted(shown)]


def skeleton_motion(skeleton: Any, frame_time: float) -> Motion:
    """A channel-less Motion holding only the wire skeleton (its bone vectors as OFFSETs)."""
    joints = len(skeleton.joint_names)
    return Motion(
        name="wire",
        joint_names=list(skeleton.joint_names),
        parents=np.array(skeleton.parents, dtype=np.int64),
        offsets=np.frombuffer(skeleton.rest_offsets, dtype="<f4").reshape(joints, 3),
        is_end_site=np.array(skeleton.is_end_site, dtype=bool),
        channels=[()] * joints,
        frame_time=frame_time,
        values=np.zeros((1, 0)),
    )


class Profiler:
    """Laban features (engines.laban) of streamed positions. End nodes and the body size
    come from the first streamed candidate of each skeleton (its animation), found as the
    server finds them in its library."""

    def __init__(self) -> None:
        self._nodes: dict[tuple[Any, ...], tuple[Any, float]] = {}

    def features(self, s: Shown) -> np.ndarray:
        from . import skeleton
        from .engines import laban

        key = (tuple(s.skeleton.joint_names), bytes(s.skeleton.rest_offsets))
        if key not in self._nodes:
            parents = np.array(s.skeleton.parents, dtype=np.int64)
            joints = len(parents)
            bones = np.frombuffer(s.skeleton.rest_offsets, dtype="<f4").reshape(joints, 3)
            lengths = np.linalg.norm(bones.astype(np.float64), axis=1)
            if not lengths.any():  # an old server: measure the streamed frames instead
                lengths = skeleton.lengths_from_positions(parents, s.positions)
            nodes = skeleton.end_nodes_from_positions(
                list(s.skeleton.joint_names),
                parents,
                np.array(s.skeleton.is_end_site, dtype=bool),
                s.positions[:: max(1, len(s.positions) // 240)],
                lengths,
                what="the streamed skeleton",
            )
            self._nodes[key] = (nodes, skeleton.body_size(s.positions, nodes))
        nodes, size = self._nodes[key]
        q = laban.frame_quantities(s.positions, s.frame_time, nodes, size)
        return laban.range_features(q, np.array([[0, q.num_frames]]))[0]


# ------------------------------------------------------------------ client


class Api:
    """Stubs plus the call metadata (token)."""

    def __init__(
        self,
        address: str,
        token: str | None = None,
        channel: Any = None,
        tls: Any = None,
    ) -> None:
        """`tls`: grpc.ssl_channel_credentials (see `tls_credentials`), else plaintext."""
        import grpc

        from .proto import iec_motion_pb2 as pb
        from .proto import iec_motion_pb2_grpc as rpc

        self.pb = pb
        options = [
            ("grpc.max_receive_message_length", 256 << 20),
            ("grpc.max_send_message_length", 64 << 20),
        ]
        if channel is None:
            channel = (
                grpc.secure_channel(address, tls, options=options)
                if tls is not None
                else grpc.insecure_channel(address, options=options)
            )
        self.channel = channel
        self.md = (("authorization", f"Bearer {token}"),) if token else ()
        self.library = rpc.LibraryServiceStub(self.channel)
        self.sessions = rpc.SessionServiceStub(self.channel)

    def stream_motion(self, motion_id: str) -> Shown:
        req = self.pb.StreamMotionRequest(motion_id=motion_id)
        _, shown = collect(self.library.StreamMotion(req, metadata=self.md))
        return shown[0]

    def stream(self, session_id: str, secret: str, generation: int) -> tuple[int, list[Shown]]:
        req = self.pb.StreamGenerationRequest(
            session_id=session_id, secret=secret, generation_id=generation
        )
        return collect(self.sessions.StreamGeneration(req, metadata=self.md))


@dataclass
class LibraryProfile:
    """Every library motion's Laban features and their spread (for z-scores)."""

    features: dict[str, np.ndarray]
    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fetch(cls, api: Api, profiler: Profiler, also: Sequence[str] = ()) -> LibraryProfile:
        """The server's own library (not every client's uploads: a rater must not pay
        for others' big files), plus the motions named in `also`."""
        motions = api.library.ListMotions(api.pb.ListMotionsRequest(), metadata=api.md).motions
        ids = [m.id for m in motions if not m.uploaded]
        ids += [m for m in also if m not in ids]
        feats = {}
        for motion_id in ids:
            try:
                feats[motion_id] = profiler.features(api.stream_motion(motion_id))
            except ValueError:
                continue  # not a humanoid the features understand
        stack = np.array(list(feats.values()))
        mean = stack.mean(axis=0)
        scale = np.maximum(stack.std(axis=0), 1e-6 + 1e-3 * np.abs(mean))
        return cls(feats, mean, scale)

    def similarity(self, a: np.ndarray, b: np.ndarray) -> float:
        d = np.linalg.norm((a - b) / self.scale)
        return float(np.exp(-d / np.sqrt(len(a))))


# ------------------------------------------------------------------ targets


class Target:
    def similarities(self, shown: list[Shown]) -> list[float]:
        raise NotImplementedError

    def rank(self, shown: list[Shown]) -> int | None:
        return None

    def describe(self) -> str:
        raise NotImplementedError


@dataclass
class FeatureTarget(Target):
    motion_id: str
    profile: LibraryProfile
    profiler: Profiler
    cache: dict[tuple[str, float, float, str], float] = field(default_factory=dict)

    def similarities(self, shown: list[Shown]) -> list[float]:
        target = self.profile.features[self.motion_id]
        out = []
        for s in shown:
            # Retrieve shows library motions again and again: remember them.
            key = (s.motion_id, s.start_time, s.end_time, "" if s.motion_id else s.label)
            if key not in self.cache:
                self.cache[key] = self.profile.similarity(self.profiler.features(s), target)
            out.append(self.cache[key])
        return out

    def rank(self, shown: list[Shown]) -> int | None:
        for i, s in enumerate(shown):
            if s.motion_id == self.motion_id:
                return i + 1
        return None

    def describe(self) -> str:
        return self.motion_id


@dataclass
class PoseTarget(Target):
    weights: np.ndarray
    positions: np.ndarray  # (F, J, 3) metres

    def similarities(self, shown: list[Shown]) -> list[float]:
        out = []
        for s in shown:
            n = min(len(s.positions), len(self.positions))
            err = np.linalg.norm(s.positions[:n] - self.positions[:n], axis=-1).mean()
            out.append(float(np.exp(-err / EDIT_SCALE_M)))
        return out

    def describe(self) -> str:
        return "weights " + " ".join(f"{w:.2f}" for w in self.weights)


def edit_target(api: Api, state: Any, weights: Sequence[float] | None, seed: int) -> PoseTarget:
    """The hidden edit: the session's motion with hidden band weights, made locally by
    the Edit engine on the motion as the server holds it (ExportMotion)."""
    from . import engines
    from .library import Library

    options = dict(
        motion_id=state.edit.motion_id,
        weight_min=state.edit.weight_min,
        weight_max=state.edit.weight_max,
        wavelet=state.edit.wavelet,
        boundary=state.edit.boundary,
        representation=state.edit.representation,
        edit_root_translation=state.edit.edit_root_translation,
    )
    if state.edit.transform:
        options["transform"] = state.edit.transform
    exported = api.library.ExportMotion(
        api.pb.GetMotionRequest(motion_id=options["motion_id"]), metadata=api.md
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lib" / f"{options['motion_id']}.bvh"
        path.parent.mkdir(parents=True)
        path.write_text(exported.bvh, encoding="utf-8")
        lib = Library(Path(tmp) / "lib", cache_dir=Path(tmp) / "cache", use_cache=False)
        engine: Any = engines.create("edit", lib, options, None, 0)
        if weights is None:
            rng = np.random.default_rng([seed, 11])
            weights = rng.uniform(options["weight_min"], options["weight_max"], engine.band_count)
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (engine.band_count,):
            raise ValueError(f"--target needs {engine.band_count} weights for this motion")
        motion = engine.apply(w)
    return PoseTarget(w, ops.wire_positions(motion).astype(np.float64))


# ------------------------------------------------------------------ rating


def scores_for(sims: Sequence[float]) -> list[int]:
    s = np.asarray(sims, dtype=np.float64)
    spread = s.max() - s.min()
    if spread < 1e-9:
        return [3] * len(s)
    return [int(x) for x in 1 + np.rint(4 * (s - s.min()) / spread)]


def levels_for(sims: Sequence[float]) -> list[str]:
    s = np.asarray(sims, dtype=np.float64)
    k = max(1, len(s) // 4)
    order = np.argsort(-s, kind="stable")
    out = ["normal"] * len(s)
    if s.max() - s.min() < 1e-9:
        return out
    for i in order[:k]:
        out[int(i)] = "good"
    for i in order[len(s) - k :]:
        if out[int(i)] == "normal":
            out[int(i)] = "bad"
    return out


LEVEL_ORDER = ("bad", "normal", "good")


def noisy_scores(scores: Sequence[int], noise: float, rng: np.random.Generator) -> list[int]:
    """An honest but imprecise person: each score is off by one (up or down, within 1..5)
    with probability `noise`, and a random score with probability noise / 4."""
    out = []
    for x in scores:
        u = rng.random()
        if u < noise / 4:
            x = int(rng.integers(1, 6))
        elif u < noise / 4 + noise:
            x = int(np.clip(x + rng.choice((-1, 1)), 1, 5))
        out.append(int(x))
    return out


def noisy_levels(levels: Sequence[str], noise: float, rng: np.random.Generator) -> list[str]:
    """As noisy_scores, on the three levels bad < normal < good."""
    idx = noisy_scores([LEVEL_ORDER.index(x) + 2 for x in levels], noise, rng)
    return [LEVEL_ORDER[int(np.clip(i - 2, 0, 2))] for i in idx]


def noise_rng(seed: int, generation: int) -> np.random.Generator:
    return np.random.default_rng([seed, 13, generation])


@dataclass
class Settings:
    engine: str
    generations: int = 10
    preset: str = ""
    seed: int = 1
    target: str | None = None
    motion: str | None = None  # edit: the motion to edit
    population: int = 0
    stop_at: float | None = None
    results: int = 0  # retrieve
    window_seconds: float = 0.0  # retrieve: search windows of clips
    noise: float = 0.0  # rating noise (noisy_scores)


def session_request(api: Api, s: Settings, motion_ids: list[str]) -> Any:
    pb = api.pb
    req = pb.CreateSessionRequest(
        engine={
            "generate": pb.ENGINE_GENERATE,
            "edit": pb.ENGINE_EDIT,
            "retrieve": pb.ENGINE_RETRIEVE,
        }[s.engine],
        seed=s.seed,
        ga=pb.GaOptions(preset=s.preset, population=s.population),
    )
    rng = np.random.default_rng([s.seed, 5])
    if s.engine == "edit":
        req.edit.motion_id = s.motion or str(rng.choice(motion_ids))
    elif s.engine == "retrieve":
        req.retrieve.results = s.results
        req.retrieve.window_seconds = s.window_seconds
    else:
        req.generate.SetInParent()
    return req


def run(
    api: Api, s: Settings, profile: LibraryProfile | None = None, profiler: Profiler | None = None
) -> Iterator[dict[str, Any]]:
    """Create a session and rate it; yield one record a generation shown."""
    if s.engine not in ENGINES:
        raise ValueError(f"--engine must be one of {ENGINES}")
    profiler = profiler or Profiler()
    pb = api.pb
    ids = [m.id for m in api.library.ListMotions(pb.ListMotionsRequest(), metadata=api.md).motions]
    created = api.sessions.CreateSession(session_request(api, s, ids), metadata=api.md)
    sid, secret, state = created.session.session_id, created.secret, created.session
    # Before anything else can fail: with these, an interrupted run's session can still
    # be deleted (DeleteSession), or reached, by whoever ran it.
    print(f"iec-motion rate: session {sid} secret {secret}", file=sys.stderr, flush=True)
    target: Target
    if s.engine == "edit":
        weights = None if s.target is None else [float(x) for x in s.target.split(",")]
        target = edit_target(api, state, weights, s.seed)
    else:
        profile = profile or LibraryProfile.fetch(api, profiler, [s.target] if s.target else [])
        pool = sorted(profile.features)
        if s.engine == "generate" and state.generate.motion_ids:
            pool = [m for m in state.generate.motion_ids if m in profile.features] or pool
        motion_id = s.target or str(np.random.default_rng([s.seed, 7]).choice(pool))
        if motion_id not in profile.features:
            raise ValueError(f"target {motion_id!r} is not a library motion with features")
        target = FeatureTarget(motion_id, profile, profiler)
    ratings = 0
    generation = state.current_generation_id
    try:
        for shown_count in range(s.generations):
            gen_id, shown = api.stream(sid, secret, generation)
            sims = target.similarities(shown)
            record: dict[str, Any] = {
                "generation": shown_count,
                "generation_id": gen_id,
                "best_similarity": round(max(sims), 6),
                "ratings": ratings,
            }
            if s.engine == "retrieve":
                rank = target.rank(shown)
                if rank is not None:
                    record["target_rank"] = rank
            yield record
            done = s.stop_at is not None and max(sims) >= s.stop_at
            if done or shown_count == s.generations - 1:
                break
            req = pb.RateRequest(session_id=sid, secret=secret, generation_id=gen_id)
            if s.engine == "retrieve":
                levels = noisy_levels(levels_for(sims), s.noise, noise_rng(s.seed, shown_count))
                req.levels.extend(
                    {"bad": pb.LEVEL_BAD, "normal": pb.LEVEL_NORMAL, "good": pb.LEVEL_GOOD}[x]
                    for x in levels
                )
                ratings += sum(x != "normal" for x in levels)
            else:
                req.scores.extend(
                    noisy_scores(scores_for(sims), s.noise, noise_rng(s.seed, shown_count))
                )
                ratings += len(sims)
            req.request_id = uuid.uuid4().hex
            generation = rate_with_retries(api, req).generation_id
    finally:
        api.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret), metadata=api.md)


def rate_with_retries(api: Api, req: Any, attempts: int = 4) -> Any:
    """Rate; if the reply is lost (UNAVAILABLE, DEADLINE_EXCEEDED) send the same request
    again: its request_id makes the server answer a stored Rate with what it produced
    instead of rating twice or refusing."""
    import grpc

    for attempt in range(attempts):
        try:
            return api.sessions.Rate(req, metadata=api.md, timeout=120)
        except grpc.RpcError as exc:
            retry = exc.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
            if not retry or attempt == attempts - 1:
                raise
            time.sleep(0.5 * 2**attempt)
    raise AssertionError("unreachable")


def tls_credentials(ca: Path | None, cert: Path | None = None, key: Path | None = None) -> Any:
    """Credentials that verify the server against `ca` (PEM; None = the system's roots)
    and, with cert and key, present a client certificate."""
    import grpc

    if (cert is None) != (key is None):
        raise ValueError("a client certificate needs both --tls-cert and --tls-key")
    try:
        return grpc.ssl_channel_credentials(
            root_certificates=ca.read_bytes() if ca else None,
            private_key=key.read_bytes() if key else None,
            certificate_chain=cert.read_bytes() if cert else None,
        )
    except OSError as exc:
        raise ValueError(f"cannot read the TLS files: {exc}") from None


# ------------------------------------------------------------------ local server


class LocalServer:
    """`iec-motion serve` on a free loopback port in a subprocess, for `rate` without
    --server (and for the benchmarks)."""

    def __init__(
        self, data_dir: Path | None = None, *extra: str, library: Path | None = None
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="iec-motion-rate-")
        from .library import default_cache_dir

        data = data_dir or Path(self._tmp.name)
        cmd = [
            sys.executable,
            "-m",
            "iec_motion",
            "serve",
            "--port",
            "0",
            "--data-dir",
            str(data),
            "--cache-dir",
            str(default_cache_dir()),
            *(["--library", str(library)] if library is not None else []),
            *extra,
        ]
        env = dict(os.environ)
        src = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("listening on "):
            self.proc.kill()
            raise RuntimeError(f"the local server did not start ({line!r})")
        self.address = line.split()[-1]

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        if self.proc.stdout:
            self.proc.stdout.close()
        self._tmp.cleanup()

    def __enter__(self) -> LocalServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------ CLI


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", required=True, choices=ENGINES)
    p.add_argument(
        "--target",
        default=None,
        help="generate / retrieve: a library motion id; edit: comma-separated band "
        "weights. Default: drawn from --seed",
    )
    p.add_argument("--motion", default=None, help="edit: the motion to edit (default: drawn)")
    p.add_argument("--server", default=None, help="HOST:PORT (default: a local server)")
    p.add_argument("--token", default=None, help="default: $IEC_MOTION_TOKEN")
    p.add_argument(
        "--tls-ca",
        type=Path,
        default=None,
        help="talk TLS to --server, verifying its certificate against this PEM file",
    )
    p.add_argument("--tls", action="store_true", help="TLS with the system's root certificates")
    p.add_argument("--tls-cert", type=Path, default=None, help="client certificate (optional)")
    p.add_argument("--tls-key", type=Path, default=None, help="its private key")
    p.add_argument("--generations", type=int, default=10, help="generations shown")
    p.add_argument("--preset", default="", choices=("", "default", "paper"))
    p.add_argument("--population", type=int, default=0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--window-seconds",
        type=float,
        default=0.0,
        help="retrieve: search overlapping windows of this length",
    )
    p.add_argument("--stop-at", type=float, default=None, help="stop at this similarity")
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="an honest but imprecise rater: a rating is off by one with probability P "
        "and random with probability P/4 (0..0.8)",
    )
    p.add_argument(
        "--library",
        type=Path,
        default=None,
        help="without --server: the local server's library folder (default: the bundled one)",
    )
    p.add_argument("--json", action="store_true", help="one JSON line a generation")


def cmd_rate(args: argparse.Namespace) -> int:
    import grpc

    settings = Settings(
        engine=args.engine,
        generations=args.generations,
        preset=args.preset,
        seed=args.seed,
        target=args.target,
        motion=args.motion,
        population=args.population,
        stop_at=args.stop_at,
        window_seconds=args.window_seconds,
        noise=args.noise,
    )
    if not 0.0 <= args.noise <= 0.8:
        print("iec-motion rate: --noise must be within 0..0.8", file=sys.stderr)
        return 2
    local = None if args.server else LocalServer(library=args.library)
    address = args.server or (local.address if local else "")
    try:
        tls = None
        if args.tls or args.tls_ca or args.tls_cert:
            tls = tls_credentials(args.tls_ca, args.tls_cert, args.tls_key)
    except ValueError as exc:
        print(f"iec-motion rate: {exc}", file=sys.stderr)
        return 2
    api = Api(address, args.token or os.environ.get("IEC_MOTION_TOKEN"), tls=tls)
    try:
        for record in run(api, settings):
            if args.json:
                print(json.dumps(record), flush=True)
            else:
                rank = record.get("target_rank")
                extra = f", target shown at {rank}" if rank else ""
                print(
                    f"generation {record['generation']}: best similarity "
                    f"{record['best_similarity']:.3f} after {record['ratings']} ratings{extra}",
                    flush=True,
                )
    except grpc.RpcError as exc:
        print(f"iec-motion rate: {exc.code().name}: {exc.details()}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"iec-motion rate: {exc}", file=sys.stderr)
        return 2
    finally:
        api.channel.close()
        if local is not None:
            local.close()
    return 0
