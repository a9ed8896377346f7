"""The preference model's description of every sub-motion of a table (its LMA features,
or a trivial one where no clip shows a humanoid), and their cache beside the table.

Finding the end nodes of every clip and their motion quantities is seconds of CPU on an
archive's table (80 clips of a 300-file archive: 8.6 s), so a server's background
builder computes the rows when it builds the table (table.generate_table) and a
session that loads the table reads them instead of computing them in its CreateSession.
The rows are a pure function of the table and its clips, which the table's key covers.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ... import cache
from ...motion import Motion
from .cutting import TransitionTable

__all__ = [
    "ROWS_VERSION",
    "cached_rows",
    "rows_path",
    "save_rows",
    "segment_rows",
    "trivial_features",
]

#: Bump when what a row holds changes (laban's features, trivial_features).
ROWS_VERSION = 1


def trivial_features(clip: Motion, ranges: np.ndarray) -> np.ndarray:
    """(R, 2 Jc) per frame range: each character joint's mean speed and mean distance
    from the body's root (skeleton.character_joints; the root first), the description
    of a skeleton that is no humanoid. Relative to the body's root and by lengths only,
    so no place or heading in the world changes it."""
    from ... import skeleton

    joints = skeleton.character_joints(clip)
    p = clip.positions()[:, joints]
    p = p - p[:, :1]
    speed = np.linalg.norm(np.gradient(p, clip.frame_time, axis=0), axis=-1)
    reach = np.linalg.norm(p, axis=-1)
    return np.array([np.r_[speed[a:b].mean(0), reach[a:b].mean(0)] for a, b in ranges])


def segment_rows(table: TransitionTable, clips: Sequence[Any]) -> np.ndarray:
    """(N, D) raw features of every sub-motion. The clips share one skeleton (the
    table's reference), so one set of end nodes serves them all: the nodes most clips'
    animation shows, and the 18 LMA features of every clip with them (some clips of a
    humanoid rig, lying down or with the arms held in, show fewer than five chains on
    their own). A skeleton no clip shows as a humanoid gets the trivial description for
    every clip instead. Either way every row has one width."""
    from ..laban import EndNodeError, end_nodes, motion_quantities, range_features

    found: dict[Any, int] = {}
    for clip in clips:
        try:
            n = end_nodes(clip)
        except EndNodeError:
            continue
        found[n] = found.get(n, 0) + 1
    nodes = max(found, key=lambda n: found[n]) if found else None
    parts = []
    for c, clip in enumerate(clips):
        sel = np.flatnonzero(table.seg_clip == c)
        ranges = np.stack([table.seg_start[sel], table.seg_stop[sel]], axis=1)
        if nodes is not None:
            q = motion_quantities(clip, nodes=nodes)
            parts.append((sel, range_features(q, ranges)))
            continue
        parts.append((sel, trivial_features(clip, ranges)))
    rows = np.zeros((len(table), parts[0][1].shape[1] if parts else 0))
    for sel, values in parts:
        rows[sel] = values
    return rows


def rows_path(table_file: Path) -> Path:
    """Where the rows of the table cached in `table_file` are kept."""
    return table_file.with_name(f"{table_file.stem}.rows-v{ROWS_VERSION}.npz")


def cached_rows(path: Path, table: TransitionTable) -> np.ndarray | None:
    """The rows kept in `path` for this table, or None (missing, damaged, other size)."""
    got = cache.load_npz(path)
    if got is None or "rows" not in got[1]:
        return None
    rows = got[1]["rows"]
    if rows.ndim != 2 or len(rows) != len(table):
        return None
    return np.asarray(rows, dtype=np.float64)


def save_rows(path: Path, rows: np.ndarray) -> None:
    cache.save_npz(path, rows=rows)
