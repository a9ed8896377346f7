"""Laban features: end nodes on every real skeleton, hand-checked values on a synthetic
skeleton moving in known ways, invariances, and nearest neighbours on the real clips."""

from __future__ import annotations

import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mocap import FILES, MANIFEST, MOCAP, rel

from iec_motion import bvh, ops
from iec_motion.engines import laban
from iec_motion.engines.retrieve_index import CosineIndex, Normaliser, build_index
from iec_motion.library import Library
from iec_motion.motion import Motion

ALL_FILES = [rel(p) for p in FILES]

# ----------------------------------------------------------------- synthetic body

# Y-up, facing +Z, left = +X. (name, parent, offset); End Sites end in "_End".
_BODY = [
    ("Hips", -1, (0, 0, 0)),
    ("LeftUpLeg", 0, (0.1, -0.05, 0)),
    ("LeftLeg", 1, (0, -0.45, 0)),
    ("LeftFoot", 2, (0, -0.45, 0)),
    ("LeftToe", 3, (0, -0.05, 0.12)),
    ("LeftToe_End", 4, (0, 0, 0.05)),
    ("RightUpLeg", 0, (-0.1, -0.05, 0)),
    ("RightLeg", 6, (0, -0.45, 0)),
    ("RightFoot", 7, (0, -0.45, 0)),
    ("RightToe", 8, (0, -0.05, 0.12)),
    ("RightToe_End", 9, (0, 0, 0.05)),
    ("Spine", 0, (0, 0.2, 0)),
    ("Chest", 11, (0, 0.25, 0)),
    ("Neck", 12, (0, 0.15, 0)),
    ("Head", 13, (0, 0.1, 0)),
    ("Head_End", 14, (0, 0.15, 0)),
    ("LeftShoulder", 12, (0.05, 0.1, 0)),
    ("LeftArm", 16, (0.15, 0, 0)),
    ("LeftForeArm", 17, (0.3, 0, 0)),
    ("LeftHand", 18, (0.25, 0, 0)),
    ("LeftFinger", 19, (0.08, 0, 0)),
    ("LeftFinger_End", 20, (0.04, 0, 0)),
    ("RightShoulder", 12, (-0.05, 0.1, 0)),
    ("RightArm", 22, (-0.15, 0, 0)),
    ("RightForeArm", 23, (-0.3, 0, 0)),
    ("RightHand", 24, (-0.25, 0, 0)),
    ("RightFinger", 25, (-0.08, 0, 0)),
    ("RightFinger_End", 26, (-0.04, 0, 0)),
]
# Hand-computed from the offsets: end nodes relative to the hip midpoint (0, -0.05, 0).
_REL = {
    "head": (0.0, 0.75, 0.0),
    "left_hand": (0.75, 0.6, 0.0),
    "right_hand": (-0.75, 0.6, 0.0),
    "left_foot": (0.1, -0.9, 0.0),
    "right_foot": (-0.1, -0.9, 0.0),
}
SIZE = 0.75 + 0.9  # hip midpoint to head + hip to ankle


def body(
    root_positions: np.ndarray,
    frame_time: float,
    *,
    yaw: float = 0.0,
    scale: float = 1.0,
    z_up: bool = False,
    names: bool = True,
) -> Motion:
    """The synthetic body, rigid, its root at the given positions (Y-up coordinates)."""
    f = len(root_positions)
    offsets = np.array([o for _, _, o in _BODY], dtype=np.float64) * scale
    root = np.asarray(root_positions, dtype=np.float64) * scale
    rot = np.zeros((f, 3))  # Zrotation Xrotation Yrotation
    rot[:, 2] = yaw
    if z_up:  # turn everything +90 degrees about X: (x, y, z) -> (x, -z, y)
        turn = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        offsets = offsets @ turn.T
        root = root @ turn.T
        if yaw:
            raise ValueError("yaw with z_up is not needed here")
    chans: list[tuple[str, ...]] = []
    for i, (name, _, _) in enumerate(_BODY):
        if i == 0:
            chans.append(
                ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
            )
        elif name.endswith("_End"):
            chans.append(())
        else:
            chans.append(("Zrotation", "Xrotation", "Yrotation"))
    rest = np.zeros((f, 3 * (sum(1 for c in chans if c) - 1)))
    values = np.concatenate([root, rot, rest], axis=1)
    return Motion(
        name="synthetic",
        joint_names=[n if names else f"j{i}" for i, (n, _, _) in enumerate(_BODY)],
        parents=np.array([p for _, p, _ in _BODY]),
        offsets=offsets,
        is_end_site=np.array([n.endswith("_End") for n, _, _ in _BODY]),
        channels=chans,
        frame_time=frame_time,
        values=values,
    )


def feats(m: Motion, **kw: object) -> dict[str, float]:
    return dict(zip(laban.FEATURE_NAMES, laban.features(m, **kw).tolist(), strict=True))  # type: ignore[arg-type]


def group(f: dict[str, float], kind: str) -> np.ndarray:
    return np.array([f[f"{kind}_{n}"] for n in laban.NODE_ORDER])


def expected_shape() -> tuple[float, float, float]:
    rel = np.array(list(_REL.values()))
    table, door, wheel = np.sqrt((rel**2).mean(axis=0)) / SIZE
    return float(table), float(door), float(wheel)


# ------------------------------------------------------------ synthetic checks


def test_synthetic_end_nodes_and_size() -> None:
    m = body(np.zeros((4, 3)), 1 / 120)
    nodes = laban.end_nodes(m)
    assert nodes.names(m) == {
        "pelvis": "Hips",
        "chest": "Chest",
        "head": "Head",
        "left_hand": "LeftHand",
        "right_hand": "RightHand",
        "left_foot": "LeftFoot",
        "right_foot": "RightFoot",
        "left_hip": "LeftUpLeg",
        "right_hip": "RightUpLeg",
    }
    assert laban.body_size(m, nodes) == pytest.approx(SIZE)
    # without names: the same joints from topology and geometry alone
    anon = body(np.zeros((4, 3)), 1 / 120, names=False)
    assert laban.end_nodes(anon) == nodes


@pytest.mark.parametrize("smoothing", [0.0, 0.05])
def test_constant_velocity(smoothing: float) -> None:
    dt = 1 / 120
    t = np.arange(360) * dt
    v = np.array([0.6, 0.0, 0.8])  # 1 unit/s
    f = feats(body(t[:, None] * v, dt), smoothing=smoothing)
    np.testing.assert_allclose(group(f, "weight"), 1.0 / SIZE, rtol=1e-6)
    np.testing.assert_allclose(group(f, "space"), 0.0, atol=1e-9)
    np.testing.assert_allclose(group(f, "time"), 0.0, atol=1e-6)
    table, door, wheel = expected_shape()
    assert (f["table"], f["door"], f["wheel"]) == pytest.approx((table, door, wheel), abs=1e-9)
    assert table == pytest.approx(np.sqrt((2 * 0.75**2 + 2 * 0.1**2) / 5) / SIZE)


def test_circular_path_finite_differences() -> None:
    dt, r, w = 1 / 120, 0.5, np.pi  # two full turns in 4 s
    t = np.arange(480) * dt
    path = np.stack([r * np.cos(w * t), np.zeros_like(t), r * np.sin(w * t)], axis=1)
    f = feats(body(path, dt), smoothing=0.0)
    np.testing.assert_allclose(group(f, "weight"), r * w / SIZE, rtol=1e-3)
    # velocity covariance over whole turns: (r w)^2 / 2 on the two floor axes
    np.testing.assert_allclose(group(f, "space"), (r * w) ** 2 / 2 / SIZE**2, rtol=2e-3)
    np.testing.assert_allclose(group(f, "time"), r * w**3 / SIZE, rtol=1e-2)


def test_circular_path_smoothed() -> None:
    """A Gaussian of sigma s scales a sinusoid of angular frequency w by exp(-(w s)^2/2)."""
    dt, r, w, s = 1 / 120, 0.5, 2 * np.pi, 0.05  # one turn a second, 6 s
    t = np.arange(720) * dt
    path = np.stack([r * np.cos(w * t), np.zeros_like(t), r * np.sin(w * t)], axis=1)
    gain = np.exp(-((w * s) ** 2) / 2)
    f = feats(body(path, dt), smoothing=s)
    # the ends (4 sigma of 6 s) are extended by reflection, not by the true circle
    np.testing.assert_allclose(group(f, "weight"), gain * r * w / SIZE, rtol=0.02)
    np.testing.assert_allclose(group(f, "space"), (gain * r * w) ** 2 / 2 / SIZE**2, rtol=0.04)
    np.testing.assert_allclose(group(f, "time"), gain * r * w**3 / SIZE, rtol=0.05)


def sudden_stop(dt: float, v0: float = 2.0, seconds: float = 4.0) -> Motion:
    t = np.arange(int(round(seconds / dt))) * dt
    x = v0 * np.minimum(t, seconds / 2)
    return body(np.stack([x, np.zeros_like(t), np.zeros_like(t)], axis=1), dt)


def test_sudden_stop() -> None:
    v0, seconds, s = 2.0, 4.0, 0.05
    f = feats(sudden_stop(1 / 120, v0, seconds), smoothing=s)
    np.testing.assert_allclose(group(f, "weight"), v0 / 2 / SIZE, rtol=0.01)
    # half the time at v0, half at rest: variance v0^2 / 4 along x, less what the blur of
    # the step takes: v(t) = v0 Phi(-(t - T/2) / s), and integral (Phi^2 - step) = -s / sqrt(pi)
    variance = v0**2 * (0.25 - s / (np.sqrt(np.pi) * seconds))
    np.testing.assert_allclose(group(f, "space"), variance / SIZE**2, rtol=2e-3)
    unsmoothed = feats(sudden_stop(1 / 120, v0, seconds), smoothing=0.0)
    # (finite differences blur the step over one frame: 1/480 of the clip)
    np.testing.assert_allclose(group(unsmoothed, "space"), v0**2 / 4 / SIZE**2, rtol=5e-3)
    # smoothed step in velocity: a = v0 g(t), jerk = v0 g'(t), integral |g'| = 2 g(0)
    jerk_integral = 2 * v0 / (s * np.sqrt(2 * np.pi))
    np.testing.assert_allclose(group(f, "time"), jerk_integral / seconds / SIZE, rtol=0.02)
    # a gentle stop (speed falling linearly over one second) is far less sudden
    dt = 1 / 120
    t = np.arange(int(seconds / dt)) * dt
    speed = v0 * np.clip(2.5 - t, 0.0, 1.0)
    x = np.cumsum(speed) * dt
    gentle = feats(body(np.stack([x, 0 * t, 0 * t], axis=1), dt), smoothing=s)
    assert (group(gentle, "time") < 0.2 * group(f, "time")).all()


def test_frame_rate_independence() -> None:
    """The same sudden stop at 30 and 120 fps: features per second agree."""
    a = laban.features(sudden_stop(1 / 120))
    b = laban.features(sudden_stop(1 / 30))
    np.testing.assert_allclose(b, a, rtol=0.05)
    # finite differences of the raw step do not: their jerk grows with the frame rate
    a0 = laban.features(sudden_stop(1 / 120), smoothing=0.0)
    b0 = laban.features(sudden_stop(1 / 30), smoothing=0.0)
    assert a0[10] > 3 * b0[10]


def test_units_up_axis_and_heading() -> None:
    dt = 1 / 60
    t = np.arange(240) * dt
    path = np.stack([0.3 * np.sin(2 * t), 0.1 * np.sin(5 * t), 0.4 * t], axis=1)
    base = laban.features(body(path, dt))
    np.testing.assert_allclose(laban.features(body(path, dt, scale=100.0)), base, rtol=1e-9)
    np.testing.assert_allclose(laban.features(body(path, dt, z_up=True)), base, rtol=1e-9)
    # turned 90 degrees about up (path turned too): the body frame follows the facing
    turned_path = path @ np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]).T
    turned = body(turned_path, dt, yaw=90.0)
    np.testing.assert_allclose(laban.features(turned)[15:], base[15:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(laban.features(turned)[:5], base[:5], rtol=1e-9)
    # the paper's world axes swap Table and Wheel instead
    world = laban.features(turned, shape_frame="world")
    np.testing.assert_allclose(world[[17, 16, 15]], base[15:], rtol=1e-9, atol=1e-12)


def test_windows_and_ranges() -> None:
    assert laban.window_ranges(100, 0.1, 0.0).tolist() == [[0, 100]]
    assert laban.window_ranges(15, 0.1, 2.0).tolist() == [[0, 15]]
    assert laban.window_ranges(50, 0.1, 2.0).tolist() == [[0, 20], [10, 30], [20, 40], [30, 50]]
    assert laban.window_ranges(55, 0.1, 2.0).tolist()[-1] == [35, 55]
    m = sudden_stop(1 / 30)  # moving for 2 s, then still
    q = laban.motion_quantities(m)
    w = laban.range_features(q, np.array([[0, 30], [90, 120], [0, 120]]))
    assert w[0, 0] > 0.9 * 2 / SIZE and w[1, 0] < 1e-3  # moving window vs resting window
    np.testing.assert_allclose(w[2], laban.features(m), rtol=1e-12)
    with pytest.raises(ValueError, match="frame ranges"):
        laban.range_features(q, np.array([[5, 5]]))


def test_bad_input() -> None:
    m = body(np.zeros((4, 3)), 1 / 120)
    chain = replace(
        m,
        joint_names=[f"c{i}" for i in range(6)],
        parents=np.arange(-1, 5),
        offsets=np.tile([0.0, 1.0, 0.0], (6, 1)),
        is_end_site=np.zeros(6, dtype=bool),
        channels=[("Xrotation",)] * 6,
        values=np.zeros((4, 6)),
    )
    with pytest.raises(laban.EndNodeError, match="five limb chains"):
        laban.end_nodes(chain)
    nodes = laban.end_nodes(m)
    with pytest.raises(ValueError, match="smoothing"):
        laban.frame_quantities(m.positions(), m.frame_time, nodes, 1.0, smoothing=-1)
    with pytest.raises(ValueError, match="shape_frame"):
        laban.frame_quantities(m.positions(), m.frame_time, nodes, 1.0, shape_frame="x")


# ------------------------------------------------------------- real skeletons

# family -> expected (head, left_hand, right_hand, left_foot, right_foot, pelvis)
_EXPECTED = {
    "daz": ("head", "lHand", "rHand", "lFoot", "rFoot", "hip"),
    "max": ("Head", "LeftWrist", "RightWrist", "LeftAnkle", "RightAnkle", "Hips"),
    "mb": ("Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot", "Hips"),
    "fair": ("Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot", "Hips"),
}


def _family(rel: str) -> str:
    if rel.startswith("fair/"):
        return "fair"
    if rel.startswith("quirks/"):  # all made from cmu/daz
        return "daz"
    return {"daz": "daz", "max": "max"}.get(rel.split("/")[1], "mb")


@pytest.fixture(scope="module")
def raw_motions() -> dict[str, Motion]:
    return {rel: bvh.load(MOCAP / rel) for rel in ALL_FILES}


def test_every_file_is_checked() -> None:
    assert len(ALL_FILES) == len(MANIFEST) == 22


@pytest.mark.parametrize("rel", ALL_FILES)
def test_end_nodes_on_real_skeletons(rel: str, raw_motions: dict[str, Motion]) -> None:
    m = raw_motions[rel]  # as the file has it: the FAIR rig is still Z-up here
    nodes = laban.end_nodes(m)
    got = nodes.names(m)
    head, lh, rh, lf, rf, pelvis = _EXPECTED[_family(rel)]
    assert (got["head"], got["left_hand"], got["right_hand"]) == (head, lh, rh)
    assert (got["left_foot"], got["right_foot"], got["pelvis"]) == (lf, rf, pelvis)
    # names aside, geometry alone finds the same hands, feet and sides; the head may
    # stop at the neck where the head bone is shorter than a detail (mb_retargeted)
    anon = laban.end_nodes(replace(m, joint_names=[f"j{i}" for i in range(m.num_joints)]))
    for k in ("left_hand", "right_hand", "left_foot", "right_foot", "pelvis", "chest"):
        assert getattr(anon, k) == getattr(nodes, k), k
    assert anon.head == nodes.head or m.parents[nodes.head] == anon.head
    # and the feature up axis is the file's (Z for FAIR, Y for the rest)
    if m.num_frames > 1:
        up = laban.up_axis_index(m.positions(), nodes)
        assert up == (2 if rel.startswith("fair/") else 1)


# ---------------------------------------------------------- nearest neighbours


def _index(folder: Path, cache: Path) -> tuple[list[str], np.ndarray, list[str]]:
    lib = Library(folder, cache_dir=cache)
    assert lib.errors == []
    index = build_index(lib, use_cache=False)
    unit = Normaliser(index.raw, "log-zscore")(index.raw)
    sims = CosineIndex(unit).similarities(unit)
    np.fill_diagonal(sims, -np.inf)
    return index.clip_ids, sims, list(index.skipped)


@pytest.fixture(scope="module")
def shared_index(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[str], np.ndarray]:
    """The captured clips, without the quirks: those re-express cmu/daz clips, so each
    would be its source's nearest neighbour."""
    folder = tmp_path_factory.mktemp("clips")
    for name in ALL_FILES:
        if not name.startswith("quirks/"):
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(MOCAP / name, folder / name)
    ids, sims, skipped = _index(folder, tmp_path_factory.mktemp("cache"))
    assert skipped == []
    return ids, sims


def test_retrieve_skips_no_file(tmp_path: Path) -> None:
    ids, _, skipped = _index(MOCAP, tmp_path)
    assert skipped == [] and len(ids) == len(ALL_FILES)


@pytest.mark.parametrize(
    "clip, kind",
    [
        ("cmu/mb/02_01", r"walk|02_01"),
        ("cmu/mb/unidentified_walk", r"walk|02_01"),
        ("cmu/max/131_01", r"cmu/max/131_"),
        ("cmu/max/131_02", r"cmu/max/131_"),
        ("cmu/max/131_03", r"cmu/max/131_"),
    ],
)
def test_nearest_neighbour_is_of_its_kind(
    clip: str, kind: str, shared_index: tuple[list[str], np.ndarray]
) -> None:
    ids, sims = shared_index
    i = ids.index(clip)
    nearest = ids[int(np.argmax(sims[i]))]
    assert re.search(kind, nearest), f"{clip}: nearest is {nearest}"


def test_same_take_in_two_conversions(shared_index: tuple[list[str], np.ndarray]) -> None:
    """CMU 01_01 as MotionBuilder (31 joints, CMU units) and Daz (43 joints, cm) files."""
    ids, sims = shared_index
    assert ids[int(np.argmax(sims[ids.index("cmu/daz/01_01")]))] == "cmu/mb/01_01"


def test_library_motions_are_y_up_and_features_match_raw(raw_motions: dict[str, Motion]) -> None:
    """Turning the FAIR rig Y-up changes no feature."""
    raw = raw_motions["fair/jumping.bvh"]
    np.testing.assert_allclose(
        laban.features(ops.to_y_up(raw)), laban.features(raw), rtol=1e-6, atol=1e-9
    )
