"""User fatigue: ratings needed to reach a target, the paper's GA settings vs our default.

For each engine and each of N seeds, the simulated rater (iec_motion.rate, over gRPC
against a local server) rates towards a hidden target drawn from the seed until the best
candidate's similarity reaches the engine's threshold, or a generation cap. Printed per
engine and preset: how often the threshold was reached, generations and ratings needed
(mean and median; a run that never reached it counts with the cap's ratings, so the
paper's figure is a lower bound), and the ratio paper / default of mean ratings.

    python benchmarks/convergence.py [--seeds 20] [--max-generations 20] [--engines ...]
        [--in-process] [--ga KEY=VALUE ...]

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

    def __init__(self, ga: dict[str, Any], options: dict[str, Any]) -> None:
        from iec_motion.library import Library

        self.library = Library.default()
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
        from iec_motion.engines import base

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
        engine: Any = base.create(s.engine, self.library, options, ga, s.seed)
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
            yield {
                "generation": shown_count,
                "best_similarity": round(max(sims), 6),
                "ratings": ratings,
            }
            if shown_count == s.generations - 1:
                break
            if s.engine == "retrieve":
                levels = rate.levels_for(sims)
                ratings += sum(x != "normal" for x in levels)
                generation = engine.rate(generation, levels)
            else:
                ratings += len(sims)
                generation = engine.rate(generation, rate.scores_for(sims))


def run_one(
    api: Any,
    engine: str,
    preset: str,
    seed: int,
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
        population=POPULATION[engine],
    )
    last: dict[str, Any] = {}
    reached = False
    per_gen = 0
    threshold = 2.0
    records = (
        api.run(settings)
        if isinstance(api, InProcess)
        else rate.run(api, settings, profile=profile, profiler=profiler)
    )
    for record in records:
        if record["generation"] == 0:
            s0 = record["best_similarity"]
            threshold = min(s0 + gain * (1.0 - s0), 0.999999)
        if record["generation"] == 1:
            per_gen = record["ratings"]
        last = record
        if record["best_similarity"] >= threshold:
            reached = True
            break
    ratings = last["ratings"]
    if not reached:
        # One more rating round would have been needed at least.
        ratings += per_gen or 1
    return {
        "reached": reached,
        "generations": last["generation"] + (0 if reached else 1),
        "ratings": ratings,
        "best": last["best_similarity"],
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
    if args.in_process:
        api = InProcess(ga, engine_options)
    else:
        local = None if args.server else rate.LocalServer()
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
        f"{'engine':9} {'preset':8} {'reached':>8} {'gens mean':>9} {'gens med':>8} "
        f"{'ratings mean':>12} {'ratings med':>11} {'best mean':>9} {'s/run':>6}"
    )
    try:
        for engine in args.engines:
            means = {}
            for preset in args.presets:
                t0 = time.perf_counter()
                runs = [
                    run_one(api, engine, preset, seed, args, profile, profiler)
                    for seed in range(1, args.seeds + 1)
                ]
                dt = (time.perf_counter() - t0) / len(runs)
                gens = [r["generations"] for r in runs]
                rts = [r["ratings"] for r in runs]
                means[preset] = statistics.mean(rts)
                print(
                    f"{engine:9} {preset:8} {sum(r['reached'] for r in runs):>4}/{len(runs):<3} "
                    f"{statistics.mean(gens):9.2f} {statistics.median(gens):8.1f} "
                    f"{statistics.mean(rts):12.1f} {statistics.median(rts):11.1f} "
                    f"{statistics.mean(r['best'] for r in runs):9.3f} {dt:6.2f}",
                    flush=True,
                )
            if set(means) != {"paper", "default"}:
                continue
            ratio = means["paper"] / means["default"] if means["default"] else float("inf")
            print(
                f"{engine:9} ratio paper/default mean ratings: {ratio:.2f}x "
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
