"""The indexed search for transition candidates against the exhaustive search."""

from __future__ import annotations

import numpy as np
import pytest

from iec_motion import ops
from iec_motion import rotations as rot
from iec_motion.engines.generate import transition_index as ti
from iec_motion.engines.generate import transitions as tr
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
