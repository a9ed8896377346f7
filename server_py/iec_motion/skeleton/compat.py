"""Which skeletons are one skeleton (compatible) and the groups of a library."""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from ..motion import Motion
from .bones import bones, character_joints
from .facts import facts

#: Two skeletons are one when every bone length after scaling differs by at most this
#: fraction of the standing height (other CMU subjects: up to 3 %) ...
BONE_TOLERANCE_OF_HEIGHT = 0.05
#: ... and at least this fraction of the joint names agree (one CMU conversion renamed
#: its finger joints between releases).
NAME_AGREEMENT = 0.75

# ------------------------------------------------------------------ compatibility


def _normal_name(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.split(":")[-1].lower())


def _layout(motion: Motion, joints: list[int]) -> tuple[Any, ...]:
    index = {j: k for k, j in enumerate(joints)}
    return tuple(
        (
            index.get(int(motion.parents[j]), -1),
            bool(motion.is_end_site[j]),
            len(motion.rotation_order(j)),
        )
        for j in joints
    )


def compatible(a: Motion, b: Motion) -> str | None:
    """None if b can be put onto a's skeleton, else the reason it cannot, in plain words.

    One skeleton: the same joint tree below the effective roots (a constant reference
    root above the hips does not count), the same rotation channels per joint, mostly the
    same joint names, and bone lengths (from the animation; End Sites aside) within
    BONE_TOLERANCE_OF_HEIGHT of the standing height after scaling to one size. OFFSETs,
    rest-pose directions, frame conventions, units and up axes may all differ.
    """
    ja, jb = character_joints(a), character_joints(b)
    if len(ja) != len(jb):
        return f"{len(ja)} joints vs {len(jb)}"
    if _layout(a, ja) != _layout(b, jb):
        return "a different joint tree or rotation channels"
    names_a = [_normal_name(a.joint_names[j]) for j in ja]
    names_b = [_normal_name(b.joint_names[j]) for j in jb]
    agree = float(np.mean([x == y for x, y in zip(names_a, names_b, strict=True)]))
    if agree < NAME_AGREEMENT:
        return f"only {agree:.0%} of the joint names agree"
    # End Sites only say where the last bone's tip is; exporters write them zero-length
    # as often as not, so their lengths are no part of the skeleton.
    ja = [j for j in ja if not a.is_end_site[j]]
    jb = [j for j in jb if not b.is_end_site[j]]
    la, lb = bones(a).lengths[ja], bones(b).lengths[jb]
    sa, sb = float(la.sum()), float(lb.sum())
    if not (sa > 0 and sb > 0):
        return "a skeleton without bones"
    diff = np.abs(la / sa - lb / sb)
    height_of_sum = facts(a).height / sa if facts(a).height > 0 else 0.5
    worst = int(np.argmax(diff))
    if diff[worst] > BONE_TOLERANCE_OF_HEIGHT * height_of_sum:
        name = a.joint_names[ja[worst]]
        return (
            f"bone {name!r} is {diff[worst] / height_of_sum:.0%} of the height longer or shorter "
            f"(at most {BONE_TOLERANCE_OF_HEIGHT:.0%} after scaling)"
        )
    return None


def groups(motions: list[Motion]) -> list[list[int]]:
    """Indices of the motions grouped by compatibility with each group's first motion."""
    out: list[list[int]] = []
    for i, m in enumerate(motions):
        for group in out:
            if compatible(motions[group[0]], m) is None:
                group.append(i)
                break
        else:
            out.append([i])
    return out
