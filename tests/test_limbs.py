"""A clip's limbs do not depend on the pose its actor holds or where it travels.

End-node detection prunes minor subtrees (fingers, toes, eyes) by their bone chains
against the body's longest bone chain (skeleton/end_nodes.py MINOR_REACH), so a crouch
that shortens the measured body does not turn a fingered hand into extra limbs. Checked on
every test file: each reads as a humanoid (from its channels and from positions alone)
whose tips are the joints its rig names head, hand/wrist and foot/ankle; and a rig with
fingers, crouched, moved far away, under a static reference root and with its joint
frames re-expressed, keeps its end nodes and its up axis.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest
from bodies import about, fresh, moved, reexpressed, under_reference
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import labelled_archive as la  # noqa: E402

from iec_motion import bvh, skeleton  # noqa: E402
from iec_motion.motion import Motion  # noqa: E402

MOCAP = Path(__file__).parent / "data" / "mocap"
FILES = sorted(MOCAP.rglob("*.bvh"))

#: Frames kept of each clip: enough to show the pose, few enough for seconds.
FRAMES = 90

#: What each end node's name says on the rigs here (the tips must be these joints).
NAMED = {
    "head": re.compile(r"head", re.I),
    "left_hand": re.compile(r"hand|wrist", re.I),
    "right_hand": re.compile(r"hand|wrist", re.I),
    "left_foot": re.compile(r"foot|ankle", re.I),
    "right_foot": re.compile(r"foot|ankle", re.I),
}


def _clip(path: Path) -> Motion:
    m = bvh.load(path)
    return m.slice_frames(0, min(FRAMES, m.num_frames))


def _verdict(m: Motion) -> tuple[dict[str, str], str]:
    """(end node names, up axis) as read afresh."""
    m = fresh(m)
    return skeleton.end_nodes(m).names(m), skeleton.analyse(m).up_axis


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(MOCAP)))
def test_every_test_file_is_a_humanoid_with_named_tips(path: Path) -> None:
    m = _clip(path)
    nodes = skeleton.end_nodes(fresh(m)).names(m)
    for key, pattern in NAMED.items():
        assert pattern.search(nodes[key]), (key, nodes)
    for key in ("left_hand", "left_foot"):
        assert skeleton.name_side(nodes[key]) == 1, nodes
        assert skeleton.name_side(nodes[key.replace("left", "right")]) == -1, nodes
    assert skeleton.analyse(fresh(m)).node_error == ""
    # A client with streamed positions only (the rater) measures bones as distances.
    streamed = skeleton.end_nodes_from_positions(
        m.joint_names, m.parents, m.is_end_site, skeleton.sample_positions(m)
    )
    assert streamed == skeleton.end_nodes(fresh(m))


#: Rigs with fingers (Daz; FAIR), one without, and the quirk files whose bones exist only
#: in their position channels or whose rest pose lies along +X.
RIGS = ("cmu/daz/01_01.bvh", "fair/dab.bvh", "cmu/mb/02_01.bvh", "quirks/zero-offsets/85_02.bvh")


@pytest.mark.parametrize("name", RIGS)
def test_crouched_travelling_and_reexpressed_keep_the_end_nodes(name: str) -> None:
    m = _clip(MOCAP / name)
    standing = _verdict(m)
    nodes = skeleton.end_nodes(fresh(m))
    deep = m
    for _ in range(2):  # 50 degrees at the thighs, 100 at the knees: a deep squat
        deep = la.styled(deep, "crouch", nodes)
    turns = np.stack([about(np.array([1.0, 2.0, 3.0]), 0.1 * j) for j in range(m.num_joints)])
    for variant in (
        la.styled(m, "crouch", nodes),
        deep,
        moved(deep, np.array([4000.0, 0.0, -2500.0])),
        under_reference(deep, np.zeros(3)),
        reexpressed(deep, turns),
    ):
        assert _verdict(variant) == standing


_DAZ = _clip(MOCAP / "cmu/daz/01_01.bvh").slice_frames(0, 30)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    deg=st.floats(0.0, 45.0),
    dx=st.floats(-100.0, 100.0),
    dz=st.floats(-100.0, 100.0),
    reference=st.booleans(),
)
def test_fingered_rig_keeps_its_limbs_whatever_the_crouch_and_place(
    deg: float, dx: float, dz: float, reference: bool
) -> None:
    """The Daz rig (fingers on both hands) crouched by `deg` at the thighs (twice that at
    the knees) and moved up to 100 m in the ground plane, or hung below a reference root
    there."""
    m = _DAZ
    variant = la.crouched(m, skeleton.end_nodes(fresh(m)), deg)
    shift = np.array([dx, 0.0, dz]) / skeleton.analyse(fresh(m)).metres_per_unit
    variant = under_reference(variant, shift) if reference else moved(variant, shift)
    assert _verdict(variant) == _verdict(m)
