"""The seam screen: whether a transition's blend keeps joint accelerations within what
the source clips themselves do (docs/generate.md, "Transition points and threshold").

A table build judges one blend per accepted transition point, tens of thousands in an
archive, so a judgement works on arrays only: the local rotations and translations of
the frames around the blend (the leaving clip's frames before it, the blend, the
entered clip's frames after it, placed by the blend's floor transform), forward
kinematics of those few frames with rotation matrices, level by level of the joint
tree, and the second differences of the positions. Building the same frames as a
Motion (Euler channels, then forward kinematics from them: `Joiner.splice` and
`joint_accelerations`) gives the same score to rounding (tested) at about thirty times
the cost.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ... import rotations as rot
from ...errors import InvalidArgument
from ...kinematics import depth_levels
from ...motion import Motion
from .blend import Joiner

#: Transitions judged in one pass of forward kinematics (prefetch).
_BATCH = 64

__all__ = ["SeamScreen", "joint_accelerations", "source_acceleration_p99"]


class SeamScreen:
    """Approves a transition if, blended with slerp, the largest joint acceleration
    around it stays within `limit` times the 99th percentile of the source clips' own
    (per frame, largest over joints, second differences `step` frames apart)."""

    def __init__(
        self,
        clips: Sequence[Motion],
        blend_frames: int,
        step: int,
        *,
        limit: float = 1.0,
        alignment: str = "point_cloud",
    ) -> None:
        self.joiner = Joiner(
            None, clips, blend="slerp", alignment=alignment, blend_frames=blend_frames
        )
        self.step = int(step)
        self.limit = float(limit)
        self.reference = source_acceleration_p99(clips, self.step)
        self.worst: dict[tuple[int, int, int, int], float] = {}
        self._known: dict[tuple[int, int, int, int], float] = {}
        t = self.joiner.template
        self._parents = t.parents
        self._levels = depth_levels(t.parents)
        parent = np.zeros(t.num_joints, dtype=bool)
        parent[t.parents[t.parents >= 0]] = True
        self._inner = [lv[parent[lv]] for lv in self._levels]
        self._inner_at = [np.flatnonzero(parent[lv]) for lv in self._levels]
        # Where position channels replace OFFSET components: (joint, axis, column).
        cols = [(j, axis, c) for j in range(t.num_joints) for c, axis in t.position_columns(j)]
        self._pos_joint = np.array([x[0] for x in cols], dtype=np.int64)
        self._pos_axis = np.array([x[1] for x in cols], dtype=np.int64)
        self._pos_col = np.array([x[2] for x in cols], dtype=np.int64)

    def _translations(self, c: int, start: int, stop: int) -> np.ndarray:
        """(n, J, 3) local translations of clip c's frames start..stop-1."""
        t = self.joiner.template
        out = np.broadcast_to(t.offsets, (stop - start, t.num_joints, 3)).copy()
        values = self.joiner.clips[c].values[start:stop]
        out[:, self._pos_joint, self._pos_axis] = values[:, self._pos_col]
        return out

    def _positions(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(n, J, 3) world positions from local rotations (n, J, 4) and translations."""
        x, y, z, w = np.moveaxis(q, -1, 0)
        r = np.empty(q.shape[:-1] + (3, 3))
        r[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
        r[..., 0, 1] = 2.0 * (x * y - z * w)
        r[..., 0, 2] = 2.0 * (x * z + y * w)
        r[..., 1, 0] = 2.0 * (x * y + z * w)
        r[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
        r[..., 1, 2] = 2.0 * (y * z - x * w)
        r[..., 2, 0] = 2.0 * (x * z - y * w)
        r[..., 2, 1] = 2.0 * (y * z + x * w)
        r[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
        pos = np.empty_like(t)
        world = np.empty_like(r)
        for d, level in enumerate(self._levels):
            ps = self._parents[level]
            if ps[0] < 0:
                pos[:, level] = t[:, level]
                world[:, level] = r[:, level]
                continue
            wp = world[:, ps]
            pos[:, level] = pos[:, ps] + np.einsum("njab,njb->nja", wp, t[:, level])
            inner = self._inner[d]  # only joints with children need a world rotation
            if inner.size:
                world[:, inner] = wp[:, self._inner_at[d]] @ r[:, inner]
        return pos

    def score(self, ca: int, i: int, cb: int, j: int) -> float:
        """The worst acceleration around the blend relative to the sources' p99: the
        frames `Joiner.splice(ca, i, cb, j, 2 * step)` has, scored as
        `joint_accelerations` scores them."""
        key = (ca, i, cb, j)
        if key not in self._known:
            self.prefetch([key])
        return self._known[key]

    def known(self, ca: int, i: int, cb: int, j: int) -> bool:
        """Whether the transition was judged already (by `prefetch` or a call)."""
        return (ca, i, cb, j) in self._known

    def prefetch(self, rows: Sequence[tuple[int, int, int, int]]) -> None:
        """Judge many transitions (clip_a, frame_a, clip_b, frame_b) at once: forward
        kinematics of all their frames in one pass costs little more than of one
        transition's (small arrays: the cost is numpy's per call), so a table build asks
        for the transitions it is likely to judge next (cutting.cut_clips). The scores
        are kept; each is the one `score` gives alone."""
        jn = self.joiner
        f, ctx = jn.blend_frames, 2 * self.step
        full: list[tuple[int, int, int, int]] = []
        edge: list[tuple[int, int, int, int]] = []
        for ca, i, cb, j in dict.fromkeys(rows):
            if (ca, i, cb, j) in self._known:
                continue
            if i + f > jn.clips[ca].num_frames or j + f > jn.clips[cb].num_frames or i < 0 or j < 0:
                raise InvalidArgument(
                    f"a transition at frames {i} -> {j} has fewer than {f} frames to blend"
                )
            # Full context on both sides: batched; near a clip's end: alone (other sizes).
            whole = i >= ctx and j + f + ctx <= jn.clips[cb].num_frames
            (full if whole else edge).append((ca, i, cb, j))
        for start in range(0, len(full), _BATCH):
            self._judge(full[start : start + _BATCH])
        for row in edge:
            self._judge([row])

    def _judge(self, rows: list[tuple[int, int, int, int]]) -> None:
        """Score rows whose splices have the same length (all with full context, or one)."""
        jn = self.joiner
        f, s = jn.blend_frames, self.step
        ctx, root = 2 * s, jn.root
        qa, ta, qb, tb = [], [], [], []
        ks = []
        for ca, i, cb, j in rows:
            lo, hi = max(i - ctx, 0), min(j + f + ctx, jn.clips[cb].num_frames)
            ks.append(i - lo)  # the blend's first frame in the splice
            qa.append(jn.local_rotations(ca)[lo : i + f])
            ta.append(self._translations(ca, lo, i + f))
            qb.append(jn.local_rotations(cb)[j:hi])
            tb.append(self._translations(cb, j, hi))
        turn, shift = self._placements(rows)
        k = ks[0]
        q1, t1 = np.stack(qa), np.stack(ta)  # (B, k + f, J, ...)
        q2, t2 = np.stack(qb), np.stack(tb)  # (B, f + rest, J, ...)
        # The entered clip placed after the left one: its root turned and shifted.
        yaw = rot.yaw_quat(turn)[:, None]
        q2[:, :, root] = rot.quat_mul(yaw, q2[:, :, root])
        c, sn = np.cos(turn)[:, None], np.sin(turn)[:, None]
        x, z = t2[:, :, root, 0].copy(), t2[:, :, root, 2].copy()
        t2[:, :, root, 0] = c * x + sn * z + shift[:, :1]
        t2[:, :, root, 2] = -sn * x + c * z + shift[:, 1:]
        w = jn.weights
        mixed = rot.quat_slerp(
            q1[:, k:], q2[:, :f], np.broadcast_to((1.0 - w)[None, :, None], q1[:, k:].shape[:3])
        )
        q = np.concatenate([q1[:, :k], mixed, q2[:, f:]], axis=1)
        wt = w[None, :, None, None]
        t = np.concatenate([t1[:, :k], t1[:, k:] * wt + t2[:, :f] * (1.0 - wt), t2[:, f:]], axis=1)
        b, m = q.shape[:2]
        pos = self._positions(q.reshape(b * m, *q.shape[2:]), t.reshape(b * m, *t.shape[2:]))
        pos = pos.reshape(b, m, *pos.shape[1:])
        acc = _accelerations(pos, s, jn.template.frame_time).max(axis=2)  # (B, m)
        start = k - s
        worst = acc[:, max(start, 0) : start + f + 2 * s].max(axis=1) / self.reference
        for row, v in zip(rows, worst.tolist(), strict=True):
            self._known[row] = float(v)

    def _placements(self, rows: list[tuple[int, int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
        """(B,) turns and (B, 2) floor shifts placing each entered clip after the left
        one (Joiner.step_at; the point-cloud fit for all rows at once)."""
        jn = self.joiner
        if jn.alignment != "point_cloud":
            steps = [jn.step_at(*row) for row in rows]
            return np.array([p.theta for p in steps]), np.array([(p.tx, p.tz) for p in steps])
        f = jn.blend_frames
        pa = np.stack([jn.cloud(ca)[i : i + f] for ca, i, _, _ in rows]).reshape(len(rows), -1, 3)
        pb = np.stack([jn.cloud(cb)[j : j + f] for _, _, cb, j in rows]).reshape(len(rows), -1, 3)
        ma, mb = pa.mean(axis=1), pb.mean(axis=1)
        ac, bc = pa - ma[:, None], pb - mb[:, None]
        c = np.sum(ac[..., 0] * bc[..., 0] + ac[..., 2] * bc[..., 2], axis=1)
        s = np.sum(ac[..., 0] * bc[..., 2] - ac[..., 2] * bc[..., 0], axis=1)
        theta = np.arctan2(s, c)  # as distance.optimal_floor_transform, row by row
        cos, sin = np.cos(theta), np.sin(theta)
        tx = ma[:, 0] - (mb[:, 0] * cos + mb[:, 2] * sin)
        tz = ma[:, 2] - (-mb[:, 0] * sin + mb[:, 2] * cos)
        return theta, np.stack([tx, tz], axis=1)

    def __call__(self, ca: int, i: int, cb: int, j: int) -> bool:
        s = self.score(ca, i, cb, j)
        self.worst[(ca, i, cb, j)] = s
        return s <= self.limit


def source_acceleration_p99(clips: Sequence[Motion], step: int) -> float:
    """99th percentile over all source frames of the largest joint acceleration."""
    per_frame = [
        joint_accelerations(m, step)[step:-step].max(axis=1)
        for m in clips
        if m.num_frames > 2 * step
    ]
    if not per_frame:
        raise InvalidArgument("the clips are too short to measure accelerations")
    return float(np.percentile(np.concatenate(per_frame), 99))


def joint_accelerations(motion: Motion, step: int = 1) -> np.ndarray:
    """(F, J) acceleration magnitude of every joint (file units / s^2): second
    differences of world positions `step` frames apart (a step of about 1/30 s keeps
    capture jitter, which 120 Hz second differences amplify, from hiding the motion).
    Frames within `step` of either end repeat the nearest computed value."""
    return _accelerations(motion.positions(), step, motion.frame_time)


def _accelerations(pos: np.ndarray, step: int, frame_time: float) -> np.ndarray:
    """(..., F, J) from positions (..., F, J, 3): frames on the third axis from the end."""
    f = pos.shape[-3]
    if f < 2 * step + 1:
        return np.zeros(pos.shape[:-1])
    a, mid, b = pos[..., 2 * step :, :, :], pos[..., step:-step, :, :], pos[..., : -2 * step, :, :]
    acc = np.linalg.norm(a - 2.0 * mid + b, axis=-1)
    acc /= (step * frame_time) ** 2
    return np.concatenate(
        [
            np.repeat(acc[..., :1, :], step, axis=-2),
            acc,
            np.repeat(acc[..., -1:, :], step, axis=-2),
        ],
        axis=-2,
    )
