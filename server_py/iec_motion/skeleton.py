"""Skeleton facts read from the animation: bones, end nodes, up axis, forward, standing
height, units, and which skeletons are one skeleton.

A BVH file's rest pose (every channel at zero) says little about the character: an
exporter may choose any frame per joint (the rest pose can lie along +X while the frames
stand it up), a root's OFFSET may hold where the capture started while the root's
position channels replace it, and every OFFSET may be zero while position channels carry
the bones. World joint positions over the frames do not depend on any of that, so every
fact here comes from them, with medians and other order statistics over the frames (a
few odd frames do not move them). A one-frame motion's only evidence is its one frame.

The decisions and their figures are in docs/motion-core.md.
"""

from __future__ import annotations

import json
import re
import threading
import weakref
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from . import rotations as rot
from .kinematics import positions_from_channels
from .motion import Motion

__all__ = [
    "CMU_UNIT_METRES",
    "UNITS",
    "Bones",
    "EndNodeError",
    "EndNodes",
    "Facts",
    "Stated",
    "analyse",
    "body_size",
    "bones",
    "compatible",
    "effective_root",
    "end_nodes",
    "end_nodes_from_positions",
    "facts",
    "facts_meta",
    "groups",
    "guess_unit",
    "lengths_from_positions",
    "retarget",
    "sample_positions",
    "stamp",
    "standing_height",
    "up_from_nodes",
]

#: CMU FAQ: multiply by (1.0/0.45) * 2.54 / 100 to get metres.
CMU_UNIT_METRES = (1.0 / 0.45) * 2.54 / 100.0
#: The units a file may be in, metres per unit, in the order guess_unit tries them.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "cmu": CMU_UNIT_METRES,
    "inch": 0.0254,
}
#: Standing heights (metres, median over the frames of a motion, so knees bent and head
#: tilted: CMU's adult subjects read 1.35-1.5 m in CMU units) that make an adult ...
ADULT_BAND_M = (1.3, 2.1)
#: ... and, in a metric unit only, a child or a performer who mostly crouches.
LOW_BAND_M = (0.6, 1.3)
METRIC_UNITS = ("m", "cm", "mm")
#: Height assumed when no unit gives a plausible person.
NOMINAL_HEIGHT_M = 1.7
#: Statistics over at most this many evenly spaced frames (medians do not need more).
MAX_SAMPLE_FRAMES = 480
#: A local translation that varies by less than this (relative to its size, plus an
#: absolute floor in file units) over the frames is constant: a bone.
CONSTANT_RELATIVE = 1e-6
#: Two skeletons are one when every bone length after scaling differs by at most this
#: fraction of the standing height (other CMU subjects: up to 3 %) ...
BONE_TOLERANCE_OF_HEIGHT = 0.05
#: ... and at least this fraction of the joint names agree (one CMU conversion renamed
#: its finger joints between releases).
NAME_AGREEMENT = 0.75
#: A child subtree that reaches less than this fraction of the body size from its parent
#: joint is a detail (fingers, toes, eyes, a hand's end bone), not one of the five chains.
MINOR_REACH = 0.11

_AXES = "XYZ"


class EndNodeError(ValueError):
    """The skeleton does not have the five chains of a humanoid."""


# ------------------------------------------------------------------------ sampling


def sample_indices(num_frames: int) -> np.ndarray:
    """Evenly spaced frame indices (all frames for short motions)."""
    if num_frames <= MAX_SAMPLE_FRAMES:
        return np.arange(num_frames)
    return np.unique(np.linspace(0, num_frames - 1, MAX_SAMPLE_FRAMES).round().astype(np.int64))


def sample_positions(motion: Motion) -> np.ndarray:
    """(S, J, 3) world positions of evenly spaced frames, file units."""
    idx = sample_indices(motion.num_frames)
    return positions_from_channels(
        motion.parents, motion.offsets, motion.channels, motion.values[idx]
    )


# --------------------------------------------------------------------------- bones


@dataclass(frozen=True)
class Bones:
    """Each joint's bone: its translation from its parent in the parent's frame, as the
    animation has it. Zero for the effective root and the constant roots above it (their
    translation places the character in the world; it is not a bone)."""

    vectors: np.ndarray  # (J, 3) file units
    fixed: np.ndarray  # (J,) bool: the local translation never changes
    root: int  # the effective root (see effective_root)

    @property
    def lengths(self) -> np.ndarray:
        return np.linalg.norm(self.vectors, axis=1)


def _translation_columns(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """(J, 3) median local translation and (J,) whether it is constant over the frames."""
    median = np.array(motion.offsets, dtype=np.float64)
    fixed = np.ones(motion.num_joints, dtype=bool)
    for j in range(motion.num_joints):
        cols = motion.position_columns(j)
        if not cols or motion.num_frames == 0:
            continue
        idx = [c for c, _ in cols]
        block = motion.values[:, idx]
        hi, lo = block.max(axis=0), block.min(axis=0)
        size = np.abs(block).max(axis=0)
        if np.any(hi - lo > CONSTANT_RELATIVE * (size + 1.0)):
            fixed[j] = False
        for k, (_c, axis) in enumerate(cols):
            median[j, axis] = float(np.median(block[:, k]))
    return median, fixed


def _rotation_constant(motion: Motion, joint: int) -> bool:
    cols = motion.rotation_columns(joint)
    if not cols or motion.num_frames == 0:
        return True
    block = motion.values[:, cols]
    return bool(np.all(block.max(axis=0) - block.min(axis=0) <= 1e-9 * (np.abs(block).max() + 1)))


def effective_root(motion: Motion) -> int:
    """The joint that carries the character: the root, or below it, past roots that never
    move and have a single child (a "Reference" node above the hips)."""
    roots = np.flatnonzero(motion.parents < 0)
    if len(roots) == 0:
        return 0
    j = int(roots[0])
    _median, fixed = _translation_columns(motion)
    while True:
        kids = [c for c in motion.children(j) if not motion.is_end_site[c]]
        if len(kids) != 1 or not fixed[j] or not _rotation_constant(motion, j):
            return j
        j = kids[0]


def bones(motion: Motion) -> Bones:
    """The bone vectors the animation uses (see Bones); cached per motion."""
    cached = _cache_get(motion, "bones")
    if cached is not None:
        return cached
    vectors, fixed = _translation_columns(motion)
    root = effective_root(motion)
    j = root
    while j >= 0:  # the effective root and the constant roots above it
        vectors[j] = 0.0
        fixed[j] = False
        j = int(motion.parents[j])
    out = Bones(vectors=vectors, fixed=fixed, root=root)
    _cache_put(motion, "bones", out)
    return out


def lengths_from_positions(parents: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(J,) median distance of each joint from its parent over the frames (0 for roots):
    bone lengths as a client that only sees world positions measures them."""
    parents = np.asarray(parents, dtype=np.int64)
    out = np.zeros(len(parents))
    has = parents >= 0
    if positions.shape[0] and has.any():
        d = np.linalg.norm(positions[:, has] - positions[:, parents[has]], axis=-1)
        out[has] = np.median(d, axis=0)
    return out


# ----------------------------------------------------------------------- end nodes


@dataclass(frozen=True)
class EndNodes:
    """Joint indices of the five end nodes and the joints the body frame is built from."""

    pelvis: int
    chest: int
    head: int
    left_hand: int
    right_hand: int
    left_foot: int
    right_foot: int
    left_hip: int  # the first joint of the leg that is away from the pelvis
    right_hip: int

    @property
    def nodes(self) -> tuple[int, int, int, int, int]:
        """The five end nodes: head, left hand, right hand, left foot, right foot."""
        return (self.head, self.left_hand, self.right_hand, self.left_foot, self.right_foot)

    def names(self, joint_names: list[str] | Motion) -> dict[str, str]:
        names = joint_names.joint_names if isinstance(joint_names, Motion) else joint_names
        keys = (
            "pelvis", "chest", "head", "left_hand", "right_hand",
            "left_foot", "right_foot", "left_hip", "right_hip",
        )  # fmt: skip
        return {k: names[getattr(self, k)] for k in keys}


_LEFT_WORD = re.compile(r"left", re.IGNORECASE)
_RIGHT_WORD = re.compile(r"right", re.IGNORECASE)
# "lThigh", "LHipJoint", "mixamorig:LThumb", "hand_L", "hand.l": a lone l/L, cased
# so that "lowerback" and "LowerBack" do not count.
_LEFT_LETTER = re.compile(r"(?:^|[:_.\- ])[lL](?=[A-Z_.\-\d ])|[_.\- ][lL]$")
_RIGHT_LETTER = re.compile(r"(?:^|[:_.\- ])[rR](?=[A-Z_.\-\d ])|[_.\- ][rR]$")
_FOOT = re.compile(r"foot|ankle", re.IGNORECASE)
_TOE = re.compile(r"toe", re.IGNORECASE)
_HAND = re.compile(r"hand|wrist", re.IGNORECASE)
_FINGER = re.compile(r"finger|thumb|index|middle|ring|pinky|end", re.IGNORECASE)
_HEAD = re.compile(r"head", re.IGNORECASE)


def name_side(name: str) -> int:
    """+1 if a joint name says left, -1 right, 0 neither (or both)."""
    left = bool(_LEFT_WORD.search(name) or _LEFT_LETTER.search(name))
    right = bool(_RIGHT_WORD.search(name) or _RIGHT_LETTER.search(name))
    return int(left) - int(right)


@dataclass(frozen=True)
class _Tree:
    """A skeleton's topology with its animated geometry (sampled frames)."""

    names: list[str]
    parents: np.ndarray
    is_end_site: np.ndarray
    positions: np.ndarray  # (S, J, 3)
    lengths: np.ndarray  # (J,) bone lengths
    children: list[list[int]]
    subtree: list[list[int]]  # each joint and all below it
    size: float  # median over frames of the largest extent: the body's size

    @classmethod
    def of(
        cls,
        names: list[str],
        parents: np.ndarray,
        is_end_site: np.ndarray,
        positions: np.ndarray,
        lengths: np.ndarray,
    ) -> _Tree:
        parents = np.asarray(parents, dtype=np.int64)
        n = len(parents)
        children: list[list[int]] = [[] for _ in range(n)]
        for j, p in enumerate(parents):
            if p >= 0:
                children[int(p)].append(j)
        subtree: list[list[int]] = [[j] for j in range(n)]
        for j in range(n - 1, -1, -1):  # parents come before children
            for c in children[j]:
                subtree[j].extend(subtree[c])
        extent = np.ptp(positions, axis=1).max(axis=1) if len(positions) else np.zeros(1)
        return cls(
            list(names),
            parents,
            np.asarray(is_end_site, dtype=bool),
            np.asarray(positions, dtype=np.float64),
            np.asarray(lengths, dtype=np.float64),
            children,
            subtree,
            float(np.median(extent)),
        )

    def path(self, j: int) -> list[int]:
        """Root first, ending at j."""
        out = [j]
        while self.parents[out[-1]] >= 0:
            out.append(int(self.parents[out[-1]]))
        return out[::-1]

    def chain(self, leaf: int, start: int) -> list[int]:
        """The joints below `start` down to `leaf`."""
        p = self.path(leaf)
        return p[p.index(start) + 1 :]

    def chain_length(self, leaf: int, start: int) -> float:
        return float(self.lengths[self.chain(leaf, start)].sum())

    def distance(self, a: int, b: int) -> float:
        """Median distance of two joints over the frames."""
        return float(np.median(np.linalg.norm(self.positions[:, a] - self.positions[:, b], axis=1)))


def _reach(tree: _Tree) -> np.ndarray:
    """(J,) median over frames of how far each joint's subtree reaches from its parent."""
    reach = np.zeros(len(tree.parents))
    for j, p in enumerate(tree.parents):
        if p >= 0:
            d = np.linalg.norm(
                tree.positions[:, tree.subtree[j]] - tree.positions[:, p, None], axis=-1
            )
            reach[j] = float(np.median(d.max(axis=1)))
    return reach


def _limb_leaves(tree: _Tree, root: int) -> list[int]:
    """The tips of the chains that remain when minor subtrees are pruned."""
    reach = _reach(tree)
    kept = [
        [c for c in tree.children[j] if reach[c] >= MINOR_REACH * tree.size]
        for j in range(len(tree.parents))
    ]
    leaves: list[int] = []
    stack = [root]
    while stack:
        j = stack.pop()
        if kept[j]:
            stack.extend(reversed(kept[j]))
        else:
            leaves.append(j)
    return leaves


def _lca(tree: _Tree, group: list[int]) -> int:
    common = tree.path(group[0])
    for leaf in group[1:]:
        other = tree.path(leaf)
        k = 0
        while k < min(len(common), len(other)) and common[k] == other[k]:
            k += 1
        common = common[:k]
    return common[-1]


def _split_body(
    tree: _Tree, leaves: list[int], pelvis: int, what: str
) -> tuple[list[int], list[int], int]:
    """(upper three tips, two leg tips, chest) of the five chains leaving the pelvis."""
    branches: dict[int, list[int]] = {}
    for leaf in leaves:
        path = tree.path(leaf)
        branches.setdefault(path[path.index(pelvis) + 1], []).append(leaf)
    upper = next((g for g in branches.values() if len(g) == 3), None)
    if upper is not None:
        return upper, [leaf for leaf in leaves if leaf not in upper], _lca(tree, upper)
    if len(branches) != 5:
        raise EndNodeError(
            f"{what}: cannot tell the upper body from the legs "
            f"(chains split {sorted(len(g) for g in branches.values())} at the pelvis)"
        )
    # All five chains leave one joint: the legs are the two tips farthest from the
    # tip that is nearest to the pelvis by chain (the head), measured over the frames.
    head = min(leaves, key=lambda leaf: tree.chain_length(leaf, pelvis))
    others = sorted(
        (leaf for leaf in leaves if leaf != head), key=lambda leaf: tree.distance(leaf, head)
    )
    return [head, *others[:2]], others[2:], pelvis


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-12, v / np.maximum(n, 1e-12), 0.0)


def _ankle(tree: _Tree, leaf: int, pelvis: int, up: np.ndarray) -> int:
    """A leg's ankle: a joint named foot/ankle (not toe), else the end of the last leg
    bone that runs along the body's up direction in most frames (the toe bone turns
    forward)."""
    joints = tree.chain(leaf, pelvis)
    named = [j for j in joints if _FOOT.search(tree.names[j]) and not _TOE.search(tree.names[j])]
    if named:
        return named[-1]
    best = joints[-1]
    for j in joints:
        if tree.lengths[j] <= 0.02 * tree.size:
            continue
        bone = _unit(tree.positions[:, j] - tree.positions[:, int(tree.parents[j])])
        if float(np.median(np.abs(np.sum(bone * up, axis=-1)))) >= 0.7:
            best = j
    return best


def _knees_forward(tree: _Tree, legs: list[int], pelvis: int, ankles: dict[int, int]) -> np.ndarray:
    """(S, 3) forward from the knees, for feet without toes: a knee bends forward, so it
    lies in front of the line from its hip to its ankle."""
    p = tree.positions
    out = np.zeros((len(p), 3))
    for leaf in legs:
        a = ankles[leaf]
        chain = tree.chain(a, pelvis)
        if len(chain) < 3:
            continue
        hip = chain[0]
        line = _unit(p[:, a] - p[:, hip])
        best, offset = None, 0.0
        for j in chain[1:-1]:
            v = p[:, j] - p[:, hip]
            v = v - np.sum(v * line, axis=-1, keepdims=True) * line
            size = float(np.median(np.linalg.norm(v, axis=-1)))
            if best is None or size > offset:
                best, offset = v, size
        if best is not None:
            out += best
    return out


def _hand(tree: _Tree, leaf: int, chest: int) -> int:
    joints = tree.chain(leaf, chest)
    named = [j for j in joints if _HAND.search(tree.names[j]) and not _FINGER.search(tree.names[j])]
    return named[-1] if named else leaf


def _head(tree: _Tree, leaf: int, chest: int) -> int:
    # The head bone can be shorter than the minor-subtree threshold (the retargeted CMU
    # rig ends in a 7 % head with a zero End Site), so the hint also looks below the tip.
    joints = tree.chain(leaf, chest) + sorted(tree.subtree[leaf])[1:]
    named = [j for j in joints if _HEAD.search(tree.names[j]) and not tree.is_end_site[j]]
    return named[0] if named else leaf


def _hip(tree: _Tree, leaf: int, pelvis: int) -> int:
    for j in tree.chain(leaf, pelvis):
        if tree.distance(j, pelvis) > 0.02 * tree.size:
            return j
    return tree.chain(leaf, pelvis)[0]


def _left_right(
    tree: _Tree, pair: list[int], start: int, left_dir: np.ndarray, what: str
) -> tuple[int, int]:
    """(left, right) of two chains leaving `start`: the names when they agree, else the
    side of the body each lies on in most frames."""
    a, b = pair
    va = int(np.sign(sum(name_side(tree.names[j]) for j in tree.chain(a, start))))
    vb = int(np.sign(sum(name_side(tree.names[j]) for j in tree.chain(b, start))))
    if va != vb and va != 0 and vb != 0:
        return (a, b) if va > vb else (b, a)
    side = np.sum((tree.positions[:, a] - tree.positions[:, b]) * left_dir, axis=-1)
    valid = np.linalg.norm(left_dir, axis=-1) > 1e-9
    if not valid.any() or not np.any(side[valid] != 0):
        raise EndNodeError(
            f"{what}: joint names do not say left from right and the feet never point "
            "forward to tell them apart"
        )
    return (a, b) if float(np.median(side[valid])) > 0 else (b, a)


def end_nodes_from_positions(
    names: list[str],
    parents: np.ndarray,
    is_end_site: np.ndarray,
    positions: np.ndarray,
    lengths: np.ndarray | None = None,
    *,
    root: int | None = None,
    what: str = "the skeleton",
) -> EndNodes:
    """The five end nodes of a humanoid from its topology and its animated positions.

    The skeleton is pruned of minor subtrees (anything reaching less than 11 % of the body
    size from its parent, over the frames); what is left has five leaves. Their lowest
    common ancestor is the pelvis; at the pelvis they split into the upper body (three:
    their common ancestor is the chest) and two legs. Of the upper three, the head is the
    tip with the shortest chain from the chest. Names decide left from right when they
    agree (Left*/l*/*_L...), else geometry does: left is up x forward, with up from the
    pelvis to the head and forward from heel to toe, frame by frame. Hands are the chain
    tips (a joint named hand/wrist wins); a foot is the ankle (see _ankle).
    positions: (S, J, 3) over some frames; lengths: bone lengths (median distances from
    the positions if None).
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = len(parents)
    if n < 6:
        raise EndNodeError(f"{what} has {n} joints; a humanoid needs at least six")
    positions = np.asarray(positions, dtype=np.float64)
    if lengths is None:
        lengths = lengths_from_positions(parents, positions)
    tree = _Tree.of(names, parents, is_end_site, positions, lengths)
    if not tree.size > 0:
        raise EndNodeError(f"{what} has no extent: every joint sits in one place")
    roots = np.flatnonzero(parents < 0)
    if len(roots) != 1:
        raise EndNodeError(f"{what} has {len(roots)} root joints; use one skeleton")
    leaves = _limb_leaves(tree, int(roots[0]) if root is None else int(root))
    if len(leaves) != 5:
        found = [tree.names[j] for j in leaves]
        raise EndNodeError(
            f"{what}: expected five limb chains (head, two arms, two legs), "
            f"found {len(leaves)} ending at {found}"
        )
    pelvis = _lca(tree, leaves)
    upper, legs, chest = _split_body(tree, leaves, pelvis, what)
    head_tip = min(upper, key=lambda leaf: tree.chain_length(leaf, chest))
    arms = [leaf for leaf in upper if leaf != head_tip]
    p = tree.positions
    up = _unit(p[:, head_tip] - p[:, pelvis])  # (S, 3) per frame
    ankles = {leaf: _ankle(tree, leaf, pelvis, up) for leaf in legs}
    forward = np.zeros_like(up)
    for a in ankles.values():
        # heel to toe: the ankle to the farthest joint below it
        below = tree.subtree[a]
        d = np.linalg.norm(p[:, below] - p[:, a, None], axis=-1)
        tip = below[int(np.argmax(np.median(d, axis=0)))]
        forward += p[:, tip] - p[:, a]
    if float(np.median(np.linalg.norm(forward, axis=-1))) < 1e-3 * tree.size:
        forward = _knees_forward(tree, legs, pelvis, ankles)
    forward -= np.sum(forward * up, axis=-1, keepdims=True) * up
    left_dir = np.cross(up, forward)
    left_leg, right_leg = _left_right(tree, legs, pelvis, left_dir, what)
    left_arm, right_arm = _left_right(tree, arms, chest, left_dir, what)
    return EndNodes(
        pelvis=pelvis,
        chest=chest,
        head=_head(tree, head_tip, chest),
        left_hand=_hand(tree, left_arm, chest),
        right_hand=_hand(tree, right_arm, chest),
        left_foot=ankles[left_leg],
        right_foot=ankles[right_leg],
        left_hip=_hip(tree, left_leg, pelvis),
        right_hip=_hip(tree, right_leg, pelvis),
    )


def end_nodes(motion: Motion) -> EndNodes:
    """The end nodes of a motion's animated skeleton (raises EndNodeError); cached."""
    cached = _cache_get(motion, "nodes")
    if isinstance(cached, EndNodeError):
        raise cached
    if cached is not None:
        return cached
    b = bones(motion)
    try:
        if motion.num_frames == 0:
            raise EndNodeError(f"{motion.name!r} has no frames")
        found: EndNodes | EndNodeError = end_nodes_from_positions(
            motion.joint_names,
            motion.parents,
            motion.is_end_site,
            sample_positions(motion),
            b.lengths,
            root=b.root,
            what=repr(motion.name),
        )
    except EndNodeError as exc:
        found = exc
    _cache_put(motion, "nodes", found)
    if isinstance(found, EndNodeError):
        raise found
    return found


#: body_size takes this percentile over frames: the frames where legs and spine are
#: nearly straight, so that the size hardly depends on how much a clip crouches.
BODY_SIZE_PERCENTILE = 90.0


def body_size(positions: np.ndarray, nodes: EndNodes) -> float:
    """The length Laban features are measured in: the hip midpoint to the head node plus
    the mean hip-to-ankle distance, each the 90th percentile over the frames (so legs
    and back nearly straight). Built from the five anatomical nodes rather than the
    skeleton's extent or its bone chains, so it does not depend on how a rig divides the
    spine or what it adds above the head or below the ankles; from world positions, so
    neither OFFSET lines nor frame conventions change it (about 0.85 of the standing
    height)."""
    p = np.asarray(positions, dtype=np.float64)
    hips = 0.5 * (p[:, nodes.left_hip] + p[:, nodes.right_hip])
    trunk = np.linalg.norm(p[:, nodes.head] - hips, axis=-1)
    legs = 0.5 * (
        np.linalg.norm(p[:, nodes.left_hip] - p[:, nodes.left_foot], axis=-1)
        + np.linalg.norm(p[:, nodes.right_hip] - p[:, nodes.right_foot], axis=-1)
    )
    q = BODY_SIZE_PERCENTILE
    size = float(np.percentile(trunk, q) + np.percentile(legs, q)) if len(p) else 0.0
    if not size > 0:
        raise EndNodeError("the skeleton has no size: head, hips and feet coincide")
    return size


def motion_body_size(motion: Motion, nodes: EndNodes) -> float:
    """body_size of a motion's sampled frames; cached per motion."""
    key = f"size{nodes.nodes}{nodes.left_hip}{nodes.right_hip}"
    cached = _cache_get(motion, key)
    if cached is None:
        cached = body_size(sample_positions(motion), nodes)
        _cache_put(motion, key, cached)
    return float(cached)


# --------------------------------------------------------------- up, forward, height


def _axis_name(index: int, sign: float) -> str:
    return ("+" if sign >= 0 else "-") + _AXES[index]


def parse_axis(text: str) -> tuple[int, int]:
    """(axis index, sign) of "+Y", "-z", "y", ..."""
    t = str(text).strip().upper()
    sign = -1 if t.startswith("-") else 1
    t = t.lstrip("+-")
    if t not in ("X", "Y", "Z"):
        raise ValueError(f"an up axis is one of +X -X +Y -Y +Z -Z, got {text!r}")
    return _AXES.index(t), sign


def up_from_nodes(positions: np.ndarray, nodes: EndNodes) -> tuple[str, float]:
    """The signed world axis the body stands along (the largest component of the median
    feet-to-head vector over the frames) and the fraction of frames whose head is above
    the feet along it."""
    feet = 0.5 * (positions[:, nodes.left_foot] + positions[:, nodes.right_foot])
    v = positions[:, nodes.head] - feet
    med = np.median(v, axis=0)
    k = int(np.argmax(np.abs(med)))
    sign = 1.0 if med[k] >= 0 else -1.0
    return _axis_name(k, sign), float(np.mean(sign * v[:, k] > 0))


def standing_height(positions: np.ndarray, up: str) -> float:
    """Median over frames of the skeleton's extent along `up` (every joint and End Site:
    from the feet to the head top while standing), file units."""
    if not len(positions):
        return 0.0
    k, sign = parse_axis(up)
    return float(np.median(np.ptp(sign * positions[..., k], axis=1)))


def forward_axis(positions: np.ndarray, nodes: EndNodes, up: str) -> str:
    """The signed horizontal world axis the body mostly faces (left hip to right hip,
    turned a quarter about up), from the median facing over the frames."""
    k, sign = parse_axis(up)
    u = np.zeros(3)
    u[k] = sign
    left = positions[:, nodes.left_hip] - positions[:, nodes.right_hip]
    left[:, k] = 0.0
    facing = np.median(_unit(np.cross(left, u)), axis=0)
    facing[k] = 0.0
    i = int(np.argmax(np.abs(facing)))
    return _axis_name(i, facing[i])


# --------------------------------------------------------------------------- units


def guess_unit(height: float) -> tuple[str, float, str]:
    """(unit, metres per unit, reason) for a standing height in file units.

    1. The unit that puts the height in the adult band (ADULT_BAND_M; the units are at
       least 2.2x apart and the band is narrower, so at most one can);
    2. else a metric unit (m, cm, mm) that puts it in the low band (LOW_BAND_M: a child,
       or a performer who mostly crouches, sits or lies): a 95 cm child in cm stays a
       child, while 45 units that would be a 1.14 m child only in inches are not read
       as inches;
    3. else no unit fits: scaled to a nominal 1.7 m person.
    """
    if not (np.isfinite(height) and height > 0):
        return "m", 1.0, "the skeleton has no height; assumed metres"
    lo, hi = ADULT_BAND_M
    for unit, f in UNITS.items():
        if lo <= height * f <= hi:
            return (
                unit,
                f,
                f"standing height {height:.4g} file units is {height * f:.2f} m in {unit}: "
                "an adult",
            )
    lo, hi = LOW_BAND_M
    for unit in METRIC_UNITS:
        f = UNITS[unit]
        if lo <= height * f < hi:
            return (
                unit,
                f,
                f"standing height {height:.4g} file units is {height * f:.2f} m in {unit}: "
                "no unit makes an adult, so a child (or a crouching performer) in a metric unit",
            )
    return (
        "unknown",
        NOMINAL_HEIGHT_M / height,
        f"standing height {height:.4g} file units is no plausible person in m, cm, mm, "
        f"CMU units or inches; scaled to a nominal {NOMINAL_HEIGHT_M} m",
    )


# --------------------------------------------------------------------------- facts


@dataclass(frozen=True)
class Stated:
    """What a library folder's TOML file says (None: not stated)."""

    unit: str | None = None
    metres_per_unit: float | None = None
    up_axis: str | None = None
    source: str = ""


@dataclass(frozen=True)
class Facts:
    """A motion's skeleton facts, as read from its animation (or as the library states)."""

    up_axis: str  # "+Y", "+Z", ...: the file's up axis
    forward_axis: str  # the axis the body mostly faces ("" if unknown)
    height: float  # standing height, file units
    unit: str  # "m", "cm", "mm", "inch", "cmu", or "unknown"
    metres_per_unit: float
    units_stated: bool
    reason: str  # why this unit and up axis, in plain words
    upright_fraction: float  # frames whose head is above the feet along up_axis
    node_error: str  # why the skeleton has no end nodes ("" if it has them)

    @property
    def standing_height_m(self) -> float:
        return self.height * self.metres_per_unit

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Facts:
        return cls(**json.loads(text))


def analyse(motion: Motion, stated: Stated | None = None) -> Facts:
    """Up axis, forward, standing height and units of a motion, from its animation; a
    stated unit or up axis wins over the guess (the reason says which is which)."""
    stated = stated or Stated()
    positions = sample_positions(motion)
    nodes: EndNodes | None
    try:
        nodes = end_nodes(motion)
        node_error = ""
    except EndNodeError as exc:
        nodes, node_error = None, str(exc)
    why_up: str
    upright = 1.0
    if nodes is not None:
        guessed_up, upright = up_from_nodes(positions, nodes)
        why_up = f"head above feet along {guessed_up} in {upright:.0%} of frames"
    else:
        extent = np.median(np.ptp(positions, axis=1), axis=0) if len(positions) else np.ones(3)
        guessed_up = "+Z" if extent[2] > extent[1] else "+Y"
        why_up = f"not a humanoid ({node_error}); up is the longer of the Y and Z extents"
    if stated.up_axis:
        k, sign = parse_axis(stated.up_axis)
        up = _axis_name(k, sign)
        why_up = (
            f"up {up} as {stated.source or 'the library'} states (the motion says {guessed_up})"
        )
        if nodes is not None:
            feet = 0.5 * (positions[:, nodes.left_foot] + positions[:, nodes.right_foot])
            upright = float(np.mean(sign * (positions[:, nodes.head, k] - feet[:, k]) > 0))
    else:
        up = guessed_up
        why_up = f"up {up}: {why_up}"
    height = standing_height(positions, up)
    forward = forward_axis(positions, nodes, up) if nodes is not None else ""
    unit, mpu, why_unit = guess_unit(height)
    if stated.unit or stated.metres_per_unit:
        if stated.metres_per_unit:
            mpu = float(stated.metres_per_unit)
            unit = stated.unit or next(
                (u for u, f in UNITS.items() if abs(f - mpu) < 1e-9 * f), "custom"
            )
        else:
            assert stated.unit is not None
            unit, mpu = stated.unit, UNITS[stated.unit]
        why_unit = (
            f"{unit} as {stated.source or 'the library'} states "
            f"(standing height {height * mpu:.2f} m; the guess was: {why_unit})"
        )
    else:
        why_unit = f"guessed: {why_unit}"
    return Facts(
        up_axis=up,
        forward_axis=forward,
        height=height,
        unit=unit,
        metres_per_unit=mpu,
        units_stated=bool(stated.unit or stated.metres_per_unit or stated.up_axis),
        reason=f"{why_unit}; {why_up}",
        upright_fraction=upright,
        node_error=node_error,
    )


# Facts travel with the motion data in Motion.meta, so that what the engines derive
# from a library motion (cut, blended, edited, put onto a reference) keeps the unit and
# height its source was read with instead of being guessed again.
_STAMP = "iec.facts"


def stamp(motion: Motion, facts: Facts) -> Motion:
    """The motion (itself, meta updated) carrying these facts."""
    motion.meta = {**motion.meta, _STAMP: facts.to_json()}
    return motion


def facts_meta(motion: Motion) -> dict[str, str]:
    """Only the facts part of a motion's meta (for motions made from it)."""
    return {_STAMP: motion.meta[_STAMP]} if motion.meta and _STAMP in motion.meta else {}


def stamped(motion: Motion) -> Facts | None:
    text = motion.meta.get(_STAMP) if motion.meta else None
    if not text:
        return None
    try:
        return Facts.from_json(text)
    except (TypeError, ValueError):
        return None


def facts(motion: Motion) -> Facts:
    """The motion's stamped facts, else analyse it (cached per motion)."""
    found = stamped(motion)
    if found is not None:
        return found
    cached = _cache_get(motion, "facts")
    if cached is None:
        cached = analyse(motion)
        _cache_put(motion, "facts", cached)
    return cached


def restamp(motion: Motion, before: Facts, **changes: Any) -> Motion:
    """The motion (a new one made from a motion with facts `before`) stamped with those
    facts, changed (e.g. after scaling or turning it)."""
    return stamp(motion, Facts(**{**asdict(before), **changes}))


# ------------------------------------------------------------------------ caching

_CACHE: weakref.WeakKeyDictionary[Motion, dict[str, Any]] = weakref.WeakKeyDictionary()
_CACHE_LOCK = threading.Lock()


def _signature(motion: Motion) -> tuple[Any, ...]:
    # Motions are mutable (ops rebinds offsets on a copy): the cache holds only while
    # the arrays it was computed from are the same objects with the same shape.
    return (id(motion.values), motion.values.shape, id(motion.offsets), motion.offsets.tobytes())


def _cache_get(motion: Motion, key: str) -> Any:
    with _CACHE_LOCK:
        entry = _CACHE.get(motion)
    if entry is None or entry.get("_sig") != _signature(motion):
        return None
    return entry.get(key)


def _cache_put(motion: Motion, key: str, value: Any) -> None:
    sig = _signature(motion)
    with _CACHE_LOCK:
        entry = _CACHE.get(motion)
        if entry is None or entry.get("_sig") != sig:
            entry = {"_sig": sig}
            _CACHE[motion] = entry
        entry[key] = value


# ------------------------------------------------------------------ compatibility


def _normal_name(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.split(":")[-1].lower())


def _effective(motion: Motion) -> list[int]:
    """The joints of the effective root's subtree, in file order."""
    root = bones(motion).root
    keep = np.zeros(motion.num_joints, dtype=bool)
    keep[root] = True
    for j in range(root + 1, motion.num_joints):
        p = int(motion.parents[j])
        keep[j] = p >= 0 and bool(keep[p])
    return [int(j) for j in np.flatnonzero(keep)]


def _layout(motion: Motion, joints: list[int]) -> tuple[Any, ...]:
    index = {j: k for k, j in enumerate(joints)}
    return tuple(
        (
            index.get(int(motion.parents[j]), -1),
            bool(motion.is_end_site[j]),
            len(motion.rotation_order(j)),
        )
        for j in joints
    )


def compatible(a: Motion, b: Motion) -> str | None:
    """None if b can be put onto a's skeleton, else the reason it cannot, in plain words.

    One skeleton: the same joint tree below the effective roots (a constant reference
    root above the hips does not count), the same rotation channels per joint, mostly the
    same joint names, and bone lengths (from the animation; End Sites aside) within
    BONE_TOLERANCE_OF_HEIGHT of the standing height after scaling to one size. OFFSETs,
    rest-pose directions, frame conventions, units and up axes may all differ.
    """
    ja, jb = _effective(a), _effective(b)
    if len(ja) != len(jb):
        return f"{len(ja)} joints vs {len(jb)}"
    if _layout(a, ja) != _layout(b, jb):
        return "a different joint tree or rotation channels"
    names_a = [_normal_name(a.joint_names[j]) for j in ja]
    names_b = [_normal_name(b.joint_names[j]) for j in jb]
    agree = float(np.mean([x == y for x, y in zip(names_a, names_b, strict=True)]))
    if agree < NAME_AGREEMENT:
        return f"only {agree:.0%} of the joint names agree"
    # End Sites only say where the last bone's tip is; exporters write them zero-length
    # as often as not, so their lengths are no part of the skeleton.
    ja = [j for j in ja if not a.is_end_site[j]]
    jb = [j for j in jb if not b.is_end_site[j]]
    la, lb = bones(a).lengths[ja], bones(b).lengths[jb]
    sa, sb = float(la.sum()), float(lb.sum())
    if not (sa > 0 and sb > 0):
        return "a skeleton without bones"
    diff = np.abs(la / sa - lb / sb)
    height_of_sum = facts(a).height / sa if facts(a).height > 0 else 0.5
    worst = int(np.argmax(diff))
    if diff[worst] > BONE_TOLERANCE_OF_HEIGHT * height_of_sum:
        name = a.joint_names[ja[worst]]
        return (
            f"bone {name!r} is {diff[worst] / height_of_sum:.0%} of the height longer or shorter "
            f"(at most {BONE_TOLERANCE_OF_HEIGHT:.0%} after scaling)"
        )
    return None


def groups(motions: list[Motion]) -> list[list[int]]:
    """Indices of the motions grouped by compatibility with each group's first motion."""
    out: list[list[int]] = []
    for i, m in enumerate(motions):
        for group in out:
            if compatible(motions[group[0]], m) is None:
                group.append(i)
                break
        else:
            out.append([i])
    return out


# ---------------------------------------------------------------------- retargeting


def _align(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The rotation matrix R with R src_i ~ dst_i (unit vectors, weighted): Kabsch where
    the vectors span more than a line, else the shortest arc of the main one."""
    h = (src * weights[:, None]).T @ dst
    u, s, vt = np.linalg.svd(h)
    if len(src) >= 2 and s[1] > 1e-3 * s[0]:
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        return vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    k = int(np.argmax(weights))
    a, b = src[k], dst[k]
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: half a turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis = axis / np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def frame_changes(motion: Motion, reference: Motion) -> tuple[list[int], list[int], np.ndarray]:
    """For compatible skeletons: the effective joints of each (matched in order) and,
    per matched joint, the rotation R_j (3, 3) taking the motion's joint frame onto the
    reference's, found from the child bones' directions."""
    jm, jr = _effective(motion), _effective(reference)
    bm, br = bones(motion).vectors, bones(reference).vectors
    index_m = {j: k for k, j in enumerate(jm)}
    r = np.broadcast_to(np.eye(3), (len(jm), 3, 3)).copy()
    for k, j in enumerate(jm):
        kids = [c for c in motion.children(j) if c in index_m]
        src, dst, w = [], [], []
        for c in kids:
            a, b = bm[c], br[jr[index_m[c]]]
            la, lb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
            if la > 0 and lb > 0:
                src.append(a / la)
                dst.append(b / lb)
                w.append(min(la / max(bones(motion).lengths.max(), 1e-300), 1.0) + 1e-9)
        p = int(motion.parents[j])
        if src:
            r[k] = _align(np.array(src), np.array(dst), np.array(w))
        elif p in index_m:
            r[k] = r[index_m[p]]  # nothing below it: keep its parent's change
    return jm, jr, r


def retarget(motion: Motion, reference: Motion, scale: float) -> np.ndarray:
    """Channel values (F, C) on the reference's skeleton that put the reference's bones
    along the motion's world bone directions frame by frame, the root's world position
    multiplied by `scale`. World positions equal the motion's wherever the bone lengths
    agree, whatever frame convention either file uses."""
    jm, jr, r = frame_changes(motion, reference)
    frames = motion.num_frames
    q_m = motion.local_rotations()
    t_m = motion.local_translations()
    root_m = jm[0]
    world_m, pos_root = _world_transform(motion, q_m, t_m, root_m)
    rq = rot.matrix_to_quat(r)  # (n, 4)
    template = reference.with_values(np.repeat(reference.values[:1], frames, axis=0))
    translations = template.local_translations()
    q_ref0 = reference.local_rotations()[:1]
    rotations = np.repeat(q_ref0, frames, axis=0)  # the reference's constant roots
    above = int(reference.parents[jr[0]])
    if above >= 0:  # the reference's constant roots above its effective root
        base_rot, base_pos = _world_transform(
            reference, q_ref0, reference.local_translations()[:1], above
        )
        inv_base = np.broadcast_to(rot.quat_inv(base_rot[0]), (frames, 4))
        base = base_pos[0]
    else:
        inv_base = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (frames, 4))
        base = np.zeros(3)
    root_world = rot.quat_mul(world_m, rot.quat_inv(np.broadcast_to(rq[0], (frames, 4))))
    rotations[:, jr[0]] = rot.quat_mul(inv_base, root_world)
    translations[:, jr[0]] = rot.quat_rotate(inv_base, pos_root * scale - base)
    index_m = {j: k for k, j in enumerate(jm)}
    bones_r = bones(reference)
    for k, j in enumerate(jm[1:], start=1):
        p = index_m[int(motion.parents[j])]
        local = rot.quat_mul(
            rot.quat_mul(np.broadcast_to(rq[p], (frames, 4)), q_m[:, j]), rot.quat_inv(rq[k])
        )
        rotations[:, jr[k]] = local
        if not bones_r.fixed[jr[k]]:
            translations[:, jr[k]] = (
                rot.quat_rotate(np.broadcast_to(rq[p], (frames, 4)), t_m[:, j]) * scale
            )
    return template.with_pose(rot.make_continuous(rotations, axis=0), translations).values


def _world_transform(
    motion: Motion, q: np.ndarray, t: np.ndarray, joint: int
) -> tuple[np.ndarray, np.ndarray]:
    """(F, 4) world rotation and (F, 3) world position of `joint` from local rotations
    q (F, J, 4) and translations t (F, J, 3), walking only its chain from the root."""
    chain = []
    j = joint
    while j >= 0:
        chain.append(j)
        j = int(motion.parents[j])
    chain.reverse()
    world, pos = q[:, chain[0]], t[:, chain[0]]
    for j in chain[1:]:
        pos = pos + rot.quat_rotate(world, t[:, j])
        world = rot.quat_mul(world, q[:, j])
    return world, pos
