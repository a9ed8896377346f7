"""A motion as the Edit engine filters it, and back: the band signal's columns.

Rotations become continuous tracks that a linear filter may change (engines/edit.py's
docstring says which representation does what): a root's heading and swing, other
joints' rotation vectors relative to their mean rotation, or unwrapped Euler angles;
`signal_to_values` turns a filtered signal back into the motion's channel values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import rotations as rot
from .. import skeleton
from ..motion import Motion

__all__ = [
    "EditLayout",
    "RotationBlock",
    "build_signal",
    "count_jumps",
    "heading_swing",
    "signal_to_values",
]

# A track step counts as a jump when it is far beyond the rotation's true change.
_JUMP_FACTOR = 3.0
_JUMP_SLACK = 0.2  # radians


@dataclass(frozen=True)
class EditLayout:
    """Which columns of the filtered signal hold what, and how to turn them back."""

    root_joints: np.ndarray  # joints whose rotation is heading + swing
    root_cols: np.ndarray  # (n, 4): heading, swing x, y, z
    rotvec_joints: np.ndarray  # other joints with three rotation channels
    rotvec_cols: np.ndarray  # (m, 3)
    references: np.ndarray  # (m, 4) each rotvec joint's reference rotation
    euler_value_cols: np.ndarray  # motion value columns filtered as (unwrapped) angles
    euler_cols: np.ndarray  # their signal columns
    position_value_cols: np.ndarray  # root position value columns, if edited
    position_cols: np.ndarray
    # Contiguous runs of rotation-edited joints sharing an Euler order (see RotationBlock).
    blocks: tuple[RotationBlock, ...] = ()


@dataclass(frozen=True)
class RotationBlock:
    """Joints of one kind and one Euler order whose signal columns are contiguous."""

    heading: bool  # True: (heading, swing x, y, z) per joint; False: a rotation vector
    order: str
    start: int  # first signal column
    width: int  # columns per joint, 4 or 3
    references: np.ndarray | None  # (n, 4) for rotation vectors relative to a reference
    value_cols: np.ndarray  # (n, 3) the joints' Euler value columns


def mean_rotation(q: np.ndarray) -> np.ndarray:
    """(F, J, 4) -> (J, 4): the chordal mean, the principal eigenvector of sum q q^T,
    which does not care about the quaternions' signs."""
    scatter = np.einsum("fji,fjk->jik", q, q)
    _, vectors = np.linalg.eigh(scatter)
    return np.asarray(vectors[..., -1])


def count_jumps(track: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(F, J, 3) rotation-vector tracks of rotations q (F, J, 4): per joint, the frames
    whose step in the track is far larger than the rotation's own change."""
    if len(track) < 2:
        return np.zeros(track.shape[1], dtype=np.int64)
    true = np.linalg.norm(rot.quat_log(rot.quat_mul(rot.quat_inv(q[:-1]), q[1:])), axis=-1)
    step = np.linalg.norm(np.diff(track, axis=0), axis=-1)
    return np.sum(step > _JUMP_FACTOR * true + _JUMP_SLACK, axis=0)


def heading_swing(q: np.ndarray, up: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(F, n, 4) -> heading angle (F, n) in radians, unwrapped, and swing quaternions,
    with q = yaw(heading) * swing and the swing's axis perpendicular to up."""
    qc = rot.make_continuous(q, axis=0)
    heading = np.unwrap(2.0 * np.arctan2(qc[..., up], qc[..., 3]), axis=0)
    swing = rot.quat_mul(rot.quat_inv(rot.yaw_quat(heading, up)), qc)
    return heading, swing


def build_signal(
    motion: Motion, representation: str, edit_root_translation: bool
) -> tuple[np.ndarray, EditLayout]:
    """The motion's channels in the representation to filter, and how to undo it."""
    full = [j for j in range(motion.num_joints) if len(motion.rotation_order(j)) == 3]
    partial = [j for j in range(motion.num_joints) if len(motion.rotation_order(j)) in (1, 2)]
    # The body's root turns like a root even below a static reference root (a studio's
    # joint_Root above the hips); the still joints above it are roots too.
    carriers = {*skeleton.reference_joints(motion), skeleton.bones(motion).root}
    carriers |= {j for j in range(motion.num_joints) if motion.parents[j] < 0}
    # Sorted by Euler order, so that each order's signal columns are one contiguous block.
    roots = sorted((j for j in full if j in carriers), key=motion.rotation_order)
    others = sorted((j for j in full if j not in carriers), key=motion.rotation_order)
    columns: list[np.ndarray] = []
    width = 0

    def add(block: np.ndarray) -> np.ndarray:
        nonlocal width
        block = block.reshape(len(block), -1)
        cols = np.arange(width, width + block.shape[1])
        columns.append(block)
        width += block.shape[1]
        return cols

    def add_components(block: np.ndarray, joints: list[int]) -> np.ndarray:
        """(F, n, k) stored per Euler order and component-major within (all x, then all
        y, ...), so that the conversion back reads each component as one contiguous run
        per frame; returns the (n, k) signal columns."""
        out = []
        for run in _order_runs(motion, joints):
            n, k = run.stop - run.start, block.shape[2]
            cols = add(np.moveaxis(block[:, run], -1, 1))
            out.append(cols.reshape(k, n).T)
        return np.concatenate(out)

    empty4 = np.zeros((0, 4), dtype=np.int64)
    empty3 = np.zeros((0, 3), dtype=np.int64)
    root_cols, rotvec_cols, references = empty4, empty3, np.zeros((0, 4))
    if representation == "rotvec":
        euler_joints = partial
        q = motion.local_rotations()
        if roots:
            heading, swing = heading_swing(q[:, roots])
            swing_rv = rot.continuous_rotvec(swing)
            block = np.concatenate([heading[..., None], swing_rv], axis=-1)
            root_cols = add_components(block, roots)
        if others:
            qo = q[:, others]
            references = mean_rotation(rot.make_continuous(qo, axis=0))
            relative = rot.quat_mul(rot.quat_inv(references)[None], qo)
            track = rot.continuous_rotvec(relative)
            absolute = rot.continuous_rotvec(qo)
            worse = count_jumps(track, relative) > count_jumps(absolute, qo)
            if worse.any():
                track[:, worse] = absolute[:, worse]
                references[worse] = np.array([0.0, 0.0, 0.0, 1.0])
            rotvec_cols = add_components(track, others)
    else:
        euler_joints = [j for j in range(motion.num_joints) if motion.rotation_order(j)]
        roots, others = [], []
    euler_value_cols = np.array(
        [c for j in euler_joints for c in motion.rotation_columns(j)], dtype=np.int64
    )
    euler_cols = np.zeros(0, dtype=np.int64)
    if len(euler_value_cols):
        angles = motion.values[:, euler_value_cols]
        if representation != "euler":
            angles = rot.unwrap_degrees(angles, axis=0)
        euler_cols = add(angles)
    position_value_cols = np.zeros(0, dtype=np.int64)
    position_cols = np.zeros(0, dtype=np.int64)
    if edit_root_translation:
        position_value_cols = np.array(
            [
                c
                for j in range(motion.num_joints)
                if j in carriers
                for c, _ in motion.position_columns(j)
            ],
            dtype=np.int64,
        )
        if len(position_value_cols):
            position_cols = add(motion.values[:, position_value_cols])
    signal = np.concatenate(columns, axis=1) if columns else np.zeros((motion.num_frames, 0))
    layout = EditLayout(
        root_joints=np.array(roots, dtype=np.int64),
        root_cols=root_cols,
        rotvec_joints=np.array(others, dtype=np.int64),
        rotvec_cols=rotvec_cols,
        references=references,
        euler_value_cols=euler_value_cols,
        euler_cols=euler_cols,
        position_value_cols=position_value_cols,
        position_cols=position_cols,
        blocks=_blocks(motion, roots, root_cols, others, rotvec_cols, references),
    )
    return signal, layout


def signal_to_values(
    motion: Motion, layout: EditLayout, signal: np.ndarray, step: int = 1
) -> np.ndarray:
    """Channel values (F, C) from a (filtered) signal: the inverse of build_signal; of
    every step-th frame only when step > 1 (what a stream at a lower rate shows)."""
    values = motion.values[::step].copy()
    signal = signal[::step]
    for block in layout.blocks:
        n = len(block.value_cols)
        comp = [
            signal[:, block.start + i * n : block.start + (i + 1) * n] for i in range(block.width)
        ]
        if block.heading:
            half = 0.5 * comp[0]
            yaw = (0.0, np.sin(half), 0.0, np.cos(half))
            q = rot.quat_mul_c(yaw, rot.rotvec_to_quat_c(*comp[1:]))
        else:
            q = rot.rotvec_to_quat_c(*comp)
            if block.references is not None:
                q = rot.quat_mul_c(tuple(block.references.T), q)
        for axis, angle in enumerate(rot.quat_to_euler_c(*q, block.order)):
            values[:, block.value_cols[:, axis]] = rot.unwrap_degrees(np.rad2deg(angle))
    if len(layout.euler_cols):
        values[:, layout.euler_value_cols] = signal[:, layout.euler_cols]
    if len(layout.position_cols):
        values[:, layout.position_value_cols] = signal[:, layout.position_cols]
    return values


def _blocks(
    motion: Motion,
    roots: list[int],
    root_cols: np.ndarray,
    others: list[int],
    rotvec_cols: np.ndarray,
    references: np.ndarray,
) -> tuple[RotationBlock, ...]:
    out = []
    for heading, joints, cols in ((True, roots, root_cols), (False, others, rotvec_cols)):
        for run in _order_runs(motion, joints):
            start, stop = run.start, run.stop
            order = motion.rotation_order(joints[start])
            refs = None if heading else references[start:stop]
            if refs is not None and np.all(refs == np.array([0.0, 0.0, 0.0, 1.0])):
                refs = None
            out.append(
                RotationBlock(
                    heading=heading,
                    order=order,
                    start=int(cols[start, 0]),
                    width=cols.shape[1],
                    references=refs,
                    value_cols=np.array(
                        [motion.rotation_columns(j) for j in joints[start:stop]], dtype=np.int64
                    ),
                )
            )
    return tuple(out)


def _order_runs(motion: Motion, joints: list[int]) -> list[slice]:
    """Runs of consecutive joints (sorted by order) that share an Euler order."""
    runs = []
    start = 0
    while start < len(joints):
        stop = start + 1
        order = motion.rotation_order(joints[start])
        while stop < len(joints) and motion.rotation_order(joints[stop]) == order:
            stop += 1
        runs.append(slice(start, stop))
        start = stop
    return runs
