"""Forward kinematics over all frames at once.

Joints are processed level by level (all joints at the same depth together), so the
Python loop runs once per tree depth, not once per joint or frame.
"""

from __future__ import annotations

from typing import Any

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


# ------------------------------------------------------------ straight from channels
#
# A faster path to world positions: Euler channels to rotation matrices to world
# positions with frames on the last axis, so each numpy call works on long contiguous
# rows instead of millions of tiny 3x3 products. The axis rotations are composed entry
# by entry with their constant zeros and ones folded away before any array work; the loop
# runs over joints (never frames); End Sites, which have no children, get a position but
# no world rotation, and zero-length bones just copy their parent's position.


def _mul(a: Any, b: Any) -> Any:
    if isinstance(a, float):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
    if isinstance(b, float):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
    return a * b


def _add(a: Any, b: Any) -> Any:
    if isinstance(a, float) and a == 0.0:
        return b
    if isinstance(b, float) and b == 0.0:
        return a
    return a + b


def _sub(a: Any, b: Any) -> Any:
    if isinstance(b, float) and b == 0.0:
        return a
    if isinstance(a, float) and a == 0.0:
        return -b
    return a - b


def _compose(order: str, cos: np.ndarray, sin: np.ndarray) -> list[Any]:
    """Row-major 3x3 entries of R_order[0] @ R_order[1] @ ...; cos/sin are (k, n, F)."""
    m: list[Any] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    for step, axis in enumerate(order):
        i = "XYZ".index(axis)
        j, k = (i + 1) % 3, (i + 2) % 3
        c, s = cos[step], sin[step]
        for row in range(3):
            a, b = m[row * 3 + j], m[row * 3 + k]
            # Right-multiplying by a rotation about axis i mixes columns j and k.
            m[row * 3 + j] = _add(_mul(a, c), _mul(b, s))
            m[row * 3 + k] = _sub(_mul(b, c), _mul(a, s))
    return m


def positions_from_channels(
    parents: np.ndarray,
    offsets: np.ndarray,
    channels: list[tuple[str, ...]],
    values: np.ndarray,
    *,
    rotation_dtype: type[np.floating[Any]] = np.float64,
) -> np.ndarray:
    """(F, J, 3) world positions from BVH channel values (degrees, file column order).

    Same rules as Motion.positions(): rotations compose in listed order (intrinsic),
    position channels replace the matching OFFSET components.

    rotation_dtype=np.float32 builds the local rotation matrices (sin, cos and their
    products) in single precision, then chains them in double: numpy's float32 sin/cos
    are SIMD and ~13x faster than float64's (which were half of this function's time).
    The error is ~1e-7 of a bone length per level, i.e. the precision of a float32
    position anyway: what the service streams (float32 on the wire) uses it, analysis
    (Motion.positions) does not.
    """
    parents = np.asarray(parents, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    frames, joints = values.shape[0], len(parents)
    vt = np.ascontiguousarray(values.T)  # (C, F): one contiguous row per channel
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    start = 0
    trans_cols: dict[int, list[tuple[int, int]]] = {}  # joint -> [(axis, column)]
    for j, chans in enumerate(channels):
        rot_cols = []
        order = ""
        for n, name in enumerate(chans):
            if name.endswith("rotation"):
                rot_cols.append(start + n)
                order += name[0]
            else:
                trans_cols.setdefault(j, []).append(("XYZ".index(name[0]), start + n))
        start += len(chans)
        if order:
            js, cols = groups.setdefault(order, ([], []))
            js.append(j)
            cols.append(rot_cols)
    # Each joint's local rotation as a contiguous (3, 3, F) block of its group's stack.
    local: list[np.ndarray | None] = [None] * joints
    identity = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, frames))
    for order, (js, cols) in groups.items():
        radians = vt[np.array(cols).T] * (np.pi / 180.0)  # (k, n, F)
        if rotation_dtype is not np.float64:
            radians = radians.astype(rotation_dtype)
        m = _compose(order, np.cos(radians), np.sin(radians))
        stack = np.empty((len(js), 3, 3, frames))
        for e in range(9):
            stack[:, e // 3, e % 3] = m[e]
        for n, j in enumerate(js):
            local[j] = stack[n]
    has_children = np.zeros(joints, dtype=bool)
    has_children[parents[parents >= 0]] = True
    moving = np.zeros(joints, dtype=bool)  # joints whose translation is a channel
    moving[list(trans_cols)] = True
    # Per joint, one (3, F) position block and one (3, 3, F) world rotation block, so
    # the loop over joints (not frames) reads and writes contiguous memory only.
    pos = np.empty((joints, 3, frames))
    world = np.empty((joints, 3, 3, frames)) if groups else None
    for j in range(joints):
        p = int(parents[j])
        if moving[j]:
            t = np.empty((3, frames))
            t[:] = offsets[j][:, None]
            for axis, col in trans_cols[j]:
                t[axis] = vt[col]
        else:
            t = offsets[j][:, None]
        if p < 0:
            pos[j] = t
            if world is not None:
                lj = local[j]
                world[j] = identity if lj is None else lj
            continue
        if p >= j:
            raise ValueError(f"joint {j} has parent {p}: parents must come before children")
        if world is None:
            np.add(pos[p], t, out=pos[j])
            continue
        rp = world[p]
        if moving[j]:
            np.add(pos[p], np.einsum("abf,bf->af", rp, t), out=pos[j])
        elif offsets[j].any():
            np.add(pos[p], np.einsum("abf,b->af", rp, offsets[j]), out=pos[j])
        else:
            pos[j] = pos[p]  # a zero-length bone sits on its parent
        if has_children[j]:
            lj = local[j]
            if lj is None:
                world[j] = rp
            else:
                np.einsum("abf,bcf->acf", rp, lj, out=world[j])
    return np.ascontiguousarray(pos.transpose(2, 0, 1))
