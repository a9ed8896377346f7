"""Drivers: the same rater policies (raters.py) against a server over gRPC, or against
the engines in this process (no server: for exploring options quickly in benchmarks).

`run(driver, settings)` creates a session, and for each generation shown: streams it,
asks the rater for its similarities and ratings (noise included), yields one record,
and rates. Both drivers hand the rater exactly what a remote client receives: float32
world positions in metres and the wire skeleton.

A record: {"generation": shown count from 0, "best_similarity", "ratings": rating
actions so far, "rated_best_similarity": the best similarity among what this generation
is rated best ("good", or the top score; noise included), and for Retrieve
"target_rank" (1-based place of the first wanted candidate: the target clip, or a
member of the wanted class; absent when none is shown) and "share" (the share of the
shown that are wanted)}.
"""

from __future__ import annotations

import sys
import tempfile
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from .. import ops
from .api import Api, Shown, rate_with_retries
from .bodies import Bodies
from .features import LABAN, POSE, Profile
from .raters import (
    EditRater,
    LabelRater,
    ProfileRater,
    Rater,
    load_labels,
    noise_rng,
    noisy_levels,
    noisy_scores,
)

__all__ = ["ENGINES", "RATERS", "GrpcDriver", "InProcessDriver", "Settings", "run"]

ENGINES = ("generate", "edit", "retrieve")
RATERS = ("laban", "pose", "labels")


@dataclass
class Settings:
    engine: str
    generations: int = 10
    preset: str = ""
    seed: int = 1
    target: str | None = None  # a library motion id; edit: comma-separated weights
    motion: str | None = None  # edit: the motion to edit
    population: int = 0
    stop_at: float | None = None
    results: int = 0  # retrieve
    window_seconds: float = 0.0  # retrieve: search windows of clips
    noise: float = 0.0  # rating noise (raters.noisy_scores)
    rater: str = "laban"  # generate / retrieve: RATERS
    labels: Path | None = None  # rater "labels": the labels file
    want: Sequence[str] = ()  # rater "labels": the wanted labels (default: drawn)
    # In-process only: GA overrides of the default preset, and engine options.
    ga: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)


class Session:
    """One open session as a driver holds it."""

    generation: int
    state: Any

    def shown(self) -> tuple[int, list[Shown]]:
        raise NotImplementedError

    def rate(self, generation: int, ratings: Sequence[Any]) -> int:
        raise NotImplementedError

    def generate_pool(self) -> list[str]:
        """Generate: the clips the session breeds from."""
        return []

    def edit_rater(self, weights: Sequence[float] | None, seed: int) -> EditRater:
        raise NotImplementedError

    def close(self) -> None:
        pass


class Driver:
    """Where sessions run; the library's motions as a client sees them."""

    def __init__(self) -> None:
        self._profiles: dict[tuple[str, tuple[str, ...]], Profile] = {}
        self.bodies = Bodies()

    def library_ids(self) -> list[str]:
        raise NotImplementedError

    def library_shown(self, motion_id: str) -> Shown:
        raise NotImplementedError

    def open(self, s: Settings) -> Session:
        raise NotImplementedError

    def profile(self, rater: str, also: Sequence[str] = ()) -> Profile:
        """The library's profile under a profile rater, built once per driver."""
        ids = self.library_ids()
        ids += [m for m in also if m not in ids]
        key = (rater, tuple(ids))
        if key not in self._profiles:
            featurize, metric = LABAN if rater == "laban" else POSE
            self._profiles[key] = Profile.build(
                ids, self.library_shown, featurize, self.bodies, metric
            )
        return self._profiles[key]


def make_rater(driver: Driver, session: Session, s: Settings) -> Rater:
    """The rater `s` asks for, its target or class drawn from the seed when not given."""
    if s.engine == "edit":
        weights = None if s.target is None else [float(x) for x in s.target.split(",")]
        return session.edit_rater(weights, s.seed)
    if s.rater not in RATERS:
        raise ValueError(f"--rater must be one of {RATERS}")
    if s.rater == "labels":
        if s.labels is None:
            raise ValueError("--rater labels needs --labels FILE")
        labels = load_labels(s.labels)
        want = frozenset(s.want)
        if not want:
            pool = sorted(m for m in driver.library_ids() if labels.get(m))
            if not pool:
                raise ValueError("no library motion has labels in the labels file")
            want = labels[str(np.random.default_rng([s.seed, 7]).choice(pool))]
        return LabelRater(labels, want)
    featurize, _ = LABAN if s.rater == "laban" else POSE
    profile = driver.profile(s.rater, [s.target] if s.target else [])
    pool = sorted(profile.features)
    if s.engine == "generate":
        pool = [m for m in session.generate_pool() if m in profile.features] or pool
    motion_id = s.target or str(np.random.default_rng([s.seed, 7]).choice(pool))
    if motion_id not in profile.features:
        raise ValueError(f"target {motion_id!r} is not a library motion with features")
    return ProfileRater(motion_id, profile, featurize, driver.bodies)


def run(driver: Driver, s: Settings) -> Iterator[dict[str, Any]]:
    """Create a session and rate it; yield one record a generation shown."""
    if s.engine not in ENGINES:
        raise ValueError(f"--engine must be one of {ENGINES}")
    session = driver.open(s)
    try:
        rater = make_rater(driver, session, s)
        ratings = 0
        for shown_count in range(s.generations):
            gen_id, shown = session.shown()
            sims = rater.similarities(shown)
            noise = noise_rng(s.seed, shown_count)
            given: list[Any]
            if s.engine == "retrieve":
                given = noisy_levels(rater.levels(shown, sims), s.noise, noise)
                top = [i for i, x in enumerate(given) if x == "good"]
            else:
                given = noisy_scores(rater.scores(shown, sims), s.noise, noise)
                top = [i for i, x in enumerate(given) if x == max(given)]
            record: dict[str, Any] = {
                "generation": shown_count,
                "generation_id": gen_id,
                "best_similarity": round(max(sims), 6),
                "ratings": ratings,
                "rated_best_similarity": round(max((sims[i] for i in top), default=-1.0), 6),
            }
            if s.engine == "retrieve":
                rank = rater.rank(shown)
                if rank is not None:
                    record["target_rank"] = rank
                record["share"] = round(rater.share(shown), 6)
            yield record
            done = s.stop_at is not None and max(sims) >= s.stop_at
            if done or shown_count == s.generations - 1:
                break
            if s.engine == "retrieve":
                ratings += sum(x != "normal" for x in given)
            else:
                ratings += len(given)
            session.rate(gen_id, given)
    finally:
        session.close()


# ------------------------------------------------------------------ over gRPC


class GrpcDriver(Driver):
    """Sessions on a server, through its public API only."""

    def __init__(self, api: Api) -> None:
        super().__init__()
        self.api = api

    def library_ids(self) -> list[str]:
        # The server's own library, not every client's uploads: a rater must not pay
        # for others' big files.
        return self.api.motion_ids(uploaded=False)

    def library_shown(self, motion_id: str) -> Shown:
        return self.api.stream_motion(motion_id)

    def open(self, s: Settings) -> Session:
        return _GrpcSession(self.api, s)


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


class _GrpcSession(Session):
    def __init__(self, api: Api, s: Settings) -> None:
        self.api = api
        created = api.sessions.CreateSession(
            session_request(api, s, api.motion_ids()), metadata=api.md
        )
        self.sid, self.secret = created.session.session_id, created.secret
        self.state = created.session
        self.generation = self.state.current_generation_id
        # Before anything else can fail: with these, an interrupted run's session can
        # still be deleted (DeleteSession), or reached, by whoever ran it.
        print(f"iec-motion rate: session {self.sid} secret {self.secret}", file=sys.stderr)

    def shown(self) -> tuple[int, list[Shown]]:
        return self.api.stream(self.sid, self.secret, self.generation)

    def rate(self, generation: int, ratings: Sequence[Any]) -> int:
        pb = self.api.pb
        req = pb.RateRequest(session_id=self.sid, secret=self.secret, generation_id=generation)
        if ratings and isinstance(ratings[0], str):
            table = {"bad": pb.LEVEL_BAD, "normal": pb.LEVEL_NORMAL, "good": pb.LEVEL_GOOD}
            req.levels.extend(table[x] for x in ratings)
        else:
            req.scores.extend(int(x) for x in ratings)
        req.request_id = uuid.uuid4().hex
        self.generation = rate_with_retries(self.api, req).generation_id
        return self.generation

    def generate_pool(self) -> list[str]:
        return list(self.state.generate.motion_ids)

    def edit_rater(self, weights: Sequence[float] | None, seed: int) -> EditRater:
        """The hidden edit: the session's motion with hidden band weights, made locally
        by the Edit engine on the motion as the server holds it (ExportMotion)."""
        from .. import engines
        from ..library import Library

        e = self.state.edit
        options: dict[str, Any] = dict(
            motion_id=e.motion_id,
            weight_min=e.weight_min,
            weight_max=e.weight_max,
            wavelet=e.wavelet,
            boundary=e.boundary,
            representation=e.representation,
            edit_root_translation=e.edit_root_translation,
        )
        if e.transform:
            options["transform"] = e.transform
        exported = self.api.library.ExportMotion(
            self.api.pb.GetMotionRequest(motion_id=e.motion_id), metadata=self.api.md
        )
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "lib" / f"{e.motion_id}.bvh"
            path.parent.mkdir(parents=True)
            path.write_text(exported.bvh, encoding="utf-8")
            lib = Library(Path(tmp) / "lib", cache_dir=Path(tmp) / "cache", use_cache=False)
            engine: Any = engines.create("edit", lib, options, None, 0)
            return _edit_rater(engine, weights, seed)

    def close(self) -> None:
        pb = self.api.pb
        self.api.sessions.DeleteSession(
            pb.SessionRef(session_id=self.sid, secret=self.secret), metadata=self.api.md
        )


def _edit_rater(engine: Any, weights: Sequence[float] | None, seed: int) -> EditRater:
    o = engine.options
    if weights is None:
        rng = np.random.default_rng([seed, 11])
        weights = rng.uniform(o["weight_min"], o["weight_max"], engine.band_count)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (engine.band_count,):
        raise ValueError(f"--target needs {engine.band_count} weights for this motion")
    return EditRater(w, ops.wire_positions(engine.apply(w)).astype(np.float64))


# ------------------------------------------------------------------ in process


class InProcessDriver(Driver):
    """The engines without the server: what the service would do, in this process.
    Settings.ga overrides the default preset's GA options and Settings.options sets
    engine options (the server exposes only the presets). Edit targets are made on the
    session's motion itself, not on its BVH export, so edit figures can differ from a
    gRPC run in the last digits."""

    def __init__(self, library: Path | None = None) -> None:
        from ..library import Library

        super().__init__()
        self.library = Library(library) if library is not None else Library.default()

    def library_ids(self) -> list[str]:
        return list(self.library.ids)

    def library_shown(self, motion_id: str) -> Shown:
        return shown_of(self.library.get(motion_id).motion, 0, motion_id=motion_id)

    def open(self, s: Settings) -> Session:
        return _LocalSession(self.library, s)


def shown_of(motion: Any, index: int, candidate: Any = None, motion_id: str = "") -> Shown:
    """What the service streams of a motion: float32 wire positions and the wire
    skeleton (rest offsets from the all-zero frame, as the service computes them)."""
    positions = ops.wire_positions(motion).astype(np.float64)
    rest = ops.wire_positions(motion.with_values(np.zeros((1, motion.num_channels))))[0]
    parents = np.asarray(motion.parents, dtype=np.int64)
    offsets = rest - np.where(parents[:, None] >= 0, rest[np.maximum(parents, 0)], 0.0)
    skeleton = SimpleNamespace(
        joint_names=list(motion.joint_names),
        parents=[int(x) for x in parents],
        is_end_site=[bool(e) for e in motion.is_end_site],
        rest_offsets=np.ascontiguousarray(offsets, dtype="<f4").tobytes(),
    )
    return Shown(
        index,
        getattr(candidate, "label", ""),
        getattr(candidate, "motion_id", motion_id),
        getattr(candidate, "start_time", 0.0),
        getattr(candidate, "end_time", 0.0),
        float(motion.frame_time),
        skeleton,
        positions,
    )


class _LocalSession(Session):
    def __init__(self, library: Any, s: Settings) -> None:
        from .. import engines

        options: dict[str, Any] = dict(s.options)
        if s.engine == "edit":
            ids = list(library.ids)
            options["motion_id"] = s.motion or str(np.random.default_rng([s.seed, 5]).choice(ids))
        elif s.engine == "retrieve":
            if s.results:
                options["results"] = s.results
            if s.window_seconds:
                options["window_seconds"] = s.window_seconds
        ga: dict[str, Any] = {"preset": s.preset or "default"}
        if s.population:
            ga["population"] = s.population
        if ga["preset"] == "default":
            ga.update(s.ga)
        self.engine: Any = engines.create(s.engine, library, options, ga, s.seed)
        self.generation = self.engine.evolution.current

    def shown(self) -> tuple[int, list[Shown]]:
        cands = self.engine.candidates(self.generation)
        return self.generation, [shown_of(c.motion, i, c) for i, c in enumerate(cands)]

    def rate(self, generation: int, ratings: Sequence[Any]) -> int:
        self.generation = self.engine.rate(generation, list(ratings))
        return self.generation

    def generate_pool(self) -> list[str]:
        return list(self.engine.options["motion_ids"])

    def edit_rater(self, weights: Sequence[float] | None, seed: int) -> EditRater:
        return _edit_rater(self.engine, weights, seed)
