"""Time of one generation with the preference model: breeding the offspring pool,
describing it, fitting the GP on every rating so far and picking by batch UCB.

    python benchmarks/preference.py [--library DIR | --archive N] [--generations 20]
        [--population 8]

Per engine: milliseconds of Evolution.rate (what the service runs when a person presses
Evolve, before any candidate is built), mean and worst over the generations, wall clock
and CPU (process time: what a loaded server pays per generation, whatever else runs), for
the default preset (preference model) and the paper's GA on the same seeds, and the time
to build the shown candidates for comparison. The ratings are random (timing only).
--archive N: the synthetic archive of N clips of benchmarks/convergence.py.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

# One BLAS thread, as benchmarks/retrieve.py: the model's products are small, and on a
# loaded machine a threaded BLAS spends more time waking threads than multiplying
# (measured 10x slower under load). Set OPENBLAS_NUM_THREADS to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

import numpy as np  # noqa: E402

from iec_motion import engines  # noqa: E402
from iec_motion.library import Library  # noqa: E402


def ratings_for(engine: Any, n: int, rng: np.random.Generator) -> list[Any]:
    if engine.rating_kind == "levels":
        return [str(x) for x in rng.choice(["bad", "normal", "good"], size=n)]
    return [int(x) for x in rng.integers(1, 6, size=n)]


def time_session(
    kind: str, library: Library, options: dict[str, Any], preset: str, args: argparse.Namespace
) -> tuple[list[float], list[float], list[float]]:
    ga: dict[str, Any] = {"preset": preset, "population": args.population}
    s = engines.create(kind, library, options, ga, 1)
    rng = np.random.default_rng(2)
    rate_ms, cpu_ms, build_ms = [], [], []
    gen = s.evolution.current
    for _ in range(args.generations):
        t0 = time.perf_counter()
        cands = s.candidates(gen)
        build_ms.append(1e3 * (time.perf_counter() - t0))
        r = ratings_for(s, len(cands), rng)
        t0, c0 = time.perf_counter(), time.process_time()
        gen = s.rate(gen, r)
        rate_ms.append(1e3 * (time.perf_counter() - t0))
        cpu_ms.append(1e3 * (time.process_time() - c0))
    return rate_ms, cpu_ms, build_ms


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--library", type=Path, default=None)
    p.add_argument("--archive", type=int, default=0, help="a synthetic archive of N clips")
    p.add_argument("--generations", type=int, default=20)
    p.add_argument("--population", type=int, default=8)
    p.add_argument("--engines", nargs="+", default=["retrieve", "edit", "generate"])
    args = p.parse_args()
    if args.archive:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from convergence import archive_folder

        args.library = archive_folder(args.archive)
    t0 = time.perf_counter()
    library = Library(args.library) if args.library else Library.default()
    print(f"{len(library)} clips (loaded in {time.perf_counter() - t0:.1f} s)", flush=True)
    print(
        f"{'engine':9} {'preset':8} {'rate mean ms':>12} {'rate max ms':>11} "
        f"{'cpu mean ms':>11} {'cpu max ms':>10} {'build mean ms':>13}"
    )
    for kind in args.engines:
        options: dict[str, Any] = {}
        if kind == "edit":
            options["motion_id"] = library.ids[0]
        if kind == "retrieve":
            options["results"] = args.population
        t0 = time.perf_counter()
        engines.create(kind, library, options, {"population": args.population}, 0)
        print(f"{kind:9} prepare {time.perf_counter() - t0:.1f} s", flush=True)
        for preset in ("paper", "default"):
            rate_ms, cpu_ms, build_ms = time_session(kind, library, options, preset, args)
            print(
                f"{kind:9} {preset:8} {statistics.mean(rate_ms):12.1f} {max(rate_ms):11.1f} "
                f"{statistics.mean(cpu_ms):11.1f} {max(cpu_ms):10.1f} "
                f"{statistics.mean(build_ms):13.1f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
