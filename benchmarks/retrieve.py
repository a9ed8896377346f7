"""Retrieve engine speed: top-9 cosine query latency over 10^3..10^6 feature vectors, a
whole generation's picks, and Laban feature extraction throughput over the default
library (with the 30 vs 120 fps agreement of the features).

    python benchmarks/retrieve.py [--repeat 50]

The vectors beyond the library are synthetic: library feature vectors, normalised as the
engine does, resampled with noise so that the search sees realistic directions.
"""

from __future__ import annotations

import os

# One BLAS thread: a product with 18 columns is memory-bound, and on a shared machine
# OpenBLAS's threads wait on each other (10^5 rows: 0.4 ms with one thread, 16 ms with two
# under load). Set OPENBLAS_NUM_THREADS to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from iec_motion import ops  # noqa: E402
from iec_motion.engines import laban  # noqa: E402
from iec_motion.engines.retrieve_index import CosineIndex, Normaliser, build_index  # noqa: E402
from iec_motion.library import Library  # noqa: E402

TARGET_MS = 20.0


def _timeit(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    fn()  # warm up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as cache:
        lib = Library.default(cache_dir=cache)
        motions = [e.motion for e in lib.entries]
        frames = sum(m.num_frames for m in motions)

        # ---------------------------------------------------------- extraction
        t = time.perf_counter()
        positions = [m.positions() for m in motions]
        t_fk = time.perf_counter() - t
        t = time.perf_counter()
        for m, p in zip(motions, positions, strict=True):
            nodes = laban.end_nodes(m)
            q = laban.frame_quantities(p, m.frame_time, nodes, laban.body_size(m, nodes))
            laban.range_features(q, laban.window_ranges(m.num_frames, m.frame_time, 2.0))
        t_feat = time.perf_counter() - t
        t = time.perf_counter()
        build_index(lib, use_cache=False)
        t_index = time.perf_counter() - t
        print(f"default library: {len(motions)} clips, {frames} frames")
        print(
            f"  feature extraction (end nodes, filters, whole clip + 2 s windows), "
            f"positions given: {frames / t_feat:,.0f} frames/s"
        )
        print(f"  forward kinematics alone: {frames / t_fk:,.0f} frames/s")
        print(
            f"  whole index from motions (FK included): {frames / t_index:,.0f} frames/s "
            f"({t_index * 1e3:.0f} ms, once per library; cached after)"
        )

        # ------------------------------------------------ frame-rate agreement
        ratios = []
        for e in lib.entries:
            if e.frame_time < 0.02:  # the 120 fps clips, resampled to 30 fps
                a = laban.features(e.motion)
                b = laban.features(ops.resample(e.motion, 1 / 30))
                ratios.append(b / np.maximum(a, 1e-12))
        r = np.array(ratios)
        groups = {"weight": r[:, 0:5], "space": r[:, 5:10], "time": r[:, 10:15]}
        groups["shape"] = r[:, 15:18]
        print(f"  30 fps / 120 fps feature ratios over {len(r)} clips (smoothing 50 ms):")
        for name, g in groups.items():
            print(
                f"    {name:6s} median {np.median(g):.3f}, 5-95 % "
                f"{np.percentile(g, 5):.3f}..{np.percentile(g, 95):.3f}"
            )

        # ------------------------------------------------------- query latency
        index = build_index(lib)
        norm = Normaliser(index.raw, "log-zscore")
        base = norm(index.raw).astype(np.float64)
        rng = np.random.default_rng(0)
        print(f"top-9 cosine query, float32, median of {args.repeat} runs:")
        prev = None
        for n in (10**3, 10**4, 10**5, 10**6):
            rows = base[rng.integers(len(base), size=n)] + 0.3 * rng.normal(size=(n, 18))
            rows /= np.linalg.norm(rows, axis=1, keepdims=True)
            search = CosineIndex(rows.astype(np.float32))
            query = norm(index.raw[:1])
            gen = norm(index.raw[:9])
            one = _timeit(lambda s=search, q=query: s.nearest(q, 9), args.repeat)
            nine = _timeit(lambda s=search, q=gen: s.nearest(q, 80), max(5, args.repeat // 3))
            growth = "" if prev is None else f"  x{one / prev:.1f} for x10 rows"
            mark = (
                ""
                if n != 10**6
                else (
                    f"  (target <= {TARGET_MS:.0f} ms: {'met' if one <= TARGET_MS else 'MISSED'})"
                )
            )
            print(
                f"  {n:>9,} vectors: one query {one:7.3f} ms{growth}; "
                f"a generation (9 queries, top 80 each) {nine:7.2f} ms{mark}"
            )
            prev = one


if __name__ == "__main__":
    main()
