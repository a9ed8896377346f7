"""The indexed search for transition candidates against the exhaustive search."""

from __future__ import annotations

import numpy as np
import pytest

from iec_motion import ops
from iec_motion import rotations as rot
from iec_motion.engines.generate import transition_index as ti
from iec_motion.engines.generate import transitions as tr
from iec_motion.engines.generate.minima import QUANTILE_LEVELS
from iec_motion.engines.generate.search_space import window_features
from iec_motion.library import Library


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    library = Library.default(cache_dir=tmp_path_factory.mktemp("cache"))
    ids = tr.default_motion_ids(library)
    clips = tr.reference_clips(library, ids)
    params = tr.Params.of(clips[0].frame_time)
    return library, ids, clips, params


def _keys(c: tr.Candidates) -> np.ndarray:
    return np.stack([c.clip_a, c.frame_a, c.clip_b, c.frame_b], axis=1)


def test_index_recall_on_the_default_library(setup: tuple) -> None:
    _, _, clips, params = setup
    exhaustive = tr.compute_candidates(clips, "point_cloud", params, "exhaustive")
    indexed = tr.compute_candidates(clips, "point_cloud", params, "index")
    height = ops.height(clips[0])
    limit = tr.auto_threshold(exhaustive, "point_cloud", height)
    ex = {tuple(k): d for k, d in zip(_keys(exhaustive).tolist(), exhaustive.distance, strict=True)}
    found = {tuple(k): d for k, d in zip(_keys(indexed).tolist(), indexed.distance, strict=True)}
    # Every minimum the index reports is one of the exhaustive search's, same distance.
    assert found and set(found) <= set(ex)
    assert all(found[k] == pytest.approx(ex[k], rel=1e-9, abs=1e-12) for k in found)
    below = [k for k, d in ex.items() if d <= limit]
    recall = sum(k in found for k in below) / len(below)
    assert len(below) > 100 and recall >= 0.95, recall
    # The sampled quantiles give about the same automatic threshold.
    assert tr.auto_threshold(indexed, "point_cloud", height) == pytest.approx(limit, rel=0.1)


def test_index_result_does_not_depend_on_the_block_split(setup: tuple) -> None:
    _, _, clips, params = setup
    tracks = tr.tracks_for(clips, "point_cloud", params.stride)
    feats = [tr.clip_features(m, t, clips[0], params) for m, t in zip(clips, tracks, strict=True)]
    whole = tr.index_candidates(tracks, feats, params, clips[0])

    def reversed_small_blocks(prep: ti.Prepared, blocks: list) -> list:
        small = prep.blocks(size=300)
        parts = [ti.run_block(prep, b) for b in reversed(small)]
        return parts

    split = tr.index_candidates(tracks, feats, params, clips[0], reversed_small_blocks)
    assert np.array_equal(_keys(whole), _keys(split))
    assert np.array_equal(whole.distance, split.distance)
    assert np.array_equal(whole.quantiles, split.quantiles)


def test_features_ignore_heading_and_floor_position(setup: tuple) -> None:
    _, _, clips, params = setup
    motion = clips[2]
    track = tr.tracks_for([motion], "point_cloud", params.stride)[0]
    feats = tr.clip_features(motion, track, clips[0], params)
    # The same clip turned 70 degrees about the vertical and moved over the floor.
    q = motion.local_rotations()
    root = int(np.flatnonzero(motion.parents < 0)[0])
    yaw = rot.yaw_quat(np.full(motion.num_frames, np.deg2rad(70.0)))
    q[:, root] = rot.quat_mul(yaw, q[:, root])
    t = motion.local_translations()
    t[:, root] = rot.quat_rotate(yaw, t[:, root]) + [3.0, 0.0, -2.0]
    moved = motion.with_pose(q, t)
    moved_track = tr.tracks_for([moved], "point_cloud", params.stride)[0]
    moved_feats = tr.clip_features(moved, moved_track, clips[0], params)
    assert np.abs(moved_feats - feats).max() < 1e-4 * ops.height(motion)


def test_auto_search_is_exhaustive_for_small_libraries_and_the_paper_metric() -> None:
    assert tr.resolve_search("auto", "point_cloud", 100) == "exhaustive"
    assert tr.resolve_search("auto", "point_cloud", 10**6) == "index"
    assert tr.resolve_search("index", "paper", 10**6) == "exhaustive"
    with pytest.raises(ValueError, match="search must be one of"):
        tr.resolve_search("kd", "point_cloud", 10)


def _similar_takes(n: int, frames: int = 150, seed: int = 0) -> list[np.ndarray]:
    """Coarse tracks of n takes of one cyclic action (an archive's many similar takes):
    each its own phase, speed and noise, travelling along x."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(10, 3)) * [0.3, 0.5, 0.3] + [0.0, 1.0, 0.0]
    amp = rng.normal(size=(2, 10, 3)) * 0.15
    t = np.arange(frames)
    out = []
    for _ in range(n):
        phase = rng.uniform(0, 2 * np.pi) + 2 * np.pi * t / (30 * rng.uniform(0.9, 1.1))
        wave = np.sin(phase)[:, None, None] * amp[0] + np.sin(2 * phase)[:, None, None] * amp[1]
        pos = base + wave
        pos = pos + rng.normal(size=pos.shape) * 0.005
        pos[:, :, 0] += 0.04 * t[:, None]
        out.append(pos)
    return out


def _prepared(n: int) -> ti.Prepared:
    tracks = _similar_takes(n)
    feats = [window_features(x, np.zeros(len(x)), 10) for x in tracks]
    return ti.prepare(
        tracks,
        feats,
        window=10,
        min_gap=20,
        margin=20,
        levels=QUANTILE_LEVELS,
        follow=lambda q: 1.5 * float(q[3]),  # as the engine: a margin over a low quantile
    )


def test_work_per_window_stays_bounded_as_similar_takes_multiply(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Every step of every walk scores one neighbourhood: count them per seeding window.
    scored = [0]
    score = ti.neighbourhoods

    def counting(
        space: ti.SearchSpace, i: np.ndarray, j: np.ndarray, exact: bool = True
    ) -> np.ndarray:
        scored[0] += len(i)
        return score(space, i, j, exact)

    monkeypatch.setattr(ti, "neighbourhoods", counting)

    def per_row(prep: ti.Prepared, **bounds: object) -> tuple[float, float]:
        scored[0] = 0
        m = len(prep.space.clip)
        got = ti.query_block(prep.space, prep.index, 0, m, follow_below=prep.follow_below, **bounds)
        rows = int(prep.space.valid[:: ti.ROW_STEP].sum())
        return scored[0] / rows, len(got[0]) / rows

    small, large = _prepared(12), _prepared(24)
    (w_small, n_small), (w_large, n_large) = per_row(small), per_row(large)
    # Twice the similar takes: about the same work and minima per window (bounded by
    # the seeds a window walks and the valley rounds), not twice as much.
    assert w_large < 1.25 * w_small, (w_small, w_large)
    assert n_large < 2 * ti.NEIGHBOURS and n_large < 1.25 * n_small
    # Without the bounds (as before them) the work per window grows with the takes:
    # the measure above tells them apart.
    unbounded = {"neighbours": 64, "valley_rounds": None}
    u_small, u_large = per_row(small, **unbounded)[0], per_row(large, **unbounded)[0]
    assert u_large > 1.4 * u_small and u_large > 1.5 * w_large, (u_small, u_large, w_large)


def test_bounded_search_does_not_depend_on_the_block_split() -> None:
    # Where the bounds bite (many similar takes), any split gives the same minima.
    prep = _prepared(12)
    m = len(prep.space.clip)
    whole = ti.merge_blocks(prep, [ti.run_block(prep, (0, m))])
    parts = [ti.run_block(prep, b) for b in reversed(prep.blocks(size=97))]
    split = ti.merge_blocks(prep, parts)
    for a, b in zip(whole[:5], split[:5], strict=True):
        assert np.array_equal(a, b)
