"""Motion utilities: resampling, up axis, units, T-pose, wire positions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mocap import FILES, MANIFEST, MOCAP, rel

from iec_motion import bvh, ops
from iec_motion import rotations as rot


def two_frame_clip(z0: float, z1: float, x0: float = 0.0, x1: float = 10.0) -> bvh.Motion:
    return bvh.loads(
        "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n"
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
        "End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n"
        f"{x0} 0 0 {z0} 0 0\n{x1} 0 0 {z1} 0 0\n"
    )


# ----------------------------------------------------------------------- resample


def test_resample_down_keeps_every_fourth_frame() -> None:
    m = bvh.load(MOCAP / "cmu" / "mb" / "02_01.bvh")
    r = ops.resample(m, 4 * m.frame_time)
    assert r.frame_time == 4 * m.frame_time
    assert r.num_frames == (m.num_frames - 1) // 4 + 1
    np.testing.assert_allclose(r.positions(), m.positions()[::4], atol=1e-6)


def test_resample_interpolates_rotations_on_the_short_arc() -> None:
    # 170 -> -170 degrees about Z is a 20 degree turn through 180; an Euler lerp would
    # swing the long way through 0.
    m = two_frame_clip(170.0, -170.0)
    r = ops.resample(m, 0.05)
    assert r.num_frames == 3
    q = r.local_rotations()[1, 0]
    expected = rot.euler_to_quat(np.array([180.0, 0.0, 0.0]), "ZYX")
    assert abs(abs(np.dot(q, expected)) - 1.0) < 1e-9
    # Translations are linear.
    np.testing.assert_allclose(r.local_translations()[1, 0], [5.0, 0.0, 0.0])
    np.testing.assert_allclose(r.positions()[1, 1], [5.0, -1.0, 0.0], atol=1e-9)


def test_resample_up_between_real_rates() -> None:
    m = bvh.load(MOCAP / "fair" / "dab.bvh")  # 30 fps
    r = ops.resample(m, 1.0 / 120.0)
    assert r.frame_time == 1.0 / 120.0
    span = (m.num_frames - 1) * m.frame_time
    assert (r.num_frames - 1) * r.frame_time <= span + 1e-9
    assert r.num_frames > 3.9 * (m.num_frames - 1)
    np.testing.assert_allclose(r.positions()[0], m.positions()[0], atol=1e-9)
    with pytest.raises(ValueError):
        ops.resample(m, 0.0)


# ------------------------------------------------------------ up axis, height, units


@pytest.mark.parametrize(
    "path",
    FILES,
    ids=rel,
)
def test_up_axis_and_height(path: Path) -> None:
    m = bvh.load(path)
    expected = "+Z" if rel(path).startswith("fair/") else "+Y"
    assert ops.up_axis(m) == expected
    if rel(path) in MANIFEST:
        assert MANIFEST[rel(path)]["up_axis_frame0"] == expected
    h = ops.height(m)
    metres = h * ops.metres_per_unit(m)
    low = 0.9 if "child" in rel(path) else 1.1  # test_skeleton checks the quirks' truths
    assert low < metres < 1.9, (h, metres)


def test_units_by_family() -> None:
    def factor(name: str) -> float:
        return ops.metres_per_unit(bvh.load(MOCAP / name))

    assert factor("cmu/mb/01_01.bvh") == pytest.approx(0.056444, rel=1e-4)
    assert factor("cmu/max/131_01.bvh") == ops.CMU_UNIT_METRES
    assert factor("cmu/daz/01_01.bvh") == 0.01
    # the Daz figure scaled by 1/128 (1.2 units tall, as some archives have it): metres
    daz = bvh.load(MOCAP / "cmu" / "daz" / "85_02.bvh")
    small = bvh.loads(bvh.dumps(ops.scaled(daz, 1 / 128)))  # written as a file of its own
    assert ops.metres_per_unit(small) == 1.0
    # a scaled motion itself keeps its size in metres: the unit is what changed
    assert ops.metres_per_unit(ops.scaled(daz, 1 / 128)) == pytest.approx(1.28)
    fair = bvh.load(MOCAP / "fair" / "zombie.bvh")  # unknown units: a nominal 1.7 m
    assert ops.height(fair) * ops.metres_per_unit(fair) == pytest.approx(1.7)


def test_to_metres_scales_positions() -> None:
    m = bvh.load(MOCAP / "cmu" / "daz" / "85_02.bvh")
    np.testing.assert_allclose(ops.to_metres(m).positions(), m.positions() * 0.01, atol=1e-9)


@pytest.mark.parametrize("name", ["dab", "wave_hello"])
def test_to_y_up_rotates_a_z_up_motion_as_a_whole(name: str) -> None:
    m = bvh.load(MOCAP / "fair" / f"{name}.bvh")
    y = ops.to_y_up(m)
    assert ops.up_axis(y) == "+Y"
    assert y.channels == m.channels and y.joint_names == m.joint_names
    p, q = m.positions(), y.positions()
    # Z-up (x, y, z) -> Y-up (x, z, -y)
    np.testing.assert_allclose(q, np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1), atol=1e-6)
    head = m.joint_index("Head")
    assert (q[:, head, 1] > q[:, 0, 1]).all()  # the head is above the hips, every frame
    # Still a valid BVH motion: it writes and reads back to the same positions.
    np.testing.assert_allclose(bvh.loads(bvh.dumps(y)).positions(), q, atol=1e-5)
    assert ops.to_y_up(y) is y


# ----------------------------------------------------------------------- T-pose


@pytest.mark.parametrize(
    "path",
    FILES,
    ids=rel,
)
def test_tpose_detected_exactly_on_the_motionbuilder_files(path: Path) -> None:
    m = bvh.load(path)
    # quirks/*/85_02 (cmu/daz/85_02 at 30 fps) open with the source's settling glitch,
    # 14 degrees in one frame then smooth: dropped like a bind pose, which is harmless.
    glitch = rel(path).startswith("quirks/") and path.stem == "85_02"
    assert ops.has_tpose(m) == (rel(path).startswith("cmu/mb/") or glitch)


def test_drop_tpose_removes_frame_zero_only() -> None:
    m = bvh.load(MOCAP / "cmu" / "mb" / "01_01.bvh")
    d = ops.drop_tpose(m)
    assert d.num_frames == m.num_frames - 1
    np.testing.assert_array_equal(d.values, m.values[1:])
    assert not ops.has_tpose(d)
    assert ops.drop_tpose(d) is d
    assert ops.drop_tpose(d, force=True).num_frames == d.num_frames - 1


# ------------------------------------------------------------------------- wire


@pytest.mark.parametrize("name", ["cmu/mb/02_01", "cmu/daz/143_04", "fair/zombie"])
def test_wire_positions_are_metres_and_y_up(name: str) -> None:
    m = ops.drop_tpose(bvh.load(MOCAP / f"{name}.bvh"))
    w = ops.wire_positions(m)
    assert w.dtype == np.float32 and w.shape == (m.num_frames, m.num_joints, 3)
    tall = w[..., 1].max(axis=1) - w[..., 1].min(axis=1)
    assert 1.0 < float(np.median(tall)) < 2.0  # a standing person, in metres
    assert float(np.median(w[..., 1].min(axis=1))) < 0.3  # feet near the ground
