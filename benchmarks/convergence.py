"""User fatigue: ratings needed to reach a target, the paper's GA settings vs our default.

For each engine and each of N seeds, the simulated rater (iec_motion.rate, over gRPC
against a local server) rates towards a hidden target drawn from the seed until the best
candidate's similarity reaches the engine's threshold, or a generation cap. Printed per
engine and preset: how often the threshold was reached, generations and ratings needed
(mean and median; a run that never reached it counts with the cap's ratings, so the
paper's figure is a lower bound), and the ratio paper / default of mean ratings.

    python benchmarks/convergence.py [--seeds 20] [--max-generations 20] [--engines ...]

Presets: "paper" is the GA the paper describes (roulette on raw scores, one-point
crossover every time, no elitism, duplicates allowed, as engines/ga.py PRESETS and each
engine's engine_presets define it); engine options stay at their defaults, so the
comparison isolates the GA settings.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

from iec_motion import rate  # noqa: E402

# Threshold of a run: its first generation's best similarity s0 plus GAIN of the way
# to 1 (s0 + gain * (1 - s0)). An absolute threshold says little here: targets differ a
# lot in how close the first random generation already is (some start above any fixed
# threshold). Both presets start from the same generation 0 (same seed, same
# population), so each seed is a paired comparison. Retrieve: the target itself shown.
GAIN = {"generate": 0.4, "edit": 0.5, "retrieve": 1.0}
POPULATION = {"generate": 0, "edit": 0, "retrieve": 4}  # 0 = the engine's preset


def run_one(
    api: rate.Api,
    engine: str,
    preset: str,
    seed: int,
    args: argparse.Namespace,
    profile: rate.LibraryProfile,
    profiler: rate.Profiler,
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
    for record in rate.run(api, settings, profile=profile, profiler=profiler):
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
    args = p.parse_args()
    args.gain = {k: float(v) for k, v in (x.split("=") for x in args.gain)}
    local = None if args.server else rate.LocalServer()
    api = rate.Api(args.server or local.address)  # type: ignore[union-attr]
    profiler = rate.Profiler()
    profile = rate.LibraryProfile.fetch(api, profiler)
    print(
        f"{args.seeds} seeds, cap {args.max_generations} generations; threshold "
        f"s0 + gain * (1 - s0), gain {({e: args.gain.get(e, GAIN[e]) for e in args.engines})}"
    )
    print(
        f"{'engine':9} {'preset':8} {'reached':>8} {'gens mean':>9} {'gens med':>8} "
        f"{'ratings mean':>12} {'ratings med':>11} {'best mean':>9} {'s/run':>6}"
    )
    try:
        for engine in args.engines:
            means = {}
            for preset in ("paper", "default"):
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
            ratio = means["paper"] / means["default"] if means["default"] else float("inf")
            print(
                f"{engine:9} ratio paper/default mean ratings: {ratio:.2f}x "
                f"({'default needs fewer' if ratio > 1 else 'DEFAULT NEEDS MORE'})",
                flush=True,
            )
    finally:
        api.channel.close()
        if local is not None:
            local.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
