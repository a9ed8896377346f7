"""The body a streamed candidate shows: its five end nodes and its size, found from the
wire skeleton and positions as the server finds them in its library (skeleton.py), once
per skeleton."""

from __future__ import annotations

from typing import Any

import numpy as np

from .api import Shown

__all__ = ["Bodies"]


class Bodies:
    """End nodes and body size of each streamed skeleton, measured on the first
    candidate streamed with it."""

    def __init__(self) -> None:
        self._known: dict[tuple[Any, ...], tuple[Any, float]] = {}

    def of(self, s: Shown) -> tuple[Any, float]:
        """(skeleton.EndNodes, body size in metres); ValueError if not a humanoid."""
        from .. import skeleton

        key = (tuple(s.skeleton.joint_names), bytes(s.skeleton.rest_offsets))
        if key not in self._known:
            parents = np.array(s.skeleton.parents, dtype=np.int64)
            joints = len(parents)
            bones = np.frombuffer(s.skeleton.rest_offsets, dtype="<f4").reshape(joints, 3)
            lengths = np.linalg.norm(bones.astype(np.float64), axis=1)
            if not lengths.any():  # an old server: measure the streamed frames instead
                lengths = skeleton.lengths_from_positions(parents, s.positions)
            nodes = skeleton.end_nodes_from_positions(
                list(s.skeleton.joint_names),
                parents,
                np.array(s.skeleton.is_end_site, dtype=bool),
                s.positions[:: max(1, len(s.positions) // 240)],
                lengths,
                what="the streamed skeleton",
            )
            self._known[key] = (nodes, skeleton.body_size(s.positions, nodes))
        return self._known[key]
