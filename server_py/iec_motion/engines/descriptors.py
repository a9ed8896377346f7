"""Motion descriptors for similarity: the 18 LMA features' groups, each described richly.

Pure numpy. A descriptor is a fixed-length vector of explainable statistics of a frame
range, every dimension belonging to one of the 18 Laban features' groups
(FEATURE_NAMES), so the Retrieve gene keeps its meaning: chromosome i takes group i
of the entry it points at. Per group:

- weight_<node>: the LMA Weight of the range and the median / 90th percentile of it over
  1 s windows; speed percentiles (10, 50, 90) of the node in the world and relative to the
  hips, and of its vertical speed (heights per second).
- space_<node>: Space of the range, median / 90th percentile over windows.
- time_<node>: Time of the range, median / 90th percentile over windows; acceleration and
  jerk percentiles (50, 90) (heights per second^2 / ^3).
- table / door / wheel: the LMA Shape of the range and its spread over windows; per node
  the mean and spread of its sideways distance / height / forward reach from the hips in
  the body frame; wheel also holds the pelvis's horizontal and vertical travel speed.

Magnitudes (everything but the signed mean heights and reaches) are compared by their
logarithm; `Scaler` learns the scaling from the library itself (no labels): log, z-score,
then PCA whitening with shrinkage, so that correlated statistics do not count many times
over. The cosine of two scaled vectors is their similarity. docs/retrieve.md has the
comparison against the LMA features alone and a trivial descriptor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..motion import Motion
from .laban import (
    DEFAULT_SMOOTHING,
    FEATURE_NAMES,
    NODE_ORDER,
    EndNodes,
    FrameQuantities,
    frame_quantities,
    gaussian_kernels,
    hip_frame,
    motion_frames,
    range_features,
    up_axis_index,
)

__all__ = [
    "DESCRIPTOR_VERSION",
    "BLOCK_NAMES",
    "DIM_BLOCK",
    "DIM_GROUP",
    "DIM_NAMES",
    "DIM_POSITIVE",
    "NUM_DIMS",
    "Scaler",
    "Terms",
    "describe",
    "frame_terms",
    "motion_terms",
    "range_descriptors",
    "trivial",
]

#: Bump when a statistic changes: cached indexes are keyed on it.
DESCRIPTOR_VERSION = 1
#: Length of the windows LMA features are pooled over (seconds); half overlapping.
POOL_WINDOW = 1.0

_NODES = NODE_ORDER
_SHAPE_AXES = ("table", "door", "wheel")  # sideways, vertical, depth (laban's order)


def _layout() -> tuple[list[str], list[int], list[bool]]:
    names: list[str] = []
    groups: list[int] = []
    positive: list[bool] = []

    def add(group: str, stat: str, pos: bool = True) -> None:
        names.append(f"{group}.{stat}")
        groups.append(FEATURE_NAMES.index(group))
        positive.append(pos)

    for g in FEATURE_NAMES:
        for stat in ("lma", "lma_win_p50", "lma_win_p90"):
            add(g, stat)
    for n in _NODES:
        g = f"weight_{n}"
        for what in ("speed", "rel_speed", "vert_speed"):
            for p in (10, 50, 90):
                add(g, f"{what}_p{p}")
    for n in _NODES:
        g = f"time_{n}"
        for what in ("acc", "jerk"):
            for p in (50, 90):
                add(g, f"{what}_p{p}")
    for axis, g in enumerate(_SHAPE_AXES):
        for n in _NODES:
            # Sideways distance is compared unsigned (mirror images differ in sign only).
            add(g, f"{n}_mean", pos=axis == 0)
            add(g, f"{n}_std")
    add("wheel", "travel_speed_p50")
    add("wheel", "travel_speed_p90")
    add("door", "bounce_speed_p50")
    add("door", "bounce_speed_p90")
    return names, groups, positive


_NAMES, _GROUPS, _POSITIVE = _layout()
DIM_NAMES: tuple[str, ...] = tuple(_NAMES)
#: (D,) the LMA feature (0..17) each dimension belongs to.
DIM_GROUP = np.array(_GROUPS, dtype=np.int64)
#: (D,) True where the statistic is a non-negative magnitude (compared by its log).
DIM_POSITIVE = np.array(_POSITIVE, dtype=bool)
NUM_DIMS = len(DIM_NAMES)


def _block(name: str) -> int:
    group, stat = name.split(".")
    if stat.startswith("lma"):
        return 0
    if group in _SHAPE_AXES and stat.endswith("_mean"):
        return 2
    return 1


#: The families of statistics `Scaler(blocks=DIM_BLOCK)` gives an equal share each: the
#: pooled LMA features; the movement (the end nodes' speed, acceleration and jerk, the
#: hips' travel, and how far each end node moves about its mean place: its spread in the
#: body frame); the posture (each end node's mean place in the body frame). Whitening all
#: 153 together leaves the 15 posture statistics a tenth of the cosine, and spreads what is
#: left of them over directions shared with the movement; a style (tired, proud, old) is
#: as much how a person holds themself as how they move.
BLOCK_NAMES = ("lma", "movement", "posture")
#: (D,) the family (index into BLOCK_NAMES) of each dimension.
DIM_BLOCK = np.array([_block(n) for n in DIM_NAMES], dtype=np.int64)


@dataclass
class Terms:
    """Per-frame quantities of one clip that the descriptor statistics are taken over."""

    lma: FrameQuantities
    speed: np.ndarray  # (F, 5) |v| of the end nodes, heights per second
    rel_speed: np.ndarray  # (F, 5) |v| relative to the hip midpoint
    vert_speed: np.ndarray  # (F, 5) |v_up|
    acc: np.ndarray  # (F, 5) |a|
    body: np.ndarray  # (F, 5, 3) end nodes from the hip midpoint: sideways, up, forward
    travel: np.ndarray  # (F, 2) |horizontal|, |vertical| hip-midpoint velocity

    @property
    def num_frames(self) -> int:
        return int(self.speed.shape[0])

    @property
    def frame_time(self) -> float:
        return self.lma.frame_time


def _smooth_derivative(x: np.ndarray, frame_time: float, smoothing: float) -> np.ndarray:
    """First time derivative (per second) with the same Gaussian laban uses."""
    if len(x) < 2:
        return np.zeros_like(x)
    if smoothing <= 0:
        return np.gradient(x, frame_time, axis=0)
    from scipy.ndimage import correlate1d

    sigma = max(smoothing / frame_time, 1.0)
    kernels = gaussian_kernels(sigma)
    r = kernels.shape[1] // 2
    pad = min(len(x) - 1, r)
    ext = np.concatenate(
        [2.0 * x[:1] - x[1 : pad + 1][::-1], x, 2.0 * x[-1:] - x[-pad - 1 : -1][::-1]]
    )
    return correlate1d(ext, kernels[1], axis=0, mode="nearest")[pad : pad + len(x)] / frame_time


def frame_terms(
    positions: np.ndarray,
    frame_time: float,
    nodes: EndNodes,
    height: float,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    up: int | None = None,
) -> Terms:
    """The per-frame terms from world positions (F, J, 3) in file units."""
    positions = np.asarray(positions, dtype=np.float64)
    up_i = up_axis_index(positions, nodes) if up is None else int(up)
    lma = frame_quantities(
        positions, frame_time, nodes, height, smoothing=smoothing, shape_frame="body", up=up_i
    )
    keep = [*nodes.nodes, nodes.left_hip, nodes.right_hip]
    p = positions[:, keep] / height
    hips = 0.5 * (p[:, 5] + p[:, 6])
    rel = p[:, :5] - hips[:, None]
    v = lma.velocity
    v_hips = _smooth_derivative(hips, frame_time, smoothing)
    v_rel = v - v_hips[:, None]
    a = _smooth_derivative(v, frame_time, smoothing)
    # The body frame as laban's Shape uses it: up, sideways along the hip line, forward.
    s, d = hip_frame(p[:, 5], p[:, 6], up_i)
    body = np.stack(
        [
            np.einsum("fnk,fk->fn", rel, s),
            rel[..., up_i],
            np.einsum("fnk,fk->fn", rel, d),
        ],
        axis=-1,
    )
    horiz = v_hips.copy()
    horiz[:, up_i] = 0.0
    return Terms(
        lma=lma,
        speed=lma.speed,
        rel_speed=np.linalg.norm(v_rel, axis=-1),
        vert_speed=np.abs(v[..., up_i]),
        acc=np.linalg.norm(a, axis=-1),
        body=body,
        travel=np.stack([np.linalg.norm(horiz, axis=1), np.abs(v_hips[:, up_i])], axis=1),
    )


def motion_terms(
    motion: Motion,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    nodes: EndNodes | None = None,
) -> Terms:
    return frame_terms(*motion_frames(motion, nodes), smoothing=smoothing)


def _pool_ranges(start: int, stop: int, frames_per_window: int) -> np.ndarray:
    length = stop - start
    if length <= frames_per_window:
        return np.array([[start, stop]], dtype=np.int64)
    hop = max(1, frames_per_window // 2)
    starts = np.arange(start, stop - frames_per_window + 1, hop)
    if starts[-1] + frames_per_window < stop:
        starts = np.append(starts, stop - frames_per_window)
    return np.stack([starts, starts + frames_per_window], axis=1)


def range_descriptors(t: Terms, ranges: np.ndarray) -> np.ndarray:
    """(R, NUM_DIMS) raw descriptors of frame ranges [start, stop) of one clip."""
    ranges = np.asarray(ranges, dtype=np.int64).reshape(-1, 2)
    whole = range_features(t.lma, ranges)  # checks the ranges
    win = max(2, int(round(POOL_WINDOW / t.frame_time)))
    out = np.empty((len(ranges), NUM_DIMS))
    for r, (a, b) in enumerate(ranges):
        pooled = range_features(t.lma, _pool_ranges(int(a), int(b), win))
        p50, p90 = np.percentile(pooled, [50, 90], axis=0)
        lma = np.stack([whole[r], p50, p90], axis=1).ravel()  # per feature: whole, p50, p90
        sl = slice(int(a), int(b))
        speeds = np.concatenate([t.speed[sl], t.rel_speed[sl], t.vert_speed[sl]], axis=1)
        sp = np.percentile(speeds, [10, 50, 90], axis=0)  # (3, 15)
        weight = sp.reshape(3, 3, 5).transpose(2, 1, 0).ravel()  # node, what, percentile
        dyn = np.percentile(np.concatenate([t.acc[sl], t.lma.jerk[sl]], axis=1), [50, 90], axis=0)
        time = dyn.reshape(2, 2, 5).transpose(2, 1, 0).ravel()
        body = t.body[sl]
        mean = body.mean(axis=0)  # (5, 3)
        mean[:, 0] = np.abs(body[:, :, 0]).mean(axis=0)
        std = body.std(axis=0)
        pose = np.stack([mean, std], axis=-1).transpose(1, 0, 2).ravel()  # axis, node, stat
        travel = np.percentile(t.travel[sl], [50, 90], axis=0)  # (2, 2): pct, what
        out[r] = np.concatenate([lma, weight, time, pose, travel[:, 0], travel[:, 1]])
    return out


def describe(
    motion: Motion,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    nodes: EndNodes | None = None,
) -> np.ndarray:
    """(NUM_DIMS,) raw descriptor of a whole motion."""
    t = motion_terms(motion, smoothing=smoothing, nodes=nodes)
    return range_descriptors(t, np.array([[0, t.num_frames]]))[0]


def trivial(t: Terms, ranges: np.ndarray) -> np.ndarray:
    """(R, 20) the trivial baseline: mean speed of each end node plus its mean position
    from the hips in the body frame (a rig-independent "mean joint speed + mean pose")."""
    ranges = np.asarray(ranges, dtype=np.int64).reshape(-1, 2)
    out = []
    for a, b in ranges:
        sl = slice(int(a), int(b))
        out.append(np.concatenate([t.speed[sl].mean(axis=0), t.body[sl].mean(axis=0).ravel()]))
    return np.array(out)


#: The least shrinkage whitening uses. Ledoit-Wolf assumes independent samples; a
#: library's windows (and a library's takes of one session) are not, so its estimate is too
#: optimistic there (0.01 on benchmarks/labelled.py's windows, where full whitening loses
#: 0.05 P@1 against half way to the identity).
MIN_SHRINKAGE = 0.5


def ledoit_wolf(z: np.ndarray, floor: float = 0.0) -> tuple[np.ndarray, float]:
    """The Ledoit-Wolf shrunk covariance of centred rows z (N, D) and its shrinkage
    (0 = the sample covariance, 1 = a multiple of the identity). The shrinkage is
    estimated from the data: a library of 15 clips is shrunk nearly to the identity, one of
    thousands keeps its correlations (Ledoit and Wolf 2004, as scikit-learn computes it)."""
    n, p = z.shape
    emp = z.T @ z / n
    mu = float(np.trace(emp)) / p
    z2 = z**2
    beta_ = float(np.sum(z2.T @ z2))
    delta_ = float(np.sum(emp**2))
    beta = (beta_ / n - n * delta_ / n) / (p * n)
    delta = (delta_ - 2.0 * mu * float(np.trace(emp)) + p * mu**2) / p
    beta = min(beta, delta)
    a = max(0.0 if delta <= 0 else beta / delta, floor)
    return (1.0 - a) * emp + a * mu * np.eye(p), a


def _whitening(z: np.ndarray) -> tuple[np.ndarray, float]:
    """(D, D) whitening projection of z-scores z (N, D) by their shrunk covariance, and
    the shrinkage; the z-scores' overall scale is kept (cosine ignores it, distances do
    not)."""
    cov, shrinkage = ledoit_wolf(z, MIN_SHRINKAGE)
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 1e-12 * max(float(vals.max()), 1e-12))
    return vecs * np.sqrt(float(vals.mean()) / vals), shrinkage


class Scaler:
    """Scaling learned from a library's own descriptors (no labels): the log of each
    magnitude (offset by 1 % of its median, so a motionless 0 stays finite), a z-score,
    then whitening by the Ledoit-Wolf shrunk covariance (`ledoit_wolf`, shrunk at least
    MIN_SHRINKAGE), so strongly
    correlated statistics count about once, while a small library, whose covariance
    cannot be estimated, stays close to plain z-scores. Rows are then unit vectors; their
    cosine is the similarity.

    `whiten=False` keeps the z-scores (an ablation).
    """

    def __init__(
        self,
        raw: np.ndarray,
        positive: np.ndarray | None = None,
        *,
        whiten: bool = True,
        blocks: np.ndarray | None = None,
    ) -> None:
        raw = np.asarray(raw, dtype=np.float64)
        if raw.ndim != 2 or len(raw) == 0:
            raise ValueError("a Scaler needs a (N, D) array of at least one descriptor")
        dims = raw.shape[1]
        self.positive = (
            np.asarray(positive, dtype=bool) if positive is not None else np.ones(dims, bool)
        )
        median = np.median(np.where(self.positive, np.maximum(raw, 0.0), np.abs(raw)), axis=0)
        self.offset = np.maximum(0.01 * median, 1e-9)
        x = self._pre(raw)
        self.mean = x.mean(axis=0)
        std = x.std(axis=0)
        self.std = np.where(std > 1e-9, std, 1.0)
        z = (x - self.mean) / self.std
        self.projection = np.eye(dims)
        self.shrinkage = 1.0
        if blocks is None:
            if whiten and len(raw) > 2:
                self.projection, self.shrinkage = _whitening(z)
            return
        blocks = np.asarray(blocks, dtype=np.int64)
        ids = np.unique(blocks)
        shrink = []
        for b in ids:
            cols = np.flatnonzero(blocks == b)
            sub = np.eye(len(cols))
            if whiten and len(raw) > 2:
                sub, a = _whitening(z[:, cols])
                shrink.append(a)
            # Each family's expected squared length becomes dims / families, so each
            # has an equal share of the cosine whatever its number of statistics.
            weight = np.sqrt(dims / (len(ids) * len(cols)))
            self.projection[np.ix_(cols, cols)] = sub * weight
        self.shrinkage = float(np.mean(shrink)) if shrink else 1.0

    def _pre(self, raw: np.ndarray) -> np.ndarray:
        return np.where(self.positive, np.log(np.maximum(raw, 0.0) + self.offset), raw)

    def features(self, raw: np.ndarray) -> np.ndarray:
        """(N, D') scaled vectors, not yet unit length (for distances and models)."""
        x = self._pre(np.atleast_2d(np.asarray(raw, dtype=np.float64)))
        return ((x - self.mean) / self.std) @ self.projection

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """(N, D') float32 unit vectors (a zero vector stays zero)."""
        x = self.features(raw)
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        return (x / np.where(norm > 0, norm, 1.0)).astype(np.float32)
