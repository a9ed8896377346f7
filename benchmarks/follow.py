"""Retrieve's choice of what to show, measured fast: the raters of iec_motion.client on
what a session shows, by motion id, without building or streaming the motions.

benchmarks/convergence.py drives a whole session as a client would (every shown motion
built, streamed, measured): about 50 s a session on a 2,200-clip archive. Here the
session's engine picks its entries and the rater judges them from what it knows of each
library clip (labels; the profile raters' features of the clip as streamed, computed
once and cached), which is what it would measure: Retrieve shows whole library clips.
The rating noise and the records are drawn as client.run draws them; the wanted class
or target too, but among the clips the index holds (convergence.py: among all). On
the 2,200-clip archive, 3 seeds, the two gave the same figures (before that change).

    python benchmarks/follow.py --labelled many|diverse [--archive-seed S]
        --rater labels|pose|laban [--seeds 10] [--first-seed 1] [--noise 0 0.15]
        [--presets default paper] [--generations 10] [--set NAME=VALUE ...] [--entries N]

--set overrides a RetrieveSession class constant (FOLLOW=0.7) for exploring variants;
--entries N (labels rater) times the engine on the archive grown to N entries.
Printed per preset and noise: rank 1 of what is wanted by generation 5 / 10 (counted
from 1 = the first, random one), the mean share of the shown that are wanted at
generations 1 / 5 / 10, and the engine's CPU time per generation.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

# One BLAS thread, as the server runs (cli.main): the ms figures are then what a
# generation costs a server process.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from iec_motion import client, engines  # noqa: E402
from iec_motion.client.bodies import Bodies  # noqa: E402
from iec_motion.client.drivers import shown_of  # noqa: E402
from iec_motion.client.features import LABAN, POSE, Profile  # noqa: E402
from iec_motion.client.raters import (  # noqa: E402
    LabelRater,
    ProfileRater,
    Rater,
    load_labels,
    noise_rng,
    noisy_levels,
)
from iec_motion.engines import retrieve  # noqa: E402
from iec_motion.engines.retrieve import RetrieveSession  # noqa: E402
from iec_motion.library import Library, default_cache_dir  # noqa: E402


def profile_of(library: Library, rater: str, folder: Path) -> Profile:
    """The profile rater's features of every library clip as streamed, cached on disk
    (the key: the folder and the library's content)."""
    cache = default_cache_dir() / "follow" / f"{folder.name}-{rater}-{library.content_key[:16]}"
    featurize, metric = LABAN if rater == "laban" else POSE
    # Clips the index skips (engines' end nodes not found) are never shown: drawing a
    # wish among them would measure nothing about the interaction.
    ids = list(engines.create("retrieve", library, {}, None, 0).index.clip_ids)
    if cache.with_suffix(".npz").is_file():
        data = np.load(cache.with_suffix(".npz"))
        feats = dict(zip(json.loads(str(data["ids"])), data["features"], strict=True))
        return Profile(feats, metric, data["scale"])
    profile = Profile.build(
        ids,
        lambda m: shown_of(library.get(m).motion, 0, motion_id=m),
        featurize,
        Bodies(),
        metric,
    )
    cache.parent.mkdir(parents=True, exist_ok=True)
    keys = list(profile.features)
    np.savez(
        cache.with_suffix(".npz"),
        ids=json.dumps(keys),
        features=np.array([profile.features[k] for k in keys]),
        scale=profile.scale,
    )
    return profile


class _ByIdRater:
    """A profile rater that looks the shown clip's features up instead of measuring
    its streamed positions (the same numbers: the clip is shown whole)."""

    def __init__(self, inner: ProfileRater) -> None:
        self.inner = inner

    def similarities(self, shown: list[Any]) -> list[float]:
        p = self.inner.profile
        target = p.features[self.inner.motion_id]
        return [p.similarity(p.features[s.motion_id], target) for s in shown]

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def make_rater(kind: str, ids: list[str], seed: int, labels: Any, profile: Any) -> Any:
    """As client.drivers.make_rater: the class or target drawn from the seed, here
    among the clips a session searches (`ids`): what a person wants is in the archive."""
    if kind == "labels":
        pool = sorted(m for m in ids if labels.get(m))
        return LabelRater(labels, labels[str(np.random.default_rng([seed, 7]).choice(pool))])
    featurize, _ = LABAN if kind == "laban" else POSE
    pool = sorted(m for m in profile.features if m in set(ids))
    motion_id = str(np.random.default_rng([seed, 7]).choice(pool))
    return _ByIdRater(ProfileRater(motion_id, profile, featurize))


def grow(library: Library, labels: dict[str, Any], size: int) -> list[str]:
    """Timing at a size the archive lacks: its index with jittered copies of its clips
    appended up to `size` entries (each statistic times exp(0.05 N(0, 1))), the copies
    labelled as their originals; every later session of this process searches it.
    Returns the grown list of entry ids."""
    full = retrieve.build_index(library, smoothing=0.05, window_seconds=0.0, shape_frame="body")
    rng = np.random.default_rng(0)
    extra = rng.integers(len(full), size=max(0, size - len(full)))
    idx = full.subset(list(full.clip_ids))

    def jitter(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, a[extra] * np.exp(0.05 * rng.standard_normal(a[extra].shape))])

    ids = list(full.clip_ids) + [f"copy{i:05d}-{full.clip_ids[e]}" for i, e in enumerate(extra)]
    for i, e in enumerate(extra):
        labels[ids[len(full) + i]] = labels[full.clip_ids[e]]
    big = type(full)(
        clip_ids=ids,
        clip_of=np.arange(len(ids)),
        ranges=np.concatenate([idx.ranges, idx.ranges[extra]]),
        times=np.concatenate([idx.times, idx.times[extra]]),
        raw=jitter(idx.raw),
        clip_raw=jitter(idx.clip_raw),
        skipped={},
        desc=jitter(idx.desc),
        clip_desc=jitter(idx.clip_desc),
    )
    retrieve.build_index = lambda *a, **k: big  # type: ignore[assignment]
    return ids


def run_one(
    library: Library,
    rater: Rater,
    preset: str,
    seed: int,
    noise: float,
    generations: int,
    entries: list[str] | None = None,
) -> dict[str, Any]:
    options = {"entries": entries} if entries else {}
    engine: Any = engines.create("retrieve", library, options, {"preset": preset}, seed)
    gen = engine.evolution.current
    rank1_at = None
    shares = []
    cpu = 0.0
    for k in range(generations):
        genes = engine.evolution.get(gen).genes
        entries = [e for e, _ in engine.pick(genes)]
        shown = [
            SimpleNamespace(motion_id=engine.index.clip_ids[int(engine.index.clip_of[e])])
            for e in entries
        ]
        sims = rater.similarities(shown)
        if rank1_at is None and rater.rank(shown) == 1:
            rank1_at = k + 1
        shares.append(rater.share(shown))
        if k == generations - 1:
            break
        given = noisy_levels(rater.levels(shown, sims), noise, noise_rng(seed, k))
        t0 = time.process_time()
        gen = engine.rate(gen, given)
        cpu += time.process_time() - t0
    return {"rank1_at": rank1_at, "shares": shares, "cpu": cpu / max(1, generations - 1)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--labelled", choices=("many", "diverse"), default="many")
    p.add_argument(
        "--archive-seed", type=int, default=0, help="the labelled archive drawn from this seed"
    )
    p.add_argument("--rater", choices=client.RATERS, default="labels")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=1, help="seeds from this one on")
    p.add_argument("--noise", nargs="+", type=float, default=[0.0])
    p.add_argument("--presets", nargs="+", default=["default"])
    p.add_argument("--generations", type=int, default=10)
    p.add_argument("--trace", action="store_true", help="per session: wanted shown a generation")
    p.add_argument("--set", nargs="*", default=[], help="NAME=VALUE RetrieveSession constants")
    p.add_argument(
        "--entries", type=int, default=0, help="labels rater: grow the archive to N (timing)"
    )
    args = p.parse_args()
    for x in args.set:
        name, value = x.split("=", 1)
        if not hasattr(RetrieveSession, name):
            p.error(f"RetrieveSession has no {name}")
        setattr(RetrieveSession, name, json.loads(value))
    from convergence import labelled_folder

    folder = labelled_folder(args.labelled, None, args.archive_seed)
    library = Library(folder)
    # Clips the index skips (engines' end nodes not found) are never shown: drawing a
    # wish among them would measure nothing about the interaction.
    ids = list(engines.create("retrieve", library, {}, None, 0).index.clip_ids)
    labels = load_labels(folder / "labels.json") if args.rater == "labels" else None
    grown = None
    if args.entries:
        if labels is None:
            p.error("--entries works with the labels rater")
        ids = grown = grow(library, labels, args.entries)
    profile = profile_of(library, args.rater, folder) if args.rater != "labels" else None
    print(
        f"{args.labelled}, archive seed {args.archive_seed} "
        f"({len(ids)} of {len(library.ids)} clips searchable), "
        f"rater {args.rater}, {args.seeds} seeds, "
        f"{args.generations} generations; overrides {args.set or 'none'}",
        flush=True,
    )
    head = f"{'preset':8} {'noise':>5} {'r1 g5':>6} {'r1 g10':>6} {'share g1/g5/g10':>15}"
    print(f"{head} {'ms/gen':>7}")
    for noise in args.noise:
        for preset in args.presets:
            runs = [
                run_one(
                    library,
                    make_rater(args.rater, ids, seed, labels, profile),
                    preset,
                    seed,
                    noise,
                    args.generations,
                    grown,
                )
                for seed in range(args.first_seed, args.first_seed + args.seeds)
            ]
            n = len(runs)
            if args.trace:
                for seed, r in enumerate(runs, args.first_seed):
                    counts = " ".join(str(round(x * 9)) for x in r["shares"])
                    print(f"  seed {seed:2}: rank 1 at {r['rank1_at']}, wanted shown {counts}")
            r5 = sum(r["rank1_at"] is not None and r["rank1_at"] <= 5 for r in runs)
            r10 = sum(r["rank1_at"] is not None and r["rank1_at"] <= 10 for r in runs)
            share = "/".join(
                f"{statistics.mean(r['shares'][k - 1] for r in runs):.2f}"
                for k in (1, 5, 10)
                if k <= args.generations
            )
            ms = 1000 * statistics.mean(r["cpu"] for r in runs)
            print(
                f"{preset:8} {noise:5.2f} {r5:>3}/{n:<2} {r10:>3}/{n:<2} {share:>15} {ms:7.1f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
