"""Skeleton facts read from the animation: bones, end nodes, up axis, forward, standing
height, units, and which skeletons are one skeleton.

A BVH file's rest pose (every channel at zero) says little about the character: an
exporter may choose any frame per joint (the rest pose can lie along +X while the frames
stand it up), a root's OFFSET may hold where the capture started while the root's
position channels replace it, and every OFFSET may be zero while position channels carry
the bones. World joint positions over the frames do not depend on any of that, so every
fact here comes from them, with medians and other order statistics over the frames (a
few odd frames do not move them). A one-frame motion's only evidence is its one frame.

One module per concern, in dependency order: memo (per-motion cache), units, bones
(sampling, the effective root), end_nodes (the humanoid's nodes, body size), axes (up,
forward, height), facts (what a motion is read as, stamped into its meta), compat (one
skeleton or not, groups), retarget. This package re-exports what the rest of the
code uses. The decisions and their figures are in docs/motion-core.md.
"""

from __future__ import annotations

from .axes import forward_axis, parse_axis, standing_height, up_from_nodes
from .bones import (
    CONSTANT_RELATIVE,
    MAX_SAMPLE_FRAMES,
    Bones,
    bones,
    character_joints,
    effective_root,
    lengths_from_positions,
    reference_joints,
    sample_indices,
    sample_positions,
)
from .compat import BONE_TOLERANCE_OF_HEIGHT, NAME_AGREEMENT, compatible, groups
from .end_nodes import (
    BODY_SIZE_PERCENTILE,
    MINOR_REACH,
    EndNodeError,
    EndNodes,
    body_size,
    end_nodes,
    end_nodes_from_positions,
    motion_body_size,
    moving_root,
    name_side,
    unit_vectors,
)
from .facts import Facts, Stated, analyse, facts, facts_meta, restamp, stamp, stamped
from .retarget import frame_changes, retarget, without_reference
from .units import (
    ADULT_BAND_M,
    CMU_UNIT_METRES,
    LOW_BAND_M,
    METRIC_UNITS,
    NOMINAL_HEIGHT_M,
    UNITS,
    guess_unit,
)

__all__ = [
    "ADULT_BAND_M",
    "BODY_SIZE_PERCENTILE",
    "BONE_TOLERANCE_OF_HEIGHT",
    "CMU_UNIT_METRES",
    "CONSTANT_RELATIVE",
    "LOW_BAND_M",
    "MAX_SAMPLE_FRAMES",
    "METRIC_UNITS",
    "MINOR_REACH",
    "NAME_AGREEMENT",
    "NOMINAL_HEIGHT_M",
    "UNITS",
    "Bones",
    "EndNodeError",
    "EndNodes",
    "Facts",
    "Stated",
    "analyse",
    "body_positions",
    "body_size",
    "bones",
    "character_joints",
    "compatible",
    "diameters",
    "effective_root",
    "end_nodes",
    "end_nodes_from_positions",
    "facts",
    "facts_meta",
    "forward_axis",
    "frame_changes",
    "groups",
    "guess_unit",
    "lengths_from_positions",
    "motion_body_size",
    "moving_root",
    "name_side",
    "parse_axis",
    "reference_joints",
    "restamp",
    "retarget",
    "sample_indices",
    "sample_positions",
    "stamp",
    "stamped",
    "standing_height",
    "unit_vectors",
    "up_from_nodes",
    "without_reference",
]
