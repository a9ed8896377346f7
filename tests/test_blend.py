"""Joining sub-motions: eq. 4.1/4.2, slerp vs Euler lerp, floor alignment, BVH export."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from iec_motion import bvh
from iec_motion import rotations as rot
from iec_motion.engines.generate import blend as bl
from iec_motion.engines.generate import seams
from iec_motion.engines.generate import table as tb
from iec_motion.engines.generate import transitions as tr
from iec_motion.library import Library
from iec_motion.motion import Motion


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory):
    library = Library.default(cache_dir=tmp_path_factory.mktemp("cache"))
    ids = tr.default_motion_ids(library)
    clips = tr.reference_clips(library, ids)
    table = tb.table_for_library(library, ids, motions=clips)[0]
    return table, clips


def test_weights_are_eq_4_2() -> None:
    a = bl.blend_weights(3)
    u = np.array([1, 2, 3]) / 4
    assert np.allclose(a, 2 * u**3 - 3 * u**2 + 1)
    w = bl.blend_weights(40)
    assert np.all(np.diff(w) < 0) and 0.99 < w[0] < 1 and 0 < w[-1] < 0.01
    assert np.allclose(w + w[::-1], 1.0)
    with pytest.raises(ValueError):
        bl.blend_weights(0)


def test_slerp_blend_endpoints_hemisphere_and_midpoint() -> None:
    rng = np.random.default_rng(1)
    q1 = rot.quat_normalize(rng.normal(size=(3, 5, 4)))
    q2 = rot.quat_normalize(rng.normal(size=(3, 5, 4)))
    a = np.array([1.0, 0.5, 0.0])
    out = bl.blend_rotations(q1, q2, a)
    same = lambda p, q: np.allclose(np.abs(np.sum(p * q, axis=-1)), 1.0)  # noqa: E731
    assert same(out[0], q1[0]) and same(out[2], q2[2])
    assert same(bl.blend_rotations(q1, -q2, a), out)  # q and -q are one rotation
    half = np.abs(np.sum(out[1] * q1[1], axis=-1))
    whole = np.abs(np.sum(q2[1] * q1[1], axis=-1))
    assert np.allclose(2 * np.arccos(np.clip(half, 0, 1)), np.arccos(np.clip(whole, 0, 1)))


def test_euler_lerp_is_eq_4_1_on_values() -> None:
    v1, v2 = np.full((2, 3), 10.0), np.full((2, 3), 30.0)
    assert np.allclose(bl.blend_euler(v1, v2, np.array([0.75, 0.25])), [[15] * 3, [25] * 3])


def test_floor_transforms_compose_and_agree_on_points_and_rotations() -> None:
    a = bl.FloorTransform(0.4, 1.0, -2.0)
    b = bl.FloorTransform(-1.3, 0.5, 3.0)
    p = np.random.default_rng(2).normal(size=(7, 3))
    assert np.allclose(a.then(b).points(p), a.points(b.points(p)))
    assert np.allclose(a.points(p)[:, 1], p[:, 1])  # height kept
    q = rot.quat_normalize(np.random.default_rng(3).normal(size=(7, 4)))
    v = np.array([0.3, -0.2, 1.0])
    turned = rot.quat_rotate(a.quats(q), v)
    assert np.allclose(turned, bl.FloorTransform(a.theta).points(rot.quat_rotate(q, v)))


def _continuation_gene(table: tr.TransitionTable, clip: int) -> list[int]:
    segs = np.flatnonzero(table.seg_clip == clip)
    return [int(s) for s in segs[:3]]


def test_continuations_replay_the_clip(setup) -> None:
    table, clips = setup
    gene = _continuation_gene(table, 0)
    joined = bl.Joiner(table, clips).build(gene)
    assert joined.seams == []
    start, stop = int(table.seg_start[gene[0]]), int(table.seg_stop[gene[-1]])
    ref = clips[0].slice_frames(start, stop).positions()
    out = joined.motion.positions()
    shift = ref[0, 0] - out[0, 0]
    shift[1] = 0.0
    assert np.allclose(out + shift, ref, atol=1e-6)
    assert out[0, 0, 0] == pytest.approx(0.0) and out[0, 0, 2] == pytest.approx(0.0)


def _transition(table: tr.TransitionTable, cross: bool) -> tuple[int, int]:
    for a, b in sorted(table.edge_distance):
        if (table.seg_clip[a] != table.seg_clip[b]) == cross:
            return a, b
    raise AssertionError("no such transition")


@pytest.mark.parametrize("alignment", bl.ALIGNMENTS)
def test_a_transition_continues_the_root_path(setup, alignment: str) -> None:
    table, clips = setup
    a, b = _transition(table, cross=True)
    joined = bl.Joiner(table, clips, alignment=alignment).build([a, b])
    ((s0, s1),) = joined.seams
    assert s1 - s0 == table.blend_frames
    root = joined.motion.positions()[:, 0]
    step = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=1)
    src = np.concatenate(
        [np.linalg.norm(np.diff(c.positions()[:, 0, [0, 2]], axis=0), axis=1) for c in clips]
    )
    # No jump at the seam: floor speed stays within what the sources show.
    assert step[s0 - 2 : s1 + 2].max() <= np.percentile(src, 99.9)
    # Height kept: the blended root height lies between the two sources' heights.
    ha = clips[table.seg_clip[a]].positions()[table.seg_stop[a] : table.seg_stop[a] + 40, 0, 1]
    hb = clips[table.seg_clip[b]].positions()[table.seg_start[b] : table.seg_start[b] + 40, 0, 1]
    y = root[s0:s1, 1]
    assert np.all(y >= np.minimum(ha, hb) - 1e-6) and np.all(y <= np.maximum(ha, hb) + 1e-6)


def test_euler_lerp_twists_when_one_side_carries_whole_turns(setup) -> None:
    table, clips = setup
    a, b = _transition(table, cross=True)
    ca, cb = int(table.seg_clip[a]), int(table.seg_clip[b])
    spun = list(clips)
    values = clips[cb].values.copy()
    cols = [c for j in range(1, clips[cb].num_joints) for c in clips[cb].rotation_columns(j)]
    values[:, cols] += 360.0
    spun[cb] = clips[cb].with_values(values)
    assert ca != cb
    plain = bl.Joiner(table, clips).build([a, b]).motion.positions()
    assert np.allclose(bl.Joiner(table, spun).build([a, b]).motion.positions(), plain, atol=1e-6)
    lerp = bl.Joiner(table, spun, blend="euler_lerp").build([a, b]).motion.positions()
    assert np.abs(lerp - plain).max() > 1.0  # limbs swing through whole turns


@pytest.mark.parametrize("blend", bl.BLENDS)
@pytest.mark.parametrize("step", [1, 2, 3])
def test_positions_without_building_match_the_built_motion(setup, blend: str, step: int) -> None:
    """The stream's shortcut (clip positions under each piece's placement) shows the same
    poses as forward kinematics of the built motion, for genes that cross clips."""
    from iec_motion.engines.generate.engine import GenerateOps

    table, clips = setup
    joiner = bl.Joiner(table, clips, blend=blend)
    ops = GenerateOps(table, 6)
    rng = np.random.default_rng(step)
    crossed = 0
    for _ in range(6):
        gene = ops.random(rng)
        clips_of = table.seg_clip[np.asarray(gene)]
        crossed += int(np.count_nonzero(clips_of[1:] != clips_of[:-1]))
        built = joiner.build(gene).motion
        want = built.positions()[::step]
        got = joiner.positions(gene, step)
        assert got.shape == want.shape
        height = np.ptp(want[..., 1])
        assert np.abs(got - want).max() < 1e-4 * height
    assert crossed > 0  # the genes do blend between clips


def test_built_motion_exports_as_bvh_and_reads_back(setup) -> None:
    table, clips = setup
    a, b = _transition(table, cross=True)
    motion = bl.Joiner(table, clips).build([a, b]).motion
    text = bvh.dumps(motion)
    back = bvh.loads(text)
    assert back.num_frames == motion.num_frames
    assert back.joint_names == motion.joint_names
    assert np.allclose(back.positions(), motion.positions(), atol=1e-5)


def test_seam_screen_scores_match_the_built_seams(setup) -> None:
    table, clips = setup
    screen = seams.SeamScreen(clips, table.blend_frames, table.stride)
    joiner = bl.Joiner(table, clips)
    for a, b in sorted(table.edge_distance)[:6]:
        i, j = int(table.seg_stop[a]), int(table.seg_start[b])
        score = screen.score(int(table.seg_clip[a]), i, int(table.seg_clip[b]), j)
        joined = joiner.build([a, b])
        acc = seams.joint_accelerations(joined.motion, table.stride).max(axis=1)
        ((s0, s1),) = joined.seams
        built = acc[s0 - table.stride : s1 + table.stride].max() / screen.reference
        assert built == pytest.approx(score, rel=1e-6)
        assert score <= 1.0  # the table only keeps transitions that pass


def test_bad_joiner_options(setup) -> None:
    table, clips = setup
    with pytest.raises(ValueError, match="blend"):
        bl.Joiner(table, clips, blend="cubic")
    with pytest.raises(ValueError, match="alignment"):
        bl.Joiner(table, clips, alignment="none")


def _every_joint_positioned(motion: Motion) -> Motion:
    """The motion with position channels on every joint (as some capture software
    writes it: the positions hold the bone offsets)."""
    channels = [
        () if motion.is_end_site[j] else ("Xposition", "Yposition", "Zposition", *c)
        for j, c in enumerate(motion.channels)
        for c in [tuple(x for x in c if x.endswith("rotation"))]
    ]
    width = sum(len(c) for c in channels)
    layout = replace(motion, channels=channels, values=np.zeros((motion.num_frames, width)))
    return layout.with_pose(motion.local_rotations(), motion.local_translations())


@pytest.mark.parametrize("alignment", bl.ALIGNMENTS)
@pytest.mark.parametrize("positioned", [False, True])
def test_seam_screen_scores_as_the_spliced_motion_does(
    setup, alignment: str, positioned: bool
) -> None:
    """The screen's array path gives the score of the splice built as a Motion (Euler
    channels and forward kinematics from them), also next to clip ends (less context)
    and with position channels on every joint."""
    table, clips = setup
    clips = [_every_joint_positioned(c) for c in clips[:2]] if positioned else clips[:2]
    f, step = table.blend_frames, table.stride
    screen = seams.SeamScreen(clips, f, step, alignment=alignment)
    rng = np.random.default_rng(5)
    cases = [(0, 1, 1, clips[1].num_frames - f - 1), (1, clips[1].num_frames - f, 0, 0)]
    for _ in range(8):
        ca, cb = int(rng.integers(2)), int(rng.integers(2))
        cases.append(
            (
                ca,
                int(rng.integers(clips[ca].num_frames - f + 1)),
                cb,
                int(rng.integers(clips[cb].num_frames - f + 1)),
            )
        )
    batched = seams.SeamScreen(clips, f, step, alignment=alignment)
    batched.prefetch(cases)  # one pass for all, as a table build asks
    assert all(batched.known(*c) for c in cases)
    ctx = 2 * step
    for ca, i, cb, j in cases:
        m = screen.joiner.splice(ca, i, cb, j, ctx)
        acc = seams.joint_accelerations(m, step).max(axis=1)
        lo = min(ctx, i) - step
        want = acc[max(lo, 0) : lo + f + 2 * step].max() / screen.reference
        assert screen.score(ca, i, cb, j) == pytest.approx(want, rel=1e-9), (ca, i, cb, j)
        assert batched.score(ca, i, cb, j) == pytest.approx(want, rel=1e-9), (ca, i, cb, j)
