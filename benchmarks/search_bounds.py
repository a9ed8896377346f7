"""The indexed search's bounds per window against the search without them, on capture
archives of benchmarks/archive.py (docs/generate.md, "A search that grows with the
archive"):

    python benchmarks/search_bounds.py WORK [--sizes 300 3000] [--seed 0]

Per size, in this process (the archive built into WORK/archive-N and its motions parsed
into WORK/cache-N on first use): the candidates of Generate's default group with the
bounds of today (transition_index.NEIGHBOURS seeds a window, VALLEY_ROUNDS) and without
them (64 seeds, valleys followed to their ends: the search before), CPU time and
minima of each; then Generate's default table (default options, seam screen included)
cut from each, and how much of the unbounded search's table the bounded one keeps:
its transitions (the same clip frames out and in) and sub-motions. Also a yardstick for
that fraction: the table cut from the unbounded search's minima less a random 0.1 % and
1 % of them (cutting takes the candidates best first and every cut moves the ones after
it, so a table is never the same once its candidates differ at all).

A 3,000-file run is long (about 15 minutes of CPU): run it alone, under `nice`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT / "server_py", ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from archive import FIGURE_FRAMES, build  # noqa: E402

from iec_motion.engines.generate import transition_index as ti  # noqa: E402
from iec_motion.engines.generate import transitions as tr  # noqa: E402
from iec_motion.engines.generate.clip_units import clip_unit, reference_clips  # noqa: E402
from iec_motion.engines.generate.minima import Candidates  # noqa: E402
from iec_motion.engines.generate.options import resolve_generate_options  # noqa: E402
from iec_motion.engines.generate.table import seam_screen  # noqa: E402
from iec_motion.library import Library  # noqa: E402

#: The search before the bounds (session 8).
UNBOUNDED: dict[str, Any] = {"neighbours": 64, "valley_rounds": None}

Edge = tuple[int, int, int, int]


def _load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def search(prep: ti.Prepared, bounds: Mapping[str, Any]) -> tuple[Candidates, float]:
    """The candidates of every query block with the given bounds, and their CPU time."""
    cpu = time.process_time()
    parts = [ti.run_block(prep, b, **bounds) for b in prep.blocks()]
    ca, fa, cb, fb, d, q = ti.merge_blocks(prep, parts)
    cand = Candidates(
        ca.astype(np.int64), fa.astype(np.int64), cb.astype(np.int64), fb.astype(np.int64), d, q
    )
    return cand, time.process_time() - cpu


def cut(
    ids: list[str], clips: list[Any], o: Mapping[str, Any], cand: Candidates
) -> tuple[set[Edge], set[tuple[int, int, int]], float]:
    """The default table's transitions (clip, frame out, clip, frame in), its sub-motions
    and the CPU time of cutting and screening."""
    screen = seam_screen(clips, o)
    cpu = time.process_time()
    table = tr.build_table(
        ids,
        clips,
        metric=o["metric"],
        blend_frames=o["blend_frames"],
        threshold=o["threshold"],
        candidates=cand,
        accept=screen,
        pair_transitions=o["pair_transitions"],
        pair_threshold=o["pair_threshold"],
        transitions_per_cut=o["transitions_per_cut"],
    )
    cpu = time.process_time() - cpu
    s_clip, s0, s1 = table.seg_clip, table.seg_start, table.seg_stop
    edges = {
        (int(s_clip[a]), int(s1[a]), int(s_clip[b]), int(s0[b])) for a, b in table.edge_distance
    }
    subs = {(int(c), int(a), int(b)) for c, a, b in zip(s_clip, s0, s1, strict=True)}
    return edges, subs, cpu


def _less(cand: Candidates, fraction: float) -> Candidates:
    keep = np.random.default_rng(1).random(len(cand)) >= fraction
    return Candidates(
        cand.clip_a[keep],
        cand.frame_a[keep],
        cand.clip_b[keep],
        cand.frame_b[keep],
        cand.distance[keep],
        cand.quantiles,
    )


def figures(n: int, work: Path, seed: int) -> None:
    folder = work / f"archive-{n}"
    if not (folder / "labels.json").is_file():
        build(folder, clips=n, frames=n * FIGURE_FRAMES, seed=seed, capture=True)
    library = Library(folder, cache_dir=work / f"cache-{n}")
    o = resolve_generate_options(library, {})
    ids = list(o["motion_ids"])
    clips = reference_clips(library, ids)
    params = tr.Params.of(clips[0].frame_time, o["blend_frames"])
    joints = tr.cloud_joints(clips[0])
    units = [
        clip_unit(library, c, ids[0], m, params, joints) for c, m in zip(ids, clips, strict=True)
    ]
    prep = tr.prepare_search([u[0] for u in units], [u[1] for u in units], params, clips[0])
    windows = len(prep.space.clip)
    print(f"{n} files: {len(ids)} clips, {windows:,} windows ({_load()})", flush=True)
    results = {}
    for name, bounds in (("unbounded", UNBOUNDED), ("bounded", {})):
        cand, s_cpu = search(prep, bounds)
        edges, subs, t_cpu = cut(ids, clips, o, cand)
        results[name] = (cand, edges, subs)
        print(
            f"  {name}: search {s_cpu:.1f} s CPU, {len(cand):,} minima "
            f"({len(cand) / windows:.2f} a window); table {t_cpu:.1f} s CPU, "
            f"{len(subs):,} sub-motions, {len(edges):,} transitions ({_load()})",
            flush=True,
        )
    base_cand, base_edges, base_subs = results["unbounded"]

    def kept(edges: set[Edge], subs: set[tuple[int, int, int]]) -> str:
        return (
            f"{len(edges & base_edges) / max(len(base_edges), 1):.2%} of the unbounded "
            f"table's transitions, {len(subs & base_subs) / max(len(base_subs), 1):.2%} of "
            "its sub-motions"
        )

    print(f"  bounded keeps {kept(*results['bounded'][1:])}", flush=True)
    for fraction in (0.001, 0.01):
        edges, subs, _ = cut(ids, clips, o, _less(base_cand, fraction))
        print(f"  yardstick, {fraction:.1%} of its minima left out: {kept(edges, subs)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("work", help="where the archives and their caches go")
    ap.add_argument("--sizes", type=int, nargs="+", default=[300])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for n in args.sizes:
        figures(n, Path(args.work), args.seed)


if __name__ == "__main__":
    main()
