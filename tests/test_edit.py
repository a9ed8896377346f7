"""The Edit engine on real library motions: bands -> candidates -> ratings -> replay."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap import MOCAP

from iec_motion import bvh, ops
from iec_motion import rotations as rot
from iec_motion.engines import edit, edit_signal
from iec_motion.engines import wavelets as wv
from iec_motion.engines.edit import EditSession, WeightOps
from iec_motion.library import Library
from iec_motion.motion import Motion

# A short walk (ZYX), a walk-stop-hop that turns 1.3 times (ZYX + ZXY arms), a Z-up FAIR
# clip (XYZ + YXZ) and the walk spinning four full turns about the vertical (no freely
# licensed clip in tests/data pirouettes that much, so the test builds one).
SPIN = "spin/02_01_4turns"
CLIPS = ["cmu/mb/02_01", "cmu/max/131_03", "fair/dab", SPIN]
WALK = "cmu/mb/02_01"
REPRESENTATIONS = edit.REPRESENTATIONS


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    root = tmp_path_factory.mktemp("edit")
    for clip in CLIPS:
        target = root / "lib" / f"{clip}.bvh"
        target.parent.mkdir(parents=True, exist_ok=True)
        if clip == SPIN:
            bvh.dump(spinning(bvh.load(MOCAP / "cmu/mb/02_01.bvh"), turns=4), target)
        else:
            shutil.copy(MOCAP / f"{clip}.bvh", target)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Library(root / "lib", cache_dir=root / "cache")


def spinning(motion: Motion, turns: float) -> Motion:
    """The motion turning steadily about +Y (the root's rotation and path), T-pose dropped."""
    motion = ops.drop_tpose(motion)
    q, t = motion.local_rotations(), motion.local_translations()
    yaw = rot.yaw_quat(np.linspace(0.0, 2.0 * np.pi * turns, motion.num_frames))
    q[:, 0] = rot.quat_mul(yaw, q[:, 0])
    t[:, 0] = rot.quat_rotate(yaw, t[:, 0])
    return motion.with_pose(q, t)


def session(library: Library, seed: int = 3, ga: Any = None, **options: Any) -> EditSession:
    return EditSession(library, {"motion_id": WALK, **options}, ga, seed)


def jerk(motion: Motion) -> float:
    """Mean squared jerk of the joint positions (file units / frame^3)."""
    return float(np.mean(np.diff(motion.positions(), n=3, axis=0) ** 2))


def same_pose(a: Motion, b: Motion, tol: float = 1e-9) -> bool:
    ra, rb = a.local_rotation_matrices(), b.local_rotation_matrices()
    pa, pb = a.positions(), b.positions()
    return bool(np.abs(ra - rb).max() < tol and np.abs(pa - pb).max() < tol * 1e3)


# ------------------------------------------------------------- eq. 5.4, 5.5


@pytest.mark.parametrize("clip", CLIPS)
@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_all_weights_one_give_the_original(
    library: Library, clip: str, representation: str
) -> None:
    s = session(library, motion_id=clip, representation=representation)
    out = s.apply(np.ones(s.band_count))
    assert same_pose(out, s.motion)
    if representation == "euler":
        assert np.allclose(out.values, s.motion.values, atol=1e-9)
    elif representation == "unwrapped_euler":
        turns = (out.values - s.motion.values) / 360.0
        assert np.allclose(turns, np.round(turns), atol=1e-9)


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_all_weights_zero_give_the_smoothest_band(library: Library, representation: str) -> None:
    s = session(library, representation=representation, edit_root_translation=True)
    zero = s.apply(np.zeros(s.band_count))
    coarse = s.decomposition.coarse
    layout = s.prepared.layout
    if representation == "rotvec":
        # Rebuild the rotations from G_fb with rotations.py (scipy), independently of the
        # engine's own fast conversion.
        q = s.motion.local_rotations()
        for j, cols in zip(layout.root_joints, layout.root_cols, strict=True):
            block = coarse[:, cols]
            q[:, j] = rot.quat_mul(rot.yaw_quat(block[:, 0]), rot.quat_exp(block[:, 1:]))
        for j, cols, ref in zip(
            layout.rotvec_joints, layout.rotvec_cols, layout.references, strict=True
        ):
            q[:, j] = rot.quat_mul(ref, rot.quat_exp(coarse[:, cols]))
        expected = rot.quat_to_matrix(q)
        assert np.abs(zero.local_rotation_matrices() - expected).max() < 1e-9
    else:
        assert np.allclose(zero.values[:, layout.euler_value_cols], coarse[:, layout.euler_cols])
    assert np.allclose(zero.values[:, layout.position_value_cols], coarse[:, layout.position_cols])
    assert jerk(zero) < 0.01 * jerk(s.motion)


def body_jerk(motion: Motion) -> float:
    """Jerk of the joints relative to the root: what the rotation bands change (the root
    translation is kept). End Sites are left out: 131_03's right thumb flips by 180
    degrees in a frame in the source (frame 235), and that one tip would dominate."""
    p = motion.positions()
    p = (p - p[:, :1])[:, ~motion.is_end_site]
    return float(np.mean(np.diff(p, n=3, axis=0) ** 2))


@pytest.mark.parametrize("clip", [WALK, "cmu/max/131_03", "fair/dab"])
def test_high_frequency_energy_grows_with_the_weights(library: Library, clip: str) -> None:
    s = session(library, motion_id=clip)
    jerks = [body_jerk(s.apply(np.full(s.band_count, a))) for a in np.linspace(0.0, 2.0, 9)]
    assert np.all(np.diff(jerks) > 0), jerks
    assert jerks[0] < 1e-3 * jerks[4] < jerks[8]


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_figure_5_3_low_pass_series_gets_smoother(library: Library, representation: str) -> None:
    s = session(library, representation=representation)
    fb = s.band_count
    jerks = []
    for removed in range(fb + 1):
        weights = np.ones(fb)
        weights[:removed] = 0.0
        jerks.append(jerk(s.apply(weights)))
    assert np.all(np.diff(jerks) < 0), jerks


def test_continuous_rotations_beat_the_papers_euler_filtering(library: Library) -> None:
    # 131_03's Euler channels jump by tens of degrees near gimbal lock; filtering them
    # directly (the paper) spreads those jumps into wobbles the rotvec default avoids.
    clip = "cmu/max/131_03"
    smooth = session(library, motion_id=clip)
    paper = session(library, motion_id=clip, representation="euler")
    weights = np.zeros(smooth.band_count)
    assert jerk(smooth.apply(weights)) < jerk(paper.apply(weights))


# ------------------------------------------------------------- the result


@pytest.mark.parametrize("clip", CLIPS)
def test_candidates_keep_bone_lengths_and_export_as_bvh(library: Library, clip: str) -> None:
    s = session(library, motion_id=clip, seed=11)
    original = s.motion
    parents = original.parents
    child = np.flatnonzero(parents >= 0)

    def bones(m: Motion) -> np.ndarray:
        p = m.positions()
        return np.linalg.norm(p[:, child] - p[:, parents[child]], axis=-1)

    for cand in s.candidates(0):
        m = cand.motion
        assert m.values.shape == original.values.shape
        assert np.array_equal(m.offsets, original.offsets)
        assert np.allclose(bones(m), bones(original), atol=1e-9)
        again = bvh.loads(bvh.dumps(m))
        assert np.allclose(again.positions(), m.positions(), atol=1e-5)
        assert cand.label.startswith("w=[") and cand.label.count(" ") == s.band_count - 1
        assert cand.motion_id == clip
        # The root still goes where it went.
        root = [c for c, _ in original.position_columns(0)]
        assert np.array_equal(m.values[:, root], original.values[:, root])


@pytest.mark.parametrize("representation", REPRESENTATIONS)
@pytest.mark.parametrize("step", [1, 2, 3])
def test_streamed_positions_match_the_built_candidate(
    library: Library, representation: str, step: int
) -> None:
    """A stream takes every step-th frame's positions without building the whole motion:
    the same poses as forward kinematics of the built candidate (spins included)."""
    for clip in (WALK, SPIN):
        s = session(library, motion_id=clip, seed=5, representation=representation)
        for cand in s.candidates(0):
            assert cand.positions is not None
            want = cand.motion.positions()[::step]
            got = cand.positions(step)
            assert got.shape == want.shape
            assert np.abs(got - want).max() < 1e-4 * np.ptp(want[..., 1])


def test_root_translation_is_edited_only_when_asked(library: Library) -> None:
    kept = session(library)
    edited = session(library, edit_root_translation=True)
    weights = np.zeros(kept.band_count)
    cols = [c for c, _ in kept.motion.position_columns(0)]
    assert np.array_equal(kept.apply(weights).values[:, cols], kept.motion.values[:, cols])
    moved = edited.apply(weights).values[:, cols]
    assert not np.allclose(moved, kept.motion.values[:, cols])
    assert np.abs(moved - kept.motion.values[:, cols]).max() < 5.0  # smoothed, not moved off


def test_continuous_rotvec_follows_steady_spins_through_full_turns() -> None:
    # The check asked of rotations.continuous_rotvec: a joint spinning three times about
    # a fixed (tilted) axis, passing exactly through the identity, keeps a smooth track.
    axis = np.array([0.3, 1.0, -0.2]) / np.linalg.norm([0.3, 1.0, -0.2])
    angle = np.linspace(0.0, 6.0 * np.pi, 361)
    q = rot.quat_exp(angle[:, None] * axis)
    q[120] = [0.0, 0.0, 0.0, 1.0]  # exactly a full turn, as a clean identity
    track = rot.continuous_rotvec(q[:, None])[:, 0]
    assert np.allclose(track, angle[:, None] * axis, atol=1e-9)


def test_root_heading_and_tilt_tracks_are_continuous(library: Library) -> None:
    # SPIN turns four times: whole-root rotation vectors jump where it passes near its
    # starting orientation; heading + swing does not.
    motion = library.get(SPIN).motion
    q = motion.local_rotations()[:, :1]
    assert edit_signal.count_jumps(rot.continuous_rotvec(q), q)[0] > 0
    heading, swing = edit_signal.heading_swing(q)
    assert edit_signal.count_jumps(rot.continuous_rotvec(swing), swing)[0] == 0
    steps = np.abs(np.diff(heading[:, 0]))
    true = np.linalg.norm(rot.quat_log(rot.quat_mul(rot.quat_inv(q[:-1]), q[1:])), axis=-1)
    assert np.all(steps <= 3 * true[:, 0] + 0.2)
    assert heading[:, 0].max() - heading[:, 0].min() > 6 * np.pi  # it did turn


# ------------------------------------------------------------- fast conversions


# ------------------------------------------------------------- genes and GA


def test_gene_operators_stay_in_range() -> None:
    rng = np.random.default_rng(5)
    for kind in edit.CROSSOVERS:
        ops = WeightOps(7, 0.5, 1.5, kind)
        a, b = ops.random(rng), ops.random(rng)
        for gene in (a, b):
            assert len(gene) == 7 and all(0.5 <= w <= 1.5 for w in gene)
        for _ in range(50):
            c, d = ops.crossover(a, b, rng)
            m = ops.mutate(c, rng)
            for gene in (c, d, m):
                assert len(gene) == 7 and all(0.5 <= w <= 1.5 for w in gene)
            assert m != c
            assert ops.decode(json.loads(json.dumps(ops.encode(m)))) == m
        if kind == "one_point":
            c, d = ops.crossover(a, b, rng)
            cut = next(i for i in range(7) if c[i] != a[i])
            assert c == a[:cut] + b[cut:] and d == b[:cut] + a[cut:]


def test_blend_children_lie_around_their_parents() -> None:
    ops = WeightOps(3, 0.0, 10.0, "blend", alpha=0.5)
    rng = np.random.default_rng(2)
    a, b = (4.0, 4.0, 4.0), (6.0, 6.0, 6.0)
    kids = np.array([ops.crossover(a, b, rng) for _ in range(300)]).reshape(-1, 3)
    assert kids.min() >= 3.0 and kids.max() <= 7.0  # alpha * spread beyond each parent
    assert kids.min() < 3.3 and kids.max() > 6.7


def test_four_distinct_candidates_each_generation_and_evolution(library: Library) -> None:
    s = session(library, seed=21)
    assert s.ga_options.population == 4
    original = jerk(s.motion)
    means = []
    generation = 0
    for _ in range(10):
        cands = s.candidates(generation)
        assert len(cands) == 4
        assert len({tuple(g) for g in s.evolution.get(generation).genes}) == 4
        assert len({c.motion.values.tobytes() for c in cands}) == 4
        # A simulated user who likes calmer motion: 5 for the calmest, 1 for the wildest.
        ratio = np.array([jerk(c.motion) / original for c in cands])
        means.append(float(np.mean(ratio)))
        ratings = [int(r) for r in 5 - np.argsort(np.argsort(ratio)) * 4 // 3]
        generation = s.rate(generation, ratings)
    assert np.mean(means[-3:]) < 0.6 * np.mean(means[:2])


def test_paper_preset_has_four_candidates_too(library: Library) -> None:
    s = session(library, ga={"preset": "paper"}, crossover="one_point", representation="euler")
    assert s.ga_options.population == 4
    assert len(s.candidates(0)) == 4
    s.rate(0, [1, 2, 3, 5])
    assert len(s.candidates(1)) == 4


def test_replay_from_saved_state_is_exact(library: Library) -> None:
    s = session(library, seed=99, crossover="one_point", weight_min=0.25, weight_max=1.75)
    generation = 0
    rng = np.random.default_rng(0)
    for step in range(6):
        if step == 3:
            generation = s.branch(1)
        generation = s.rate(generation, [int(x) for x in rng.integers(1, 6, 4)])
    state = json.loads(json.dumps(s.state()))
    again = EditSession(library, state["engine_options"], None, state["seed"], state=state)
    assert again.state() == s.state()
    for g in range(len(s.evolution.generations)):
        for a, b in zip(s.candidates(g), again.candidates(g), strict=True):
            assert a.label == b.label
            assert np.array_equal(a.motion.values, b.motion.values)


def test_info_and_gene_length(library: Library) -> None:
    s = session(library, motion_id="cmu/max/131_03")
    frames = s.motion.num_frames
    assert s.info() == {"band_count": wv.band_count(frames, "sym4")[0]}
    assert all(len(g) == s.band_count for g in s.evolution.get(0).genes)
    haar = session(library, motion_id="cmu/max/131_03", wavelet="haar")
    assert haar.info()["band_count"] == wv.paper_band_count(frames)  # haar fits the paper's fb


# ------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"motion_id": None}, "needs motion_id"),
        ({"motion_id": ""}, "needs motion_id"),
        ({"motion_id": "cmu/nope"}, "not in the library"),
        ({"weight_min": 2.0, "weight_max": 1.0}, "smaller than weight_max"),
        ({"weight_min": float("nan")}, "finite"),
        ({"weight_max": "2"}, "must be a number"),
        ({"representation": "quat"}, "representation must be one of"),
        ({"crossover": "two_point"}, "crossover must be one of"),
        ({"wavelet": "morl"}, "wavelet must be a discrete"),
        ({"boundary": "smooth"}, "boundary mode"),
        ({"transform": "cwt"}, "transform must be one of"),
        ({"edit_root_translation": "yes"}, "true or false"),
        ({"blend_alpha": 5}, "blend_alpha"),
        ({"mutation_scale": 0}, "mutation_scale"),
        ({"levels": 3}, "unknown Edit engine options"),
    ],
)
def test_bad_options_raise_value_errors(
    library: Library, options: dict[str, Any], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        EditSession(library, {"motion_id": WALK, **options}, None, 0)


def test_bad_ratings_and_weights(library: Library) -> None:
    s = session(library)
    with pytest.raises(ValueError, match="4 ratings"):
        s.rate(0, [3, 3, 3])
    with pytest.raises(ValueError, match="within 1..5"):
        s.rate(0, [0, 3, 3, 3])
    with pytest.raises(ValueError, match="band weights"):
        s.apply(np.ones(s.band_count + 2))


def test_every_default_library_motion_edits(prepared_cache: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        library = Library.default(cache_dir=prepared_cache)
    assert len(library) > 0
    for entry_id in library.ids:
        s = EditSession(library, {"motion_id": entry_id}, None, 7)
        assert s.band_count >= 1
        first = s.candidates(0)
        assert len({c.motion.values.tobytes() for c in first}) == 4, entry_id
        assert same_pose(s.apply(np.ones(s.band_count)), s.motion), entry_id
        nxt = s.candidates(s.rate(0, [5, 1, 3, 2]))
        assert len({c.motion.values.tobytes() for c in nxt}) == 4, entry_id


def test_the_service_entry_points(library: Library) -> None:
    from iec_motion import engines

    s = engines.create("edit", library, {"motion_id": WALK, "wavelet": ""}, {"preset": "paper"}, 5)
    assert isinstance(s, EditSession)
    assert (s.kind, s.rating_kind, s.info()) == ("edit", "scores", {"band_count": s.band_count})
    assert s.options["wavelet"] == wv.DEFAULT_WAVELET  # "" from the wire means the default
    nxt = s.rate(0, [5, 4, 1, 1])
    state = json.loads(json.dumps(s.state()))
    again = engines.restore("edit", library, state)
    assert [c.label for c in again.candidates(nxt)] == [c.label for c in s.candidates(nxt)]
