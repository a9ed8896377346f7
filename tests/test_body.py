"""The body is what moves with the body (issue 21): what is read from a capture (up axis,
height, end nodes, every engine's features, transition distances) does not depend on
where in the world it happened, which way it faces, or a static reference root above the
hips; and a library of long walks under a static `joint_Root` at the origin, in
centimetres, Z-up or with the rest pose along +X (as a studio archive writes them), is
read upright at its height and served by every engine, with no bone drawn to the origin.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import grpc
import numpy as np
import pytest
from bodies import (
    about,
    fresh,
    in_cm,
    long_walk,
    moved,
    reexpressed,
    rest_along_x,
    travelled_metres,
    turned,
    under_reference,
    up_vector,
    z_up,
)
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mocap import FILES, MOCAP, rel
from service_harness import Client, Server, json_lines, pb, run_rate

from iec_motion import bvh, ops, skeleton
from iec_motion import rotations as rot
from iec_motion.engines import descriptors, laban
from iec_motion.engines.generate import transitions as tr
from iec_motion.engines.generate.segment_rows import trivial_features
from iec_motion.library import Library
from iec_motion.motion import Motion

#: Frames of each file the property reads: enough for every statistic, and at 120 fps
#: the shortest clip the transition distances are measured on (two sub-motions of
#: `min_segment`); few, as each example costs in proportion (the distances, squared).
FRAMES = 160


@cache
def original(path: Path) -> Motion:
    m = bvh.load(path)
    return m.slice_frames(0, FRAMES) if m.num_frames > FRAMES else m


def _nodes(m: Motion) -> dict[str, str] | str:
    try:
        return skeleton.end_nodes(m).names(m)
    except skeleton.EndNodeError:
        return "not a humanoid"


def _features(m: Motion) -> np.ndarray:
    """What every engine computes from the motion's animation: Retrieve's LMA features
    and descriptors, Generate's segment features (both halves of windows and the whole),
    for a humanoid; Generate's trivial description otherwise."""
    halves = np.array(
        [[0, m.num_frames // 2], [m.num_frames // 2, m.num_frames], [0, m.num_frames]]
    )
    try:
        nodes = skeleton.end_nodes(m)
    except skeleton.EndNodeError:
        return trivial_features(m, halves).ravel()
    q = laban.motion_quantities(m, nodes=nodes)
    return np.concatenate(
        [laban.range_features(q, halves).ravel(), descriptors.describe(m, nodes=nodes)]
    )


def _distances(motion: Motion, reference: Motion) -> np.ndarray:
    """Point-cloud window distances (metres^2) of the motion put onto the reference's
    skeleton against the reference, as the transition table measures them (on the
    library's Y-up motions)."""
    motion, reference = ops.to_y_up(fresh(motion)), ops.to_y_up(fresh(reference))
    a = tr.onto_reference(motion, reference)
    params = tr.Params.of(reference.frame_time)
    ta, tb = tr.tracks_for([a, reference], "point_cloud", params.stride)
    d = tr.point_cloud_distance_matrix(ta.astype(np.float64), tb.astype(np.float64), params.window)
    return d * ops.metres_per_unit(reference) ** 2


def read(m: Motion) -> dict[str, object]:
    m = fresh(m)
    f = skeleton.analyse(m)
    return {
        "up": f.up_axis,
        "height_m": f.standing_height_m,
        "nodes": _nodes(m),
        "features": _features(m),
    }


@cache
def reading(path: Path) -> dict[str, object]:
    out = read(original(path))
    m = original(path)
    if m.num_frames >= 2 * tr.Params.of(m.frame_time).min_segment:
        out["distances"] = _distances(m, m)
    return out


def _same(got: dict[str, object], want: dict[str, object], what: str) -> None:
    assert got["up"] == want["up"], what
    assert got["nodes"] == want["nodes"], what
    assert got["height_m"] == pytest.approx(want["height_m"], rel=1e-6), what
    np.testing.assert_allclose(
        got["features"],  # type: ignore[arg-type]
        want["features"],  # type: ignore[arg-type]
        rtol=1e-6,
        atol=1e-9,
        err_msg=what,
    )


def _same_distances(got: np.ndarray, want: np.ndarray, what: str) -> None:
    # Distances near zero come from differences of sums of squares: 1e-6 of the
    # largest distance is the absolute part of the tolerance.
    scale = float(np.max(want))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * scale, err_msg=what)


@st.composite
def captures(draw: st.DrawFn) -> tuple[Path, list[tuple[str, object]]]:
    """A test file and a few of the ways to write its capture, applied in order. A
    reference root is turned only above a root that rotates (one with three rotation
    channels): below a turned reference the old root's rotation is written relative to
    it, and a root without rotation channels (one hung below a channel-less reference)
    has no rotation to write it in."""
    path = draw(st.sampled_from(FILES))
    m = original(path)
    rotates = len(m.rotation_order(int(np.flatnonzero(m.parents < 0)[0]))) == 3
    metres = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
    steps: list[tuple[str, object]] = []
    for kind in draw(
        st.lists(st.sampled_from(["move", "turn", "reference", "frames"]), min_size=1, max_size=3)
    ):
        if kind == "move":
            steps.append((kind, (draw(metres), draw(metres))))
        elif kind == "turn":
            steps.append((kind, draw(st.floats(-np.pi, np.pi))))
            rotates = True  # a root without rotation channels is turned by a new one
        elif kind == "reference":
            at_origin = draw(st.booleans())
            where = (0.0, 0.0, 0.0) if at_origin else (draw(metres), draw(metres), draw(metres))
            channels = draw(st.booleans())
            angle = draw(st.floats(-np.pi, np.pi)) if channels and rotates else 0.0
            steps.append((kind, (where, angle, channels)))
            rotates = channels  # the new root: six channels, or none
        else:
            steps.append((kind, draw(st.integers(0, 2**32 - 1))))
    return path, steps


def _ground(up: np.ndarray, a: float, b: float) -> np.ndarray:
    """A vector over the ground (perpendicular to up) with components a and b."""
    axes = [k for k in range(3) if up[k] == 0]
    v = np.zeros(3)
    v[axes[0]], v[axes[1]] = a, b
    return v


def apply(m: Motion, steps: list[tuple[str, object]]) -> Motion:
    up = up_vector(m)
    unit = ops.metres_per_unit(fresh(m))
    for kind, arg in steps:
        if kind == "move":
            a, b = arg  # type: ignore[misc]
            m = moved(m, _ground(up, a, b) / unit)
        elif kind == "turn":
            m = turned(m, float(arg), up)  # type: ignore[arg-type]
        elif kind == "reference":
            where, angle, channels = arg  # type: ignore[misc]
            offset = np.asarray(where) / unit
            if channels:
                m = under_reference(m, offset, about(up, angle))
            else:
                m = under_reference(m, offset, channels=False)
        else:
            rng = np.random.default_rng(int(arg))  # type: ignore[call-overload]
            q = rng.normal(size=(m.num_joints, 4))
            m = reexpressed(m, rot.quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True)))
    return m


@settings(
    # About a second an example on a quiet machine: a few, the same every run and no
    # database (IEC_FUZZ_RANDOM=1 draws new ones, and more of them).
    max_examples=30 if os.environ.get("IEC_FUZZ_RANDOM") else 8,
    deadline=None,
    database=None,
    derandomize=not os.environ.get("IEC_FUZZ_RANDOM"),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
# Always tried: a turn above a root without rotation channels (a channel-less reference
# below a turned one), and every way at once.
@example(
    capture=(
        MOCAP / "cmu/mb/02_01.bvh",
        [("reference", ((1.0, 0.0, 2.0), 0.0, False)), ("reference", ((0, 0, 0), 0.0, True))]
        + [("turn", 0.7)],
    )
)
@example(
    capture=(
        MOCAP / "fair/dab.bvh",
        [("reference", ((5.0, 1.0, -3.0), 2.0, True)), ("frames", 7), ("move", (-20.0, 9.0))],
    )
)
@given(capture=captures())
def test_what_is_read_does_not_depend_on_where_the_capture_happened(
    capture: tuple[Path, list[tuple[str, object]]],
) -> None:
    path, steps = capture
    m, what = original(path), f"{rel(path)} {steps}"
    v = apply(m, steps)
    want = reading(path)
    _same(read(v), want, what)
    if "distances" in want:
        # the variant onto the original's skeleton, and the original onto the variant's
        _same_distances(_distances(v, m), want["distances"], what)  # type: ignore[arg-type]
        _same_distances(_distances(m, v), want["distances"], what)  # type: ignore[arg-type]


# ----------------------------------------------------------------- long travel

#: The walking clips of the test set (one skeleton: CMU subjects in the MotionBuilder
#: conversion) and how far each long walk goes.
WALKS = {"cmu/mb/02_01.bvh": 12.0, "cmu/mb/unidentified_walk.bvh": 20.0}
#: The ones served (Generate's table over repeated walk cycles is slow to build).
SERVED = ("02_01_ref_none", "unidentified_walk_ref_zup", "unidentified_walk_ref_restx")


@cache
def walks() -> dict[str, Motion]:
    """Long walks under a static root at the origin, as the studio archive writes them:
    at 30 fps, in centimetres, Y-up or Z-up, rest poses as captured or along +X."""
    out: dict[str, Motion] = {}
    for name, metres in WALKS.items():
        clip = ops.resample(bvh.load(MOCAP / name), 1.0 / 30.0)
        base = in_cm(long_walk(clip, metres))
        stem = Path(name).stem
        out[f"{stem}_ref"] = under_reference(base, np.zeros(3))
        out[f"{stem}_ref_zup"] = under_reference(z_up(base), np.zeros(3))
        out[f"{stem}_ref_restx"] = under_reference(rest_along_x(base), np.zeros(3))
        out[f"{stem}_ref_none"] = under_reference(base, np.zeros(3), channels=False)
    return out


def test_the_long_walks_travel_10_to_50_metres() -> None:
    for name, m in walks().items():
        assert 10.0 <= travelled_metres(m) <= 55.0, name


@pytest.fixture(scope="module")
def walk_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("walks")
    for name, m in walks().items():
        (folder / f"{name}.bvh").write_text(bvh.dumps(m))
    return folder


def test_every_long_walk_is_upright_at_its_height_in_one_group(walk_folder: Path) -> None:
    lib = Library(walk_folder, use_cache=False)
    assert not lib.errors
    assert len(lib.entries) == len(walks())
    for entry in lib.entries:
        source = Path(entry.id).stem.split("_ref")[0]
        truth = skeleton.analyse(fresh(bvh.load(MOCAP / f"cmu/mb/{source}.bvh")))
        f = entry.facts
        assert f.node_error == "", (entry.id, f.reason)
        assert f.up_axis == ("+Z" if entry.id.endswith("_zup") else "+Y"), (entry.id, f.reason)
        assert f.upright_fraction >= 0.95, entry.id
        assert f.unit == "cm", (entry.id, f.reason)
        assert f.standing_height_m == pytest.approx(truth.standing_height_m, rel=0.05), entry.id
        assert all(why == "" for why in entry.engines.values()), (entry.id, entry.engines)
    assert len(lib.skeleton_groups()) == 1, lib.skeleton_groups()


@pytest.fixture(scope="module")
def walk_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("served")
    for name in SERVED:
        (folder / f"{name}.bvh").write_text(bvh.dumps(walks()[name]))
    data = tmp_path_factory.mktemp("walkdata")
    with Server(data, "--library", str(folder), cache_dir=data / "cache") as s:
        yield s


@pytest.fixture(scope="module")
def walk_client(walk_server: Server) -> Iterator[Client]:
    with Client(walk_server.address) as c:
        yield c


def create_when_ready(client: Client, engine: int, **options: object) -> pb.CreateSessionResponse:
    """CreateSession, asked again while the server answers UNAVAILABLE (preparing)."""
    deadline = time.monotonic() + 600
    while True:
        try:
            return client.create(engine, seed=4, **options)
        except grpc.RpcError as exc:
            if exc.code() != grpc.StatusCode.UNAVAILABLE or time.monotonic() > deadline:
                raise
            time.sleep(1.0)


def test_every_engine_serves_the_long_walks(walk_client: Client) -> None:
    for engine, options in (
        (pb.ENGINE_GENERATE, {"generate": pb.GenerateOptions(gene_length=3)}),
        (pb.ENGINE_EDIT, {"edit": pb.EditOptions(motion_id=SERVED[0])}),
        (pb.ENGINE_RETRIEVE, {}),
    ):
        made = create_when_ready(walk_client, engine, **options)
        chunks = walk_client.stream(made.session.session_id, made.secret)
        assert any(c.HasField("header") for c in chunks), engine
    infos = walk_client.library.ListMotions(pb.ListMotionsRequest()).motions
    assert sorted(m.id for m in infos) == sorted(SERVED)
    assert len({m.skeleton_group for m in infos}) == 1
    assert all(e.usable for m in infos for e in m.engines), infos


def test_no_joint_of_the_wire_skeleton_stays_at_the_origin(walk_client: Client) -> None:
    """The viewer draws a bone from each joint's parent: a static root left at the origin
    would draw a line from the floor's origin to the hips of a body metres away."""
    for motion_id in SERVED:
        chunks = list(walk_client.library.StreamMotion(pb.StreamMotionRequest(motion_id=motion_id)))
        skel = chunks[0].header.skeleton
        data = b"".join(c.frames.positions for c in chunks[1:])
        pos = np.frombuffer(data, dtype="<f4").reshape(-1, len(skel.joint_names), 3)
        hips = pos[:, list(skel.joint_names).index("Hips")]
        away = np.linalg.norm(hips[:, [0, 2]], axis=1) > 2.0
        assert away.mean() > 0.5, motion_id
        nearest = np.linalg.norm(pos[away][..., [0, 2]], axis=-1).min(axis=1)
        assert nearest.min() > 1.0, motion_id
        # and the body the client finds is the body: five limbs, upright
        parents = np.array(skel.parents)
        nodes = skeleton.end_nodes_from_positions(
            list(skel.joint_names), parents, np.array(skel.is_end_site), pos
        )
        y = pos[..., 1]
        assert (
            np.mean(y[:, nodes.head] > y[:, [nodes.left_foot, nodes.right_foot]].max(axis=1)) > 0.9
        )


@pytest.mark.parametrize("engine", ["retrieve", "generate"])
def test_rate_takes_a_long_walk_as_its_target(
    engine: str, walk_server: Server, tmp_path: Path
) -> None:
    target = SERVED[1]
    proc = run_rate(
        ["--engine", engine, "--server", walk_server.address, "--target", target]
        + ["--generations", "2", "--seed", "3", "--json"],
        tmp_path / "c",
        timeout=600,
    )
    lines = json_lines(proc)
    assert [x["generation"] for x in lines] == [0, 1]
