"""Transitions: pose distances, minima, skeleton groups, cutting, the follow table, cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from iec_motion import ops
from iec_motion.engines.generate import distance as dm
from iec_motion.engines.generate import minima
from iec_motion.engines.generate import table as tb
from iec_motion.engines.generate import transitions as tr
from iec_motion.library import Library
from iec_motion.motion import Motion


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library.default(cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def group(library: Library) -> tuple[list[str], list]:
    ids = tr.default_motion_ids(library)
    return ids, tr.reference_clips(library, ids)


@pytest.fixture(scope="module")
def table(library: Library, group: tuple[list[str], list]) -> tr.TransitionTable:
    ids, clips = group
    return tb.table_for_library(library, ids, motions=clips)[0]


def _turn(points: np.ndarray, theta: float, tx: float, tz: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    out = points.copy()
    out[..., 0] = c * points[..., 0] + s * points[..., 2] + tx
    out[..., 2] = -s * points[..., 0] + c * points[..., 2] + tz
    return out


# ------------------------------------------------------------------ distances


def test_closed_form_distance_matches_brute_force_minimum() -> None:
    rng = np.random.default_rng(3)
    pa = rng.normal(size=(9, 5, 3)) * [1.0, 2.0, 1.0]
    pb = rng.normal(size=(8, 5, 3))
    k = 3
    d = tr.point_cloud_distance_matrix(pa, pb, k)
    assert d.shape == (7, 6)
    thetas = np.linspace(-np.pi, np.pi, 721)
    for i in (0, 3, 6):
        for j in (0, 2, 5):
            a, b = pa[i : i + k], pb[j : j + k]
            theta, tx, tz = dm.optimal_floor_transform(a, b)
            direct = np.mean(np.sum((a - _turn(b, theta, tx, tz)) ** 2, axis=-1))
            assert d[i, j] == pytest.approx(direct, rel=1e-9, abs=1e-12)
            # No other rotation (with its best translation) does better.
            for t in thetas[::20]:
                moved = _turn(b, t, 0.0, 0.0)
                shift = (a - moved).reshape(-1, 3).mean(axis=0)
                shift[1] = 0.0
                other = np.mean(np.sum((a - moved - shift) ** 2, axis=-1))
                assert other >= d[i, j] - 1e-9


def test_distance_ignores_turns_and_floor_shifts_but_not_height() -> None:
    rng = np.random.default_rng(4)
    pa = rng.normal(size=(12, 6, 3))
    moved = _turn(pa, 1.1, 5.0, -3.0)
    d = tr.point_cloud_distance_matrix(pa, moved, 4)
    assert np.allclose(np.diag(d), 0.0, atol=1e-9)
    lifted = pa + [0.0, 0.5, 0.0]
    assert np.allclose(np.diag(tr.point_cloud_distance_matrix(pa, lifted, 4)), 0.25)


def test_optimal_floor_transform_recovers_a_known_one() -> None:
    rng = np.random.default_rng(5)
    pb = rng.normal(size=(20, 3))
    pa = _turn(pb, -0.7, 2.0, 4.0)
    theta, tx, tz = dm.optimal_floor_transform(pa, pb)
    assert (theta, tx, tz) == pytest.approx((-0.7, 2.0, 4.0), abs=1e-9)


def test_blocked_minima_equal_one_block(monkeypatch: pytest.MonkeyPatch, group) -> None:
    _, clips = group
    params = tr.Params.of(clips[0].frame_time)
    tracks = [t[:150] for t in tr.tracks_for(clips, "point_cloud", params.stride)]
    kwargs = dict(metric="point_cloud", window=params.window, min_gap=20, margin=5)
    monkeypatch.setattr(minima, "_BLOCK_ROWS", 10_000)
    whole = tr.find_minima(tracks, **kwargs)
    monkeypatch.setattr(minima, "_BLOCK_ROWS", 7)
    blocked = tr.find_minima(tracks, **kwargs)
    assert len(whole) > 50
    for name in ("clip_a", "frame_a", "clip_b", "frame_b"):
        assert np.array_equal(getattr(whole, name), getattr(blocked, name))
    assert np.allclose(whole.distance, blocked.distance)
    # Every minimum is one: no neighbour is smaller (checked directly, away from the
    # excluded borders).
    full = tr.point_cloud_distance_matrix(np.concatenate(tracks), np.concatenate(tracks), 10)
    starts = np.cumsum([0] + [len(t) for t in tracks])
    checked = 0
    for a, i, b, j, d in zip(
        whole.clip_a, whole.frame_a, whole.clip_b, whole.frame_b, whole.distance, strict=True
    ):
        gi, gj = starts[a] + i, starts[b] + j
        assert full[gi, gj] == pytest.approx(d)
        na, nb = len(tracks[a]), len(tracks[b])
        inner = min(i, j) > 5 and i + 1 <= na - 10 + 1 - 5 and j + 1 <= nb - 10 + 1 - 5
        if inner and (a != b or abs(i - j) > 21):
            assert d <= full[gi - 1 : gi + 2, gj - 1 : gj + 2].min() + 1e-9
            checked += 1
    assert checked > 20


def test_minima_respect_margin_and_self_gap(group) -> None:
    _, clips = group
    params = tr.Params.of(clips[0].frame_time)
    tracks = tr.tracks_for(clips[2:], "point_cloud", params.stride)
    cand = tr.find_minima(tracks, metric="point_cloud", window=10, min_gap=25, margin=8)
    lengths = np.array([len(t) for t in tracks])
    assert np.all(cand.frame_a >= 8) and np.all(cand.frame_b >= 8)
    assert np.all(cand.frame_a + 8 <= lengths[cand.clip_a] - 10 + 1)
    same = cand.clip_a == cand.clip_b
    assert np.all(np.abs(cand.frame_a - cand.frame_b)[same] >= 25)


def test_paper_metric_is_the_difference_of_angle_sums(group) -> None:
    _, clips = group
    m = clips[2]
    sums = tr.angle_sums(m)
    cols = [c for j in range(m.num_joints) for c in m.rotation_columns(j)]
    assert sums[10] == pytest.approx(m.values[10, cols].sum())
    d = tr.paper_distance_matrix(sums[:5], sums[:7])
    assert d[3, 6] == pytest.approx(abs(sums[3] - sums[6]))
    cand = tr.find_minima([sums[::4]], metric="paper", window=10, min_gap=20, margin=5)
    assert len(cand) > 0 and np.all(cand.distance >= 0)


# ------------------------------------------------------------ skeletons


def test_default_library_has_four_skeleton_groups(library: Library) -> None:
    groups = tr.skeleton_groups(library)
    assert sorted(len(g) for g in groups) == [3, 4, 4, 4]
    assert tr.default_motion_ids(library) == [
        "cmu/mb/01_01",
        "cmu/mb/01_03",
        "cmu/mb/02_01",
        "cmu/mb/unidentified_walk",
    ]
    # Same joint tree, but the 3dsMax conversion names its joints otherwise.
    why = tr.compatible(library.get("cmu/mb/01_01").motion, library.get("cmu/max/131_01").motion)
    assert why is not None and "names agree" in why


def test_onto_reference_keeps_bone_directions_and_scales_the_root(library: Library) -> None:
    ref = library.get("cmu/mb/01_01").motion
    other = library.get("cmu/mb/02_01").motion
    moved = tr.onto_reference(other, ref, name="x")
    assert moved.joint_names == ref.joint_names
    assert np.array_equal(moved.offsets, ref.offsets)

    def directions(m: Motion) -> np.ndarray:
        p = m.positions()
        d = p[:, 1:] - p[:, m.parents[1:]]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        return np.where(n > 1e-9, d / np.maximum(n, 1e-12), 0.0)

    # every bone points where the other subject's does, frame by frame
    np.testing.assert_allclose(directions(moved), directions(other), atol=1e-7)
    ratio = ops.height(ref) / ops.height(other)
    assert ratio != pytest.approx(1.0, abs=1e-3)
    assert np.allclose(moved.local_translations()[:, 0], other.local_translations()[:, 0] * ratio)
    with pytest.raises(tr.SkeletonMismatch, match="cannot share"):
        tr.onto_reference(library.get("fair/dab").motion, ref)


def test_other_euler_orders_are_rewritten_in_the_reference_layout(library: Library) -> None:
    # 131_02 onto 131_01 (same layout) and the 30 fps jumping jacks (resampled to 120 fps).
    ref = library.get("cmu/max/131_01").motion
    jj = library.get("cmu/max/jumping_jacks_30fps").motion
    moved = tr.onto_reference(jj, ref)
    assert moved.frame_time == ref.frame_time
    assert moved.duration == pytest.approx(jj.duration, abs=4 * jj.frame_time)


# ------------------------------------------------------------------ table


def test_table_partitions_every_clip_and_keeps_the_head_tail_rule(
    table: tr.TransitionTable,
) -> None:
    assert len(table) > 20 and len(table.edge_distance) > 20
    for c, n in enumerate(table.clip_frames):
        segs = np.flatnonzero(table.seg_clip == c)
        starts, stops = table.seg_start[segs], table.seg_stop[segs]
        assert starts[0] == 0 and stops[-1] == n
        assert np.array_equal(starts[1:], stops[:-1])
    short_clip = (table.seg_start == 0) & (table.seg_stop == table.clip_frames[table.seg_clip])
    lengths = (table.seg_stop - table.seg_start)[~short_clip]
    assert lengths.min() >= table.meta["min_segment"]
    # Heads have no predecessor and tails no successor, so the table alone keeps the rule.
    assert not table.follows[:, table.is_head].any()
    assert not table.follows[table.is_tail].any()
    for (a, b), d in table.edge_distance.items():
        # Within the global threshold, or one of a clip pair's own best (pair limit).
        cross = table.seg_clip[a] != table.seg_clip[b]
        assert table.follows[a, b] and d <= (table.meta["pair_limit"] if cross else table.threshold)
        assert table.seg_stop[a] + table.blend_frames <= table.clip_frames[table.seg_clip[a]]
    for a in range(len(table) - 1):
        if table.is_continuation(a, a + 1):
            assert table.follows[a, a + 1]


def test_cross_clip_transitions_exist_with_the_auto_threshold(
    table: tr.TransitionTable, group
) -> None:
    cross = [(a, b) for a, b in table.edge_distance if table.seg_clip[a] != table.seg_clip[b]]
    assert cross, "the default library should mix clips"
    metres = np.sqrt(table.threshold) * ops.metres_per_unit(group[1][0])
    assert table.meta["threshold_option"] == pytest.approx(metres)
    assert 0.02 < metres < 0.15


def _pair_counts(table: tr.TransitionTable) -> dict[tuple[int, int], int]:
    counts: dict[tuple[int, int], int] = {}
    for a, b in table.edge_distance:
        key = (int(table.seg_clip[a]), int(table.seg_clip[b]))
        counts[key] = counts.get(key, 0) + 1
    return counts


def test_every_pair_of_clips_is_connected(table: tr.TransitionTable) -> None:
    """One global threshold left the default library with 2 transitions between different
    clips; each ordered pair now keeps its own best ones (seam-screened or not)."""
    counts = _pair_counts(table)
    k = table.meta["pair_transitions"]
    clips = len(table.clip_ids)
    pairs = [(a, b) for a in range(clips) for b in range(clips) if a != b]
    assert k == tr.PAIR_TRANSITIONS > 0
    assert all(counts.get(p, 0) >= 2 for p in pairs), counts
    # The two long takes have plenty of matches: the guarantee is met in full there.
    assert counts[(0, 1)] >= k and counts[(1, 0)] >= k
    cross = sum(v for (a, b), v in counts.items() if a != b)
    assert cross >= 3 * len(pairs)
    # Cross-clip transitions above the global threshold are the pairs' own best ones.
    above = [
        d
        for (a, b), d in table.edge_distance.items()
        if table.seg_clip[a] != table.seg_clip[b] and d > table.threshold
    ]
    assert above and max(above) <= table.meta["pair_limit"]


def test_pair_transitions_off_is_the_global_threshold_alone(library: Library, group) -> None:
    ids, clips = group
    table = tb.table_for_library(library, ids, motions=clips, pair_transitions=0)[0]
    assert all(d <= table.threshold for d in table.edge_distance.values())
    cross = sum(v for (a, b), v in _pair_counts(table).items() if a != b)
    assert cross < 8
    with pytest.raises(ValueError, match="pair_transitions"):
        tr.build_table(ids, clips, pair_transitions=-1)


def test_pair_threshold_override_bounds_the_pairs(library: Library, group) -> None:
    ids, clips = group
    table = tb.table_for_library(library, ids, motions=clips, pair_threshold=0.12)[0]
    assert table.meta["pair_threshold_option"] == pytest.approx(0.12)
    limit = (0.12 / ops.CMU_UNIT_METRES) ** 2
    assert all(d <= max(limit, table.threshold) for d in table.edge_distance.values())


def test_edge_distances_are_the_distances_at_the_cuts(table: tr.TransitionTable, group) -> None:
    """Transition points moved onto an existing cut are measured where they land: every
    edge's distance is the window distance at its own frames."""
    _, clips = group
    params = tr.Params.of(clips[0].frame_time)
    measure = tr._window_measure(clips, "point_cloud", params)
    for (a, b), d in table.edge_distance.items():
        ca, cb = int(table.seg_clip[a]), int(table.seg_clip[b])
        got = measure(ca, int(table.seg_stop[a]), cb, int(table.seg_start[b]))
        assert got == pytest.approx(d, rel=1e-6, abs=1e-9)


def test_threshold_override_in_metres(library: Library, group) -> None:
    ids, clips = group
    strict = tb.table_for_library(library, ids, motions=clips, threshold=0.03, pair_transitions=0)[
        0
    ]
    loose = tb.table_for_library(library, ids, motions=clips, threshold=0.12, pair_transitions=0)[0]
    assert strict.meta["threshold_option"] == pytest.approx(0.03)
    assert len(strict.edge_distance) < len(loose.edge_distance)
    limit = (0.03 / ops.CMU_UNIT_METRES) ** 2
    assert all(d <= limit for d in strict.edge_distance.values())


def test_candidates_are_cached_under_the_library_cache(library: Library, group) -> None:
    ids, clips = group
    files = list((Path(library.cache_dir) / "transitions").glob("*.npz"))
    assert files, "the table fixture should have written the cache"
    again = tb.table_for_library(library, ids, motions=clips)[0]
    fresh = tr.build_table(ids, clips)
    assert np.array_equal(again.follows, fresh.follows)
    assert np.array_equal(again.seg_start, fresh.seg_start)


def test_walk_lengths_and_gene_checks(table: tr.TransitionTable) -> None:
    can = table.walk_lengths(6)
    assert can[1].all() and can[6].any()
    assert not can[2][table.is_tail].any()
    start = int(np.flatnonzero(can[6])[0])
    gene = [start]
    for left in range(5, 0, -1):
        gene.append(int(np.flatnonzero(table.follows[gene[-1]] & can[left])[0]))
    assert table.check_gene(gene) is None
    head = int(np.flatnonzero(table.is_head)[0])
    assert "only stand first" in str(table.check_gene([gene[0], head]))
    assert "does not exist" in str(table.check_gene([len(table)]))


def test_groups_need_clips(library: Library) -> None:
    with pytest.raises(ValueError, match="lacks"):
        tr.reference_clips(library, ["cmu/mb/nope"])
    with pytest.raises(tr.SkeletonMismatch):
        tr.reference_clips(library, ["cmu/mb/01_01", "cmu/max/131_01"])
