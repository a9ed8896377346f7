"""User fatigue: ratings needed to reach a target, the paper's GA settings vs our default.

For each engine and each of N seeds, a simulated rater (iec_motion.client: the same
policies behind a gRPC driver, against a local server, or an in-process driver) rates
towards what it wants, drawn from the seed, until the best candidate's similarity
reaches the engine's threshold, or a generation cap. Printed per engine and preset: how
often the threshold was reached, generations and ratings needed (mean and median; a run
that never reached it counts with the cap's ratings, so the paper's figure is a lower
bound), and the ratio paper / default of mean ratings.

    python benchmarks/convergence.py [--seeds 20] [--max-generations 20] [--engines ...]
        [--library DIR | --archive N [--archive-seed S] | --labelled many|diverse]
        [--rater laban|pose|labels [--labels FILE] [--want a,b]] [--noise 0 0.2]
        [--in-process [--ga KEY=VALUE ...] [--option ENGINE.KEY=VALUE ...]]

--archive N builds (once, cached under the cache dir) a synthetic archive of N clips from
the bundled ones (benchmarks/archive.py: mirrored, time-warped, cut; --archive-seed draws
another one, for figures on an archive nothing was tuned on) and runs on it;
--labelled builds a labelled archive (benchmarks/labelled_archive.py: contents x styles)
and --rater labels then wants one of its classes; --library DIR runs on any folder of
BVH files. Raters (client/raters.py): laban, a hidden clip by the paper's 18 features
(the engines' own notion); pose, a hidden clip by pose-and-speed histograms no engine
computes; labels, a wanted class (good: all wanted labels, normal: some, bad: none).
--noise P makes the rater imprecise (client.noisy_scores: off by one with probability P,
random with P/4), one block of figures per value. Printed per engine, preset and noise:
runs reaching the target, generations and ratings needed (mean, median), runs in which
the best similarity shown ever fell ("fell"), runs in which it fell below the best the
rater had rated best so far ("fell*": a "good" or a generation's top score, noise
included), and for Retrieve the runs with what is wanted (the target, a class member)
at rank 1 within 10 generations counted from 0 ("rank1<=10", the older figures), by
generation 5 and 10 counted from 1 = the first shown ("r1 g5", "r1 g10"), and the mean
share of the shown that are wanted at generations 1, 5, 10. With the label rater every
run goes to the cap.

--in-process drives the engines directly (no server, no gRPC) with the same rater code
on the very float32 positions the service would stream, for exploring options quickly:
`--ga key=value` overrides the default preset's GA options there and `--option` sets
engine options (the server exposes only the presets). Edit targets are made on the
session's motion itself, not on its BVH export, so edit figures can differ from the gRPC
run in the last digits.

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
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

from iec_motion import client  # noqa: E402

# Threshold of a run: its first generation's best similarity s0 plus GAIN of the way
# to 1 (s0 + gain * (1 - s0)). An absolute threshold says little here: targets differ a
# lot in how close the first random generation already is (some start above any fixed
# threshold). Both presets start from the same generation 0 (same seed, same
# population), so each seed is a paired comparison. Retrieve: the target itself shown.
GAIN = {"generate": 0.4, "edit": 0.5, "retrieve": 1.0}
POPULATION = {"generate": 0, "edit": 0, "retrieve": 4}  # 0 = the engine's preset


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


def labelled_folder(kind: str, clips: int | None, seed: int = 0) -> Path:
    """A labelled archive (benchmarks/labelled_archive.py), built once."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import labelled_archive

    from iec_motion.library import default_cache_dir

    name = f"labelled-{kind}" + (f"-{clips}" if clips else "") + (f"-seed{seed}" if seed else "")
    folder = default_cache_dir() / "archives" / name
    if not (folder / "labels.json").is_file():
        labelled_archive.build(folder, kind, clips=clips, seed=seed)
    return folder


def run_one(
    driver: Any,
    engine: str,
    preset: str,
    seed: int,
    noise: float,
    args: argparse.Namespace,
) -> dict[str, Any]:
    gain = args.gain.get(engine, GAIN[engine])
    settings = client.Settings(
        engine=engine,
        generations=args.max_generations,
        preset=preset,
        seed=seed,
        population=POPULATION[engine] if args.population is None else args.population,
        noise=noise,
        rater=args.rater,
        labels=args.labels,
        want=args.want,
        ga=args.ga,
        options=args.engine_options.get(engine, {}),
    )
    last: dict[str, Any] = {}
    reached = False
    fell = fell_rated = False
    best_so_far = best_rated = -1.0
    rank1_at = None
    ratings_at = gens_at = 0
    per_gen = 0
    threshold = 2.0
    shares: dict[int, float] = {}
    for record in client.run(driver, settings):
        shares[record["generation"]] = record.get("share", 0.0)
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
        # Retrieve goes on until the target is also at rank 1 (for that figure); with
        # the label rater, to the cap (for the share of the class shown).
        if args.rater == "labels":
            continue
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
        # "By generation k": within the first k generations shown (generation 1 is the
        # first, random one).
        "rank1_by_5": rank1_at is not None and rank1_at < 5,
        "rank1_by_10": rank1_at is not None and rank1_at < 10,
        "share": [shares.get(k - 1) for k in (1, 5, 10)],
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
    p.add_argument(
        "--rater",
        default="laban",
        choices=client.RATERS,
        help="laban: the paper's features; pose: pose-and-speed histograms; labels: a "
        "wanted class (--labels, or --labelled)",
    )
    p.add_argument("--labels", type=Path, default=None, help="--rater labels: a labels file")
    p.add_argument(
        "--want", default="", help="--rater labels: wanted labels (default: drawn per seed)"
    )
    p.add_argument(
        "--labelled",
        choices=("many", "diverse"),
        default=None,
        help="run on a labelled archive (benchmarks/labelled_archive.py; --rater labels "
        "reads its labels): many takes per class (--archive N clips, default 2200), or "
        "style-diverse with few",
    )
    args = p.parse_args()
    args.engine_options = {}
    for x in args.option:
        k, v = x.split("=", 1)
        eng, key = k.split(".", 1)
        args.engine_options.setdefault(eng, {})[key] = json.loads(v)
    args.gain = {k: float(v) for k, v in (x.split("=") for x in args.gain)}
    args.ga = {k: json.loads(v) for k, v in (x.split("=", 1) for x in args.ga)}
    args.want = [x for x in args.want.split(",") if x]
    local = None
    driver: Any
    library = args.library
    if args.labelled:
        library = labelled_folder(args.labelled, args.archive or None, args.archive_seed)
        args.labels = args.labels or library / "labels.json"
        print(f"labelled archive ({args.labelled}): {library}", flush=True)
    elif args.archive:
        library = archive_folder(args.archive, args.archive_seed)
        print(f"archive of {args.archive} clips (seed {args.archive_seed}): {library}", flush=True)
    if args.in_process:
        driver = client.InProcessDriver(library)
    else:
        local = None if args.server else client.LocalServer(library=library)
        driver = client.GrpcDriver(client.Api(args.server or local.address))  # type: ignore[union-attr]
    if args.ga or args.engine_options:
        print(f"default preset overrides: {args.ga}; engine options: {args.engine_options}")
    print(
        f"{args.seeds} seeds, cap {args.max_generations} generations, rater {args.rater}; "
        f"threshold s0 + gain * (1 - s0), gain "
        f"{ ({e: args.gain.get(e, GAIN[e]) for e in args.engines}) }"
    )
    print(
        f"{'engine':9} {'preset':8} {'noise':>5} {'reached':>8} {'gens mean':>9} "
        f"{'gens med':>8} {'ratings mean':>12} {'ratings med':>11} {'best mean':>9} "
        f"{'fell':>5} {'fell*':>5} {'rank1<=10':>9} {'r1 g5':>6} {'r1 g10':>6} "
        f"{'share g1/g5/g10':>15} {'s/run':>6}"
    )
    try:
        for engine in args.engines:
            for noise in args.noise:
                means = {}
                for preset in args.presets:
                    t0 = time.perf_counter()
                    runs = [
                        run_one(driver, engine, preset, seed, noise, args)
                        for seed in range(1, args.seeds + 1)
                    ]
                    dt = (time.perf_counter() - t0) / len(runs)
                    gens = [r["generations"] for r in runs]
                    rts = [r["ratings"] for r in runs]
                    means[preset] = statistics.mean(rts)
                    n = len(runs)
                    retrieve = engine == "retrieve"

                    def count(
                        key: str, runs: list[dict[str, Any]] = runs, retrieve: bool = retrieve
                    ) -> str:
                        return f"{sum(r[key] for r in runs)}/{len(runs)}" if retrieve else "-"

                    share = "-"
                    if retrieve:
                        share = "/".join(
                            f"{statistics.mean(x for x in col if x is not None):.2f}"
                            if any(x is not None for x in col)
                            else "-"
                            for col in zip(*(r["share"] for r in runs), strict=True)
                        )
                    print(
                        f"{engine:9} {preset:8} {noise:5.2f} "
                        f"{sum(r['reached'] for r in runs):>4}/{n:<3} "
                        f"{statistics.mean(gens):9.2f} {statistics.median(gens):8.1f} "
                        f"{statistics.mean(rts):12.1f} {statistics.median(rts):11.1f} "
                        f"{statistics.mean(r['best'] for r in runs):9.3f} "
                        f"{sum(r['fell'] for r in runs):>5} "
                        f"{sum(r['fell_rated'] for r in runs):>5} "
                        f"{count('rank1_within_10'):>9} {count('rank1_by_5'):>6} "
                        f"{count('rank1_by_10'):>6} {share:>15} {dt:6.2f}",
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
        if isinstance(driver, client.GrpcDriver):
            driver.api.close()
        if local is not None:
            local.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
