"""Forward kinematics over all frames at once.

Joints are processed level by level (all joints at the same depth together), so the
Python loop runs once per tree depth, not once per joint or frame.
"""

from __future__ import annotations

import numpy as np

from .rotations import quat_mul, quat_rotate


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joint indices grouped by depth in the tree; roots (parent -1) first."""
    parents = np.asarray(parents, dtype=np.int64)
    depth = np.zeros(len(parents), dtype=np.int64)
    for j, p in enumerate(parents):
        if p >= j:
            raise ValueError(f"joint {j} has parent {p}: parents must come before children")
        depth[j] = 0 if p < 0 else depth[p] + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max(initial=-1)) + 1)]


def forward_kinematics(
    parents: np.ndarray, rotations: np.ndarray, translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World positions and rotations from local ones.

    parents: (J,), -1 for a root. rotations: local rotations, either quaternions
    (F, J, 4) or matrices (F, J, 3, 3). translations: (F, J, 3), each joint's offset from
    its parent in the parent's frame (a root's is its world position).
    Returns (positions (F, J, 3), world rotations in the same form as `rotations`).
    """
    parents = np.asarray(parents, dtype=np.int64)
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    as_quat = rotations.shape[-1] == 4
    positions = np.empty_like(translations)
    world = np.empty_like(rotations)
    for level in depth_levels(parents):
        ps = parents[level]
        if ps[0] < 0:
            positions[:, level] = translations[:, level]
            world[:, level] = rotations[:, level]
            continue
        parent_rot = world[:, ps]
        if as_quat:
            positions[:, level] = positions[:, ps] + quat_rotate(parent_rot, translations[:, level])
            world[:, level] = quat_mul(parent_rot, rotations[:, level])
        else:
            offset = np.einsum("fjab,fjb->fja", parent_rot, translations[:, level])
            positions[:, level] = positions[:, ps] + offset
            world[:, level] = parent_rot @ rotations[:, level]
    return positions, world
