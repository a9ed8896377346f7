"""What the indexed search (transition_index.py) searches: each window's pose feature,
and the windows' exact point-cloud distances.

A window's feature does not change when the window is turned about the vertical axis or
moved over the floor: its joint positions at FEATURE_FRAMES of its frames, relative to
the window's floor centroid and turned to the window's heading. The exact distance is
the closed form of distance.py, for any pairs of windows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ... import rotations as rot
from ... import skeleton
from ...motion import Motion
from .distance import clip_index, windows_of

__all__ = [
    "SearchSpace",
    "clip_headings",
    "concat_features",
    "exact_pairs",
    "lateral_axis",
    "window_features",
]

#: Frames of a window that make its feature, as fractions of the window (first, middle,
#: last): the metric sums over every frame, but poses change smoothly within 1/3 s.
FEATURE_FRAMES = (0.0, 0.5, 1.0)


# ------------------------------------------------------------------ features (per clip)


def lateral_axis(reference: Motion) -> np.ndarray:
    """The rest pose's left-right axis in the root's frame: the horizontal direction of
    its widest spread (arms or hips), which stays horizontal when the body bends. Over
    the character's joints: a static reference joint above the hips is no part of it.
    (In the rest pose every joint's frame is the world's, so this is also the axis in
    the body root's frame.)"""
    rest = reference.rest_positions()[skeleton.character_joints(reference)]
    xz = rest[:, [0, 2]] - rest[:, [0, 2]].mean(axis=0)
    _, vecs = np.linalg.eigh(xz.T @ xz)
    v = vecs[:, -1]
    return np.array([v[0], 0.0, v[1]])


def clip_headings(motion: Motion, stride: int, axis: np.ndarray) -> np.ndarray:
    """(F,) per coarse frame, the angle about +Y of the body root's left-right axis: its
    world rotation (the still reference joints above it included, so a turned
    reference root turns the headings with it)."""
    q_all = motion.local_rotations()[::stride]
    chain = [*skeleton.reference_joints(motion), skeleton.bones(motion).root]
    q = q_all[:, chain[0]]
    for j in chain[1:]:
        q = rot.quat_mul(q, q_all[:, j])
    v = rot.quat_rotate(q, np.broadcast_to(axis, q.shape[:-1] + (3,)))
    return np.arctan2(-v[:, 2], v[:, 0])


def window_features(track: np.ndarray, headings: np.ndarray, k: int) -> np.ndarray:
    """(W, 3 * len(FEATURE_FRAMES) * P) float32 features of the W = F - k + 1 windows of
    one clip's coarse track (F, P, 3), given the per-frame headings (F,)."""
    f, p, _ = track.shape
    w = f - k + 1
    if w <= 0:
        return np.zeros((0, 3 * len(FEATURE_FRAMES) * p), dtype=np.float32)
    c = np.concatenate([np.zeros((1, 2)), np.cumsum(track[:, :, [0, 2]].mean(axis=1), axis=0)])
    centre = (c[k:] - c[:-k]) / k  # (W, 2) floor centroid of each window
    unit = np.stack([np.cos(headings), np.sin(headings)], axis=1)
    u = np.concatenate([np.zeros((1, 2)), np.cumsum(unit, axis=0)])
    mean = u[k:] - u[:-k]
    theta = np.arctan2(mean[:, 1], mean[:, 0])  # (W,) circular mean heading
    cos, sin = np.cos(theta), np.sin(theta)
    parts = []
    for frac in FEATURE_FRAMES:
        t = np.arange(w) + int(round(frac * (k - 1)))
        x = track[t, :, 0] - centre[:, :1]
        z = track[t, :, 2] - centre[:, 1:]
        # Turn by -theta about +Y: the window's heading onto the x axis.
        xr = cos[:, None] * x - sin[:, None] * z
        zr = sin[:, None] * x + cos[:, None] * z
        parts += [xr, track[t, :, 1], zr]
    scale = 1.0 / np.sqrt(len(FEATURE_FRAMES) * p)
    return (np.concatenate(parts, axis=1) * scale).astype(np.float32)


def concat_features(per_clip: Sequence[np.ndarray], lengths: Sequence[int], k: int) -> np.ndarray:
    """The features of the windows of the clips' concatenated coarse frames (as the
    SearchSpace numbers them): a window that crosses into the next clip gets zeros (it is
    never allowed anyway)."""
    dim = next((f.shape[1] for f in per_clip if f.ndim == 2), 0)
    rows = []
    for f, n in zip(per_clip, lengths, strict=True):
        pad = np.zeros((n - len(f), dim), dtype=np.float32)
        rows += [f.reshape(-1, dim), pad]
    out = np.concatenate(rows) if rows else np.zeros((0, dim), dtype=np.float32)
    return out[: max(int(sum(lengths)) - k + 1, 0)]


# ------------------------------------------------------------------ exact distances


@dataclass
class SearchSpace:
    """All windows of a set of clips (concatenated coarse frames) with what the exact
    metric needs; built once, shared by every query block."""

    xzy: np.ndarray  # (N, 3P) x, z then y of every coarse frame (one row per frame)
    mean_x: np.ndarray  # (M,) window floor centroid
    mean_z: np.ndarray
    energy: np.ndarray  # (M,)
    count: int  # points per window
    k: int
    clip: np.ndarray  # (M,) clip of each window start
    local: np.ndarray  # (M,) window start within its clip
    valid: np.ndarray  # (M,) window inside its clip and away from its ends
    min_gap: int
    # xzy in float32: the walks' screening copy (half the bytes to gather, twice the
    # speed; see descend).
    xzy32: np.ndarray
    # (C,) per clip, or None: only pairs with a clip in focus are searched (the clips
    # added since the last search; table.py keeps the others' minima).
    focus: np.ndarray | None = None

    @property
    def points(self) -> int:
        """P, the points of a frame."""
        return self.xzy.shape[1] // 3

    @classmethod
    def of(cls, tracks: Sequence[np.ndarray], k: int, *, min_gap: int, margin: int) -> SearchSpace:
        lengths = np.array([len(t) for t in tracks], dtype=np.int64)
        clip, local, valid = clip_index(lengths.tolist(), k)
        valid &= (local >= margin) & (local + margin <= lengths[clip] - k + 1)
        # C order whatever the tracks' layout: the window sums then add in one order,
        # and a track read back from the cache gives bit-identical distances.
        points = (
            np.ascontiguousarray(np.concatenate(list(tracks)), dtype=np.float64)
            if len(tracks)
            else np.zeros((0, 1, 3))
        )
        w = windows_of(points, k)
        xzy = np.ascontiguousarray(np.concatenate([w.xz, w.y], axis=1))
        return cls(
            xzy,
            w.mean_x,
            w.mean_z,
            w.energy,
            w.count,
            k,
            clip,
            local,
            valid,
            min_gap,
            xzy.astype(np.float32),
        )

    def allowed(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Which window pairs the search may consider (the exhaustive search's mask)."""
        m = len(self.clip)
        inside = (i >= 0) & (i < m) & (j >= 0) & (j < m)
        ii, jj = np.where(inside, i, 0), np.where(inside, j, 0)
        ok = inside & self.valid[ii] & self.valid[jj]
        near = (self.clip[ii] == self.clip[jj]) & (
            np.abs(self.local[ii] - self.local[jj]) < self.min_gap
        )
        if self.focus is not None:
            ok &= self.focus[self.clip[ii]] | self.focus[self.clip[jj]]
        return ok & ~near


def exact_pairs(space: SearchSpace, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The point-cloud distances of window pairs (i[n], j[n]), exactly as the exhaustive
    search computes them; inf where the pair is not allowed."""
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    ok = space.allowed(i, j)
    out = np.full(len(i), np.inf)
    a, b = i[ok], j[ok]
    if len(a) == 0:
        return out
    p = space.points
    c = np.zeros(len(a))
    s = np.zeros(len(a))
    yy = np.zeros(len(a))
    for d in range(space.k):
        fa, fb = space.xzy[a + d], space.xzy[b + d]
        c += np.einsum("ij,ij->i", fa[:, : 2 * p], fb[:, : 2 * p])
        s += np.einsum("ij,ij->i", fa[:, :p], fb[:, p : 2 * p])
        s -= np.einsum("ij,ij->i", fa[:, p : 2 * p], fb[:, :p])
        yy += np.einsum("ij,ij->i", fa[:, 2 * p :], fb[:, 2 * p :])
    n = space.count
    c = c / n - (space.mean_x[a] * space.mean_x[b] + space.mean_z[a] * space.mean_z[b])
    s = s / n - (space.mean_x[a] * space.mean_z[b] - space.mean_z[a] * space.mean_x[b])
    d2 = space.energy[a] + space.energy[b] - 2.0 * yy / n - 2.0 * np.hypot(c, s)
    out[ok] = np.maximum(d2, 0.0)
    return out


#: Window pairs re-scored at once: small enough that a chunk's frames stay in the CPU's
#: cache (measured: 512 pairs a chunk re-score at twice the speed of 4096).
