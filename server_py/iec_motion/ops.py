"""Motion utilities the engines need: resampling, up axis, units, T-pose removal, and the
positions the service streams. The choices (heuristics, thresholds) are in
docs/motion-core.md.
"""

from __future__ import annotations

import numpy as np

from . import rotations as rot
from . import skeleton
from .kinematics import positions_from_channels
from .motion import Motion

__all__ = [
    "CMU_UNIT_METRES",
    "drop_tpose",
    "has_tpose",
    "height",
    "metres_per_unit",
    "resample",
    "scaled",
    "to_metres",
    "to_wire",
    "to_y_up",
    "up_axis",
    "wire_positions",
]

CMU_UNIT_METRES = skeleton.CMU_UNIT_METRES
NOMINAL_HEIGHT_M = skeleton.NOMINAL_HEIGHT_M


# -------------------------------------------------------------------------- resampling


def resample(motion: Motion, frame_time: float) -> Motion:
    """The motion at a new frame time, over the same span of time.

    Rotations are interpolated with quaternion slerp (never Euler lerp: the files carry
    angles past +-1000 degrees and per-joint orders), translations linearly. Frame 0 is
    kept; the last new frame is the last one that falls within the original span.
    """
    frame_time = float(frame_time)
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise ValueError(f"frame_time must be a positive number of seconds, got {frame_time}")
    f = motion.num_frames
    if f < 2:
        return motion.with_values(motion.values, frame_time=frame_time)
    span = (f - 1) * motion.frame_time
    count = int(np.floor(span / frame_time + 1e-9)) + 1
    t = np.arange(count) * frame_time / motion.frame_time  # in source frames
    i0 = np.minimum(np.floor(t).astype(np.int64), f - 2)
    a = t - i0
    q = rot.make_continuous(motion.local_rotations(), axis=0)
    rotations = rot.quat_slerp(q[i0], q[i0 + 1], np.broadcast_to(a[:, None], q[i0].shape[:2]))
    tr = motion.local_translations()
    translations = tr[i0] * (1.0 - a)[:, None, None] + tr[i0 + 1] * a[:, None, None]
    return motion.with_pose(rotations, translations, frame_time=frame_time)


# ---------------------------------------------------------------- up axis, height, units
#
# Read from the animation by the skeleton package (one home for skeleton analysis); a motion the
# library loaded carries the facts it was read with (skeleton.stamp), so what engines
# derive from it keeps them.


def up_axis(motion: Motion) -> str:
    """The file's up axis as read from the animation: "+Y", "+Z", "-X", ..."""
    return skeleton.facts(motion).up_axis


def height(motion: Motion) -> float:
    """Standing height in file units: the median over frames of the skeleton's extent
    along its up axis (feet to head top)."""
    return skeleton.facts(motion).height


def metres_per_unit(motion: Motion) -> float:
    """Scale factor from file units to metres (skeleton.guess_unit, or as stated)."""
    return skeleton.facts(motion).metres_per_unit


def scaled(motion: Motion, factor: float) -> Motion:
    """The motion with every length (offsets and position channels) multiplied."""
    values = motion.values.copy()
    for j in range(motion.num_joints):
        for col, _axis in motion.position_columns(j):
            values[:, col] *= factor
    before = skeleton.facts(motion)
    out = motion.with_values(values)
    out.offsets = motion.offsets * factor
    return skeleton.restamp(
        out,
        before,
        height=before.height * factor,
        metres_per_unit=before.metres_per_unit / factor,
    )


def to_metres(motion: Motion) -> Motion:
    out = scaled(motion, metres_per_unit(motion))
    return skeleton.restamp(out, skeleton.facts(out), unit="m", metres_per_unit=1.0)


def _to_y(up: str) -> np.ndarray:
    """(3, 3) rotation taking the signed axis `up` onto +Y."""
    k, sign = skeleton.parse_axis(up)
    v = np.zeros(3)
    v[k] = sign
    y = np.array([0.0, 1.0, 0.0])
    if v @ y > 0.5:
        return np.eye(3)
    if v @ y < -0.5:  # upside down: half a turn about X
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross(v, y)  # a quarter turn about v x Y
    axis /= np.linalg.norm(axis)
    vx = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + vx + vx @ vx


def to_y_up(motion: Motion) -> Motion:
    """A Y-up motion. Any other up axis is turned onto +Y as a whole (+Z: -90 degrees
    about X): every OFFSET and position channel is rotated and every local rotation
    conjugated (q -> R q R^-1), so world positions turn by R and the result is still an
    ordinary BVH motion with the same channel layout. Y-up motions come back unchanged."""
    before = skeleton.facts(motion)
    if before.up_axis == "+Y":
        return motion
    m = _to_y(before.up_axis)
    q = rot.matrix_to_quat(m)
    rotations = rot.quat_mul(rot.quat_mul(q, motion.local_rotations()), rot.quat_inv(q))
    translations = motion.local_translations() @ m.T
    out = motion.with_pose(rotations, translations)
    out.offsets = motion.offsets @ m.T
    return skeleton.restamp(out, before, up_axis="+Y")


# -------------------------------------------------------------------------- T-pose


def _frame_jumps(motion: Motion, frames: int) -> np.ndarray:
    """Mean joint rotation angle (degrees) between consecutive frames, for the first
    `frames` frames; only joints that have rotation channels count."""
    q = motion.local_rotations()[:frames]
    has_rot = np.array([bool(motion.rotation_order(j)) for j in range(motion.num_joints)])
    if not has_rot.any() or len(q) < 2:
        return np.zeros(max(len(q) - 1, 0))
    q = q[:, has_rot]
    dots = np.abs(np.sum(q[1:] * q[:-1], axis=-1)).clip(0.0, 1.0)
    return np.rad2deg(2.0 * np.arccos(dots)).mean(axis=1)


def has_tpose(motion: Motion, *, min_jump_deg: float = 12.0, ratio: float = 8.0) -> bool:
    """Whether frame 0 is a synthetic bind pose: the mean joint rotation jump from frame 0
    to 1 is large (the CMU MotionBuilder conversions jump 85-175 degrees on the limbs) and
    many times the typical jump between the following frames."""
    if motion.num_frames < 3:
        return False
    jumps = _frame_jumps(motion, min(motion.num_frames, 121))
    typical = float(np.median(jumps[1:]))
    return bool(jumps[0] >= min_jump_deg and jumps[0] >= ratio * max(typical, 1e-3))


def drop_tpose(motion: Motion, *, force: bool = False) -> Motion:
    """The motion without its T-pose frame 0 (if it has one, or always with force=True)."""
    if motion.num_frames >= 2 and (force or has_tpose(motion)):
        return motion.slice_frames(1)
    return motion


# ------------------------------------------------------------------------ the wire


def wire_positions(motion: Motion) -> np.ndarray:
    """(F, J, 3) float32 world positions in metres, Y-up: what the service streams."""
    return to_wire(motion, posed_for_wire(motion, motion.values)).astype(np.float32)


def posed_for_wire(motion: Motion, values: np.ndarray) -> np.ndarray:
    """(F, J, 3) world positions, in file space, of channel `values` on `motion`'s
    skeleton, at the wire's accuracy: the local rotations are built in float32
    (kinematics.positions_from_channels' rotation_dtype), 2-4x faster, and their error
    (~2e-7 m measured on the library) is below what float32 positions resolve anyway."""
    return positions_from_channels(
        motion.parents, motion.offsets, motion.channels, values, rotation_dtype=np.float32
    )


def to_wire(motion: Motion, vectors: np.ndarray) -> np.ndarray:
    """(..., 3) float64 vectors in `motion`'s file space (positions or bone vectors) in
    metres, Y-up: the transform wire_positions applies, for other vectors (the service's
    bone vectors) without running FK."""
    f = skeleton.facts(motion)
    if f.up_axis != "+Y":
        vectors = vectors @ _to_y(f.up_axis).T
    return vectors * f.metres_per_unit
