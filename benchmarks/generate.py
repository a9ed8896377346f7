"""Generate engine figures: transition-table time (default library and 10x the frames,
with the growth ratio), seam quality, and the time to breed and build a generation.

    python benchmarks/generate.py [--genes N] [--repeat N] [--skip-10x]

1. Table time: the default group's clips on the reference skeleton, distance minima
   ("point_cloud", blocked numpy), cutting with the seam screen; not using the disk
   cache. Then the same for a library of 10x the frames (each clip repeated 10 times
   under its own id); the growth ratio is time(10x) / time(1x) (O(frames^2) would be 100).
   Also the counts of transitions within and between clips, with and without the
   per-pair guarantee (pair_transitions), and how many random genes mix clips.
2. Seams: the worst seam of N random genes (L = 6) relative to the sources' own 99th
   percentile of per-frame largest joint acceleration (second differences ~1/30 s apart);
   also for the paper's Euler lerp on the same genes.
3. A generation: rate 8 candidates, breed the next 8 (L = 6) and build their motions
   (best and median of --repeat); target <= 50 ms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "server_py"))

from iec_motion.engines import transitions as tr  # noqa: E402
from iec_motion.engines.blend import (  # noqa: E402
    Joiner,
    SeamScreen,
    joint_accelerations,
    source_acceleration_p99,
)
from iec_motion.engines.generate import GenerateOps, GenerateSession  # noqa: E402
from iec_motion.library import Library  # noqa: E402


def table_time(
    ids: list[str], clips: list, pair_transitions: int = tr.PAIR_TRANSITIONS
) -> tuple[float, float, tr.TransitionTable]:
    params = tr.Params.of(clips[0].frame_time)
    t0 = time.perf_counter()
    cand = tr.compute_candidates(clips, "point_cloud", params)
    t1 = time.perf_counter()
    screen = SeamScreen(clips, params.blend_frames, params.stride)
    table = tr.build_table(
        ids, clips, candidates=cand, accept=screen, pair_transitions=pair_transitions
    )
    t2 = time.perf_counter()
    return t1 - t0, t2 - t0, table


def describe(table: tr.TransitionTable) -> str:
    cross = sum(1 for a, b in table.edge_distance if table.seg_clip[a] != table.seg_clip[b])
    pairs = {
        (int(table.seg_clip[a]), int(table.seg_clip[b]))
        for a, b in table.edge_distance
        if table.seg_clip[a] != table.seg_clip[b]
    }
    n = len(table.clip_ids)
    return (
        f"{len(table)} sub-motions, {len(table.edge_distance)} transitions "
        f"({len(table.edge_distance) - cross} within clips, {cross} between clips, "
        f"{len(pairs)}/{n * (n - 1)} ordered clip pairs joined), threshold "
        f"{table.meta['threshold_option'] * 100:.1f} cm RMS, pair limit "
        f"{table.meta['pair_threshold_option'] * 100:.1f} cm"
    )


def mixing(table: tr.TransitionTable, genes: list) -> str:
    mixed = sum(len({int(table.seg_clip[s]) for s in g}) > 1 for g in genes)
    return f"{mixed}/{len(genes)} random genes (L = 6) use more than one clip"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--genes", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--skip-10x", action="store_true")
    args = ap.parse_args()

    lib = Library.default(cache_dir=tempfile.mkdtemp(prefix="iec-bench-"))
    ids = tr.default_motion_ids(lib)
    clips = tr.reference_clips(lib, ids)
    frames = sum(c.num_frames for c in clips)
    print(f"default group: {len(ids)} clips, {frames} frames at {1 / clips[0].frame_time:.0f} fps")

    _, _, single = table_time(ids, clips, pair_transitions=0)
    print(f"table, global threshold only (pair_transitions=0): {describe(single)}")
    dist1, total1, table = table_time(ids, clips)
    print(f"table (1x):  distances {dist1:.2f} s, total {total1:.2f} s -> {describe(table)}")
    if not args.skip_10x:
        big_ids = [f"{i}#{k}" for k in range(10) for i in ids]
        big = [c for _ in range(10) for c in clips]
        dist10, total10, big_table = table_time(big_ids, big)
        print(
            f"table (10x): distances {dist10:.2f} s, total {total10:.2f} s -> "
            f"{len(big_table)} sub-motions; growth x{dist10 / dist1:.0f} (distances), "
            f"x{total10 / total1:.0f} (total); quadratic would be x100"
        )

    # Seams of random genes, slerp (default) and the paper's Euler lerp.
    step = table.stride
    p99 = source_acceleration_p99(clips, step)
    ops = GenerateOps(table, 6)
    rng = np.random.default_rng(1)
    genes = [ops.random(rng) for _ in range(args.genes)]
    single_ops = GenerateOps(single, 6)
    single_rng = np.random.default_rng(1)
    single_genes = [single_ops.random(single_rng) for _ in range(args.genes)]
    print(f"mixing: {mixing(table, genes)} (global threshold only: {mixing(single, single_genes)})")
    for blend in ("slerp", "euler_lerp"):
        joiner = Joiner(table, clips, blend=blend)
        worst, count = 0.0, 0
        for g in genes:
            joined = joiner.build(g)
            acc = joint_accelerations(joined.motion, step).max(axis=1)
            for s0, s1 in joined.seams:
                worst = max(worst, float(acc[s0 - step : s1 + step].max()) / p99)
                count += 1
        print(f"seams ({blend}): worst of {count} = {worst:.2f} x the sources' 99th percentile")

    # One generation: rate, breed 8, build 8.
    session = GenerateSession(lib, {"gene_length": 6}, None, 3)
    session.candidates(0)
    times = []
    gen = 0
    for r in range(args.repeat):
        ratings = [int(x) for x in np.random.default_rng(r).integers(1, 6, 8)]
        t0 = time.perf_counter()
        gen = session.rate(gen, ratings)
        session.candidates(gen)
        times.append(time.perf_counter() - t0)
    print(
        f"breed + build 8 candidates (L=6): best {min(times) * 1e3:.1f} ms, "
        f"median {statistics.median(times) * 1e3:.1f} ms (target <= 50 ms)"
    )


if __name__ == "__main__":
    main()
