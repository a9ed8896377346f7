"""A motion's skeleton facts (up, forward, height, unit) and how they travel with it."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..motion import Motion
from .axes import axis_name, forward_axis, parse_axis, standing_height, up_from_nodes
from .bones import character_joints, sample_positions
from .end_nodes import EndNodeError, EndNodes, end_nodes
from .memo import recall, remember
from .units import UNITS, guess_unit

# --------------------------------------------------------------------------- facts


@dataclass(frozen=True)
class Stated:
    """What a library folder's TOML file says (None: not stated)."""

    unit: str | None = None
    metres_per_unit: float | None = None
    up_axis: str | None = None
    source: str = ""


@dataclass(frozen=True)
class Facts:
    """A motion's skeleton facts, as read from its animation (or as the library states)."""

    up_axis: str  # "+Y", "+Z", ...: the file's up axis
    forward_axis: str  # the axis the body mostly faces ("" if unknown)
    height: float  # standing height, file units
    unit: str  # "m", "cm", "mm", "inch", "cmu", or "unknown"
    metres_per_unit: float
    units_stated: bool
    reason: str  # why this unit and up axis, in plain words
    upright_fraction: float  # frames whose head is above the feet along up_axis
    node_error: str  # why the skeleton has no end nodes ("" if it has them)

    @property
    def standing_height_m(self) -> float:
        return self.height * self.metres_per_unit

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> Facts:
        return cls(**json.loads(text))


def analyse(motion: Motion, stated: Stated | None = None) -> Facts:
    """Up axis, forward, standing height and units of a motion, from its animation; a
    stated unit or up axis wins over the guess (the reason says which is which)."""
    stated = stated or Stated()
    positions = sample_positions(motion)
    # Extents and heights over the character only: a static reference joint above the
    # hips stays where the capture began while the actor walks away from it.
    body = positions[:, character_joints(motion)]
    nodes: EndNodes | None
    try:
        nodes = end_nodes(motion)
        node_error = ""
    except EndNodeError as exc:
        nodes, node_error = None, str(exc)
    why_up: str
    upright = 1.0
    if nodes is not None:
        guessed_up, upright = up_from_nodes(positions, nodes)
        why_up = f"head above feet along {guessed_up} in {upright:.0%} of frames"
    else:
        extent = np.median(np.ptp(body, axis=1), axis=0) if len(body) else np.ones(3)
        guessed_up = "+Z" if extent[2] > extent[1] else "+Y"
        why_up = f"not a humanoid ({node_error}); up is the longer of the Y and Z extents"
    if stated.up_axis:
        k, sign = parse_axis(stated.up_axis)
        up = axis_name(k, sign)
        why_up = (
            f"up {up} as {stated.source or 'the library'} states (the motion says {guessed_up})"
        )
        if nodes is not None:
            feet = 0.5 * (positions[:, nodes.left_foot] + positions[:, nodes.right_foot])
            upright = float(np.mean(sign * (positions[:, nodes.head, k] - feet[:, k]) > 0))
    else:
        up = guessed_up
        why_up = f"up {up}: {why_up}"
    height = standing_height(body, up)
    forward = forward_axis(positions, nodes, up) if nodes is not None else ""
    unit, mpu, why_unit = guess_unit(height)
    if stated.unit or stated.metres_per_unit:
        if stated.metres_per_unit:
            mpu = float(stated.metres_per_unit)
            unit = stated.unit or next(
                (u for u, f in UNITS.items() if abs(f - mpu) < 1e-9 * f), "custom"
            )
        else:
            assert stated.unit is not None
            unit, mpu = stated.unit, UNITS[stated.unit]
        why_unit = (
            f"{unit} as {stated.source or 'the library'} states "
            f"(standing height {height * mpu:.2f} m; the guess was: {why_unit})"
        )
    else:
        why_unit = f"guessed: {why_unit}"
    return Facts(
        up_axis=up,
        forward_axis=forward,
        height=height,
        unit=unit,
        metres_per_unit=mpu,
        units_stated=bool(stated.unit or stated.metres_per_unit or stated.up_axis),
        reason=f"{why_unit}; {why_up}",
        upright_fraction=upright,
        node_error=node_error,
    )


# Facts travel with the motion data in Motion.meta, so that what the engines derive
# from a library motion (cut, blended, edited, put onto a reference) keeps the unit and
# height its source was read with instead of being guessed again.
_STAMP = "iec.facts"


def stamp(motion: Motion, facts: Facts) -> Motion:
    """The motion (itself, meta updated) carrying these facts."""
    motion.meta = {**motion.meta, _STAMP: facts.to_json()}
    return motion


def facts_meta(motion: Motion) -> dict[str, str]:
    """Only the facts part of a motion's meta (for motions made from it)."""
    return {_STAMP: motion.meta[_STAMP]} if motion.meta and _STAMP in motion.meta else {}


def stamped(motion: Motion) -> Facts | None:
    text = motion.meta.get(_STAMP) if motion.meta else None
    if not text:
        return None
    try:
        return Facts.from_json(text)
    except (TypeError, ValueError):
        return None


def facts(motion: Motion) -> Facts:
    """The motion's stamped facts, else analyse it (cached per motion)."""
    found = stamped(motion)
    if found is not None:
        return found
    cached = recall(motion, "facts")
    if cached is None:
        cached = analyse(motion)
        remember(motion, "facts", cached)
    return cached


def restamp(motion: Motion, before: Facts, **changes: Any) -> Motion:
    """The motion (a new one made from a motion with facts `before`) stamped with those
    facts, changed (e.g. after scaling or turning it)."""
    return stamp(motion, Facts(**{**asdict(before), **changes}))
