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
from typing import Any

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
    parents: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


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
                np.asarray(motion.parents, dtype=np.int64),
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
    clips: Sequence[Clip] | None = None,
) -> LabelledSet:
    """Windows of every labelled clip (load_clips, or `clips`) and of its variants. Clips
    above max_fps are decimated first (the descriptors are frame-rate independent; this
    is for speed)."""
    out_clips = []
    for c in load_clips(mocap) if clips is None else clips:
        step = max(1, int(round((1.0 / c.frame_time) / max_fps)))
        c = replace(c, positions=c.positions[::step], frame_time=c.frame_time * step)
        out_clips.append(c)
        if mirror:
            out_clips.append(mirrored(c))
        out_clips.extend(warped(c, s) for s in warps)
    return _windows(out_clips, window, hop)


def _windows(clips: list[Clip], window: float, hop: float) -> LabelledSet:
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


# ------------------------------------------------------------ styles of one walk
#
# The judged case is an archive of ONE actor: styles such as tired, proud or old walking
# differ in posture and tempo, never in the skeleton. Among the shared clips the walks
# with a match from another take are two plain walks and two takes of one subject, so
# "walking style" there is largely "which skeleton" (the trivial mean pose recognises a
# rig's proportions). This set takes each base walk and re-performs it in every style,
# so every source holds every style on its own skeleton: the skeleton says nothing about
# the style, and a neighbour from another base walk counts only if its style is the same.
# Styles are posture offsets (body parts turned about a joint in the body frame, bone
# lengths kept) and tempo; their values are round figures chosen before measuring.

#: base walks (one per take: the retargeted 02_01 is the same take as cmu/mb/02_01)
STYLE_BASES = (
    "cmu/mb/02_01.bvh",
    "cmu/mb/unidentified_walk.bvh",
    "cmu/max/131_01.bvh",
    "cmu/max/131_02.bvh",
    "fair/zombie.bvh",
)
#: style -> tempo, then degrees: spine lean forward, head drop, arms out sideways, arms
#: forward; then factors of the legs' stride and the arms' swing (their fore-aft angle
#: about its mean).
STYLES: dict[str, tuple[float, float, float, float, float, float, float]] = {
    "neutral": (1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0),
    "brisk": (1.3, 0.0, 0.0, 0.0, 0.0, 1.2, 1.0),
    "hunched": (1.0, 25.0, 0.0, 0.0, 0.0, 1.0, 1.0),
    "tired": (0.8, 10.0, 25.0, 0.0, 0.0, 1.0, 0.5),
    "proud": (1.1, -12.0, -10.0, 0.0, 0.0, 1.0, 1.3),
    "old": (0.7, 30.0, 0.0, 0.0, 0.0, 0.6, 1.0),
    "happy": (1.2, 0.0, 0.0, 35.0, 0.0, 1.0, 1.5),
    "reaching": (0.8, 0.0, 0.0, 0.0, 70.0, 1.0, 0.3),
}
#: seconds of each base walk used (the 26 s zombie walk would otherwise outweigh the rest)
STYLE_SECONDS = 8.0


def subtree(parents: np.ndarray, joint: int) -> np.ndarray:
    """`joint` and every joint below it."""
    inside = np.zeros(len(parents), bool)
    inside[joint] = True
    for j in range(len(parents)):  # parents come before children
        if parents[j] >= 0 and inside[parents[j]]:
            inside[j] = True
    return np.flatnonzero(inside)


def _child_towards(parents: np.ndarray, top: int, joint: int) -> int:
    """The child of `top` on the path from it down to `joint`."""
    j = joint
    while parents[j] != top:
        if parents[j] < 0:
            raise ValueError(f"joint {joint} is not below {top}")
        j = int(parents[j])
    return j


def _turn(
    p: np.ndarray, joints: np.ndarray, pivot: int, axis: np.ndarray, deg: float | np.ndarray
) -> None:
    """Turn `joints` about joint `pivot` by deg (a number or one per frame) around the
    per-frame unit axis (F, 3), in place (Rodrigues; distances to the pivot, so bone
    lengths, are kept)."""
    if np.all(np.asarray(deg) == 0.0):
        return
    th = np.radians(np.broadcast_to(np.asarray(deg, dtype=np.float64), (len(p),)))[:, None, None]
    c = p[:, pivot][:, None, :]
    v = p[:, joints] - c
    k = axis[:, None, :]
    kv = np.sum(k * v, axis=-1, keepdims=True)
    p[:, joints] = c + v * np.cos(th) + np.cross(k, v) * np.sin(th) + k * kv * (1 - np.cos(th))


def _swing(
    p: np.ndarray,
    joints: np.ndarray,
    pivot: int,
    tip: int,
    side: np.ndarray,
    up: np.ndarray,
    facing: np.ndarray,
    factor: float,
) -> None:
    """A limb's fore-aft swing (the pivot-to-tip angle about the sideways axis, about its
    mean over the clip) made `factor` times as wide, in place."""
    if factor == 1.0:
        return
    v = p[:, tip] - p[:, pivot]
    angle = np.degrees(np.arctan2(np.sum(v * facing, axis=1), -np.sum(v * up, axis=1)))
    # A positive turn about sideways takes down towards the back: the angle falls.
    _turn(p, joints, pivot, side, -(factor - 1.0) * (angle - angle.mean()))


def styled(c: Clip, style: str, take: float = 0.0) -> Clip:
    """The clip walked in `style` (STYLES): body parts turned in the body frame, then
    played at the style's tempo. `take` (-1..1) makes another take of the style: every
    angle off by take * 20 % and the tempo by take * 5 %."""
    tempo, lean, head, out, forward, stride, swing = STYLES[style]
    tempo *= 1.0 + 0.05 * take
    stride, swing = (1.0 + (f - 1.0) * (1.0 + 0.2 * take) for f in (stride, swing))
    lean, head, out, forward = (a * (1.0 + 0.2 * take) for a in (lean, head, out, forward))
    p = c.positions.copy()
    n, par = c.nodes, c.parents
    up_i = laban.up_axis_index(p, n)
    side, facing = laban.hip_frame(p[:, n.left_hip], p[:, n.right_hip], up_i)
    # sideways x up = facing (laban's frame), so a positive turn about sideways takes up
    # towards facing: a forward lean.
    up = np.zeros_like(side)
    up[:, up_i] = 1.0
    if np.mean(np.sum(np.cross(side, up) * facing, axis=1)) < 0:
        side = -side
    spine = _child_towards(par, n.pelvis, n.chest)
    _turn(p, subtree(par, spine), n.pelvis, side, lean)
    neck = _child_towards(par, n.chest, n.head)
    _turn(p, subtree(par, neck), n.chest, side, head)
    hips = 0.5 * (p[:, n.left_hip] + p[:, n.right_hip])
    for hand in (n.left_hand, n.right_hand):
        shoulder = _child_towards(par, n.chest, hand)
        arm = subtree(par, shoulder)
        # The arms keep hanging, as a person's do when the spine leans.
        _turn(p, arm, shoulder, side, -lean)
        # Out: about the facing axis, the hand away from the body's midline.
        trial = p.copy()
        _turn(trial, arm, shoulder, facing, out)

        def reach(q: np.ndarray, hand: int = hand) -> float:
            return float(np.mean(np.abs(np.sum((q[:, hand] - hips) * side, axis=1))))

        _turn(p, arm, shoulder, facing, out if reach(trial) >= reach(p) else -out)
        _swing(p, arm, shoulder, hand, side, up, facing, swing)
        # Forward: about the sideways axis, a hanging arm (down) towards facing.
        _turn(p, arm, shoulder, side, -forward)
    for foot in (n.left_foot, n.right_foot):
        hip = _child_towards(par, n.pelvis, foot)
        _swing(p, subtree(par, hip), hip, foot, side, up, facing, stride)
    keep = min(len(p), int(round(STYLE_SECONDS / c.frame_time)))
    out_clip = replace(c, variant=style, style=style, positions=p[:keep])
    return warped(out_clip, tempo) if abs(tempo - 1.0) > 1e-9 else out_clip


def build_styles(
    mocap: Path = MOCAP,
    *,
    takes: int = 1,
    window: float = 2.0,
    hop: float = 1.0,
    max_fps: float = 30.0,
) -> LabelledSet:
    """Windows of every base walk in every style, `style` labelling them. takes=1: the
    source is the base walk, so precision counts only other walkers' windows (styles
    across walkers). takes > 1: each style performed `takes` times (styled's `take`
    spread over -1..1), the source is the take (`<base>#<k>`) and `variant` the base
    walk: restricted to one base walk (`only`), an archive of one actor whose other
    takes of a style are what counts."""
    clips = []
    for c in load_clips(mocap):
        if c.name not in STYLE_BASES:
            continue
        step = max(1, int(round((1.0 / c.frame_time) / max_fps)))
        c = replace(c, positions=c.positions[::step], frame_time=c.frame_time * step)
        for k in range(takes):
            take = 0.0 if takes == 1 else -1.0 + 2.0 * k / (takes - 1)
            for style in STYLES:
                x = styled(c, style, take)
                if takes > 1:
                    x = replace(x, name=f"{c.name}#{k}", variant=c.name)
                clips.append(x)
    return _windows(clips, window, hop)


# ------------------------------------------------------------ one skeleton's proportions


def chain(parents: np.ndarray, top: int, joint: int) -> list[int]:
    """The joints below `top` down to `joint` (each names the bone from its parent)."""
    out = []
    j = joint
    while j != top:
        if j < 0:
            raise ValueError(f"joint {joint} is not below {top}")
        out.append(j)
        j = int(parents[j])
    return out[::-1]


def _chains(c: Clip) -> dict[str, list[int]]:
    n, par = c.nodes, c.parents
    return {
        "trunk": chain(par, n.pelvis, n.head),
        "left_arm": chain(par, n.chest, n.left_hand),
        "right_arm": chain(par, n.chest, n.right_hand),
        "left_leg": chain(par, n.pelvis, n.left_foot),
        "right_leg": chain(par, n.pelvis, n.right_foot),
    }


def _bone_lengths(c: Clip) -> np.ndarray:
    par = np.maximum(c.parents, 0)
    return np.median(np.linalg.norm(c.positions - c.positions[:, par], axis=-1), axis=0)


def chain_lengths(c: Clip) -> dict[str, float]:
    """Length of each limb and of the trunk, in body sizes."""
    bones = _bone_lengths(c)
    return {k: float(bones[v].sum()) / c.height for k, v in _chains(c).items()}


def proportioned(c: Clip, target: dict[str, float]) -> Clip:
    """The clip on a skeleton with the `target` chain lengths (chain_lengths of another
    clip): every bone of a chain scaled by the chain's factor (bones off the chains take
    their parent bone's), positions rebuilt from the root along the tree, so the motion's
    directions are kept and only the proportions change. Body size stays the clip's."""
    own = chain_lengths(c)
    factor = np.ones(len(c.parents))
    on_chain = np.zeros(len(c.parents), bool)
    for k, joints in _chains(c).items():
        factor[joints] = target[k] / own[k]
        on_chain[joints] = True
    p = c.positions
    out = p.copy()
    for j in range(len(c.parents)):
        q = int(c.parents[j])
        if q < 0:
            continue
        if not on_chain[j]:
            factor[j] = factor[q] if on_chain[q] or q > 0 else 1.0
        out[:, j] = out[:, q] + (p[:, j] - p[:, q]) * factor[j]
    return replace(c, positions=out)


def build_one_skeleton(
    mocap: Path = MOCAP, reference: str = "cmu/mb/02_01.bvh", **kwargs: Any
) -> LabelledSet:
    """build(), every clip (and variant) first given the chain proportions of `reference`,
    so which rig a take was captured on cannot tell its style."""
    clips = load_clips(mocap)
    ref = next(c for c in clips if c.name == reference)
    target = chain_lengths(ref)
    return build(mocap, clips=[proportioned(c, target) for c in clips], **kwargs)
