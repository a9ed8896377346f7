"""User fatigue: ratings needed to reach a target, the paper's GA settings vs our default.

For each engine and each of N seeds, the simulated rater (iec_motion.rate, over gRPC
against a local server) rates towards a hidden target drawn from the seed until the best
candidate's similarity reaches the engine's threshold, or a generation cap. Printed per
engine and preset: how often the threshold was reached, generations and ratings needed
(mean and median; a run that never reached it counts with the cap's ratings, so the
paper's figure is a lower bound), and the ratio paper / default of mean ratings.

    python benchmarks/convergence.py [--seeds 20] [--max-generations 20] [--engines ...]
        [--library DIR | --archive N [--archive-seed S]] [--noise 0 0.2] [--in-process]
        [--ga KEY=VALUE ...]

--archive N builds (once, cached under the cache dir) a synthetic archive of N clips from
the bundled ones (benchmarks/archive.py: mirrored, time-warped, cut; --archive-seed draws
another one, for figures on an archive nothing was tuned on) and runs on it;
--library DIR runs on any folder of BVH files. --noise P makes the rater imprecise
(rate.noisy_scores: off by one with probability P, random with P/4), one block of
figures per value. Printed per engine, preset and noise: runs reaching the target,
generations and ratings needed (mean, median), runs in which the best similarity shown
ever fell ("fell"), runs in which it fell below the best the rater had rated best so far
("fell*": a "good" or a generation's top score, noise included; --in-process only, as it
needs the ratings given), and for Retrieve the runs with the target at rank 1 within 10
generations.

--in-process drives the engines directly (no server, no gRPC) with the same rater code
(rate.FeatureTarget / rate.PoseTarget on the very float32 positions the service would
stream), for exploring GA options quickly: `--ga key=value` overrides the default
preset's GA options there (the server exposes only the presets). Edit targets are made
on the session's motion itself, not on its BVH export, so edit figures can differ from
the gRPC run in the last digits. The figures to report come from the gRPC run.

Presets: "paper" is the GA the paper describes (roulette on raw scores, one-point
crossover every time, no elitism, duplicates allowed, as engines/ga.py PRESETS and each
engine's engine_presets define it); engine options stay at their defaults, so the
comparison isolates the GA settings.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

import numpy as np  # noqa: E402

from iec_motion import rate  # noqa: E402

# Threshold of a run: its first generation's best similarity s0 plus GAIN of the way
# to 1 (s0 + gain * (1 - s0)). An absolute threshold says little here: targets differ a
# lot in how close the first random generation already is (some start above any fixed
# threshold). Both presets start from the same generation 0 (same seed, same
# population), so each seed is a paired comparison. Retrieve: the target itself shown.
GAIN = {"generate": 0.4, "edit": 0.5, "retrieve": 1.0}
POPULATION = {"generate": 0, "edit": 0, "retrieve": 4}  # 0 = the engine's preset


class InProcess:
    """The engines and the rater without the server: what rate.run does over gRPC."""

    def __init__(
        self, ga: dict[str, Any], options: dict[str, Any], library: Path | None = None
    ) -> None:
        from iec_motion.library import Library

        self.library = Library(library) if library is not None else Library.default()
        self.ga = ga
        self.options = options
        self.profiler = rate.Profiler()
        feats = {}
        for entry in self.library.entries:
            try:
                feats[entry.id] = self.profiler.features(self.shown(entry.motion, 0))
            except ValueError:
                continue
        stack = np.array(list(feats.values()))
        mean = stack.mean(axis=0)
        scale = np.maximum(stack.std(axis=0), 1e-6 + 1e-3 * np.abs(mean))
        self.profile = rate.LibraryProfile(feats, mean, scale)

    def shown(self, motion: Any, index: int, candidate: Any = None) -> rate.Shown:
        """What the service streams: float32 wire positions and the wire skeleton (rest
        offsets from the all-zero frame, as the service computes them)."""
        positions = rate.ops.wire_positions(motion).astype(np.float64)
        rest = rate.ops.wire_positions(motion.with_values(np.zeros((1, motion.num_channels))))[0]
        parents = np.asarray(motion.parents, dtype=np.int64)
        offsets = rest - np.where(parents[:, None] >= 0, rest[np.maximum(parents, 0)], 0.0)
        skeleton = SimpleNamespace(
            joint_names=list(motion.joint_names),
            parents=[int(x) for x in parents],
            is_end_site=[bool(e) for e in motion.is_end_site],
            rest_offsets=np.ascontiguousarray(offsets, dtype="<f4").tobytes(),
        )
        return rate.Shown(
            index,
            getattr(candidate, "label", ""),
            getattr(candidate, "motion_id", ""),
            getattr(candidate, "start_time", 0.0),
            getattr(candidate, "end_time", 0.0),
            float(motion.frame_time),
            skeleton,
            positions,
        )

    def run(self, s: rate.Settings) -> Any:
        from iec_motion import engines

        ids = self.library.ids
        rng = np.random.default_rng([s.seed, 5])
        options: dict[str, Any] = dict(self.options.get(s.engine, {}))
        if s.engine == "edit":
            options["motion_id"] = str(rng.choice(ids))
        ga: dict[str, Any] = {"preset": s.preset}
        if s.population:
            ga["population"] = s.population
        if s.preset == "default":
            ga.update(self.ga)
        engine: Any = engines.create(s.engine, self.library, options, ga, s.seed)
        target: rate.Target
        if s.engine == "edit":
            o = engine.options
            w = np.random.default_rng([s.seed, 11]).uniform(
                o["weight_min"], o["weight_max"], engine.band_count
            )
            target = rate.PoseTarget(w, rate.ops.wire_positions(engine.apply(w)).astype(float))
        else:
            pool = sorted(self.profile.features)
            if s.engine == "generate":
                pool = [m for m in engine.options["motion_ids"] if m in self.profile.features]
            motion_id = str(np.random.default_rng([s.seed, 7]).choice(pool))
            target = rate.FeatureTarget(motion_id, self.profile, self.profiler)
        ratings = 0
        generation = engine.evolution.current
        for shown_count in range(s.generations):
            cands = engine.candidates(generation)
            shown = [self.shown(c.motion, i, c) for i, c in enumerate(cands)]
            sims = target.similarities(shown)
            record = {
                "generation": shown_count,
                "best_similarity": round(max(sims), 6),
                "ratings": ratings,
            }
            rank = target.rank(shown)
            if rank is not None:
                record["target_rank"] = rank
            noise = rate.noise_rng(s.seed, shown_count)
            given: list[Any]
            if s.engine == "retrieve":
                given = rate.noisy_levels(rate.levels_for(sims), s.noise, noise)
                top = [i for i, x in enumerate(given) if x == "good"]
            else:
                given = rate.noisy_scores(rate.scores_for(sims), s.noise, noise)
                top = [i for i, x in enumerate(given) if x == max(given)]
            # What the rater marked best this generation (noise included): the issue's
            # "the best rated stays shown" is about these.
            record["rated_best_similarity"] = round(max((sims[i] for i in top), default=-1.0), 6)
            yield record
            if shown_count == s.generations - 1:
                break
            if s.engine == "retrieve":
                ratings += sum(x != "normal" for x in given)
            else:
                ratings += len(sims)
            generation = engine.rate(generation, given)


def archive_folder(clips: int, seed: int = 0) -> Path:
    """A synthetic archive of `clips` clips (benchmarks/archive.py), built once."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import archive

    from iec_motion.library import default_cache_dir

    name = f"convergence-{clips}" + (f"-seed{seed}" if seed else "")
    folder = default_cache_dir() / "archives" / name
    if not (folder / "labels.json").is_file():
        archive.build(folder, clips=clips, seed=seed)
    return folder


def run_one(
    api: Any,
    engine: str,
    preset: str,
    seed: int,
    noise: float,
    args: argparse.Namespace,
    profile: rate.LibraryProfile | None,
    profiler: rate.Profiler | None,
) -> dict[str, Any]:
    gain = args.gain.get(engine, GAIN[engine])
    settings = rate.Settings(
        engine=engine,
        generations=args.max_generations,
        preset=preset,
        seed=seed,
        population=POPULATION[engine] if args.population is None else args.population,
        noise=noise,
    )
    last: dict[str, Any] = {}
    reached = False
    fell = fell_rated = False
    best_so_far = best_rated = -1.0
    rank1_at = None
    ratings_at = gens_at = 0
    per_gen = 0
    threshold = 2.0
    records = (
        api.run(settings)
        if isinstance(api, InProcess)
        else rate.run(api, settings, profile=profile, profiler=profiler)
    )
    for record in records:
        fell = fell or record["best_similarity"] < best_so_far - 1e-9
        best_so_far = max(best_so_far, record["best_similarity"])
        # Shown less than the best the rater has marked best so far ("good", the top
        # score of a generation): a best rated dropped for something worse.
        fell_rated = fell_rated or record["best_similarity"] < best_rated - 1e-9
        best_rated = max(best_rated, record.get("rated_best_similarity", -1.0))
        if record.get("target_rank") == 1 and rank1_at is None:
            rank1_at = record["generation"]
        if record["generation"] == 0:
            s0 = record["best_similarity"]
            threshold = min(s0 + gain * (1.0 - s0), 0.999999)
        if record["generation"] == 1:
            per_gen = record["ratings"]
        last = record
        if record["best_similarity"] >= threshold and not reached:
            reached = True
            ratings_at = record["ratings"]
            gens_at = record["generation"]
        # Retrieve goes on until the target is also at rank 1 (for that figure).
        if reached and (engine != "retrieve" or rank1_at is not None):
            break
    if reached:
        ratings, generations = ratings_at, gens_at
    else:
        # One more rating round would have been needed at least.
        ratings, generations = last["ratings"] + (per_gen or 1), last["generation"] + 1
    return {
        "reached": reached,
        "generations": generations,
        "ratings": ratings,
        "best": last["best_similarity"],
        "fell": fell,
        "fell_rated": fell_rated,
        "rank1_within_10": rank1_at is not None and rank1_at <= 10,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--max-generations", type=int, default=20)
    p.add_argument("--engines", nargs="+", default=list(GAIN))
    p.add_argument("--server", default=None)
    p.add_argument("--gain", nargs="*", default=[], help="engine=value overrides of GAIN")
    p.add_argument("--in-process", action="store_true", help="no server (exploration)")
    p.add_argument("--presets", nargs="+", default=["paper", "default"])
    p.add_argument("--noise", nargs="+", type=float, default=[0.0])
    p.add_argument("--library", type=Path, default=None, help="a folder of BVH files")
    p.add_argument("--archive", type=int, default=0, help="a synthetic archive of N clips")
    p.add_argument(
        "--archive-seed",
        type=int,
        default=0,
        help="the archive's seed: another archive, for figures on one not tuned on",
    )
    p.add_argument(
        "--population", type=int, default=None, help="override the population (0: presets')"
    )

    p.add_argument(
        "--ga", nargs="*", default=[], help="--in-process: KEY=VALUE default-preset overrides"
    )
    p.add_argument(
        "--option",
        nargs="*",
        default=[],
        help="--in-process: ENGINE.KEY=VALUE engine options (both presets)",
    )
    args = p.parse_args()
    engine_options: dict[str, dict[str, Any]] = {}
    for x in args.option:
        k, v = x.split("=", 1)
        eng, key = k.split(".", 1)
        engine_options.setdefault(eng, {})[key] = json.loads(v)
    args.gain = {k: float(v) for k, v in (x.split("=") for x in args.gain)}
    ga = {k: json.loads(v) for k, v in (x.split("=", 1) for x in args.ga)}
    local = None
    api: Any
    profile = profiler = None
    library = args.library
    if args.archive:
        library = archive_folder(args.archive, args.archive_seed)
        print(f"archive of {args.archive} clips (seed {args.archive_seed}): {library}", flush=True)
    if args.in_process:
        api = InProcess(ga, engine_options, library)
    else:
        local = None if args.server else rate.LocalServer(library=library)
        api = rate.Api(args.server or local.address)  # type: ignore[union-attr]
        profiler = rate.Profiler()
        profile = rate.LibraryProfile.fetch(api, profiler)
    if ga or engine_options:
        print(f"default preset overrides: {ga}; engine options: {engine_options}")
    print(
        f"{args.seeds} seeds, cap {args.max_generations} generations; threshold "
        f"s0 + gain * (1 - s0), gain { ({e: args.gain.get(e, GAIN[e]) for e in args.engines}) }"
    )
    print(
        f"{'engine':9} {'preset':8} {'noise':>5} {'reached':>8} {'gens mean':>9} "
        f"{'gens med':>8} {'ratings mean':>12} {'ratings med':>11} {'best mean':>9} "
        f"{'fell':>5} {'fell*':>5} {'rank1<=10':>9} {'s/run':>6}"
    )
    # fell*: the best rated dropped (needs the ratings given: --in-process only).
    api_rated = isinstance(api, InProcess)
    try:
        for engine in args.engines:
            for noise in args.noise:
                means = {}
                for preset in args.presets:
                    t0 = time.perf_counter()
                    runs = [
                        run_one(api, engine, preset, seed, noise, args, profile, profiler)
                        for seed in range(1, args.seeds + 1)
                    ]
                    dt = (time.perf_counter() - t0) / len(runs)
                    gens = [r["generations"] for r in runs]
                    rts = [r["ratings"] for r in runs]
                    means[preset] = statistics.mean(rts)
                    n = len(runs)
                    rank1 = (
                        f"{sum(r['rank1_within_10'] for r in runs)}/{n}"
                        if engine == "retrieve"
                        else "-"
                    )
                    print(
                        f"{engine:9} {preset:8} {noise:5.2f} "
                        f"{sum(r['reached'] for r in runs):>4}/{n:<3} "
                        f"{statistics.mean(gens):9.2f} {statistics.median(gens):8.1f} "
                        f"{statistics.mean(rts):12.1f} {statistics.median(rts):11.1f} "
                        f"{statistics.mean(r['best'] for r in runs):9.3f} "
                        f"{sum(r['fell'] for r in runs):>5} "
                        f"{sum(r['fell_rated'] for r in runs) if api_rated else '-':>5} "
                        f"{rank1:>9} {dt:6.2f}",
                        flush=True,
                    )
                if set(means) != {"paper", "default"}:
                    continue
                ratio = means["paper"] / means["default"] if means["default"] else float("inf")
                print(
                    f"{engine:9} noise {noise:.2f} ratio paper/default mean ratings: "
                    f"{ratio:.2f}x "
                    f"({'default needs fewer' if ratio > 1 else 'DEFAULT NEEDS MORE'})",
                    flush=True,
                )
    finally:
        if not args.in_process:
            api.channel.close()
        if local is not None:
            local.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
