"""Up axis, forward axis and standing height from world positions."""

from __future__ import annotations

import numpy as np

from .end_nodes import EndNodes, unit_vectors

_AXES = "XYZ"

# --------------------------------------------------------------- up, forward, height


def axis_name(index: int, sign: float) -> str:
    return ("+" if sign >= 0 else "-") + _AXES[index]


def parse_axis(text: str) -> tuple[int, int]:
    """(axis index, sign) of "+Y", "-z", "y", ..."""
    t = str(text).strip().upper()
    sign = -1 if t.startswith("-") else 1
    t = t.lstrip("+-")
    if t not in ("X", "Y", "Z"):
        raise ValueError(f"an up axis is one of +X -X +Y -Y +Z -Z, got {text!r}")
    return _AXES.index(t), sign


def up_from_nodes(positions: np.ndarray, nodes: EndNodes) -> tuple[str, float]:
    """The signed world axis the body stands along (the largest component of the median
    feet-to-head vector over the frames) and the fraction of frames whose head is above
    the feet along it."""
    feet = 0.5 * (positions[:, nodes.left_foot] + positions[:, nodes.right_foot])
    v = positions[:, nodes.head] - feet
    med = np.median(v, axis=0)
    k = int(np.argmax(np.abs(med)))
    sign = 1.0 if med[k] >= 0 else -1.0
    return axis_name(k, sign), float(np.mean(sign * v[:, k] > 0))


def standing_height(positions: np.ndarray, up: str) -> float:
    """Median over frames of the skeleton's extent along `up` (every joint and End Site:
    from the feet to the head top while standing), file units."""
    if not len(positions):
        return 0.0
    k, sign = parse_axis(up)
    return float(np.median(np.ptp(sign * positions[..., k], axis=1)))


def forward_axis(positions: np.ndarray, nodes: EndNodes, up: str) -> str:
    """The signed horizontal world axis the body mostly faces (left hip to right hip,
    turned a quarter about up), from the median facing over the frames."""
    k, sign = parse_axis(up)
    u = np.zeros(3)
    u[k] = sign
    left = positions[:, nodes.left_hip] - positions[:, nodes.right_hip]
    left[:, k] = 0.0
    facing = np.median(unit_vectors(np.cross(left, u)), axis=0)
    facing[k] = 0.0
    i = int(np.argmax(np.abs(facing)))
    return axis_name(i, facing[i])
