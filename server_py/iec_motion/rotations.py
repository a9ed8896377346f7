"""Rotation maths, vectorised over any leading shape.

Conventions: quaternions are scalar-last (x, y, z, w), as in scipy.spatial.transform.
Euler angles are degrees, composed intrinsically in the order given, exactly as BVH lists
its channels: order "ZYX" means R = Rz @ Ry @ Rx.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_AXES = "XYZ"


def _check_order(order: str) -> str:
    order = order.upper()
    if len(order) != 3 or any(axis not in _AXES for axis in order):
        raise ValueError(f"Euler order must be three of X, Y, Z (such as 'ZYX'), got {order!r}")
    return order


def _flat(a: np.ndarray, width: int) -> tuple[np.ndarray, tuple[int, ...]]:
    a = np.asarray(a, dtype=np.float64)
    if a.shape[-1:] != (width,):
        raise ValueError(f"expected a last axis of size {width}, got shape {a.shape}")
    return a.reshape(-1, width), a.shape[:-1]


def _elementary(axis: str, radians: np.ndarray) -> np.ndarray:
    c, s = np.cos(radians), np.sin(radians)
    m = np.zeros(radians.shape + (3, 3))
    i = _AXES.index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def euler_to_matrix(degrees: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) angles in the listed order -> (..., 3, 3) rotation matrices."""
    order = _check_order(order)
    radians = np.deg2rad(np.asarray(degrees, dtype=np.float64))
    m = _elementary(order[0], radians[..., 0])
    m = m @ _elementary(order[1], radians[..., 1])
    return m @ _elementary(order[2], radians[..., 2])


def euler_to_quat(degrees: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) angles in the listed order -> (..., 4) unit quaternions."""
    order = _check_order(order)
    flat, lead = _flat(degrees, 3)
    # Intrinsic composition (the BVH convention) of the three elementary quaternions,
    # first axis first: what scipy's Rotation.from_euler(order.upper()) computes, bit
    # for bit (tested), at a tenth of its time in scipy 1.17 (about 5 us a rotation
    # there: 11 of the 18 s of putting a 200-clip archive onto its reference skeleton).
    half = np.deg2rad(flat) / 2.0
    c, s = np.cos(half), np.sin(half)
    q = None
    for n, axis in enumerate(order):
        e = np.zeros((len(flat), 4))
        e[:, 3] = c[:, n]
        e[:, _AXES.index(axis)] = s[:, n]
        q = e if q is None else quat_mul(q, e)
    assert q is not None
    return q.reshape(lead + (4,))


def quat_to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3) angles in degrees, each within [-180, 180].

    At gimbal lock (middle angle +-90) the whole remaining turn goes to the first angle.
    """
    order = _check_order(order)
    q = np.asarray(q, dtype=np.float64)
    angles = quat_to_euler_c(q[..., 0], q[..., 1], q[..., 2], q[..., 3], order)
    return np.rad2deg(np.stack(angles, axis=-1))


def _rotation() -> Any:
    """scipy's Rotation, imported when first used: importing scipy.spatial takes most
    of a worker's start (an upload worker, which parses BVH text, never needs it)."""
    from scipy.spatial.transform import Rotation

    return Rotation


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    flat, lead = _flat(q, 4)
    return _rotation().from_quat(flat).as_matrix().reshape(lead + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    lead = m.shape[:-2]
    return _rotation().from_matrix(m.reshape(-1, 3, 3)).as_quat().reshape(lead + (4,))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a), broadcasting."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_inv(q: np.ndarray) -> np.ndarray:
    """Inverse of unit quaternions (the conjugate)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4), broadcasting."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    return q / np.where(norm == 0.0, 1.0, norm)


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation from q0 (t=0) to q1 (t=1) along the shorter arc."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    # q and -q are the same rotation: flip to the same hemisphere or the blend takes the
    # long way round.
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Unit quaternions -> rotation vectors (axis * angle, radians, angle in [0, pi]),
    shape (..., 3): scipy's as_rotvec, in numpy (scipy's took 2.7 us a quaternion, half
    of an Edit session's preparation)."""
    flat, lead = _flat(q, 4)
    flat = flat / np.linalg.norm(flat, axis=-1, keepdims=True)
    flat = np.where(flat[:, 3:] < 0.0, -flat, flat)  # q and -q: the same rotation
    angle = 2.0 * np.arctan2(np.linalg.norm(flat[:, :3], axis=-1), flat[:, 3])
    small = angle <= 1e-3  # angle / sin(angle / 2) by its series there, as scipy does
    a2 = angle * angle
    series = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    scale = np.where(small, series, angle / np.sin(np.where(small, 1.0, angle) / 2.0))
    return (scale[:, None] * flat[:, :3]).reshape(lead + (3,))


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) -> unit quaternions (..., 4)."""
    r = np.asarray(rotvec, dtype=np.float64)
    return np.stack(rotvec_to_quat_c(r[..., 0], r[..., 1], r[..., 2]), axis=-1)


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along `axis` so that each quaternion shares a hemisphere with the last.

    Needed before filtering or interpolating quaternion tracks over time.
    """
    q = np.moveaxis(np.asarray(q, dtype=np.float64), axis, 0).copy()
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def continuous_rotvec(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Rotation vectors along `axis` without the jumps of a wrapped angle.

    scipy's rotation vectors keep the angle within [0, pi], so a track that turns past pi
    jumps to the opposite axis. Each frame may instead take angle + 2*pi*k about its
    axis (the same rotation; both signs of the axis give the same set of vectors);
    choosing the k nearest the previous frame keeps a spinning joint's track smooth,
    which is what filtering it (the Edit engine) needs. exp() of the result gives back
    the same rotations.

    The nearest of the vectors (angle + 2*pi*k) * axis to the previous frame's p is the
    one whose length is nearest p's projection on the axis, so the rule is a recurrence
    on one number per joint: s = angle + 2*pi * rint((s_prev * cos_axes - angle) / 2*pi).
    At (numerically) the identity the axis is arbitrary: the previous frame's is kept,
    so a spin through a full turn stays on its track instead of falling back to 0.
    """
    r = np.moveaxis(quat_log(q), axis, 0)
    shape = r.shape
    r = r.reshape(len(r), -1, 3)
    n = len(r)
    angle = np.linalg.norm(r, axis=-1)
    unit = r / np.where(angle == 0.0, 1.0, angle)[..., None]
    turned = angle >= 1e-12
    turned[0] = True
    last = np.maximum.accumulate(np.where(turned, np.arange(n)[:, None], 0), axis=0)
    unit = np.take_along_axis(unit, last[..., None], axis=0)
    a = np.where(turned, angle, 0.0)
    cos = np.sum(unit[1:] * unit[:-1], axis=-1)  # between each frame's axis and the last
    two_pi = 2.0 * np.pi
    # A usual track has few turns and axes that change little between frames: each
    # frame's turn count is then the last one's plus the step's nearest whole turn, for
    # all frames at once. That is checked against the rule itself (the same arithmetic
    # as the loop below); from the first frame where it does not hold, frame by frame.
    turns = np.zeros_like(a)
    turns[1:] = np.cumsum(np.rint((a[:-1] * cos - a[1:]) / two_pi), axis=0)
    s = turns * two_pi + a
    ruled = np.rint((s[:-1] * cos - a[1:]) / two_pi)
    wrong = np.flatnonzero((ruled != turns[1:]).any(axis=-1))
    for i in range(int(wrong[0]) + 1 if wrong.size else n, n):
        step = s[i]
        np.multiply(s[i - 1], cos[i - 1], out=step)
        step -= a[i]
        step /= two_pi
        np.rint(step, out=step)
        step *= two_pi
        step += a[i]
    # Frames left as they were keep scipy's vector exactly.
    out = np.where(((s == a) & turned)[..., None], r, s[..., None] * unit)
    return np.moveaxis(out.reshape(shape), 0, axis)


def unwrap_degrees(angles: np.ndarray, axis: int = 0) -> np.ndarray:
    """Remove 360 degree jumps along `axis` (Euler tracks that wrap at +-180)."""
    angles = np.moveaxis(np.array(angles, dtype=np.float64), axis, 0)
    if len(angles) > 1:
        turns = np.rint(np.diff(angles, axis=0) / 360.0)
        angles[1:] -= 360.0 * np.cumsum(turns, axis=0)
    return np.moveaxis(angles, 0, axis)


def yaw_quat(radians: np.ndarray, up: int = 1) -> np.ndarray:
    """Quaternions turning by `radians` about the up axis (0=x, 1=y, 2=z)."""
    radians = np.asarray(radians, dtype=np.float64)
    q = np.zeros(radians.shape + (4,))
    q[..., up] = np.sin(radians / 2.0)
    q[..., 3] = np.cos(radians / 2.0)
    return q


# ------------------------------------------- component-wise (the fast paths)
#
# Plain numpy on component arrays: converting candidates back to Euler channels is the
# hot path of the engines, and scipy's Rotation objects are ~5x slower there.

Quat = tuple[Any, Any, Any, Any]  # x, y, z, w component arrays (or scalars)
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def rotvec_to_quat_c(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> Quat:
    theta = np.sqrt(x * x + y * y + z * z)
    # sin(theta/2)/theta, with its series near zero where the division loses precision.
    small = theta < 1e-6
    scale = np.where(small, 0.5 - theta * theta / 48.0, np.sin(0.5 * theta) / (theta + small))
    return x * scale, y * scale, z * scale, np.cos(0.5 * theta)


def quat_mul_c(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b on components."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_to_euler_c(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, w: np.ndarray, order: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsic Euler angles (radians) in the listed order, R = R_1 @ R_2 @ R_3."""
    i, j, k = (_AXIS[a] for a in order)
    parity = 1.0 if (j - i) % 3 == 1 else -1.0  # XYZ, YZX, ZXY are cyclic
    xyz = (x, y, z)

    def m(row: int, col: int) -> np.ndarray:
        if row == col:
            u, v = [(y, z), (x, z), (x, y)][row]
            return 1.0 - 2.0 * (u * u + v * v)
        # 2 (v_row v_col -+ w v_other): minus when (row, col) runs in cyclic order.
        sign = -1.0 if (col - row) % 3 == 1 else 1.0
        return 2.0 * (xyz[row] * xyz[col] + sign * w * xyz[3 - row - col])

    r_ii, r_ij = m(i, i), m(i, j)
    cos_b = np.hypot(r_ii, r_ij)
    b = np.arctan2(parity * m(i, k), cos_b)
    a = np.arctan2(-parity * m(j, k), m(k, k))
    c = np.arctan2(-parity * r_ij, r_ii)
    lock = cos_b < 1e-9
    if np.any(lock):
        # Gimbal lock: only a + c (or a - c) is defined; put it all in the first angle.
        a = np.where(lock, np.arctan2(parity * m(k, j), m(j, j)), a)
        c = np.where(lock, 0.0, c)
    return a, b, c
