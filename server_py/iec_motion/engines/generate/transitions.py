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

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ... import ops, skeleton
from ...errors import FailedPrecondition, InvalidArgument
from ...motion import Motion
from . import transition_index
from .cutting import Accept, Measure, TransitionTable, cut_clips
from .distance import paper_distance_matrix, point_cloud_distance_matrix
from .minima import METRICS, QUANTILE_LEVELS, Candidates, find_minima
from .search_space import clip_headings, lateral_axis, window_features

if TYPE_CHECKING:
    from ...library import Library
    from ...library.interface import Clips

__all__ = [
    "METRICS",
    "SkeletonMismatch",
    "TransitionTable",
    "TableError",
    "TooFewTransitions",
    "auto_pair_limit",
    "auto_threshold",
    "build_table",
    "compatible",
    "cut_clips",
    "default_motion_ids",
    "find_minima",
    "on_reference",
    "onto_reference",
    "paper_distance_matrix",
    "point_cloud_distance_matrix",
    "skeleton_groups",
]

#: How transition candidates are found (see compute_candidates).
SEARCHES = ("auto", "index", "exhaustive")
#: "auto" searches exhaustively up to this many coarse frames (about 4 minutes of
#: motion): exact, and there no slower than building the index.
EXHAUSTIVE_MAX_WINDOWS = 8000
#: The index follows minima along their valleys below this multiple of the automatic
#: threshold (transition_index.py).
FOLLOW_OF_THRESHOLD = 1.5
#: Bump when anything that changes the cached candidates changes.
TABLE_VERSION = 3  # 3: the reference skeleton is the body (skeleton.without_reference)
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
#: Below the global threshold, each cut point keeps at most this many transitions out of
#: it and as many into it, its nearest (cutting.cut_clips): similar clips of an archive
#: share minima, so that without a cap the transitions grow with the square of the
#: similar clips (x36 for x10 the files), with them the cutting and the seam screen.
TRANSITIONS_PER_CUT = 12
#: A pair's transition point may move onto an existing cut this fraction of the blend
#: length away (the distance and the seam are judged where it lands).
SNAP_OF_BLEND = 0.5

#: map_blocks(prepared, blocks): the index's query blocks' results, in block order
#: (a process pool's or a Dask client's map).
MapBlocks = Callable[
    [transition_index.Prepared, list[tuple[int, int]]], Iterable[tuple[np.ndarray, ...]]
]


class SkeletonMismatch(InvalidArgument):
    """Clips that cannot share one reference skeleton."""


class TableError(InvalidArgument):
    """A transition table that cannot serve the request (e.g. no gene of length L)."""


class TooFewTransitions(FailedPrecondition, TableError):
    """The library's clips join into no gene of the asked length: a fact of the library
    (FAILED_PRECONDITION), though a smaller gene_length may do (still a TableError)."""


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
    return on_reference(values, motion, reference, name)


def on_reference(
    values: np.ndarray, motion: Motion, reference: Motion, name: str | None = None
) -> Motion:
    """The Motion onto_reference makes of its channel values (the reference's layout,
    the motion's own notes, the reference's facts): how a cached result is rebuilt."""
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


# ---------------------------------------------------------------- thresholds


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


def tracks_for(
    motions: Sequence[Motion], metric: str, stride: int, joints: np.ndarray | None = None
) -> list[np.ndarray]:
    """Per clip, its coarse track: the point cloud's joints (default: those of the first
    clip's skeleton, cloud_joints) or the angle sums, every stride-th frame."""
    if metric == "point_cloud":
        joints = cloud_joints(motions[0]) if joints is None else joints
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
            raise InvalidArgument(f"blend_frames must be at least 2, got {bf}")
        window = max(2, int(round(bf / stride)))
        # Two blends must fit in a sub-motion: one entering it, one leaving it.
        min_segment = 2 * bf
        return cls(stride, window, bf, min_segment, -(-min_segment // stride))


def clip_features(
    motion: Motion, track: np.ndarray, reference: Motion, params: Params
) -> np.ndarray:
    """The index's window features of one clip on the reference skeleton."""
    axis = lateral_axis(reference)
    headings = clip_headings(motion, params.stride, axis)
    return window_features(track, headings, params.window)


def resolve_search(search: str, metric: str, windows: int) -> str:
    """ "index" or "exhaustive" for a search option ("auto": the exhaustive search for
    the paper's metric and for small libraries, where it is exact and no slower)."""
    if search not in SEARCHES:
        raise InvalidArgument(f"search must be one of {SEARCHES}, got {search!r}")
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


def prepare_search(
    tracks: Sequence[np.ndarray],
    features: Sequence[np.ndarray],
    params: Params,
    reference: Motion,
    focus: Sequence[bool] | None = None,
) -> transition_index.Prepared:
    """The index search over per-clip tracks and features, ready for its query blocks."""
    height = ops.height(reference)

    def follow(quantiles: np.ndarray) -> float:
        # Valleys are followed below (a margin over) the automatic threshold.
        e = np.zeros(0)
        auto = auto_threshold(Candidates(e, e, e, e, e, quantiles), "point_cloud", height)
        return FOLLOW_OF_THRESHOLD * auto

    return transition_index.prepare(
        tracks,
        features,
        window=params.window,
        min_gap=params.margin,
        margin=params.margin,
        levels=QUANTILE_LEVELS,
        follow=follow,
        focus=focus,
    )


def index_candidates(
    tracks: Sequence[np.ndarray],
    features: Sequence[np.ndarray],
    params: Params,
    reference: Motion,
    map_blocks: MapBlocks | None = None,
    focus: Sequence[bool] | None = None,
) -> Candidates:
    """Candidates by the index from per-clip tracks and features (see compute_candidates)."""
    prep = prepare_search(tracks, features, params, reference, focus)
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
    transitions_per_cut: int = TRANSITIONS_PER_CUT,
) -> TransitionTable:
    """The transition table of clips already on one skeleton (see onto_reference).

    threshold: for "point_cloud" an RMS joint distance in metres, for "paper" degrees
    (a difference of angle sums); None picks it from the distances (auto_threshold).
    pair_transitions: per ordered pair of different clips, up to this many of its best
    minima within pair_threshold (same units; None: auto_pair_limit, never below the
    threshold) are taken first; 0 = the global threshold only.
    transitions_per_cut: below the global threshold, at most this many transitions
    leave and enter each cut point, its nearest (0: every minimum, the paper's rule).
    """
    if transitions_per_cut < 0:
        raise InvalidArgument(f"transitions_per_cut must be 0 or more, got {transitions_per_cut}")
    if pair_transitions < 0:
        raise InvalidArgument(f"pair_transitions must be 0 or more, got {pair_transitions}")
    if metric not in METRICS:
        raise InvalidArgument(f"metric must be one of {METRICS}, got {metric!r}")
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
        per_cut=transitions_per_cut,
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
            "transitions_per_cut": int(transitions_per_cut),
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


def reference_clips(
    library: Clips,
    clip_ids: Sequence[str],
    onto: Callable[[str, Motion, Motion], Motion] | None = None,
) -> list[Motion]:
    """The clips on the first clip's skeleton (the reference), without the still
    reference joints above its body (skeleton.without_reference): joining moves the
    body's root, which a static joint_Root without channels would not let it do.
    onto(clip id, motion, reference): what puts one clip on it (default onto_reference;
    table.py's keeps the results on disk)."""
    if not clip_ids:
        raise TableError("motion_ids is empty: name at least one library clip")
    missing = [c for c in clip_ids if c not in library]
    if missing:
        raise InvalidArgument(f"motion_ids names clips the library lacks: {missing}")
    reference = skeleton.without_reference(library.get(clip_ids[0]).motion)
    if onto is None:
        return [onto_reference(library.get(c).motion, reference, name=c) for c in clip_ids]
    return [onto(c, library.get(c).motion, reference) for c in clip_ids]
