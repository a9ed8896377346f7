"""Skeleton facts from the animation (the skeleton package): units, the quirk files through the
real server (upright, their stated heights, one skeleton with the Daz originals, every
engine), stated units, and invariance under re-expressed joint frames, moved root
OFFSETs and other units (hypothesis)."""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from bodies import reexpressed
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mocap import FILES, MOCAP, needs_mocap, rel
from service_harness import Client, Server, json_lines, pb, run_rate

from iec_motion import bvh, ops, skeleton
from iec_motion import rotations as rot
from iec_motion.engines import laban
from iec_motion.engines.generate import transitions as tr
from iec_motion.library import Library
from iec_motion.motion import Motion

pytestmark = needs_mocap

# ------------------------------------------------------------------ the quirks' truth


def quirk_truth() -> dict[str, float]:
    """Standing heights (cm) from the quirks README's table."""
    text = (MOCAP / "quirks" / "README.md").read_text()
    out: dict[str, float] = {}
    for line in text.splitlines():
        cells = [c.strip().strip("`") for c in line.split("|")[1:-1]]
        if len(cells) != 4 or not cells[0].endswith(".bvh") and "*" not in cells[0]:
            continue
        # "164.6 cm", "159.2 / 149.5 / 150.4 cm (...)": the first
        # number of each "/"-separated part
        heights = [float(re.findall(r"\d+(?:\.\d+)?", part)[0]) for part in cells[3].split(" / ")]
        if cells[0].startswith("zero-offsets/*"):
            for stem, h in zip(("01_01", "85_02", "143_04"), heights, strict=True):
                out[f"quirks/zero-offsets/{stem}.bvh"] = h
        elif heights:
            out[f"quirks/{cells[0]}"] = heights[0]
    return out


TRUTH = quirk_truth() if FILES else {}


def test_the_readme_gives_seven_truths() -> None:
    assert len(TRUTH) == 7, TRUTH
    assert TRUTH["quirks/child-95cm.bvh"] == 95.0


# ---------------------------------------------------------------------------- units


@pytest.mark.parametrize(
    "height, unit",
    [
        (170.0, "cm"),
        (95.0, "cm"),  # a child in cm stays a child ...
        (1.72, "m"),
        (1.13, "m"),  # ... as one in metres does
        (1750.0, "mm"),
        (26.0, "cmu"),  # CMU's scaled inches
        (67.0, "inch"),  # an adult in inches
        (44.0, "unknown"),  # a 1.1 m child only in inches, a 2.5 m giant in CMU units
        (5000.0, "unknown"),
    ],
)
def test_guess_unit(height: float, unit: str) -> None:
    got, mpu, why = skeleton.guess_unit(height)
    assert got == unit, why
    if unit == "unknown":
        assert height * mpu == pytest.approx(skeleton.NOMINAL_HEIGHT_M)
    else:
        assert mpu == skeleton.UNITS[unit] and unit in why


# --------------------------------------------------------------- through the server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("data")
    with Server(data, "--library", str(MOCAP), cache_dir=data / "cache") as s:
        yield s


@pytest.fixture(scope="module")
def client(server: Server) -> Iterator[Client]:
    with Client(server.address) as c:
        yield c


@pytest.fixture(scope="module")
def infos(client: Client) -> dict[str, pb.MotionInfo]:
    return {m.id: m for m in client.library.ListMotions(pb.ListMotionsRequest()).motions}


def streamed(client: Client, motion_id: str) -> tuple[pb.Skeleton, np.ndarray]:
    chunks = list(client.library.StreamMotion(pb.StreamMotionRequest(motion_id=motion_id)))
    head = chunks[0].header
    data = b"".join(c.frames.positions for c in chunks[1:])
    joints = len(head.skeleton.joint_names)
    return head.skeleton, np.frombuffer(data, dtype="<f4").reshape(-1, joints, 3)


def test_every_shared_file_is_listed(infos: dict[str, pb.MotionInfo]) -> None:
    assert sorted(f"{i}.bvh" for i in infos) == sorted(rel(p) for p in FILES)


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_streams_upright_at_its_height_for_every_engine(
    path: Path, client: Client, infos: dict[str, pb.MotionInfo]
) -> None:
    motion_id = rel(path)[:-4]
    info = infos[motion_id]
    skel, pos = streamed(client, motion_id)
    parents = np.array(skel.parents)
    bones = np.frombuffer(skel.rest_offsets, dtype="<f4").reshape(-1, 3).astype(np.float64)
    lengths = np.linalg.norm(bones, axis=1)
    # The client finds the body from what it was sent: the bone vectors are real bones
    # (the ones the frames have) ...
    if len(pos) > 1:
        measured = skeleton.lengths_from_positions(parents, pos.astype(np.float64))
        bone = lengths > 0
        assert np.allclose(lengths[bone], measured[bone], rtol=1e-3, atol=2e-3)
    nodes = skeleton.end_nodes_from_positions(
        list(skel.joint_names), parents, np.array(skel.is_end_site), pos, lengths
    )
    # ... and it stands along +Y: the head above a foot in at least 95 % of the frames
    # (cmu/daz/85_02 flips: its head is below both feet in 5 % of them) ...
    y = pos[..., 1]
    above = y[:, nodes.head] > y[:, [nodes.left_foot, nodes.right_foot]].min(axis=1)
    assert above.mean() >= 0.95, above.mean()
    # ... at its standing height: the quirks README's truth within 5 %; a person otherwise
    # (the median over frames of CMU subjects in CMU units: 1.34-1.48 m; docs/motion-core.md).
    height = float(np.median(np.ptp(y, axis=1)))
    assert info.standing_height == pytest.approx(height, rel=1e-3)
    if rel(path) in TRUTH:
        assert height == pytest.approx(TRUTH[rel(path)] / 100.0, rel=0.05)
        assert info.unit == "cm" and info.metres_per_unit == 0.01
    else:
        assert 1.3 <= height <= 2.0, height
    assert info.up_axis == ("+Z" if rel(path).startswith("fair/") else "+Y")
    assert not info.units_stated and info.units_reason.startswith("guessed")
    # ... usable by every engine (the one-frame rest pose has no motion to cut or index)
    support = {e.engine: (e.usable, e.reason) for e in info.engines}
    assert set(support) == {pb.ENGINE_GENERATE, pb.ENGINE_EDIT, pb.ENGINE_RETRIEVE}
    if info.num_frames > 1:
        assert all(ok for ok, _ in support.values()), support
    else:
        assert not support[pb.ENGINE_RETRIEVE][0] and "frames" in support[pb.ENGINE_RETRIEVE][1]


def test_quirks_share_the_daz_skeleton(infos: dict[str, pb.MotionInfo]) -> None:
    daz = infos["cmu/daz/01_01"].skeleton_group
    assert daz and infos["cmu/daz/85_02"].skeleton_group == daz
    for folder in ("lying", "zero-offsets"):
        for stem in ("01_01", "85_02", "143_04"):
            assert infos[f"quirks/{folder}/{stem}"].skeleton_group == daz, (folder, stem)
    assert infos["quirks/child-95cm"].skeleton_group == daz  # one skeleton up to scale
    assert infos["cmu/mb/01_01"].skeleton_group != daz


def test_rest_offsets_of_position_channel_bones_are_not_zero(client: Client) -> None:
    skel, _ = streamed(client, "quirks/zero-offsets/01_01")
    bones = np.frombuffer(skel.rest_offsets, dtype="<f4").reshape(-1, 3)
    lengths = np.linalg.norm(bones, axis=1)
    names = list(skel.joint_names)
    assert lengths[names.index("hip")] == 0.0  # its OFFSET is a capture position
    assert 0.35 < lengths[names.index("lShin")] < 0.5  # a shin, in metres


def test_generate_over_the_quirks_and_originals_streams_one_skeleton(client: Client) -> None:
    ids = [f"quirks/{f}/{s}" for f in ("lying", "zero-offsets") for s in ("01_01", "143_04")]
    ids.insert(0, "cmu/daz/143_04")
    made = client.create(
        pb.ENGINE_GENERATE, seed=3, generate=pb.GenerateOptions(motion_ids=ids, gene_length=3)
    )
    chunks = client.stream(made.session.session_id, made.secret)
    heads = [c.header for c in chunks if c.HasField("header")]
    assert len(heads) == 8
    pos = np.frombuffer(b"".join(c.frames.positions for c in chunks if c.HasField("frames")), "<f4")
    pos = pos.reshape(-1, len(heads[0].skeleton.joint_names), 3)
    heights = np.ptp(pos[..., 1], axis=1)
    assert 1.2 < float(np.median(heights)) < 1.8  # the reference's size, upright


# ----------------------------------------------------------------- stated units


def test_a_folder_states_units_and_up_axis(tmp_path: Path) -> None:
    folder = tmp_path / "lib" / "studio"
    folder.mkdir(parents=True)
    shutil.copy(MOCAP / "quirks" / "child-95cm.bvh", folder / "child.bvh")
    shutil.copy(MOCAP / "fair" / "dab.bvh", tmp_path / "lib" / "dab.bvh")
    (folder / "iec-motion.toml").write_text('unit = "inch"\nup_axis = "+Y"\n')
    lib = Library(tmp_path / "lib", cache_dir=tmp_path / "cache")
    child = lib.get("studio/child").facts
    assert child is not None and child.unit == "inch" and child.units_stated
    assert child.standing_height_m == pytest.approx(0.95 * 2.54, rel=1e-3)
    assert "states" in child.reason and "guess" in child.reason
    dab = lib.get("dab").facts  # not under the file: guessed
    assert dab is not None and not dab.units_stated and dab.up_axis == "+Z"
    (folder / "iec-motion.toml").write_text('unit = "furlong"\n')
    bad = Library(tmp_path / "lib", cache_dir=tmp_path / "cache")
    assert "studio/child" not in bad and "furlong" in str(bad.errors[0])


# ------------------------------------------------------------------ invariance


def moved_root(motion: Motion, offset: np.ndarray) -> Motion:
    """The root OFFSET changed where the root's position channels replace all of it."""
    out = motion.with_values(motion.values)
    out.offsets = motion.offsets.copy()
    out.offsets[0] = offset
    out.meta = {}
    return out


def in_units(motion: Motion, factor: float) -> Motion:
    out = ops.scaled(motion, factor)
    out.meta = {}
    return out


@pytest.fixture(scope="module")
def clips() -> tuple[Motion, Motion]:
    a = bvh.load(MOCAP / "cmu" / "daz" / "143_04.bvh")
    b = bvh.load(MOCAP / "cmu" / "daz" / "01_01.bvh")
    return a.slice_frames(0, 240), b.slice_frames(0, 240)


def _rotations(seed: int, n: int) -> np.ndarray:
    """n rotations drawn uniformly (normalised Gaussian quaternions)."""
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return rot.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


@st.composite
def variants(draw: st.DrawFn) -> tuple[str, object]:
    kind = draw(st.sampled_from(["frames", "root", "units"]))
    if kind == "frames":
        return kind, draw(st.integers(0, 2**32 - 1))
    if kind == "root":
        xyz = st.floats(-500, 500, allow_nan=False, allow_infinity=False)
        return kind, np.array([draw(xyz), draw(xyz), draw(xyz)])
    # the clips are in cm: the same lengths in another unit a file may be in
    unit = draw(st.sampled_from(["m", "mm", "inch", "cmu"]))
    return kind, skeleton.UNITS["cm"] / skeleton.UNITS[unit]


def _variant(m: Motion, kind: str, arg: object) -> Motion:
    if kind == "frames":
        return reexpressed(m, _rotations(int(arg), m.num_joints))  # type: ignore[call-overload]
    if kind == "root":
        return moved_root(m, np.asarray(arg))
    return in_units(m, float(arg))  # type: ignore[arg-type]


def _distances(motion: Motion, reference: Motion) -> np.ndarray:
    """Point-cloud window distances (metres^2) between the motion and the reference, both
    on the reference's skeleton, as the transition table measures them."""
    a = tr.onto_reference(motion, reference)
    params = tr.Params.of(reference.frame_time)
    ta, tb = tr.tracks_for([a, reference], "point_cloud", params.stride)
    d = tr.point_cloud_distance_matrix(ta.astype(np.float64), tb.astype(np.float64), params.window)
    return d * ops.metres_per_unit(reference) ** 2


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(variant=variants())
def test_invariant_under_frames_root_offset_and_units(
    clips: tuple[Motion, Motion], variant: tuple[str, object]
) -> None:
    m, other = clips
    v = _variant(m, *variant)
    # world positions are the same motion (units aside)
    np.testing.assert_allclose(
        v.positions()[::40] * ops.metres_per_unit(v),
        m.positions()[::40] * ops.metres_per_unit(m),
        rtol=1e-6,
        atol=1e-9,
    )
    assert ops.up_axis(v) == ops.up_axis(m)
    assert ops.height(v) * ops.metres_per_unit(v) == pytest.approx(
        ops.height(m) * ops.metres_per_unit(m), rel=1e-6
    )
    np.testing.assert_allclose(laban.features(v), laban.features(m), rtol=1e-6, atol=1e-12)
    assert skeleton.compatible(m, v) is None and skeleton.compatible(other, v) is None
    # transition distances: the variant onto another clip, and another clip onto it
    np.testing.assert_allclose(_distances(v, other), _distances(m, other), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(_distances(other, v), _distances(other, m), rtol=1e-6, atol=1e-12)


# ------------------------------------------------------------------------ rate


@pytest.fixture(scope="module")
def quirk_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One server of only the quirk files for every engine's run: it prepares the
    library once (each engine's run is a session of its own on it)."""
    data = tmp_path_factory.mktemp("quirkdata")
    with Server(data, "--library", str(MOCAP / "quirks"), cache_dir=data / "cache") as s:
        yield s


@pytest.mark.parametrize("engine", ["generate", "edit", "retrieve"])
def test_rate_runs_on_a_library_of_only_the_quirk_files(
    engine: str, quirk_server: Server, tmp_path: Path
) -> None:
    proc = run_rate(
        ["--engine", engine, "--server", quirk_server.address]
        + ["--generations", "2", "--seed", "2", "--json"],
        tmp_path / "c",
        timeout=600,
    )
    lines = json_lines(proc)
    assert [x["generation"] for x in lines] == [0, 1]
    assert all(0.0 <= x["best_similarity"] <= 1.0 for x in lines)
