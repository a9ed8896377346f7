"""A labelled development set for descriptors: windows of the shared clips, by action.

Labels come from the clips' descriptions in tests/data/mocap/manifest.json (the sources'
own words, not from looking at the descriptors). Each clip also gives variants made in
position space: mirrored (reflected across a vertical plane, left and right swapped) and
time-warped (played 0.8x and 1.25x as fast, positions interpolated), so a descriptor
that depends on handedness or tempo pays for it.

Nearest-neighbour precision counts only neighbours from *other* source clips (every
variant of the query's own clip is left out), so neighbouring windows of one take do not
make a descriptor look good; queries whose action has a single source clip only serve as
distractors.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

from iec_motion import bvh, ops  # noqa: E402
from iec_motion.engines import descriptors, laban  # noqa: E402

# The repository's own test data (15 labelled clips, the freely licensed ones), so a clone
# gives the same figures anywhere; a bigger labelled set can be passed in (`--mocap` in
# benchmarks/descriptors.py), whose files not present here are left out.
MOCAP = Path(__file__).resolve().parents[1] / "tests" / "data" / "mocap"

# file -> (action, style); the style says who / how, for the within-walking check.
LABELS: dict[str, tuple[str, str]] = {
    "cmu/mb/02_01.bvh": ("walk", "plain"),
    "cmu/mb/unidentified_walk.bvh": ("walk", "plain"),
    "cmu/mb_retargeted/02_01.bvh": ("walk", "plain"),
    "cmu/max/131_01.bvh": ("walk", "mj"),
    "cmu/max/131_02.bvh": ("walk", "mj"),
    "fair/zombie.bvh": ("walk", "zombie"),
    "cmu/mb/01_01.bvh": ("jump", "forward"),
    "cmu/daz/01_01.bvh": ("jump", "forward"),
    "fair/jumping.bvh": ("jump", "forward"),
    "cmu/max/131_03.bvh": ("jump", "hop"),
    "cmu/daz/85_02.bvh": ("jump", "twist"),
    "cmu/daz_scaled/60_10_scaled.bvh": ("salsa", "a"),
    "cmu/daz_scaled/61_10_scaled.bvh": ("salsa", "b"),
    "cmu/max/jumping_jacks_30fps.bvh": ("jumping_jacks", ""),
    "cmu/daz/143_04.bvh": ("run", ""),
    "cmu/mb_retargeted/05_06.bvh": ("dance", ""),
    "cmu/mb/01_03.bvh": ("climb", ""),
    "fair/wave_hello.bvh": ("wave", ""),
    "fair/dab.bvh": ("dab", ""),
}


@dataclass
class Clip:
    name: str
    action: str
    style: str
    variant: str
    positions: np.ndarray  # (F, J, 3) file units
    frame_time: float
    nodes: laban.EndNodes
    height: float


@dataclass
class LabelledSet:
    clips: list[Clip]
    clip_of: np.ndarray  # (E,) index into clips
    ranges: np.ndarray  # (E, 2)
    action: list[str] = field(default_factory=list)
    style: list[str] = field(default_factory=list)
    source: list[str] = field(default_factory=list)
    variant: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.clip_of)


def load_clips(mocap: Path = MOCAP) -> list[Clip]:
    out = []
    for name, (action, style) in LABELS.items():
        path = mocap / name
        if not path.is_file():
            continue
        motion = ops.drop_tpose(bvh.load(path))
        nodes = laban.end_nodes(motion)
        out.append(
            Clip(
                name,
                action,
                style,
                "original",
                motion.positions(),
                motion.frame_time,
                nodes,
                laban.body_size(motion, nodes),
            )
        )
    return out


def mirrored(c: Clip) -> Clip:
    """Reflected across a vertical plane, left and right end nodes swapped."""
    up = laban.up_axis_index(c.positions, c.nodes)
    axis = [k for k in range(3) if k != up][0]
    p = c.positions.copy()
    p[..., axis] *= -1.0
    n = c.nodes
    nodes = replace(
        n,
        left_hand=n.right_hand,
        right_hand=n.left_hand,
        left_foot=n.right_foot,
        right_foot=n.left_foot,
        left_hip=n.right_hip,
        right_hip=n.left_hip,
    )
    return replace(c, variant="mirrored", positions=p, nodes=nodes)


def warped(c: Clip, speed: float) -> Clip:
    """Played `speed` times as fast (same frame rate, positions interpolated)."""
    f = len(c.positions)
    t = np.arange(0.0, f - 1, speed)
    i = np.floor(t).astype(int)
    w = (t - i)[:, None, None]
    j = np.minimum(i + 1, f - 1)
    p = (1 - w) * c.positions[i] + w * c.positions[j]
    return replace(c, variant=f"x{speed:g}", positions=p)


def build(
    mocap: Path = MOCAP,
    *,
    window: float = 2.0,
    hop: float = 1.0,
    warps: Sequence[float] = (0.8, 1.25),
    mirror: bool = True,
    max_fps: float = 30.0,
) -> LabelledSet:
    """Windows of every labelled clip and of its variants. Clips above max_fps are
    decimated first (the descriptors are frame-rate independent; this is for speed)."""
    clips = []
    for c in load_clips(mocap):
        step = max(1, int(round((1.0 / c.frame_time) / max_fps)))
        c = replace(c, positions=c.positions[::step], frame_time=c.frame_time * step)
        clips.append(c)
        if mirror:
            clips.append(mirrored(c))
        clips.extend(warped(c, s) for s in warps)
    clip_of, ranges = [], []
    out = LabelledSet(clips, np.zeros(0, int), np.zeros((0, 2), int))
    for k, c in enumerate(clips):
        size = int(round(window / c.frame_time))
        step = max(1, int(round(hop / c.frame_time)))
        f = len(c.positions)
        starts = list(range(0, max(1, f - size + 1), step)) if f > size else [0]
        for s in starts:
            clip_of.append(k)
            ranges.append((s, min(f, s + size)))
            out.action.append(c.action)
            out.style.append(c.style)
            out.source.append(c.name)
            out.variant.append(c.variant)
    out.clip_of = np.array(clip_of)
    out.ranges = np.array(ranges)
    return out


def raw_matrix(
    data: LabelledSet, fn: Callable[[descriptors.Terms, np.ndarray], np.ndarray]
) -> np.ndarray:
    """fn(terms of a clip, its ranges) for every clip, stacked in entry order."""
    rows = np.zeros((len(data), 0))
    parts = []
    for k, c in enumerate(data.clips):
        sel = np.flatnonzero(data.clip_of == k)
        t = descriptors.frame_terms(c.positions, c.frame_time, c.nodes, c.height)
        parts.append((sel, fn(t, data.ranges[sel])))
    dims = parts[0][1].shape[1]
    rows = np.zeros((len(data), dims))
    for sel, values in parts:
        rows[sel] = values
    return rows


def precision(
    vectors: np.ndarray,
    labels: Sequence[str],
    source: Sequence[str],
    ks: Sequence[int] = (1, 5),
    metric: str = "cosine",
    only: Sequence[bool] | None = None,
) -> dict[int, float]:
    """Mean P@k by label over queries with at least one same-label entry from another
    source; neighbours from the query's own source are excluded."""
    x = np.asarray(vectors, dtype=np.float64)
    if metric == "cosine":
        sims = x @ x.T
    else:
        sq = (x**2).sum(axis=1)
        sims = -(sq[:, None] + sq[None, :] - 2 * x @ x.T)
    lab = np.asarray(labels)
    src = np.asarray(source)
    mask = np.ones(len(lab), bool) if only is None else np.asarray(only, bool)
    totals = {k: 0.0 for k in ks}
    count = 0
    for q in range(len(lab)):
        if not mask[q]:
            continue
        allowed = (src != src[q]) & mask
        if not np.any(allowed & (lab == lab[q])):
            continue
        s = np.where(allowed, sims[q], -np.inf)
        order = np.argsort(-s, kind="stable")
        count += 1
        for k in ks:
            top = order[:k]
            totals[k] += float(np.mean(lab[top] == lab[q]))
    return {k: totals[k] / max(count, 1) for k in ks}
