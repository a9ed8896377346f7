"""Forward kinematics against a straightforward joint-by-joint, frame-by-frame loop."""

from __future__ import annotations

import numpy as np
import pytest
from mocap import MOCAP
from scipy.spatial.transform import Rotation

from iec_motion import bvh
from iec_motion.kinematics import forward_kinematics, positions_from_channels


def reference(parents: np.ndarray, mats: np.ndarray, trans: np.ndarray) -> np.ndarray:
    frames, joints = trans.shape[:2]
    out = np.zeros((frames, joints, 3))
    for f in range(frames):
        world = [np.eye(4)] * joints
        for j in range(joints):
            m = np.eye(4)
            m[:3, :3] = mats[f, j]
            m[:3, 3] = trans[f, j]
            world[j] = m if parents[j] < 0 else world[parents[j]] @ m
            out[f, j] = world[j][:3, 3]
    return out


@pytest.fixture
def skeleton() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    parents = np.array([-1, 0, 1, 2, 1, 4, 0, 6, -1, 8])  # two roots, branches
    frames, joints = 5, len(parents)
    rots = Rotation.random(frames * joints, random_state=rng).as_quat().reshape(frames, joints, 4)
    trans = rng.normal(size=(frames, joints, 3))
    trans[:, 3] = 0.0  # a zero-length bone
    return parents, rots, trans


def test_quaternion_fk_matches_the_loop(skeleton: tuple[np.ndarray, ...]) -> None:
    parents, rots, trans = skeleton
    mats = Rotation.from_quat(rots.reshape(-1, 4)).as_matrix().reshape(rots.shape[:2] + (3, 3))
    pos, world = forward_kinematics(parents, rots, trans)
    np.testing.assert_allclose(pos, reference(parents, mats, trans), atol=1e-12)
    # World rotation of a leaf: the product down its chain.
    chain = mats[:, 0] @ mats[:, 1] @ mats[:, 2] @ mats[:, 3]
    got = Rotation.from_quat(world[:, 3].reshape(-1, 4)).as_matrix().reshape(chain.shape)
    np.testing.assert_allclose(got, chain, atol=1e-12)


def test_matrix_fk_matches_quaternion_fk(skeleton: tuple[np.ndarray, ...]) -> None:
    parents, rots, trans = skeleton
    mats = Rotation.from_quat(rots.reshape(-1, 4)).as_matrix().reshape(rots.shape[:2] + (3, 3))
    pos_q, _ = forward_kinematics(parents, rots, trans)
    pos_m, world_m = forward_kinematics(parents, mats, trans)
    np.testing.assert_allclose(pos_m, pos_q, atol=1e-12)
    assert world_m.shape == mats.shape


def test_children_must_follow_parents() -> None:
    with pytest.raises(ValueError):
        forward_kinematics(np.array([1, -1]), np.zeros((1, 2, 4)), np.zeros((1, 2, 3)))


@pytest.mark.parametrize(
    "name", ["cmu/mb/01_01", "cmu/max/131_01", "cmu/daz/85_02", "fair/dab", "fair/wave_hello"]
)
def test_positions_from_channels_match_motion_positions(name: str) -> None:
    m = bvh.load(MOCAP / f"{name}.bvh")
    fast = positions_from_channels(m.parents, m.offsets, m.channels, m.values)
    np.testing.assert_allclose(fast, m.positions(), atol=1e-9)


def test_positions_from_channels_odd_layouts() -> None:
    # Several roots, a joint with six channels, partial rotations, no rotation at all.
    text = (
        "HIERARCHY\nROOT a\n{\nOFFSET 1 2 3\nCHANNELS 2 Yposition Zrotation\n"
        "JOINT b\n{\nOFFSET 0 1 0\n"
        "CHANNELS 6 Xposition Yposition Zposition Xrotation Zrotation Yrotation\n"
        "End Site\n{\nOFFSET 0 0.5 0\n}\n}\n}\n"
        "ROOT c\n{\nOFFSET 5 0 0\nCHANNELS 0\nJOINT d\n{\nOFFSET 0 0 1\nCHANNELS 1 Xrotation\n"
        "End Site\n{\nOFFSET 0 0 1\n}\n}\n}\n"
        "MOTION\nFrames: 3\nFrame Time: 0.1\n"
        "0 0 0 0 0 0 0 0 0\n1 30 0 2 0 45 10 20 90\n-1 -30 3 0 1 -45 -10 5 -90\n"
    )
    m = bvh.loads(text)
    fast = positions_from_channels(m.parents, m.offsets, m.channels, m.values)
    np.testing.assert_allclose(fast, m.positions(), atol=1e-12)
    assert fast.shape == (3, 6, 3)
    np.testing.assert_allclose(fast[:, 3], [[5, 0, 0]] * 3)
