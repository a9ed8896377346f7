"""Rotation maths against scipy's independent implementation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from iec_motion import rotations as rot

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def random_quats(n: int, seed: int) -> np.ndarray:
    return rot.quat_normalize(np.random.default_rng(seed).normal(size=(n, 4)))


@pytest.mark.parametrize("order", ORDERS)
def test_euler_to_matrix_is_intrinsic_in_listed_order(order: str) -> None:
    angles = np.random.default_rng(0).uniform(-1500, 1500, (500, 3))
    ours = rot.euler_to_matrix(angles, order)
    # Upper-case axes are intrinsic in scipy, the BVH convention.
    ref = Rotation.from_euler(order, angles, degrees=True).as_matrix()
    assert np.allclose(ours, ref, atol=1e-12)
    assert np.allclose(rot.quat_to_matrix(rot.euler_to_quat(angles, order)), ref, atol=1e-12)


@pytest.mark.parametrize("order", ORDERS + ["XYX", "ZYZ"])
def test_euler_to_quat_is_scipys_bit_for_bit(order: str) -> None:
    # The same quaternions, signs included: cached features and tables built with
    # scipy's from_euler stay valid.
    angles = np.random.default_rng(5).uniform(-1500, 1500, (2000, 3))
    ref = Rotation.from_euler(order, angles, degrees=True).as_quat()
    assert np.array_equal(rot.euler_to_quat(angles, order), ref)
    assert rot.euler_to_quat(angles.reshape(40, 50, 3), order).shape == (40, 50, 4)


@pytest.mark.parametrize("order", ORDERS)
def test_quat_to_euler_round_trips_including_gimbal_lock(order: str) -> None:
    q = random_quats(2000, 1)
    lock = np.array([[10.0, 90.0, 5.0], [20.0, -90.0, -40.0], [-30, 90, 60], [170, -90, 0]])
    q = np.concatenate([q, rot.euler_to_quat(lock, order)])
    angles = rot.quat_to_euler(q, order)
    assert np.all(np.abs(angles) <= 180.0 + 1e-9)
    ref = Rotation.from_quat(q).as_matrix()
    assert np.abs(rot.euler_to_matrix(angles, order) - ref).max() < 1e-7
    # Away from the lock the angles themselves are scipy's.
    away = np.abs(angles[:2000, 1]) < 85.0
    scipy_angles = Rotation.from_quat(q[:2000]).as_euler(order, degrees=True)
    assert np.allclose(angles[:2000][away], scipy_angles[away], atol=1e-7)


def test_quat_exp_and_log_match_scipy() -> None:
    rng = np.random.default_rng(2)
    r = rng.normal(size=(1000, 3)) * rng.choice([1e-9, 1e-4, 1.0, 3.0], size=(1000, 1))
    q = rot.quat_exp(r)
    ref = Rotation.from_rotvec(r).as_quat()
    assert np.allclose(np.abs(np.sum(q * ref, axis=-1)), 1.0, atol=1e-12)
    assert np.allclose(rot.quat_log(q), Rotation.from_quat(q).as_rotvec(), atol=1e-12)


def test_quat_mul_composes_like_matrices() -> None:
    a, b = random_quats(100, 3), random_quats(100, 4)
    m = rot.quat_to_matrix(rot.quat_mul(a, b))
    assert np.allclose(m, rot.quat_to_matrix(a) @ rot.quat_to_matrix(b), atol=1e-12)
    v = np.random.default_rng(5).normal(size=(100, 3))
    assert np.allclose(rot.quat_rotate(a, v), np.einsum("nij,nj->ni", rot.quat_to_matrix(a), v))


def test_slerp_takes_the_short_arc() -> None:
    q0 = rot.euler_to_quat(np.array([0.0, 0.0, 0.0]), "ZYX")
    q1 = -rot.euler_to_quat(np.array([170.0, 0.0, 0.0]), "ZYX")  # same rotation, flipped
    mid = rot.quat_slerp(q0, q1, 0.5)
    assert np.allclose(rot.quat_to_euler(mid, "ZYX"), [85.0, 0.0, 0.0], atol=1e-9)


def test_unwrap_degrees_removes_wraps_only() -> None:
    true = np.cumsum(np.random.default_rng(6).uniform(-20, 20, (300, 2)), axis=0)
    wrapped = (true + 180.0) % 360.0 - 180.0
    un = rot.unwrap_degrees(wrapped, axis=0)
    assert np.allclose(un - un[0], true - true[0])
    assert np.allclose(rot.unwrap_degrees(wrapped.T, axis=1), un.T)


def test_continuous_rotvec_follows_several_turns() -> None:
    yaw = np.linspace(0.0, 1440.0, 400)
    q = rot.euler_to_quat(np.stack([yaw, np.zeros_like(yaw), np.zeros_like(yaw)], -1), "ZYX")
    r = rot.continuous_rotvec(q)
    assert np.abs(np.diff(r, axis=0)).max() < 0.1  # 3.6 degrees a frame, no jumps
    assert np.isclose(np.linalg.norm(r[-1]), np.deg2rad(1440.0), atol=1e-6)
    assert np.allclose(np.abs(np.sum(rot.quat_exp(r) * q, axis=-1)), 1.0)


def greedy_rotvec(q: np.ndarray) -> np.ndarray:
    """continuous_rotvec's rule, frame by frame (as it was written before the all-frames
    pass): of the vectors (angle + 2*pi*k) * axis, either sign of the axis, the one
    nearest the previous frame's; at the identity the previous frame's axis."""
    r = Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(q.shape[:-1] + (3,))
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    unit = r / np.where(angle == 0.0, 1.0, angle)
    for i in range(1, len(r)):
        prev = r[i - 1]
        best = r[i]
        best_d = np.linalg.norm(best - prev, axis=-1, keepdims=True)
        prev_norm = np.linalg.norm(prev, axis=-1, keepdims=True)
        prev_unit = prev / np.where(prev_norm == 0.0, 1.0, prev_norm)
        unit[i] = np.where(angle[i] < 1e-12, prev_unit, unit[i])
        proj = np.sum(prev * unit[i], axis=-1, keepdims=True)
        for sign in (1.0, -1.0):
            base = angle[i] if sign > 0 else angle[i] - 2.0 * np.pi
            k = np.round((proj - base) / (2.0 * np.pi))
            cand = (base + 2.0 * np.pi * k) * unit[i]
            d = np.linalg.norm(cand - prev, axis=-1, keepdims=True)
            best = np.where(d < best_d, cand, best)
            best_d = np.minimum(d, best_d)
        r[i] = best
    return r


@pytest.mark.parametrize("seed", range(4))
def test_continuous_rotvec_is_the_frame_by_frame_rule(seed: int) -> None:
    """Smooth spins of many turns (the all-frames pass), noisy axes and jumps (the
    frame-by-frame rest), and stretches at the identity: the same vectors as the rule
    applied one frame at a time, to rounding."""
    rng = np.random.default_rng(seed)
    frames, joints = 400, 6
    spin = np.cumsum(rng.normal(0, 0.2, (frames, joints, 3)), axis=0)
    spin[:, :2] += np.linspace(0, 30, frames)[:, None, None] * rng.normal(size=(1, 2, 3))
    spin[150:190, 3] = 0.0
    spin[250:, 5] = rng.normal(0, 2.0, (frames - 250, 3))  # jumps: no track to follow
    q = rot.quat_exp(spin)
    ours = rot.continuous_rotvec(q)
    assert np.allclose(ours, greedy_rotvec(q), atol=1e-9)
    assert np.allclose(np.abs(np.sum(rot.quat_exp(ours) * q, axis=-1)), 1.0)


def test_quat_log_is_scipys_rotvec() -> None:
    q = random_quats(5000, 7)
    q[:20, :3] *= 1e-9  # near the identity (the series)
    q[20:40] *= -1.0  # the other sign: the same rotation
    ref = Rotation.from_quat(q).as_rotvec()
    assert np.allclose(rot.quat_log(q), ref, atol=1e-12)
