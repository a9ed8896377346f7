"""Joining sub-motions into one motion (the paper's eq. 4.1 and 4.2).

At a transition from clip A (leaving at frame i) to clip B (entering at frame j) the F
frames A[i..i+F-1] and B[j..j+F-1] are blended, x = 1..F:

    M(x) = M1(x) a(x) + M2(x) (1 - a(x)),   a(x) = 2 (x/(F+1))^3 - 3 (x/(F+1))^2 + 1

Rotations: by default slerp per joint (same hemisphere), which is the same weight
applied along the arc between two rotations; "euler_lerp" applies eq. 4.1 to the Euler
channel values as written (the paper's, which twists limbs when the files carry angles
past +-180 degrees). Before blending, B is turned about the vertical axis and moved in
the floor plane to continue A (height kept): by default the least-squares fit of B's
window onto A's (positions of all joints, Kovar et al.), or "root": B's root put where
A's root is, facing A's root heading, on the first blended frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from ... import ops, skeleton
from ... import rotations as rot
from ...errors import InvalidArgument
from ...lru import Lru
from ...motion import Motion
from .distance import optimal_floor_transform
from .transitions import TransitionTable, cloud_joints

__all__ = [
    "ALIGNMENTS",
    "BLENDS",
    "FloorTransform",
    "Joined",
    "Joiner",
    "Piece",
    "blend_weights",
    "blend_euler",
    "blend_rotations",
]

BLENDS = ("slerp", "euler_lerp")
#: Forward-kinematics positions kept per Joiner (float32): a large archive's clips are
#: read again and again by the candidates of its sessions.
CLIP_POSITIONS_BYTES = 256 << 20
ALIGNMENTS = ("point_cloud", "root")


def _nbytes(a: np.ndarray) -> int:
    return int(a.nbytes)


def blend_weights(frames: int) -> np.ndarray:
    """a(x) of eq. 4.2 for x = 1..F: a smooth step from near 1 down to near 0."""
    if frames < 1:
        raise InvalidArgument(f"blend frames must be at least 1, got {frames}")
    u = np.arange(1, frames + 1, dtype=np.float64) / (frames + 1)
    return 2.0 * u**3 - 3.0 * u**2 + 1.0


def blend_rotations(q1: np.ndarray, q2: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Eq. 4.1 for unit quaternions (F, J, 4): a(x) of q1 and 1 - a(x) of q2, along the
    shorter arc (slerp flips q2 into q1's hemisphere)."""
    a = np.asarray(a, dtype=np.float64)
    t = np.broadcast_to((1.0 - a)[:, None], q1.shape[:2])
    return rot.quat_slerp(q1, q2, t)


def blend_euler(v1: np.ndarray, v2: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Eq. 4.1 literally, on channel values (F, C)."""
    a = np.asarray(a, dtype=np.float64)[:, None]
    return v1 * a + v2 * (1.0 - a)


# ------------------------------------------------------------ floor transforms


@dataclass(frozen=True)
class FloorTransform:
    """p -> R_y(theta) p + (tx, 0, tz): a turn about the vertical axis and a floor shift."""

    theta: float = 0.0
    tx: float = 0.0
    tz: float = 0.0

    def then(self, inner: FloorTransform) -> FloorTransform:
        """self o inner: apply inner first."""
        c, s = np.cos(self.theta), np.sin(self.theta)
        return FloorTransform(
            self.theta + inner.theta,
            self.tx + c * inner.tx + s * inner.tz,
            self.tz - s * inner.tx + c * inner.tz,
        )

    def points(self, p: np.ndarray) -> np.ndarray:
        """Float32 points stay float32 (the stream's positions), all else is float64."""
        c, s = float(np.cos(self.theta)), float(np.sin(self.theta))
        out = np.array(p, dtype=np.float32 if p.dtype == np.float32 else np.float64, copy=True)
        x, z = p[..., 0], p[..., 2]
        out[..., 0] = c * x + s * z + self.tx
        out[..., 2] = -s * x + c * z + self.tz
        return out

    def quats(self, q: np.ndarray) -> np.ndarray:
        """World-frame rotations turned by theta about +Y (applied after q)."""
        return rot.quat_mul(rot.yaw_quat(np.asarray(self.theta), up=1), q)


def heading(q_root: np.ndarray) -> np.ndarray:
    """Heading angle about +Y of the root's local +Z axis (radians)."""
    f = rot.quat_rotate(q_root, np.array([0.0, 0.0, 1.0]))
    return np.arctan2(f[..., 0], f[..., 2])


# ------------------------------------------------------------------ joiner


#: (clip, first frame, one past the last): a sub-motion by what it is, not by the index a
#: table gives it.
Piece = tuple[int, int, int]


def pieces_or(joiner: Joiner, gene: Sequence[int] | Sequence[Piece]) -> list[Piece]:
    """The gene's pieces: given as such, or looked up in the joiner's table."""
    if len(gene) and not isinstance(gene[0], (int, np.integer)):
        return [(int(c), int(a), int(b)) for c, a, b in cast(Sequence[Piece], gene)]
    return joiner.pieces_of(cast(Sequence[int], gene))


@dataclass
class _Block:
    """One transition's F blended frames, in the leaving clip's coordinates."""

    values: np.ndarray  # (F, C) channel values (root columns recomputed later)
    root_q: np.ndarray  # (F, 4)
    root_p: np.ndarray  # (F, 3)
    step: FloorTransform  # places the entered clip in the leaving clip's coordinates
    positions: np.ndarray | None = None  # (F, J, 3) float32 file space, once asked for


@dataclass(frozen=True)
class _Part:
    """A stretch of a gene's motion under its floor placement: frames start..stop of a
    clip, or a blend."""

    place: FloorTransform
    clip: int = -1
    start: int = 0
    stop: int = 0
    block: _Block | None = None


@dataclass
class Joined:
    """A built gene: the motion and where its blends are (output frame ranges)."""

    motion: Motion
    seams: list[tuple[int, int]]
    pieces: list[tuple[int, int]]  # output frame range of each gene element


class _PerClip:
    """Per clip index, an array made by `make(clip)` when first read, then kept."""

    def __init__(self, make: Callable[[int], np.ndarray]) -> None:
        self._make = make
        self._got: dict[int, np.ndarray] = {}

    def __getitem__(self, c: int) -> np.ndarray:
        got = self._got.get(c)
        if got is None:
            got = self._got[c] = self._make(c)
        return got


class Joiner:
    """Builds the motion of a gene of sub-motions from clips on one reference skeleton."""

    def __init__(
        self,
        table: TransitionTable | None,
        clips: Sequence[Motion],
        *,
        blend: str = "slerp",
        alignment: str = "point_cloud",
        blend_frames: int | None = None,
    ) -> None:
        if blend not in BLENDS:
            raise InvalidArgument(f"blend must be one of {BLENDS}, got {blend!r}")
        if alignment not in ALIGNMENTS:
            raise InvalidArgument(f"alignment must be one of {ALIGNMENTS}, got {alignment!r}")
        self.table = table
        self.clips = list(clips)
        if not self.clips:
            raise InvalidArgument("a Joiner needs at least one clip")
        self.blend = blend
        self.alignment = alignment
        self.template = self.clips[0]
        roots = np.flatnonzero(self.template.parents < 0)
        if len(roots) != 1:
            raise InvalidArgument(f"joining needs one root joint, the skeleton has {len(roots)}")
        self.root = int(roots[0])
        if len(self.template.rotation_order(self.root)) != 3:
            raise InvalidArgument("joining needs a root with three rotation channels")
        self.root_rot_cols = np.array(self.template.rotation_columns(self.root))
        self.root_pos_cols = self.template.position_columns(self.root)
        self.rot_cols = np.array(
            [c for j in range(self.template.num_joints) for c in self.template.rotation_columns(j)],
            dtype=np.int64,
        )
        self.order = self.template.rotation_order(self.root)
        if blend_frames is None:
            if table is None:
                raise InvalidArgument("a Joiner needs a table or blend_frames")
            blend_frames = table.blend_frames
        self.blend_frames = int(blend_frames)
        self.weights = blend_weights(self.blend_frames)
        self.joints = cloud_joints(self.template)
        # Per clip: every joint's rotations (each blend reads a slice: converting the
        # Euler angles of each slice again cost the seam screen most of its time), and
        # the root's translation track (the floor transforms change only the root).
        # Each made when first read: a session's genes read a few of an archive's
        # hundreds of clips (all 80 of a 300-file archive's took 1.7 s of its start).
        self._q = _PerClip(lambda c: self.clips[c].local_rotations())
        self._root_q = _PerClip(lambda c: self._q[c][:, self.root])
        self._root_p = _PerClip(lambda c: self.clips[c].local_translations()[:, self.root])
        self._blocks: dict[tuple[int, int, int, int], _Block] = {}
        self._warm_bytes = 0  # what warm_until made so far
        self._clouds: dict[int, np.ndarray] = {}
        # Bounded: a large archive's clips would not all fit (the oldest go first).
        self._clip_pos: Lru[int, np.ndarray] = Lru(CLIP_POSITIONS_BYTES, _nbytes)
        # What every built motion shares: skeleton, frame time, facts (one frame).
        self.layout = self.template.with_values(
            self.template.values[:1], name="layout", meta=skeleton.facts_meta(self.template)
        )

    # ---------------------------------------------------------- transitions

    @property
    def _table(self) -> TransitionTable:
        if self.table is None:
            raise InvalidArgument("this Joiner has no transition table")
        return self.table

    def block(self, a: int, b: int) -> _Block:
        """The blend of the transition from sub-motion a to b (computed once, kept)."""
        t = self._table
        return self._block(
            int(t.seg_clip[a]), int(t.seg_stop[a]), int(t.seg_clip[b]), int(t.seg_start[b])
        )

    def _block(self, ca: int, i: int, cb: int, j: int) -> _Block:
        # Kept by where it leaves and enters, not by table index: a generation stored
        # with another table's cut (engines/generate/records.py) shares the blends.
        key = (ca, i, cb, j)
        found = self._blocks.get(key)
        if found is None:
            found = self._blocks[key] = self.block_at(ca, i, cb, j)
        return found

    def warm(self) -> None:
        for a, b in self._table.edge_distance:
            self.block(a, b)

    def warm_until(self, deadline: float, budget_bytes: int) -> bool:
        """Make what candidates read ahead of the genes that read it: each clip's
        positions, then each transition's blend and its positions, until
        `time.perf_counter()` passes `deadline` (called again, it goes on where it
        stopped) or what they hold passes `budget_bytes`. True once nothing is left to
        make (all made, or the budget spent). A generation 0 of new genes costs a
        session ~100 ms of a core in blends made on first use; warmed, a few."""
        # Each call makes at least one thing it finds missing, whatever the deadline.
        for c in range(len(self.clips)):
            if self._warm_bytes > budget_bytes:
                return True
            if self._clip_pos.get(c) is None:
                self._warm_bytes += _nbytes(self._clip_positions(c))
                if time.perf_counter() > deadline:
                    return False
        for a, b in self._table.edge_distance:
            if self._warm_bytes > budget_bytes:
                return True
            block = self.block(a, b)
            if block.positions is None:
                positions = self._block_positions(block)
                self._warm_bytes += block.values.nbytes + positions.nbytes
                if time.perf_counter() > deadline:
                    return False
        return True

    def cloud(self, c: int) -> np.ndarray:
        """The point-cloud joints' positions of clip c (computed once: the seam screen
        aligns thousands of blends in a large library)."""
        got = self._clouds.get(c)
        if got is None:
            got = self._clouds[c] = self.clips[c].positions()[:, self.joints]
        return got

    def local_rotations(self, c: int) -> np.ndarray:
        """(F, J, 4) local rotations of clip c (converted once)."""
        return self._q[c]

    def step_at(self, ca: int, i: int, cb: int, j: int) -> FloorTransform:
        """What places clip cb (entered at frame j) after clip ca (left at frame i): the
        least-squares fit of the windows' point clouds, or the roots' placement."""
        f = self.blend_frames
        if self.alignment == "point_cloud":
            return FloorTransform(
                *optimal_floor_transform(self.cloud(ca)[i : i + f], self.cloud(cb)[j : j + f])
            )
        ha = heading(self._root_q[ca][i])
        hb = heading(self._root_q[cb][j])
        turn = FloorTransform(float(ha - hb))
        moved = turn.points(self._root_p[cb][j])
        pa = self._root_p[ca][i]
        return FloorTransform(turn.theta, float(pa[0] - moved[0]), float(pa[2] - moved[2]))

    def block_at(self, ca: int, i: int, cb: int, j: int) -> _Block:
        """The blend leaving clip ca at frame i into clip cb at frame j."""
        f = self.blend_frames
        ma = self.clips[ca]
        mb = self.clips[cb]
        wa = ma.slice_frames(i, i + f)
        wb = mb.slice_frames(j, j + f)
        if len(wa.values) != f or len(wb.values) != f:
            raise InvalidArgument(
                f"a transition at frames {i} -> {j} has fewer than {f} frames to blend"
            )
        qa, qb = self._q[ca][i : i + f], self._q[cb][j : j + f]
        ta, tb = wa.local_translations(), wb.local_translations()
        step = self.step_at(ca, i, cb, j)
        qb = qb.copy()
        tb = tb.copy()
        qb[:, self.root] = step.quats(qb[:, self.root])
        tb[:, self.root] = step.points(tb[:, self.root])
        w = self.weights
        if self.blend == "slerp":
            q = blend_rotations(qa, qb, w)
            tr = ta * w[:, None, None] + tb * (1.0 - w[:, None, None])
            values = wa.with_pose(q, tr).values
            root_q = q[:, self.root]
            root_p = tr[:, self.root]
        else:
            vb = wb.values.copy()
            vb[:, self.root_rot_cols] = rot.unwrap_degrees(
                rot.quat_to_euler(qb[:, self.root], self.order), axis=0
            )
            for col, axis in self.root_pos_cols:
                vb[:, col] = tb[:, self.root, axis]
            values = blend_euler(wa.values, vb, w)
            blended = wa.with_values(values)
            root_q = blended.local_rotations()[:, self.root]
            root_p = blended.local_translations()[:, self.root]
        return _Block(values, root_q, root_p, step)

    # ---------------------------------------------------------------- genes

    def pieces_of(self, gene: Sequence[int]) -> list[Piece]:
        """A gene of table sub-motions as what it joins: (clip, start, stop) each,
        every step checked against the table."""
        t = self._table
        for s, nxt in zip(gene[:-1], gene[1:], strict=True):
            if not t.follows[int(s), int(nxt)]:
                raise InvalidArgument(f"sub-motion {int(nxt)} may not follow {int(s)}")
        return [(int(t.seg_clip[s]), int(t.seg_start[s]), int(t.seg_stop[s])) for s in gene]

    def _parts(
        self, gene: Sequence[int] | Sequence[Piece]
    ) -> tuple[list[_Part], list[tuple[int, int]], list[tuple[int, int]]]:
        """A gene's motion as its parts in order, each under its floor placement: each
        sub-motion in turn, blended into the next where it is a transition (a
        continuation in the same clip needs no blend); then the output frame ranges of the
        blends (seams) and of each gene element (pieces). The gene is table indices or
        the pieces themselves ((clip, start, stop): what a stored generation showed)."""
        steps = pieces_or(self, gene)
        f = self.blend_frames
        parts: list[_Part] = []
        seams: list[tuple[int, int]] = []
        pieces: list[tuple[int, int]] = []
        c0, s0, _ = steps[0]
        p0 = self._root_p[c0][s0]
        # The result starts with its root over the floor origin, heading as captured.
        place = FloorTransform(0.0, -float(p0[0]), -float(p0[2]))
        pending: _Block | None = None
        length = 0
        for pos, (c, start, stop) in enumerate(steps):
            piece_start = length
            if pending is not None:
                # The blend lies in the previous clip's coordinates, under `place`.
                parts.append(_Part(place, block=pending))
                seams.append((length, length + f))
                length += f
                place = place.then(pending.step)
                start += f
                pending = None
            parts.append(_Part(place, clip=c, start=start, stop=stop))
            length += stop - start
            pieces.append((piece_start, length))
            if pos + 1 < len(steps):
                cn, sn, _ = steps[pos + 1]
                if not (cn == c and sn == stop):  # a transition, not a continuation
                    pending = self._block(c, stop, cn, sn)
        return parts, seams, pieces

    def build(self, gene: Sequence[int] | Sequence[Piece], name: str = "generated") -> Joined:
        """The motion of a gene (its seams and pieces beside it)."""
        parts, seams, pieces = self._parts(gene)
        values, root_q, root_p = [], [], []
        for part in parts:
            if part.block is not None:
                values.append(part.block.values)
                q, p = part.block.root_q, part.block.root_p
            else:
                values.append(self.clips[part.clip].values[part.start : part.stop])
                q = self._root_q[part.clip][part.start : part.stop]
                p = self._root_p[part.clip][part.start : part.stop]
            root_q.append(part.place.quats(q))
            root_p.append(part.place.points(p))
        out = np.concatenate(values)
        q = np.concatenate(root_q)
        p = np.concatenate(root_p)
        out[:, self.root_rot_cols] = rot.quat_to_euler(q, self.order)
        for col, axis in self.root_pos_cols:
            out[:, col] = p[:, axis]
        # Blends and the root are written within +-180 degrees, the clips as captured:
        # unwrapping keeps every channel continuous (the same rotations).
        out[:, self.rot_cols] = rot.unwrap_degrees(out[:, self.rot_cols], axis=0)
        motion = self.template.with_values(out, name=name, meta=self.layout.meta)
        return Joined(motion, seams, pieces)

    def positions(self, gene: Sequence[int] | Sequence[Piece], step: int = 1) -> np.ndarray:
        """(F', J, 3) file-space world positions of every step-th frame of the gene's
        motion, without building it: a turn about the vertical axis and a floor shift of
        the root move the whole pose rigidly, so each piece is its clip's own positions
        (forward kinematics once per clip) under its placement, and each blend its
        block's. Equal to forward kinematics of `build(gene).motion` up to rounding
        (float32 rotations, as ops.wire_positions)."""
        parts, _, _ = self._parts(gene)
        out = []
        at = 0  # output frame index of the part's first frame
        for part in parts:
            if part.block is not None:
                source = self._block_positions(part.block)
            else:
                source = self._clip_positions(part.clip)[part.start : part.stop]
            out.append(part.place.points(source[(-at) % step :: step]))
            at += len(source)
        return np.concatenate(out)

    def _clip_positions(self, c: int) -> np.ndarray:
        found = self._clip_pos.get(c)
        if found is None:
            found = self._fk(self.clips[c].values)
            self._clip_pos.put(c, found)
        return found

    def _block_positions(self, block: _Block) -> np.ndarray:
        if block.positions is None:
            block.positions = self._fk(block.values)
        return block.positions

    def _fk(self, values: np.ndarray) -> np.ndarray:
        # Kept as float32: half the memory, and what the wire sends anyway.
        return ops.posed_for_wire(self.template, values).astype(np.float32)

    def splice(self, ca: int, i: int, cb: int, j: int, context: int) -> Motion:
        """`context` frames of clip ca before frame i, the blend, then `context` frames
        of clip cb after the blend: what a gene shows around this transition."""
        f = self.blend_frames
        blk = self.block_at(ca, i, cb, j)
        ma, mb = self.clips[ca], self.clips[cb]
        lo, hi = max(i - context, 0), min(j + f + context, mb.num_frames)
        values = np.concatenate([ma.values[lo:i], blk.values, mb.values[j + f : hi]])
        q = np.concatenate(
            [self._root_q[ca][lo:i], blk.root_q, blk.step.quats(self._root_q[cb][j + f : hi])]
        )
        p = np.concatenate(
            [self._root_p[ca][lo:i], blk.root_p, blk.step.points(self._root_p[cb][j + f : hi])]
        )
        values[:, self.root_rot_cols] = rot.quat_to_euler(q, self.order)
        for col, axis in self.root_pos_cols:
            values[:, col] = p[:, axis]
        return self.template.with_values(
            values, name="splice", meta=skeleton.facts_meta(self.template)
        )
