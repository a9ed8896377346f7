"""What the service streams, without a server: candidates reused by gene are the ones the
engine builds, the rest offsets and frame steps of the wire form, float32 FK accuracy."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from mocap import MOCAP

from iec_motion import bvh, engines, ops, skeleton
from iec_motion.engines.base import EngineSession
from iec_motion.kinematics import positions_from_channels
from iec_motion.library import Library
from iec_motion.service import convert
from iec_motion.service.engine_host import Loaded


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library(MOCAP, cache_dir=tmp_path_factory.mktemp("cache"))


OPTIONS: dict[str, dict[str, Any]] = {
    "generate": {"gene_length": 3, "motion_ids": ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]},
    "edit": {"motion_id": "cmu/mb/02_01"},
    "retrieve": {"results": 6},
}


def _ratings(engine: EngineSession, n: int, rng: np.random.Generator) -> list[object]:
    if engine.rating_kind == "levels":
        return [["bad", "normal", "good"][int(x)] for x in rng.integers(0, 3, n)]
    return [int(x) for x in rng.integers(1, 6, n)]


@pytest.mark.parametrize("kind", ["generate", "edit", "retrieve"])
def test_reused_candidates_are_what_the_engine_builds(library: Library, kind: str) -> None:
    engine = engines.create(kind, library, OPTIONS[kind], {}, 7)
    loaded = Loaded(engine)
    fresh = engines.create(kind, library, OPTIONS[kind], {}, 7)  # same seed: same genes
    rng = np.random.default_rng(0)
    gen, reused = 0, 0
    for _ in range(5):
        shown = loaded.build(gen)
        genes = fresh.evolution.get(gen).genes
        assert genes == engine.evolution.get(gen).genes
        built = fresh.build_candidates(list(genes))
        assert [c.label for c in shown] == [c.label for c in built]
        for a, b in zip(shown, built, strict=True):
            assert np.array_equal(a.motion.values, b.motion.values)
            assert a.motion_id == b.motion_id and a.start_time == b.start_time
        before = {id(c) for c in shown}
        ratings = _ratings(engine, len(shown), rng)
        gen = engine.rate(gen, ratings)
        assert fresh.rate(gen - 1, ratings) == gen
        reused += sum(id(c) in before for c in loaded.build(gen))
    if kind in ("generate", "edit"):
        assert reused > 0  # elites at least: the point of the cache
    # A kept generation comes back as the very same objects (no rebuild).
    assert all(a is b for a, b in zip(loaded.build(gen), loaded.build(gen), strict=True))


def _zup_motion() -> bvh.Motion:
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 1.0 2.0 3.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0.0 0.0 40.0
    CHANNELS 4 Zposition Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0.0 5.0 30.0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0.0 0.0 10.0
      }
    }
  }
  JOINT Leg
  {
    OFFSET 10.0 0.0 -90.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 8.0 -80.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333
1 2 3 10 20 30 7 5 6 7 1 2 3 4 5 6
2 3 4 11 21 31 8 6 7 8 2 3 4 5 6 7
3 4 5 12 22 32 9 7 8 9 3 4 5 6 7 8
"""
    return bvh.loads(text)


@pytest.mark.parametrize("source", ["zup", "cmu/mb/02_01", "fair/zombie"])
def test_rest_offsets_are_the_bones_the_frames_use(library: Library, source: str) -> None:
    """Skeleton.rest_offsets: each joint's bone vector in wire space (metres, Y-up), so a
    client measures from it the bone lengths the streamed frames have; the root's
    translation places the body and is no bone."""
    motion = _zup_motion() if source == "zup" else library.get(source).motion
    if source == "zup":
        assert ops.up_axis(motion) == "+Z"
    wire = convert.wire_motion(motion)
    got = np.frombuffer(wire.skeleton.rest_offsets, dtype="<f4").reshape(-1, 3)
    frames = np.frombuffer(wire.positions, dtype="<f4").reshape(wire.num_frames, -1, 3)
    parents = motion.parents
    # joints whose translation never changes (the synthetic Spine's Zposition moves: its
    # bone is its median translation)
    child = (parents >= 0) & skeleton.bones(motion).fixed
    measured = np.linalg.norm(frames[:, child] - frames[:, parents[child]], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(got[child], axis=1), measured.max(0), atol=1e-5)
    np.testing.assert_allclose(measured.max(0), measured.min(0), atol=1e-5)
    assert not got[parents < 0].any()
    # and in the frames' own space: the bone vectors the animation has, turned and scaled
    bones = skeleton.bones(motion).vectors
    np.testing.assert_allclose(got, ops.to_wire(motion, bones), atol=1e-6)
    assert list(wire.skeleton.parents) == [int(p) for p in parents]


def test_frame_step() -> None:
    cmu = 0.0083333  # what the CMU files write: 120.0005 fps
    assert convert.frame_step(cmu, 0) == 1
    assert convert.frame_step(cmu, 120) == 1
    assert convert.frame_step(cmu, 60) == 2
    assert convert.frame_step(cmu, 50) == 3  # whole steps only: 40 fps
    assert convert.frame_step(cmu, 30) == 4
    assert convert.frame_step(1 / 30, 60) == 1  # never more frames than the motion has
    assert convert.frame_step(cmu, 1) == 120


def test_stepped_wire_is_every_kth_frame(library: Library) -> None:
    motion = library.get("cmu/mb/02_01").motion
    full = convert.wire_motion(motion)
    half = convert.wire_motion(motion, 3)
    assert convert.wire_motion(motion, 3) is half  # cached per step
    assert half.frame_step == 3 and half.frame_time == pytest.approx(3 * motion.frame_time)
    assert half.num_frames == -(-motion.num_frames // 3)
    a = np.frombuffer(full.positions, dtype="<f4").reshape(full.num_frames, -1, 3)
    b = np.frombuffer(half.positions, dtype="<f4").reshape(half.num_frames, -1, 3)
    np.testing.assert_allclose(b, a[::3], atol=1e-6)
    chunks = list(
        convert.motion_chunks(
            half, convert.pb.CandidateHeader(), index=0, count=1, generation_id=0, max_frames=0
        )
    )
    assert chunks[0].header.frame_step == 3 and chunks[0].header.num_frames == half.num_frames


@pytest.mark.parametrize("name", ["cmu/daz/01_01", "cmu/max/131_03", "fair/dab"])
def test_float32_rotations_stay_within_a_micrometre(library: Library, name: str) -> None:
    m = library.get(name).motion
    exact = positions_from_channels(m.parents, m.offsets, m.channels, m.values)
    fast = positions_from_channels(
        m.parents, m.offsets, m.channels, m.values, rotation_dtype=np.float32
    )
    error = float(np.abs(exact - fast).max()) * ops.metres_per_unit(m)
    assert error < 1e-6
    wire = ops.wire_positions(m)
    np.testing.assert_allclose(wire, ops.to_wire(m, exact), atol=2e-6)


@pytest.mark.parametrize("offset", [0.0, 1000.0, -40_000.0])
def test_int16_encoding_is_within_half_a_step_anywhere(offset: float) -> None:
    """Far from the origin too: the origin sent is one float32 holds exactly, so the
    float32 arithmetic subtracts what the client adds back."""
    rng = np.random.default_rng(3)
    points = (rng.normal(size=(500, 4, 3)) * [2.0, 0.8, 5.0] + [offset, 1.0, -offset]).astype("<f4")
    wire = convert.WireMotion(convert.pb.Skeleton(), 1 / 60, 500, 4, points.tobytes())
    small = convert.encoded(wire, convert.INT16)
    assert len(small.positions) * 2 == len(wire.positions)
    chunk = convert.pb.FrameChunk(
        positions_int16=small.positions, origin=small.origin, scale=small.scale
    )
    back = convert.frame_positions(chunk).reshape(points.shape).astype(np.float64)
    err = np.abs(back - points)
    # The decoded value is a float32 too: one ulp of it (4 mm at 40 km) counts as well.
    slack = float(np.spacing(np.abs(points).max()))
    assert err.max() <= 0.502 * small.scale + slack
    assert small.scale == pytest.approx(np.ptp(points.reshape(-1, 3), axis=0).max() / 2 / 32767)
    assert convert.encoded(small, convert.INT16) is small
