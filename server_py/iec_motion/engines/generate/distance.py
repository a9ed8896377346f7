"""The windowed point-cloud distance in closed form (Kovar, Gleicher and Pighin, Motion
Graphs, 2002), and where each window of a concatenation of clips lies.

Two windows of k coarse frames are compared after the rotation about the vertical axis
and the floor-plane translation that fit them best; the fit has a closed form in a few
per-window sums (`windows_of`), so a block of distances is a few matrix products
(`cloud_block`). Both searches use these: the exhaustive one (transitions.find_minima)
and the indexed one (transition_index), which is why they live in neither.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Windows",
    "clip_index",
    "cloud_block",
    "optimal_floor_transform",
    "paper_distance_matrix",
    "point_cloud_distance_matrix",
    "windows_of",
]


@dataclass
class Windows:
    """Per-window sums over k frames of a concatenation of clips (coarse frames)."""

    xz: np.ndarray  # (N, 2P): x then z coordinates per frame
    sz: np.ndarray  # (N, 2P): z then -x, so that xz[i] . sz[j] = x_i z_j - z_i x_j
    y: np.ndarray  # (N, P)
    mean_x: np.ndarray  # (M,) window centroid, M = N - k + 1 window starts
    mean_z: np.ndarray
    energy: np.ndarray  # (M,) mean |p|^2 minus the floor centroid's |c|^2
    count: int  # points per window: k * P


def window_sum(a: np.ndarray, k: int) -> np.ndarray:
    c = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
    return c[k:] - c[:-k]


def windows_of(points: np.ndarray, k: int) -> Windows:
    """points (N, P, 3) -> the window statistics of the closed-form distance."""
    n, p, _ = points.shape
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    count = k * p
    sx = window_sum(x.sum(axis=1), k) / count
    sz = window_sum(z.sum(axis=1), k) / count
    sq = window_sum((points**2).sum(axis=(1, 2)), k) / count
    return Windows(
        xz=np.concatenate([x, z], axis=1),
        sz=np.concatenate([z, -x], axis=1),
        y=y,
        mean_x=sx,
        mean_z=sz,
        energy=sq - sx**2 - sz**2,
        count=count,
    )


def diag_window(g: np.ndarray, rows: int, cols: int, k: int) -> np.ndarray:
    """sum_d g[r + d, c + d] for d < k: the k-frame window sum of frame products."""
    out = g[:rows, :cols].copy()
    for d in range(1, k):
        out += g[d : d + rows, d : d + cols]
    return out


def cloud_block(wa: Windows, wb: Windows, r0: int, r1: int, k: int) -> np.ndarray:
    """Distances of windows r0..r1-1 of a against every window of b (mean squared
    distance per point after the optimal vertical rotation and floor translation)."""
    rows, cols = r1 - r0, len(wb.mean_x)
    fa = slice(r0, r1 + k - 1)
    c = diag_window(wa.xz[fa] @ wb.xz.T, rows, cols, k) / wa.count
    s = diag_window(wa.xz[fa] @ wb.sz.T, rows, cols, k) / wa.count
    yy = diag_window(wa.y[fa] @ wb.y.T, rows, cols, k) / wa.count
    ax, az = wa.mean_x[r0:r1, None], wa.mean_z[r0:r1, None]
    bx, bz = wb.mean_x[None, :], wb.mean_z[None, :]
    c -= ax * bx + az * bz
    s -= ax * bz - az * bx
    d = wa.energy[r0:r1, None] + wb.energy[None, :] - 2.0 * yy - 2.0 * np.hypot(c, s)
    return np.maximum(d, 0.0)


def point_cloud_distance_matrix(pa: np.ndarray, pb: np.ndarray, k: int) -> np.ndarray:
    """(Na-k+1, Nb-k+1) windowed point-cloud distances of two position tracks (N, P, 3),
    as mean squared distance per point (sqrt gives an RMS length). For tests and small
    inputs; `find_minima` does the same in blocks."""
    wa, wb = windows_of(pa, k), windows_of(pb, k)
    return cloud_block(wa, wb, 0, len(wa.mean_x), k)


def paper_distance_matrix(sa: np.ndarray, sb: np.ndarray) -> np.ndarray:
    """|sum of angles of frame i - sum of angles of frame j| (the paper's metric)."""
    return np.abs(np.asarray(sa, dtype=np.float64)[:, None] - np.asarray(sb)[None, :])


def optimal_floor_transform(pa: np.ndarray, pb: np.ndarray) -> tuple[float, float, float]:
    """(theta, tx, tz): rotating pb by theta about +Y, then translating by (tx, 0, tz),
    best matches pa in the least-squares sense (both (..., 3), equal shapes)."""
    a = pa.reshape(-1, 3)
    b = pb.reshape(-1, 3)
    ca = a.mean(axis=0)
    cb = b.mean(axis=0)
    ac = a - ca
    bc = b - cb
    c = float(np.sum(ac[:, 0] * bc[:, 0] + ac[:, 2] * bc[:, 2]))
    s = float(np.sum(ac[:, 0] * bc[:, 2] - ac[:, 2] * bc[:, 0]))
    theta = float(np.arctan2(s, c))
    cos, sin = np.cos(theta), np.sin(theta)
    # R_y(theta) maps (x, z) to (x cos + z sin, -x sin + z cos).
    rbx = cb[0] * cos + cb[2] * sin
    rbz = -cb[0] * sin + cb[2] * cos
    return theta, float(ca[0] - rbx), float(ca[2] - rbz)


def clip_index(lengths: Sequence[int], k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the concatenated coarse frames: each window start's clip, its frame within
    the clip, and whether the window lies inside one clip."""
    sizes = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    total = int(sizes.sum())
    m = max(total - k + 1, 0)
    clip = np.repeat(np.arange(len(sizes)), sizes)[:m]
    local = np.arange(m) - starts[clip]
    valid = local + k <= sizes[clip]
    return clip, local, valid
