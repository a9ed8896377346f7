"""Putting a motion onto a compatible skeleton's joint frames and bones."""

from __future__ import annotations

import numpy as np

from .. import rotations as rot
from ..motion import Motion
from .bones import bones, character_joints, reference_joints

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
    jm, jr = character_joints(motion), character_joints(reference)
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
    if len(jm) > 1:
        # Every joint below the root at once: L' = R_parent L R_joint^-1, t' = R_parent t.
        index_m = {j: k for k, j in enumerate(jm)}
        src, dst = np.array(jm[1:]), np.array(jr[1:])
        rp = rq[[index_m[int(motion.parents[j])] for j in jm[1:]]][None]  # (1, n, 4)
        rotations[:, dst] = rot.quat_mul(rot.quat_mul(rp, q_m[:, src]), rot.quat_inv(rq[1:])[None])
        moving = ~bones(reference).fixed[dst]
        if moving.any():
            translations[:, dst[moving]] = (
                rot.quat_rotate(rp[:, moving], t_m[:, src[moving]]) * scale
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


def without_reference(motion: Motion) -> Motion:
    """The motion without the still reference joints above its body (a static
    joint_Root above the hips), their constant placement put into the body root's own
    channels (the first frame's: they never change), so the world positions of every
    other joint stay as they were. The motion itself where there are none, or where the
    body's root has no channels to take a turned placement."""
    above = reference_joints(motion)
    if not above or motion.num_frames == 0:
        return motion
    r = bones(motion).root
    q_all, t_all = motion.local_rotations(), motion.local_translations()
    q_base, p_base = q_all[0, above[0]], t_all[0, above[0]]
    for j in above[1:]:
        p_base = p_base + rot.quat_rotate(q_base, t_all[0, j])
        q_base = rot.quat_mul(q_base, q_all[0, j])
    turned = not np.allclose(np.abs(q_base[3]), 1.0, atol=1e-12)
    if turned and len(motion.rotation_order(r)) != 3:
        return motion
    keep = [j for j in range(motion.num_joints) if j not in set(above)]
    index = {old: new for new, old in enumerate(keep)}
    cols = [
        c
        for j in keep
        for c in range(
            int(motion.channel_start[j]), int(motion.channel_start[j]) + len(motion.channels[j])
        )
    ]
    body = Motion(
        name=motion.name,
        joint_names=[motion.joint_names[j] for j in keep],
        parents=np.array([index.get(int(motion.parents[j]), -1) for j in keep]),
        offsets=motion.offsets[keep],
        is_end_site=motion.is_end_site[keep],
        channels=[motion.channels[j] for j in keep],
        frame_time=motion.frame_time,
        values=motion.values[:, cols],
        meta=dict(motion.meta),
    )
    root = index[r]
    if not turned:  # a shift only: add it where the root's translation is written
        out = body.with_values(body.values.copy())
        out.offsets = body.offsets.copy()
        out.offsets[root] += p_base  # the components no position channel replaces
        for col, axis in body.position_columns(root):
            out.values[:, col] += p_base[axis]
            out.offsets[root, axis] = body.offsets[root, axis]
    else:
        frames = motion.num_frames
        q, t = body.local_rotations(), body.local_translations()
        base = np.broadcast_to(q_base, (frames, 4))
        q[:, root] = rot.quat_mul(base, q[:, root])
        t[:, root] = p_base + rot.quat_rotate(base, t[:, root])
        out = body.with_pose(q, t)
        out.offsets = body.offsets.copy()
        out.offsets[root] = t[0, root]  # the components no position channel replaces
    out.meta = dict(motion.meta)
    return out
