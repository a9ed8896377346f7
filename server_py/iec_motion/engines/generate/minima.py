"""The exhaustive search for transition candidates: every pair of windows' distance,
in blocks of rows, and the local minima of it (the paper's section 4 pre-processing;
the indexed search of transition_index.py finds a subset of the same minima).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...errors import InvalidArgument
from .distance import clip_index, cloud_block, paper_distance_matrix, windows_of

__all__ = ["METRICS", "QUANTILE_LEVELS", "Candidates", "find_minima"]

METRICS = ("point_cloud", "paper")
_BLOCK_ROWS = 256


@dataclass
class Candidates:
    """Local minima of the distance between clip windows (coarse frame indices)."""

    clip_a: np.ndarray
    frame_a: np.ndarray
    clip_b: np.ndarray
    frame_b: np.ndarray
    distance: np.ndarray
    quantiles: np.ndarray  # distance quantiles at QUANTILE_LEVELS over all valid pairs

    def __len__(self) -> int:
        return len(self.distance)


QUANTILE_LEVELS = np.array([0.001, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5])


def find_minima(
    tracks: Sequence[np.ndarray],
    *,
    metric: str,
    window: int,
    min_gap: int,
    margin: int,
    keep_below: float = np.inf,
) -> Candidates:
    """Local minima of the distance between every pair of clips (each with itself too).

    tracks: per clip, coarse frames of (P, 3) positions ("point_cloud") or (,) angle
    sums ("paper"). window: k coarse frames. Within one clip, windows closer than
    `min_gap` are ignored (a clip is trivially similar to itself nearby). Window starts
    closer than `margin` to either end of their clip are ignored (no transition may
    enter a clip's first sub-motion or leave its last).

    Computed in blocks of rows of the (all windows) x (all windows) matrix, so memory is
    O(rows x windows); the loop runs over blocks, never over frames.
    """
    # scipy is imported when first used: about a second of CPU that every process
    # naming the engines (the server, each engine host at its start) would pay.
    from scipy.ndimage import minimum_filter

    if metric not in METRICS:
        raise InvalidArgument(f"metric must be one of {METRICS}, got {metric!r}")
    k = window if metric == "point_cloud" else 1
    lengths = [len(t) for t in tracks]
    clip, local, valid = clip_index(lengths, k)
    lengths_arr = np.asarray(lengths)
    valid &= (local >= margin) & (local + margin <= lengths_arr[clip] - k + 1)
    m = len(clip)
    if m == 0:
        empty = np.zeros(0, dtype=np.int64)
        return Candidates(empty, empty, empty, empty, np.zeros(0), np.zeros(len(QUANTILE_LEVELS)))
    if metric == "point_cloud":
        w = windows_of(np.concatenate(list(tracks)).astype(np.float64), k)

        def rows_of(r0: int, r1: int) -> np.ndarray:
            return cloud_block(w, w, r0, r1, k)

    else:
        sums = np.concatenate([np.asarray(t, dtype=np.float64).reshape(-1) for t in tracks])

        def rows_of(r0: int, r1: int) -> np.ndarray:
            return paper_distance_matrix(sums[r0:r1], sums)

    out: list[tuple[np.ndarray, ...]] = []
    # A sample of every block's valid distances sets the automatic threshold.
    rng = np.random.default_rng(0)
    samples: list[np.ndarray] = []
    for r0 in range(0, m, _BLOCK_ROWS):
        r1 = min(r0 + _BLOCK_ROWS, m)
        e0, e1 = max(r0 - 1, 0), min(r1 + 1, m)
        d = rows_of(e0, e1)
        mask = valid[e0:e1, None] & valid[None, :]
        same = clip[e0:e1, None] == clip[None, :]
        near = np.abs(local[e0:e1, None] - local[None, :]) < min_gap
        mask &= ~(same & near)
        d = np.where(mask, d, np.inf)
        is_min = (d == minimum_filter(d, size=3, mode="constant", cval=np.inf)) & (d < keep_below)
        is_min[: r0 - e0] = False
        is_min[r1 - e0 :] = False
        ii, jj = np.nonzero(is_min)
        ii = ii + e0
        out.append((clip[ii], local[ii], clip[jj], local[jj], d[ii - e0, jj]))
        inner = d[r0 - e0 : r1 - e0]
        finite = inner[np.isfinite(inner)]
        if len(finite):
            take = min(len(finite), 4096)
            samples.append(rng.choice(finite, size=take, replace=False))
    cat = [np.concatenate(parts) for parts in zip(*out, strict=True)]
    pool = np.concatenate(samples) if samples else np.zeros(1)
    quantiles = np.quantile(pool, QUANTILE_LEVELS)
    return Candidates(
        cat[0].astype(np.int64),
        cat[1].astype(np.int64),
        cat[2].astype(np.int64),
        cat[3].astype(np.int64),
        cat[4].astype(np.float64),
        quantiles,
    )
