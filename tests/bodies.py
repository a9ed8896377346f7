"""Ways a capture of one performance can be written that must not change what is read
from it: moved in the ground plane, turned about the up axis, hung below a static
reference root, its joint frames re-expressed; and long walks made from the walking
clips (their cycles repeated and offset, 10-50 m of travel), as studio archives have
them. Shared by tests/test_body.py and the mixed-library tests.

Every function returns a new Motion with no stamped facts (meta empty), so what the
code under test reads it as is read afresh.
"""

from __future__ import annotations

import numpy as np

from iec_motion import ops, skeleton
from iec_motion import rotations as rot
from iec_motion.motion import Motion

REFERENCE_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def fresh(motion: Motion) -> Motion:
    out = motion.with_values(motion.values)
    out.offsets = motion.offsets.copy()
    out.meta = {}
    return out


def up_vector(motion: Motion) -> np.ndarray:
    k, sign = skeleton.parse_axis(skeleton.analyse(fresh(motion)).up_axis)
    v = np.zeros(3)
    v[k] = sign
    return v


def about(axis: np.ndarray, radians: float) -> np.ndarray:
    """(3, 3) rotation by `radians` about the unit `axis`."""
    x, y, z = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(radians) * k + (1.0 - np.cos(radians)) * (k @ k)


def _root(motion: Motion) -> int:
    return int(np.flatnonzero(motion.parents < 0)[0])


def moved(motion: Motion, vector: np.ndarray) -> Motion:
    """The whole capture translated by `vector`: the root's position channels, or its
    OFFSET components that no channel replaces."""
    out = fresh(motion)
    r = _root(motion)
    cols = dict((axis, col) for col, axis in motion.position_columns(r))
    for axis in range(3):
        if axis in cols:
            out.values[:, cols[axis]] += vector[axis]
        else:
            out.offsets[r, axis] += vector[axis]
    return out


def turned(motion: Motion, radians: float, up: np.ndarray | None = None) -> Motion:
    """The whole capture turned about its up axis through the world origin. A root with
    three rotation channels turns itself; otherwise a static root above it does."""
    up = up_vector(motion) if up is None else up
    turn = about(up, radians)
    r = _root(motion)
    if len(motion.rotation_order(r)) != 3:
        # No rotation channels to turn: a static root above it turns the whole capture.
        out = under_reference(motion, np.zeros(3))
        out.values[:, 3:6] = rot.quat_to_euler(rot.matrix_to_quat(turn), "ZXY")
        return out
    q_turn = rot.matrix_to_quat(turn)
    q = motion.local_rotations()
    q[:, r] = rot.quat_mul(np.broadcast_to(q_turn, q[:, r].shape), q[:, r])
    t = motion.local_translations()
    t[:, r] = t[:, r] @ turn.T
    out = motion.with_pose(q, t)
    out.offsets = motion.offsets.copy()
    out.offsets[r] = turn @ motion.offsets[r]
    out.meta = {}
    return out


def under_reference(
    motion: Motion,
    offset: np.ndarray,
    turn: np.ndarray | None = None,
    *,
    channels: bool = True,
    name: str = "joint_Root",
) -> Motion:
    """The motion below a static reference root at `offset`, turned by `turn` (3x3),
    with the same world positions: the old root's translation and rotation are written
    relative to it (t' = R^T (t - offset), L' = R^T L). Six constant channels, as studio
    exports write it, or none (its OFFSET only)."""
    turn = np.eye(3) if turn is None else np.asarray(turn, dtype=np.float64)
    offset = np.asarray(offset, dtype=np.float64)
    r = _root(motion)
    inner = fresh(motion)
    if not np.allclose(turn, np.eye(3)):
        assert len(motion.rotation_order(r)) == 3, "a turned reference needs a rotating root"
        q = motion.local_rotations()
        q[:, r] = rot.quat_mul(np.broadcast_to(rot.matrix_to_quat(turn.T), q[:, r].shape), q[:, r])
        t = motion.local_translations()
        t[:, r] = (t[:, r] - offset) @ turn
        inner = motion.with_pose(q, t)
        inner.offsets = motion.offsets.copy()
        inner.offsets[r] = turn.T @ (motion.offsets[r] - offset)
    else:
        inner = moved(motion, -offset)
    frames = motion.num_frames
    if channels:
        euler = rot.quat_to_euler(rot.matrix_to_quat(turn), "ZXY")
        head = np.concatenate([offset, euler])
        cols: tuple[str, ...] = REFERENCE_CHANNELS
        values = np.concatenate([np.repeat(head[None], frames, axis=0), inner.values], axis=1)
    else:
        assert np.allclose(turn, np.eye(3)), "a reference root without channels cannot turn"
        cols, values = (), inner.values.copy()
    return Motion(
        name=motion.name,
        joint_names=[name, *motion.joint_names],
        parents=np.concatenate([[-1], np.where(motion.parents < 0, 0, motion.parents + 1)]),
        offsets=np.concatenate([offset[None], inner.offsets]),
        is_end_site=np.concatenate([[False], motion.is_end_site]),
        channels=[cols, *motion.channels],
        frame_time=motion.frame_time,
        values=values,
    )


def reexpressed(motion: Motion, changes: np.ndarray) -> Motion:
    """Each joint's frame turned by changes[j] (3x3), compensated so that world positions
    stay: bone_j' = C_p^-1 bone_j, L_j' = C_p^-1 L_j C_j (joints without three rotation
    channels keep their frame)."""
    c = np.array(changes, dtype=np.float64)
    for j in range(motion.num_joints):
        if len(motion.rotation_order(j)) != 3:
            c[j] = np.eye(3)
    parent_c = np.array([c[p] if p >= 0 else np.eye(3) for p in motion.parents])
    qc, qp = rot.matrix_to_quat(c), rot.matrix_to_quat(parent_c)
    q = motion.local_rotations()
    q2 = rot.quat_mul(rot.quat_mul(rot.quat_inv(qp)[None], q), qc[None])
    t = np.einsum("jba,fjb->fja", parent_c, motion.local_translations())  # C_p^T t
    out = motion.with_pose(q2, t)
    out.offsets = np.einsum("jba,jb->ja", parent_c, motion.offsets)
    out.meta = {}
    return out


def rest_along_x(motion: Motion) -> Motion:
    """The rest pose (every channel zero) lying along +X while the frames stand it up,
    as some studio exporters write it: every joint frame turned a quarter about Z."""
    return reexpressed(
        motion,
        np.broadcast_to(about(np.array([0.0, 0.0, 1.0]), np.pi / 2), (motion.num_joints, 3, 3)),
    )


def z_up(motion: Motion) -> Motion:
    """A Y-up motion written Z-up (a quarter turn about X, as ops.to_y_up undoes)."""
    m = about(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # +Y -> +Z
    q = rot.matrix_to_quat(m)
    rotations = rot.quat_mul(rot.quat_mul(q, motion.local_rotations()), rot.quat_inv(q))
    out = motion.with_pose(rotations, motion.local_translations() @ m.T)
    out.offsets = motion.offsets @ m.T
    out.meta = {}
    return out


def in_cm(motion: Motion) -> Motion:
    """The motion in centimetres (it must have a known unit)."""
    out = ops.scaled(fresh(motion), ops.metres_per_unit(fresh(motion)) / 0.01)
    out.meta = {}
    return out


def _cycle(motion: Motion) -> tuple[int, int]:
    """(a, b): frames a gait cycle apart (b - a at least 0.8 s) whose poses, every joint
    but the root, are nearest: the piece [a, b) repeats with a small seam."""
    q = motion.local_rotations()
    body = [j for j in range(motion.num_joints) if motion.parents[j] >= 0]
    q = rot.make_continuous(q[:, body], axis=0)
    shortest = int(round(0.8 / motion.frame_time))
    best, pair = np.inf, (0, motion.num_frames - 1)
    for a in range(0, max(1, motion.num_frames // 3), max(1, motion.num_frames // 30)):
        d = np.abs(np.sum(q[a + shortest :] * q[a], axis=-1))  # (F', J) |cos half-angle|
        cost = (1.0 - np.minimum(d, 1.0)).sum(axis=1)
        if len(cost) == 0:
            continue
        k = int(np.argmin(cost))
        if cost[k] < best:
            best, pair = float(cost[k]), (a, a + shortest + k)
    return pair


def long_walk(motion: Motion, metres: float) -> Motion:
    """A walk of at least `metres` (about, along the clip's own path): its gait cycle
    repeated, each repeat offset by the cycle's travel over the ground."""
    a, b = _cycle(motion)
    up = up_vector(motion)
    r = _root(motion)
    cols = dict((axis, col) for col, axis in motion.position_columns(r))
    assert len(cols) == 3, "a walk whose root has position channels"
    start = motion.values[a, [cols[0], cols[1], cols[2]]]
    stop = motion.values[b, [cols[0], cols[1], cols[2]]]
    step = stop - start
    step -= (step @ up) * up  # over the ground only
    travel = float(np.linalg.norm(step)) * ops.metres_per_unit(fresh(motion))
    repeats = max(1, int(np.ceil(metres / max(travel, 1e-6))))
    piece = motion.values[a:b]
    parts = []
    for i in range(repeats):
        block = piece.copy()
        for axis in range(3):
            block[:, cols[axis]] += i * step[axis]
        parts.append(block)
    return fresh(motion.with_values(np.concatenate(parts), name=f"{motion.name}_long"))


def travelled_metres(motion: Motion) -> float:
    """How far the body's root gets from where it started, over the ground, metres."""
    m = fresh(motion)
    p = m.positions()[:, skeleton.bones(m).root]
    up = up_vector(m)
    d = p - p[:1]
    d -= np.outer(d @ up, up)
    return float(np.linalg.norm(d, axis=1).max()) * ops.metres_per_unit(m)


# -------------------------------------------------------------- other skeletons


def without(motion: Motion, joint: int) -> Motion:
    """The motion with `joint` and everything below it removed (an arm: no humanoid;
    a toe's End Site: the 26-joint variant of a 27-joint rig)."""
    drop = np.zeros(motion.num_joints, dtype=bool)
    drop[joint] = True
    for j in range(joint + 1, motion.num_joints):
        p = int(motion.parents[j])
        drop[j] = p >= 0 and bool(drop[p])
    keep = np.flatnonzero(~drop)
    new_index = -np.ones(motion.num_joints, dtype=np.int64)
    new_index[keep] = np.arange(len(keep))
    cols = [
        c
        for j in keep
        for c in range(
            int(motion.channel_start[j]), int(motion.channel_start[j]) + len(motion.channels[j])
        )
    ]
    return Motion(
        name=motion.name,
        joint_names=[motion.joint_names[j] for j in keep],
        parents=np.array([new_index[p] if p >= 0 else -1 for p in motion.parents[keep]]),
        offsets=motion.offsets[keep],
        is_end_site=motion.is_end_site[keep],
        channels=[motion.channels[j] for j in keep],
        frame_time=motion.frame_time,
        values=motion.values[:, cols],
    )


def with_zero_bone(motion: Motion, child: int) -> Motion:
    """A zero-length joint with three (zero) rotation channels inserted above `child`
    (a twist joint as some rigs have): the same world positions, one more joint."""
    p = int(motion.parents[child])
    assert p >= 0
    n = motion.num_joints
    order = list(range(child)) + [-1] + list(range(child, n))  # -1: the new joint
    new_index = {old: k for k, old in enumerate(order) if old >= 0}
    parents, names, offsets, ends, channels = [], [], [], [], []
    for old in order:
        if old < 0:
            parents.append(new_index[p])
            names.append(f"{motion.joint_names[child]}_twist")
            offsets.append(np.zeros(3))
            ends.append(False)
            channels.append(("Zrotation", "Xrotation", "Yrotation"))
            continue
        q = int(motion.parents[old])
        parents.append(child if old == child else (new_index[q] if q >= 0 else -1))
        names.append(motion.joint_names[old])
        offsets.append(motion.offsets[old])
        ends.append(bool(motion.is_end_site[old]))
        channels.append(motion.channels[old])
    start = int(motion.channel_start[child])
    zeros = np.zeros((motion.num_frames, 3))
    values = np.concatenate([motion.values[:, :start], zeros, motion.values[:, start:]], axis=1)
    return Motion(
        name=motion.name,
        joint_names=names,
        parents=np.array(parents),
        offsets=np.array(offsets),
        is_end_site=np.array(ends),
        channels=channels,
        frame_time=motion.frame_time,
        values=values,
    )
