"""Motion utilities the engines need: resampling, up axis, units, T-pose removal, and the
positions the service streams. The choices (heuristics, thresholds) are in
docs/motion-core.md.
"""

from __future__ import annotations

import numpy as np

from . import rotations as rot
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

#: CMU FAQ: multiply by (1.0/0.45) * 2.54 / 100 to get metres.
CMU_UNIT_METRES = (1.0 / 0.45) * 2.54 / 100.0
#: Height assumed for a skeleton in unknown units.
NOMINAL_HEIGHT_M = 1.7

# Rotating Z-up to Y-up: -90 degrees about X takes +Z to +Y (and +Y to -Z).
_Z_TO_Y = np.array([-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])
_Z_TO_Y_MATRIX = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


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


def up_axis(motion: Motion) -> str:
    """ "y" or "z": the axis the skeleton's bones mostly run along in its rest pose.

    In a rest pose (T-pose, A-pose or arms down) legs, spine and neck, which together are
    longer than both arms, lie along the up axis, so the summed |OFFSET| per axis picks it
    out even when the arms are spread sideways.
    """
    extent = np.abs(motion.offsets[motion.parents >= 0]).sum(axis=0)
    return "z" if extent[2] > extent[1] else "y"


def _up_index(motion: Motion) -> int:
    return 2 if up_axis(motion) == "z" else 1


def height(motion: Motion) -> float:
    """Standing height in file units: the rest pose's extent along the up axis (End Sites
    included, so from the toe tips to the head top)."""
    rest = motion.rest_positions()
    axis = _up_index(motion)
    return float(rest[:, axis].max() - rest[:, axis].min()) if len(rest) else 0.0


def metres_per_unit(motion: Motion) -> float:
    """Scale factor from file units to metres, guessed from the skeleton's height.

    CMU's scaled inches (skeletons 20-32 units tall) x0.056444; centimetres (100-250)
    x0.01; millimetres (1000-2500) x0.001; metres (0.8-2.5) x1; anything else is scaled
    to a nominal 1.7 m person.
    """
    h = height(motion)
    if not (np.isfinite(h) and h > 0):
        return 1.0
    if 0.8 <= h <= 2.5:
        return 1.0
    if 20.0 <= h <= 32.0:
        return CMU_UNIT_METRES
    if 100.0 <= h <= 250.0:
        return 0.01
    if 1000.0 <= h <= 2500.0:
        return 0.001
    return NOMINAL_HEIGHT_M / h


def scaled(motion: Motion, factor: float) -> Motion:
    """The motion with every length (offsets and position channels) multiplied."""
    values = motion.values.copy()
    for j in range(motion.num_joints):
        for col, _axis in motion.position_columns(j):
            values[:, col] *= factor
    out = motion.with_values(values)
    out.offsets = motion.offsets * factor
    return out


def to_metres(motion: Motion) -> Motion:
    return scaled(motion, metres_per_unit(motion))


def to_y_up(motion: Motion) -> Motion:
    """A Y-up motion. A Z-up one is turned -90 degrees about X as a whole: every OFFSET
    and position channel is rotated and every local rotation conjugated (q -> R q R^-1),
    so world positions turn by R, the rest pose is Y-up too (up_axis() then says "y"),
    and the result is still an ordinary BVH motion with the same channel layout.
    Y-up motions come back unchanged."""
    if up_axis(motion) == "y":
        return motion
    rotations = rot.quat_mul(rot.quat_mul(_Z_TO_Y, motion.local_rotations()), rot.quat_inv(_Z_TO_Y))
    translations = motion.local_translations() @ _Z_TO_Y_MATRIX.T
    out = motion.with_pose(rotations, translations)
    out.offsets = motion.offsets @ _Z_TO_Y_MATRIX.T
    return out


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
    """(F, J, 3) float32 world positions in metres, Y-up: what the service streams.

    The local rotations are built in float32 (kinematics.positions_from_channels'
    rotation_dtype): 2-4x faster, and its error (~2e-7 m measured on the library) is
    below what float32 positions resolve anyway."""
    positions = positions_from_channels(
        motion.parents, motion.offsets, motion.channels, motion.values, rotation_dtype=np.float32
    )
    return to_wire(motion, positions).astype(np.float32)


def to_wire(motion: Motion, vectors: np.ndarray) -> np.ndarray:
    """(..., 3) float64 vectors in `motion`'s file space (positions or bone offsets) in
    metres, Y-up: the transform wire_positions applies, for other vectors (the service's
    rest offsets) without running FK."""
    if up_axis(motion) == "z":
        vectors = vectors @ _Z_TO_Y_MATRIX.T
    return vectors * metres_per_unit(motion)
