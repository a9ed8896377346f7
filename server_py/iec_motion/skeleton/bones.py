"""Bones as the animation has them, the effective root, and the sampled frames every
statistic is taken over."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import positions_from_channels
from ..motion import Motion
from .memo import recall, remember

#: Statistics over at most this many evenly spaced frames (medians do not need more).
MAX_SAMPLE_FRAMES = 480
#: A local translation that varies by less than this (relative to its size, plus an
#: absolute floor in file units) over the frames is constant: a bone.
CONSTANT_RELATIVE = 1e-6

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


def _still(motion: Motion) -> np.ndarray:
    """(J,) whether each joint's own channels never change over the frames (a joint
    without channels is still)."""
    _median, fixed = _translation_columns(motion)
    return np.array(
        [bool(fixed[j]) and _rotation_constant(motion, j) for j in range(motion.num_joints)]
    )


def effective_root(motion: Motion) -> int:
    """The joint that carries the character: the root, or below it, past joints that
    never move (a static "Reference" or "joint_Root" node above the hips, at the origin
    or anywhere). From a still joint the walk goes on into its only child, or, when it
    has several, into the only one whose subtree moves (the others are static props).
    A one-frame motion shows no movement, so there only single children are followed."""
    roots = np.flatnonzero(motion.parents < 0)
    if len(roots) == 0:
        return 0
    still = _still(motion)
    moves = ~still
    for j in range(motion.num_joints - 1, -1, -1):  # parents come before children
        p = int(motion.parents[j])
        if p >= 0 and moves[j]:
            moves[p] = True
    j = int(roots[0])
    while still[j]:
        kids = [c for c in motion.children(j) if not motion.is_end_site[c]]
        live = [c for c in kids if moves[c]]
        if len(kids) == 1:
            j = kids[0]
        elif len(live) == 1 and motion.num_frames >= 2:
            j = live[0]
        else:
            break
    if not [c for c in motion.children(j) if not motion.is_end_site[c]]:
        return int(roots[0])  # a chain that never branches or moves: no body below a root
    return j


def bones(motion: Motion) -> Bones:
    """The bone vectors the animation uses (see Bones); cached per motion."""
    cached = recall(motion, "bones")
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
    remember(motion, "bones", out)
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


def character_joints(motion: Motion) -> list[int]:
    """The joints of the effective root's subtree, in file order."""
    root = bones(motion).root
    keep = np.zeros(motion.num_joints, dtype=bool)
    keep[root] = True
    for j in range(root + 1, motion.num_joints):
        p = int(motion.parents[j])
        keep[j] = p >= 0 and bool(keep[p])
    return [int(j) for j in np.flatnonzero(keep)]


def body_positions(motion: Motion) -> np.ndarray:
    """(S, Jc, 3) world positions of the character's joints (character_joints) over the
    sampled frames, file units: what every size, extent and height is measured on, so a
    static reference joint above the hips (at the origin while the actor walks 40 m
    away) never counts."""
    return sample_positions(motion)[:, character_joints(motion)]


def diameters(positions: np.ndarray) -> np.ndarray:
    """(S,) per frame, the largest distance between two of the given joints (S, J, 3):
    the body's size in that frame, whichever way it faces and wherever it stands."""
    p = np.asarray(positions, dtype=np.float64)
    if p.shape[0] == 0 or p.shape[1] == 0:
        return np.zeros(p.shape[0])
    out = np.empty(p.shape[0])
    step = max(1, 2_000_000 // max(p.shape[1] ** 2, 1))  # bounded memory per block
    for a in range(0, p.shape[0], step):
        block = p[a : a + step] - p[a : a + step].mean(axis=1, keepdims=True)
        sq = np.sum(block**2, axis=-1)
        d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.einsum("sik,sjk->sij", block, block)
        out[a : a + step] = np.sqrt(np.maximum(d2.max(axis=(1, 2)), 0.0))
    return out


def reference_joints(motion: Motion) -> list[int]:
    """The still joints above the effective root (root first): they place the character
    in the world and are no part of its body."""
    j = int(motion.parents[bones(motion).root]) if motion.num_joints else -1
    out = []
    while j >= 0:
        out.append(j)
        j = int(motion.parents[j])
    return out[::-1]
