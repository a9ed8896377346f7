"""Transitions between library clips: pose distances, transition points, sub-motions and
the table of which sub-motion may follow which (the paper's section 4 pre-processing).

Pipeline (docs/generate.md gives the reasons):

1. The clips of one skeleton group are put onto one reference skeleton (`onto_reference`):
   same joint tree and rest directions, other bone lengths; root translation scaled by
   the height ratio, frames resampled to the reference frame time.
2. Frame-to-frame distances between every pair of clips (a clip with itself too), on a
   coarse time grid (about 30 samples a second), in row blocks so memory stays bounded:
   - "point_cloud" (default; Kovar, Gleicher and Pighin, Motion Graphs, 2002): joint
     positions over a window of k frames, minimised in closed form over a rotation about
     the vertical axis and a floor-plane translation;
   - "paper": the difference of the sums of all joint angles of two frames.
3. Transition points are local minima (3x3 neighbourhood) of the distance. First, for
   every ordered pair of different clips, up to `pair_transitions` of that pair's best
   minima below a looser per-pair limit (round robin over the pairs, so that no pair
   takes all the room to cut); then every minimum below the global threshold, from the
   best. A minimum is accepted only if no sub-motion gets shorter than `min_segment`
   frames (and the seam screen approves its blend); clips are cut there.
4. The table: sub-motion a may be followed by b if b continues a in its clip, or a
   transition leaves a's clip where a ends and enters b's clip where b starts. No
   transition enters a clip's first sub-motion or leaves its last, so a clip's head can
   only stand first in a gene and its tail only last (the paper's rule).

Distances in clip i's window start and clip j's window start compare frames i..i+k-1 with
j..j+k-1; the transition then blends those k frames (x `stride` at full rate).
"""

from __future__ import annotations

import hashlib
from bisect import bisect_left
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.ndimage import minimum_filter

from ... import cache, ops, skeleton
from ...motion import Motion
from . import transition_index
from .distance import (
    clip_index,
    cloud_block,
    paper_distance_matrix,
    point_cloud_distance_matrix,
    windows_of,
)

if TYPE_CHECKING:
    from ...library import Library

__all__ = [
    "METRICS",
    "SkeletonMismatch",
    "TransitionTable",
    "TableError",
    "auto_pair_limit",
    "auto_threshold",
    "build_table",
    "compatible",
    "cut_clips",
    "default_motion_ids",
    "find_minima",
    "onto_reference",
    "paper_distance_matrix",
    "point_cloud_distance_matrix",
    "skeleton_groups",
    "table_for_library",
]

METRICS = ("point_cloud", "paper")
#: How transition candidates are found (see compute_candidates).
SEARCHES = ("auto", "index", "exhaustive")
#: "auto" searches exhaustively up to this many coarse frames (about 4 minutes of
#: motion): exact, and there no slower than building the index.
EXHAUSTIVE_MAX_WINDOWS = 8000
#: The index follows minima along their valleys below this multiple of the automatic
#: threshold (transition_index.py).
FOLLOW_OF_THRESHOLD = 1.5
#: Bump when anything that changes the cached candidates changes.
TABLE_VERSION = 2
#: Coarse sampling rate of the distance computation (Kovar et al. sample at 30 Hz too).
DISTANCE_RATE_HZ = 30.0
#: Automatic threshold: the quantile of the distances between windows (excluding a
#: clip's nearly identical neighbourhood) ...
AUTO_QUANTILE = 0.02
#: ... but for the point cloud metric never more than this RMS joint distance, as a
#: fraction of the rest pose's height (CMU's rest height of 1.45 m: 10 cm).
AUTO_MAX_RMS_OF_HEIGHT = 0.07
#: Between two different clips, this many of the pair's best minima are taken even
#: above the global threshold (one threshold for the whole library leaves different
#: takes nearly unconnected: their best matches lie above the within-take ones) ...
PAIR_TRANSITIONS = 6
#: ... as long as they stay below this per-pair limit: for the point cloud an RMS joint
#: distance of this fraction of the rest height (CMU: 22 cm), for the paper's metric the
#: PAIR_QUANTILE quantile of the distances. The seam screen still judges every blend.
PAIR_MAX_RMS_OF_HEIGHT = 0.15
PAIR_QUANTILE = 0.1
#: ... and only towards each clip's this many nearest other clips (large libraries).
PAIR_NEIGHBOURS = 8
#: A pair's transition point may move onto an existing cut this fraction of the blend
#: length away (the distance and the seam are judged where it lands).
SNAP_OF_BLEND = 0.5
_BLOCK_ROWS = 256

#: accept(clip_a, frame_a, clip_b, frame_b): whether a transition's blend is good enough.
Accept = Callable[[int, int, int, int], bool]
#: measure(clip_a, frame_a, clip_b, frame_b): the distance of the windows there.
Measure = Callable[[int, int, int, int], float]
#: map_blocks(prepared, blocks): the index's query blocks' results, in block order
#: (a process pool's or a Dask client's map).
MapBlocks = Callable[
    [transition_index.Prepared, list[tuple[int, int]]], Iterable[tuple[np.ndarray, ...]]
]


class SkeletonMismatch(ValueError):
    """Clips that cannot share one reference skeleton."""


class TableError(ValueError):
    """A transition table that cannot serve the request (e.g. no gene of length L)."""


# -------------------------------------------------------------- skeleton groups
#
# Compatibility, groups and the frame changes between skeletons live in the skeleton package (one
# home for skeleton analysis, from the animation); these are the engine's views of them.


def compatible(a: Motion, b: Motion) -> str | None:
    """None if b can be put onto a's skeleton, else the reason it cannot
    (skeleton.compatible: joint tree, names, bone lengths after scaling)."""
    return skeleton.compatible(a, b)


def skeleton_groups(library: Library) -> list[list[str]]:
    """Library ids grouped by skeleton compatibility (the groups the library found,
    Entry.skeleton_group), in library order. Anything with `entries` will do (the
    service passes its library without uploads)."""
    groups: dict[str, list[str]] = {}
    for entry in library.entries:
        groups.setdefault(entry.skeleton_group or entry.id, []).append(entry.id)
    return list(groups.values())


def default_motion_ids(library: Library) -> list[str]:
    """The largest group of compatible clips (most clips, then most seconds of motion)."""
    groups = skeleton_groups(library)
    if not groups:
        raise TableError("the motion library is empty")

    def size(group: list[str]) -> tuple[int, float]:
        return len(group), sum(library.get(i).duration for i in group)

    return max(groups, key=size)


def onto_reference(motion: Motion, reference: Motion, name: str | None = None) -> Motion:
    """The motion on the reference skeleton: the reference's names, bones and channel
    layout turned frame by frame so that every bone points where the motion's does
    (skeleton.retarget: whatever frame convention either file uses), the root's path
    scaled by the ratio of standing heights, frames resampled to the reference frame
    time. The result carries the reference's facts (unit, height)."""
    why = compatible(reference, motion)
    if why is not None:
        raise SkeletonMismatch(
            f"{motion.name!r} cannot share the skeleton of {reference.name!r}: {why}"
        )
    if abs(motion.frame_time - reference.frame_time) > 1e-6 * reference.frame_time:
        motion = ops.resample(motion, reference.frame_time)
    scale = ops.height(reference) / max(ops.height(motion), 1e-12)
    values = skeleton.retarget(motion, reference, scale)
    out = Motion(
        name=name or motion.name,
        joint_names=list(reference.joint_names),
        parents=reference.parents.copy(),
        offsets=reference.offsets.copy(),
        is_end_site=reference.is_end_site.copy(),
        channels=list(reference.channels),
        frame_time=reference.frame_time,
        values=values,
        meta=dict(motion.meta),
    )
    return skeleton.stamp(out, skeleton.facts(reference))


# -------------------------------------------------------------- distances


def cloud_joints(motion: Motion) -> np.ndarray:
    """Joints whose positions form the point cloud: the effective root and every joint
    that is not co-located with its parent (zero-length bones would count a point twice;
    a constant reference root above the hips is not part of the body)."""
    b = skeleton.bones(motion)
    nonzero = b.lengths > 1e-6 * max(ops.height(motion), 1e-9)
    nonzero[b.root] = True
    return np.flatnonzero(nonzero)


# ---------------------------------------------------------------- minima


@dataclass
class Candidates:
    """Local minima of the distance between clip windows (coarse frame indices)."""

    clip_a: np.ndarray
    frame_a: np.ndarray
    clip_b: np.ndarray
    frame_b: np.ndarray
    distance: np.ndarray
    quantiles: np.ndarray  # distance quantiles at QUANTILE_LEVELS over all valid pairs

    def __len__(self) -> int:
        return len(self.distance)


QUANTILE_LEVELS = np.array([0.001, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5])


def find_minima(
    tracks: Sequence[np.ndarray],
    *,
    metric: str,
    window: int,
    min_gap: int,
    margin: int,
    keep_below: float = np.inf,
) -> Candidates:
    """Local minima of the distance between every pair of clips (each with itself too).

    tracks: per clip, coarse frames of (P, 3) positions ("point_cloud") or (,) angle
    sums ("paper"). window: k coarse frames. Within one clip, windows closer than
    `min_gap` are ignored (a clip is trivially similar to itself nearby). Window starts
    closer than `margin` to either end of their clip are ignored (no transition may
    enter a clip's first sub-motion or leave its last).

    Computed in blocks of rows of the (all windows) x (all windows) matrix, so memory is
    O(rows x windows); the loop runs over blocks, never over frames.
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    k = window if metric == "point_cloud" else 1
    lengths = [len(t) for t in tracks]
    clip, local, valid = clip_index(lengths, k)
    lengths_arr = np.asarray(lengths)
    valid &= (local >= margin) & (local + margin <= lengths_arr[clip] - k + 1)
    m = len(clip)
    if m == 0:
        empty = np.zeros(0, dtype=np.int64)
        return Candidates(empty, empty, empty, empty, np.zeros(0), np.zeros(len(QUANTILE_LEVELS)))
    if metric == "point_cloud":
        w = windows_of(np.concatenate(list(tracks)).astype(np.float64), k)

        def rows_of(r0: int, r1: int) -> np.ndarray:
            return cloud_block(w, w, r0, r1, k)

    else:
        sums = np.concatenate([np.asarray(t, dtype=np.float64).reshape(-1) for t in tracks])

        def rows_of(r0: int, r1: int) -> np.ndarray:
            return paper_distance_matrix(sums[r0:r1], sums)

    out: list[tuple[np.ndarray, ...]] = []
    # A sample of every block's valid distances sets the automatic threshold.
    rng = np.random.default_rng(0)
    samples: list[np.ndarray] = []
    for r0 in range(0, m, _BLOCK_ROWS):
        r1 = min(r0 + _BLOCK_ROWS, m)
        e0, e1 = max(r0 - 1, 0), min(r1 + 1, m)
        d = rows_of(e0, e1)
        mask = valid[e0:e1, None] & valid[None, :]
        same = clip[e0:e1, None] == clip[None, :]
        near = np.abs(local[e0:e1, None] - local[None, :]) < min_gap
        mask &= ~(same & near)
        d = np.where(mask, d, np.inf)
        is_min = (d == minimum_filter(d, size=3, mode="constant", cval=np.inf)) & (d < keep_below)
        is_min[: r0 - e0] = False
        is_min[r1 - e0 :] = False
        ii, jj = np.nonzero(is_min)
        ii = ii + e0
        out.append((clip[ii], local[ii], clip[jj], local[jj], d[ii - e0, jj]))
        inner = d[r0 - e0 : r1 - e0]
        finite = inner[np.isfinite(inner)]
        if len(finite):
            take = min(len(finite), 4096)
            samples.append(rng.choice(finite, size=take, replace=False))
    cat = [np.concatenate(parts) for parts in zip(*out, strict=True)]
    pool = np.concatenate(samples) if samples else np.zeros(1)
    quantiles = np.quantile(pool, QUANTILE_LEVELS)
    return Candidates(
        cat[0].astype(np.int64),
        cat[1].astype(np.int64),
        cat[2].astype(np.int64),
        cat[3].astype(np.int64),
        cat[4].astype(np.float64),
        quantiles,
    )


def auto_threshold(candidates: Candidates, metric: str, height: float) -> float:
    """The threshold when none is given: the AUTO_QUANTILE quantile of all window
    distances, and for the point cloud at most (AUTO_MAX_RMS_OF_HEIGHT x height)^2."""
    q = float(np.interp(AUTO_QUANTILE, QUANTILE_LEVELS, candidates.quantiles))
    if metric == "point_cloud":
        q = min(q, (AUTO_MAX_RMS_OF_HEIGHT * height) ** 2)
    return q


def auto_pair_limit(candidates: Candidates, metric: str, height: float) -> float:
    """The per-pair limit when none is given (see PAIR_MAX_RMS_OF_HEIGHT)."""
    if metric == "point_cloud":
        return (PAIR_MAX_RMS_OF_HEIGHT * height) ** 2
    return float(np.interp(PAIR_QUANTILE, QUANTILE_LEVELS, candidates.quantiles))


# ---------------------------------------------------------------- cutting


@dataclass
class TransitionTable:
    """Sub-motions (clip frames start..stop) and which may follow which."""

    clip_ids: list[str]
    clip_frames: np.ndarray  # (C,) frames of each clip at full rate
    seg_clip: np.ndarray  # (N,) the clip of each sub-motion
    seg_start: np.ndarray  # (N,) first frame
    seg_stop: np.ndarray  # (N,) one past the last frame
    follows: np.ndarray  # (N, N) bool: follows[a, b] = b may come right after a
    edge_distance: dict[tuple[int, int], float]  # transitions (not continuations)
    threshold: float
    metric: str
    window: int  # coarse frames
    stride: int  # full-rate frames per coarse frame
    blend_frames: int
    frame_time: float
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.seg_clip)

    @property
    def is_head(self) -> np.ndarray:
        return self.seg_start == 0

    @property
    def is_tail(self) -> np.ndarray:
        return self.seg_stop == self.clip_frames[self.seg_clip]

    def successors(self, a: int) -> np.ndarray:
        return np.flatnonzero(self.follows[a])

    def is_continuation(self, a: int, b: int) -> bool:
        return bool(self.seg_clip[a] == self.seg_clip[b] and self.seg_stop[a] == self.seg_start[b])

    def walk_lengths(self, length: int) -> np.ndarray:
        """(length + 1, N) bool: can[l, s] = some walk of l sub-motions starts at s."""
        n = len(self)
        can = np.zeros((length + 1, n), dtype=bool)
        if length >= 1:
            can[1] = True
        adj = self.follows.astype(np.int32)
        for step in range(2, length + 1):
            can[step] = (adj @ can[step - 1].astype(np.int32)) > 0
        return can

    def check_gene(self, gene: Sequence[int]) -> str | None:
        """None if the gene keeps the table and the head/tail rule, else what it breaks."""
        n = len(self)
        for p, s in enumerate(gene):
            if not 0 <= int(s) < n:
                return f"position {p}: sub-motion {s} does not exist (0..{n - 1})"
        last = len(gene) - 1
        for p, s in enumerate(gene):
            if self.is_head[s] and p != 0:
                return f"position {p}: sub-motion {s} begins its clip and may only stand first"
            if self.is_tail[s] and p != last:
                return f"position {p}: sub-motion {s} ends its clip and may only stand last"
        for p in range(last):
            if not self.follows[gene[p], gene[p + 1]]:
                return f"position {p + 1}: sub-motion {gene[p + 1]} may not follow {gene[p]}"
        return None

    def label(self, s: int) -> str:
        name = self.clip_ids[int(self.seg_clip[s])].rsplit("/", 1)[-1]
        t0 = self.seg_start[s] * self.frame_time
        t1 = self.seg_stop[s] * self.frame_time
        return f"{name} {t0:.1f}-{t1:.1f}s"


def cut_clips(
    clip_frames: Sequence[int] | np.ndarray,
    candidates: Candidates,
    *,
    threshold: float,
    stride: int,
    min_segment: int,
    accept: Accept | None = None,
    pair_transitions: int = 0,
    pair_limit: float = 0.0,
    measure: Measure | None = None,
    snap: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[tuple[int, int], float]]:
    """Accept transitions so that every sub-motion keeps at least `min_segment` frames
    (and, if given, `accept(clip_a, frame_a, clip_b, frame_b)` approves the blend):
    first up to `pair_transitions` per ordered pair of different clips among that pair's
    minima within `pair_limit`, best first, the pairs taking turns; then every minimum
    within `threshold`, best first. With `measure(clip_a, frame_a, clip_b, frame_b)` (the
    distance of two windows, full-rate frames), a transition point that does not fit
    may move onto an existing cut up to `snap` frames away, if the distance there stays
    within the limit. Returns (seg_clip, seg_start, seg_stop, transitions),
    the last mapping (sub-motion a, sub-motion b) to the transition's distance."""
    frames = np.asarray(clip_frames, dtype=np.int64)
    order = np.lexsort(
        (
            candidates.frame_b,
            candidates.clip_b,
            candidates.frame_a,
            candidates.clip_a,
            candidates.distance,
        )
    )
    ca = candidates.clip_a[order]
    fa = candidates.frame_a[order] * stride
    cb = candidates.clip_b[order]
    fb = candidates.frame_b[order] * stride
    dist = candidates.distance[order]
    cuts: list[list[int]] = [[0, int(n)] for n in frames]

    def fits(c: int, f: int) -> bool:
        cs = cuts[c]
        pos = bisect_left(cs, f)
        if pos < len(cs) and cs[pos] == f:
            return True
        return f - cs[pos - 1] >= min_segment and cs[pos] - f >= min_segment

    def place(c: int, f: int) -> int | None:
        """Where a transition at frame f of clip c can be: f itself, or (with `measure`)
        the nearest existing inner cut within `snap` frames (a short clip has room for
        few cuts, and a minimum rarely falls exactly on one)."""
        if fits(c, f):
            return f
        if measure is None or snap <= 0:
            return None
        cs = cuts[c]
        pos = bisect_left(cs, f)
        near = [x for x in (cs[pos - 1], cs[min(pos, len(cs) - 1)]) if 0 < x < frames[c]]
        near = [x for x in near if abs(x - f) <= snap]
        return min(near, key=lambda x: (abs(x - f), x)) if near else None

    accepted: list[tuple[int, int, int, int, float]] = []
    tried: set[int] = set()
    # Where candidates snap onto the same cuts, the blend there is judged once.
    judged: set[tuple[int, int, int, int]] = set()

    def take(n: int, limit: float) -> bool:
        """Accept sorted candidate n if it fits and its blend passes (each judged once)."""
        if n in tried:
            return False
        tried.add(n)
        a, b = int(ca[n]), int(cb[n])
        i, j = place(a, int(fa[n])), place(b, int(fb[n]))
        if i is None or j is None:
            return False
        if a == b and (i == j or abs(i - j) < min_segment):
            return False
        if (a, i, b, j) in judged:
            return False
        judged.add((a, i, b, j))
        d = float(dist[n])
        if (i, j) != (int(fa[n]), int(fb[n])):
            assert measure is not None
            d = measure(a, i, b, j)
            if d > limit:
                return False
        if accept is not None and not accept(a, i, b, j):
            return False
        for c, f in ((a, i), (b, j)):
            cs = cuts[c]
            pos = bisect_left(cs, f)
            if cs[pos] != f:
                cs.insert(pos, f)
        accepted.append((a, i, b, j, d))
        return True

    if pair_transitions > 0:
        # Per ordered pair of different clips: its candidates within the limit, best
        # first (the sort above), and how many are taken. The pairs take turns, best
        # pair first in each round, so that a pair with many good matches cannot use up
        # the room to cut a short clip before the others had a chance.
        pairs: dict[tuple[int, int], list[int]] = {}
        for n in np.flatnonzero((ca != cb) & (dist <= pair_limit)).tolist():
            pairs.setdefault((int(ca[n]), int(cb[n])), []).append(n)
        # Only each clip's PAIR_NEIGHBOURS nearest other clips (by their best match): the
        # guarantee then grows with the number of clips, not with its square.
        nearest: dict[int, list[tuple[int, int]]] = {}
        for key in sorted(pairs, key=lambda key: (dist[pairs[key][0]], key)):
            nearest.setdefault(key[0], []).append(key)
        pairs = {key: pairs[key] for keys in nearest.values() for key in keys[:PAIR_NEIGHBOURS]}
        queue = {key: iter(ns) for key, ns in pairs.items()}
        taken = dict.fromkeys(pairs, 0)
        turn = sorted(pairs, key=lambda key: (dist[pairs[key][0]], key))
        while turn:
            still: list[tuple[int, int]] = []
            for key in turn:
                # One pass over the pair's candidates at most, over all rounds.
                if any(take(n, pair_limit) for n in queue[key]):
                    taken[key] += 1
                    if taken[key] < pair_transitions:
                        still.append(key)
            turn = still
    # One pass over the candidate transitions (not over frames).
    for n in np.flatnonzero(dist <= threshold).tolist():
        take(n, threshold)
    seg_clip: list[int] = []
    seg_start: list[int] = []
    seg_stop: list[int] = []
    first: dict[tuple[int, int], int] = {}
    last: dict[tuple[int, int], int] = {}
    for c, cs in enumerate(cuts):
        for s0, s1 in zip(cs[:-1], cs[1:], strict=True):
            idx = len(seg_clip)
            seg_clip.append(c)
            seg_start.append(s0)
            seg_stop.append(s1)
            first[(c, s0)] = idx
            last[(c, s1)] = idx
    edges: dict[tuple[int, int], float] = {}
    for a, i, b, j, d in accepted:
        key = (last[(a, i)], first[(b, j)])
        edges[key] = min(d, edges.get(key, np.inf))
    return (
        np.asarray(seg_clip, dtype=np.int64),
        np.asarray(seg_start, dtype=np.int64),
        np.asarray(seg_stop, dtype=np.int64),
        edges,
    )


# ---------------------------------------------------------------- the table


def coarse_stride(frame_time: float) -> int:
    return max(1, int(round(1.0 / (frame_time * DISTANCE_RATE_HZ))))


def default_blend_frames(frame_time: float) -> int:
    """About 1/3 s, a whole number of coarse frames (Kovar et al.'s window)."""
    stride = coarse_stride(frame_time)
    coarse = max(2, int(round(1.0 / 3.0 / (frame_time * stride))))
    return coarse * stride


def angle_sums(motion: Motion) -> np.ndarray:
    """(F,) sum of every rotation channel of each frame, as the values are written."""
    cols = [c for j in range(motion.num_joints) for c in motion.rotation_columns(j)]
    return motion.values[:, cols].sum(axis=1)


def tracks_for(motions: Sequence[Motion], metric: str, stride: int) -> list[np.ndarray]:
    if metric == "point_cloud":
        joints = cloud_joints(motions[0])
        return [m.with_values(m.values[::stride]).positions()[:, joints] for m in motions]
    return [angle_sums(m)[::stride] for m in motions]


@dataclass(frozen=True)
class Params:
    """Sampling of one table: derived from the frame time and the blend length."""

    stride: int  # full-rate frames per coarse frame
    window: int  # coarse frames per distance window
    blend_frames: int  # full-rate frames blended at a transition
    min_segment: int  # full-rate frames: the shortest sub-motion
    margin: int  # coarse frames: transitions stay this far from clip ends

    @classmethod
    def of(cls, frame_time: float, blend_frames: int | None = None) -> Params:
        stride = coarse_stride(frame_time)
        bf = default_blend_frames(frame_time) if blend_frames is None else int(blend_frames)
        if bf < 2:
            raise ValueError(f"blend_frames must be at least 2, got {bf}")
        window = max(2, int(round(bf / stride)))
        # Two blends must fit in a sub-motion: one entering it, one leaving it.
        min_segment = 2 * bf
        return cls(stride, window, bf, min_segment, -(-min_segment // stride))


def clip_features(
    motion: Motion, track: np.ndarray, reference: Motion, params: Params
) -> np.ndarray:
    """The index's window features of one clip on the reference skeleton."""
    axis = transition_index.lateral_axis(reference)
    headings = transition_index.clip_headings(motion, params.stride, axis)
    return transition_index.window_features(track, headings, params.window)


def resolve_search(search: str, metric: str, windows: int) -> str:
    """ "index" or "exhaustive" for a search option ("auto": the exhaustive search for
    the paper's metric and for small libraries, where it is exact and no slower)."""
    if search not in SEARCHES:
        raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
    if metric != "point_cloud":
        return "exhaustive"
    if search == "auto":
        return "exhaustive" if windows <= EXHAUSTIVE_MAX_WINDOWS else "index"
    return search


def compute_candidates(
    motions: Sequence[Motion],
    metric: str,
    params: Params,
    search: str = "auto",
    map_blocks: MapBlocks | None = None,
) -> Candidates:
    """The local minima of the chosen distance over all clip pairs (the costly part):
    by the exhaustive search or by the index (transition_index.py); map_blocks
    runs the index's query blocks (default: here, one after another)."""
    tracks = tracks_for(motions, metric, params.stride)
    windows = sum(len(t) for t in tracks)
    if resolve_search(search, metric, windows) == "exhaustive":
        return find_minima(
            tracks,
            metric=metric,
            window=params.window,
            min_gap=params.margin,
            margin=params.margin,
        )
    features = [
        clip_features(m, t, motions[0], params) for m, t in zip(motions, tracks, strict=True)
    ]
    return index_candidates(tracks, features, params, motions[0], map_blocks)


def index_candidates(
    tracks: Sequence[np.ndarray],
    features: Sequence[np.ndarray],
    params: Params,
    reference: Motion,
    map_blocks: MapBlocks | None = None,
    focus: Sequence[bool] | None = None,
) -> Candidates:
    """Candidates by the index from per-clip tracks and features (see compute_candidates)."""
    height = ops.height(reference)

    def follow(quantiles: np.ndarray) -> float:
        # Valleys are followed below (a margin over) the automatic threshold.
        e = np.zeros(0)
        auto = auto_threshold(Candidates(e, e, e, e, e, quantiles), "point_cloud", height)
        return FOLLOW_OF_THRESHOLD * auto

    prep = transition_index.prepare(
        tracks,
        features,
        window=params.window,
        min_gap=params.margin,
        margin=params.margin,
        levels=QUANTILE_LEVELS,
        follow=follow,
        focus=focus,
    )
    blocks = prep.blocks()
    if map_blocks is None:
        parts = [transition_index.run_block(prep, b) for b in blocks]
    else:
        parts = list(map_blocks(prep, blocks))
    ca, fa, cb, fb, dist, quantiles = transition_index.merge_blocks(prep, parts)
    return Candidates(
        ca.astype(np.int64),
        fa.astype(np.int64),
        cb.astype(np.int64),
        fb.astype(np.int64),
        dist.astype(np.float64),
        quantiles,
    )


def window_distance(pa: np.ndarray, pb: np.ndarray) -> float:
    """The point-cloud distance of two windows (k, P, 3) of equal shape: the closed form
    find_minima uses (mean squared point distance after the best vertical rotation and
    floor translation), for one pair, with no window sums to build."""
    a = np.asarray(pa, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(pb, dtype=np.float64).reshape(-1, 3)
    n = len(a)
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    ea = float(np.einsum("ij,ij->", a, a)) / n - ma[0] ** 2 - ma[2] ** 2
    eb = float(np.einsum("ij,ij->", b, b)) / n - mb[0] ** 2 - mb[2] ** 2
    g = a.T @ b / n  # (3, 3) mean products of the coordinates
    c = g[0, 0] + g[2, 2] - (ma[0] * mb[0] + ma[2] * mb[2])
    s = g[0, 2] - g[2, 0] - (ma[0] * mb[2] - ma[2] * mb[0])
    return max(float(ea + eb - 2.0 * g[1, 1] - 2.0 * np.hypot(c, s)), 0.0)


def _window_measure(motions: Sequence[Motion], metric: str, params: Params) -> Measure:
    """The distance of the windows at two full-rate frames (multiples of the stride),
    as find_minima computes it; tracks made on first use. Called once per transition
    point that snaps onto a cut: thousands of times in an archive, so one pair's closed
    form (window_distance), not a distance matrix of two windows."""
    tracks: list[np.ndarray] = []

    def measure(a: int, i: int, b: int, j: int) -> float:
        if not tracks:
            tracks.extend(tracks_for(motions, metric, params.stride))
        i, j = i // params.stride, j // params.stride
        if metric == "paper":
            return float(abs(float(tracks[a][i]) - float(tracks[b][j])))
        k = params.window
        return window_distance(tracks[a][i : i + k], tracks[b][j : j + k])

    return measure


def build_table(
    clip_ids: Sequence[str],
    motions: Sequence[Motion],
    *,
    metric: str = "point_cloud",
    blend_frames: int | None = None,
    threshold: float | None = None,
    candidates: Candidates | None = None,
    accept: Accept | None = None,
    pair_transitions: int = PAIR_TRANSITIONS,
    pair_threshold: float | None = None,
    search: str = "auto",
) -> TransitionTable:
    """The transition table of clips already on one skeleton (see onto_reference).

    threshold: for "point_cloud" an RMS joint distance in metres, for "paper" degrees
    (a difference of angle sums); None picks it from the distances (auto_threshold).
    pair_transitions: per ordered pair of different clips, up to this many of its best
    minima within pair_threshold (same units; None: auto_pair_limit, never below the
    threshold) are taken first; 0 = the global threshold only.
    """
    if pair_transitions < 0:
        raise ValueError(f"pair_transitions must be 0 or more, got {pair_transitions}")
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    if not motions:
        raise TableError("no clips to build a transition table from")
    frame_time = motions[0].frame_time
    params = Params.of(frame_time, blend_frames)
    if candidates is None:
        candidates = compute_candidates(motions, metric, params, search)
    height = ops.height(motions[0])
    if threshold is None:
        limit = auto_threshold(candidates, metric, height)
    elif metric == "point_cloud":
        limit = (float(threshold) / ops.metres_per_unit(motions[0])) ** 2
    else:
        limit = float(threshold)
    if pair_threshold is None:
        pair_limit = max(auto_pair_limit(candidates, metric, height), limit)
    elif metric == "point_cloud":
        pair_limit = (float(pair_threshold) / ops.metres_per_unit(motions[0])) ** 2
    else:
        pair_limit = float(pair_threshold)
    clip_frames = np.array([m.num_frames for m in motions], dtype=np.int64)
    measure = None
    if pair_transitions > 0:
        measure = _window_measure(motions, metric, params)
    seg_clip, seg_start, seg_stop, edges = cut_clips(
        clip_frames,
        candidates,
        threshold=limit,
        stride=params.stride,
        min_segment=params.min_segment,
        accept=accept,
        pair_transitions=pair_transitions,
        pair_limit=pair_limit,
        measure=measure,
        snap=int(SNAP_OF_BLEND * params.blend_frames),
    )
    n = len(seg_clip)
    follows = np.zeros((n, n), dtype=bool)
    cont = (seg_clip[:-1] == seg_clip[1:]) & (seg_stop[:-1] == seg_start[1:])
    idx = np.flatnonzero(cont)
    follows[idx, idx + 1] = True
    for a, b in edges:
        follows[a, b] = True
    return TransitionTable(
        clip_ids=list(clip_ids),
        clip_frames=clip_frames,
        seg_clip=seg_clip,
        seg_start=seg_start,
        seg_stop=seg_stop,
        follows=follows,
        edge_distance=edges,
        threshold=limit,
        metric=metric,
        window=params.window,
        stride=params.stride,
        blend_frames=params.blend_frames,
        frame_time=frame_time,
        meta={
            "candidates": len(candidates),
            "min_segment": params.min_segment,
            "pair_transitions": int(pair_transitions),
            "pair_limit": pair_limit,
            "pair_threshold_option": (
                float(np.sqrt(pair_limit)) * ops.metres_per_unit(motions[0])
                if metric == "point_cloud"
                else pair_limit
            ),
            # The threshold in the option's units: metres RMS, or degrees for "paper".
            "threshold_option": (
                float(np.sqrt(limit)) * ops.metres_per_unit(motions[0])
                if metric == "point_cloud"
                else limit
            ),
        },
    )


# ---------------------------------------------------------------- library + cache


def _cache_key(
    library: Library, clip_ids: Sequence[str], metric: str, params: Params, search: str
) -> str:
    h = hashlib.sha256(f"transitions-v{TABLE_VERSION}-{metric}-{params}-{search}".encode())
    for cid in clip_ids:
        h.update(b"\0" + cid.encode() + b"\0" + library.get(cid).content_hash.encode())
    return h.hexdigest()[:32]


def _load_candidates(path: Path) -> Candidates | None:
    cached = cache.load_npz(path)
    if cached is None:
        return None
    z = cached[1]
    try:
        return Candidates(
            z["clip_a"], z["frame_a"], z["clip_b"], z["frame_b"], z["distance"], z["quantiles"]
        )
    except KeyError:  # an old or damaged file: a miss
        return None


def _save_candidates(path: Path, cand: Candidates) -> None:
    cache.save_npz(
        path,
        clip_a=cand.clip_a,
        frame_a=cand.frame_a,
        clip_b=cand.clip_b,
        frame_b=cand.frame_b,
        distance=cand.distance,
        quantiles=cand.quantiles,
    )


def reference_clips(library: Library, clip_ids: Sequence[str]) -> list[Motion]:
    """The clips on the first clip's skeleton (the reference)."""
    if not clip_ids:
        raise TableError("motion_ids is empty: name at least one library clip")
    missing = [c for c in clip_ids if c not in library]
    if missing:
        raise ValueError(f"motion_ids names clips the library lacks: {missing}")
    reference = library.get(clip_ids[0]).motion
    return [onto_reference(library.get(c).motion, reference, name=c) for c in clip_ids]


def table_for_library(
    library: Library,
    clip_ids: Sequence[str],
    *,
    metric: str = "point_cloud",
    blend_frames: int | None = None,
    threshold: float | None = None,
    motions: Sequence[Motion] | None = None,
    accept: Accept | None = None,
    pair_transitions: int = PAIR_TRANSITIONS,
    pair_threshold: float | None = None,
    search: str = "auto",
    candidates: Candidates | None = None,
) -> tuple[TransitionTable, list[Motion]]:
    """The table for library clips; the distance minima are cached on disk under
    library.cache_dir, keyed by the clips' content, the metric, the window and the
    search (unless given: candidates)."""
    motions = list(motions) if motions is not None else reference_clips(library, clip_ids)
    params = Params.of(motions[0].frame_time, blend_frames)
    key = _cache_key(library, clip_ids, metric, params, search)
    path = Path(library.cache_dir) / "transitions" / f"{key}.npz"
    use_cache = bool(getattr(library, "use_cache", True))
    cand = candidates
    if cand is None and use_cache:
        cand = _load_candidates(path)
    if cand is None:
        cand = compute_candidates(motions, metric, params, search)
        if use_cache:
            _save_candidates(path, cand)
    table = build_table(
        clip_ids,
        motions,
        metric=metric,
        blend_frames=params.blend_frames,
        threshold=threshold,
        candidates=cand,
        accept=accept,
        pair_transitions=pair_transitions,
        pair_threshold=pair_threshold,
    )
    return table, motions
