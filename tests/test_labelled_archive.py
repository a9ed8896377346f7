"""The labelled archives of the benchmarks: servable, labelled, and each style a
measured, visible change of the take it is applied to."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import labelled_archive as la  # noqa: E402

from iec_motion.engines import laban  # noqa: E402
from iec_motion.library import Library  # noqa: E402


def test_archive_is_servable_and_labelled(tmp_path: Path) -> None:
    labels = la.build(tmp_path / "a", "diverse", clips=5, seed=1)
    assert json.loads((tmp_path / "a" / "labels.json").read_text()) == labels
    lib = Library(tmp_path / "a", cache_dir=tmp_path / "cache")
    assert not lib.errors and sorted(lib.ids) == sorted(labels)
    for content, style in labels.values():
        assert content and all(part in la.STYLES for part in style.split("+"))
    again = la.build(tmp_path / "b", "diverse", clips=5, seed=1)
    assert again == labels
    name = next(iter(labels))
    assert (tmp_path / "a" / f"{name}.bvh").read_bytes() == (
        tmp_path / "b" / f"{name}.bvh"
    ).read_bytes()


def _measures(motion: object, nodes: laban.EndNodes) -> dict[str, float]:
    p = motion.positions()  # type: ignore[attr-defined]
    hips = 0.5 * (p[:, nodes.left_hip] + p[:, nodes.right_hip])
    trunk = p[:, nodes.head] - hips
    _, facing = laban.hip_frame(p[:, nodes.left_hip], p[:, nodes.right_hip], 1)
    lean = np.degrees(np.arctan2(np.sum(trunk * facing, axis=1), trunk[:, 1]))
    arm = p[:, nodes.left_hand] - p[:, nodes.chest]
    feet = np.minimum(p[:, nodes.left_foot, 1], p[:, nodes.right_foot, 1])
    return {
        "frames": float(len(p)),
        "lean": float(lean.mean()),
        "hips": float(np.median(hips[:, 1] - feet)),
        "feet": float(np.median(feet)),
        "arm": float(np.linalg.norm(arm - arm.mean(axis=0), axis=1).mean()),
        # how far the joints move about the hips, frame to frame (travel left out)
        "moves": float(np.linalg.norm(np.diff(p - hips[:, None], axis=0), axis=-1).mean()),
    }


# The second walk (subject 131's stylised walk) barely swings its arms: twice a small
# swing moves the hands little more.
@pytest.mark.parametrize(("source", "swing_gain"), [("cmu/mb/02_01", 1.3), ("cmu/max/131_01", 1.0)])
def test_styles_are_measured_visible_changes(source: str, swing_gain: float) -> None:
    entry = Library.default().get(source)
    nodes = laban.end_nodes(entry.motion)
    take = la._take(entry.motion, np.random.default_rng(4))
    base = _measures(take, nodes)
    size = laban.body_size(take, nodes)

    def styled(style: str) -> dict[str, float]:
        return _measures(la.styled(take, style, nodes), nodes)

    assert styled("slow")["frames"] == pytest.approx(base["frames"] / 0.7, abs=2)
    assert styled("fast")["frames"] == pytest.approx(base["frames"] / 1.4, abs=2)
    assert 10.0 < styled("lean")["lean"] - base["lean"] < 25.0  # forward, about 20 degrees
    assert styled("swing")["arm"] > swing_gain * base["arm"]
    assert styled("stiff")["moves"] < 0.8 * base["moves"]
    crouch = styled("crouch")
    assert crouch["hips"] < base["hips"] - 0.05 * size  # lower hips over the feet ...
    assert abs(crouch["feet"] - base["feet"]) < 0.05 * size  # ... still on the floor
