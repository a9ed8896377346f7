"""The synthetic archive builder of the benchmarks: deterministic, servable, labelled."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import archive  # noqa: E402

from iec_motion.library import Library  # noqa: E402


def test_archive_is_deterministic_servable_and_labelled(tmp_path: Path) -> None:
    a = archive.build(tmp_path / "a", clips=8, frames=8 * 60, seed=3)
    b = archive.build(tmp_path / "b", clips=12, frames=12 * 60, seed=3)
    # Clip i depends only on (seed, i): the larger archive extends the smaller one.
    assert a == b[:8]
    for label in a:
        assert (tmp_path / "a" / f"{label.id}.bvh").read_bytes() == (
            tmp_path / "b" / f"{label.id}.bvh"
        ).read_bytes()
    assert archive.build(tmp_path / "c", clips=8, frames=8 * 60, seed=4) != a
    lib = Library(tmp_path / "a", cache_dir=tmp_path / "cache")
    assert not lib.errors and lib.ids == sorted(x.id for x in a)
    assert archive.load_labels(tmp_path / "a") == a
    for label in a:
        entry = lib.get(label.id)
        assert abs(entry.frame_time - 1 / 30) < 1e-6
        assert entry.frames == label.frames >= archive.MIN_FRAMES
        assert label.source in Library.default(cache_dir=tmp_path / "cache").ids and label.action
        assert not entry.tpose_dropped
    assert {x.mirrored for x in b} == {True, False}


def test_mirror_reflects_the_pose_and_swaps_sides(tmp_path: Path) -> None:
    src = Library.default(cache_dir=tmp_path / "cache").get("fair/dab").motion
    mirrored = archive.mirror(src)
    p, pm = src.positions(), mirrored.positions()
    names = src.joint_names
    left = names.index("LeftHand")
    right = names.index("RightHand")
    # Exactly symmetric skeleton: the right hand goes where the left hand's image was.
    assert np.allclose(pm[:, right] * [-1, 1, 1], p[:, left], atol=1e-6 * np.ptp(p))
    assert np.allclose(archive.mirror(mirrored).positions(), p, atol=1e-9 * np.ptp(p))
