"""Laban Movement Analysis features of a motion (the paper's eqs. 6.1 to 6.7).

Pure functions over numpy arrays. The pipeline:

1. `end_nodes(motion)` finds the five end nodes (head, both hands, both feet) plus the
   pelvis and chest of any humanoid skeleton from its topology and animation, with joint
   names only as hints (the skeleton package; see docs/motion-core.md for the rules).
2. World positions are divided by the body size (`body_size`, from the animation, so CMU
   units, centimetres and metres compare), optionally smoothed in
   time (a Gaussian whose width is in seconds, so 30 and 120 fps clips get the same
   filter), and differentiated per second (velocity, acceleration, jerk).
3. Per-frame quantities are summed with cumulative sums, so the features of any frame
   range (a whole clip, or every overlapping window of it) cost O(1) each.

Feature order (18): Weight, Space, Time for the end nodes in NODE_ORDER, grouped by
effort (five Weights, five Spaces, five Times), then Table, Door, Wheel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import skeleton
from ..errors import InvalidArgument
from ..motion import Motion
from ..skeleton import EndNodeError, EndNodes

__all__ = [
    "DEFAULT_SMOOTHING",
    "FEATURE_NAMES",
    "FEATURE_VERSION",
    "NODE_ORDER",
    "EndNodeError",
    "EndNodes",
    "FrameQuantities",
    "end_nodes",
    "features",
    "frame_quantities",
    "range_features",
    "up_axis_index",
    "window_ranges",
]

#: Bump when any feature definition changes: cached library indexes are keyed on it.
FEATURE_VERSION = 4  # 4: Space in the clip's heading axes

NODE_ORDER = ("head", "left_hand", "right_hand", "left_foot", "right_foot")
FEATURE_NAMES: tuple[str, ...] = (
    *(f"weight_{n}" for n in NODE_ORDER),
    *(f"space_{n}" for n in NODE_ORDER),
    *(f"time_{n}" for n in NODE_ORDER),
    "table",
    "door",
    "wheel",
)

#: Gaussian sigma in seconds of the derivative filters. The third derivative multiplies
#: noise by (2 pi f)^3, so without a band limit Time measures the capture's jitter and
#: depends on the frame rate (a 120 fps clip resampled to 30 fps loses 90 % of its Time).
#: At 50 ms every feature of a clip agrees within about 15 % between 120 and 30 fps
#: (benchmarks/retrieve.py prints the ratios) while gait (1-2 Hz) keeps 80-95 %.
DEFAULT_SMOOTHING = 0.05

#: Derivative kernels reach 6 sigma each side (the Gaussian is 1.5e-8 there).
_TRUNCATE = 6.0


def end_nodes(motion: Motion) -> EndNodes:
    """The five end nodes of a humanoid skeleton, found on its animation
    (skeleton.end_nodes: topology, joint names as hints, geometry over the frames)."""
    return skeleton.end_nodes(motion)


# ----------------------------------------------------------------------- features


def up_axis_index(positions: np.ndarray, nodes: EndNodes) -> int:
    """The world axis (0, 1, 2) the body stands along: the largest component of the
    median pelvis-to-head vector over the frames (robust to a few frames upside down)."""
    v = np.median(positions[:, nodes.head] - positions[:, nodes.pelvis], axis=0)
    return int(np.argmax(np.abs(v)))


@dataclass
class FrameQuantities:
    """Per-frame terms whose means over a frame range are the features."""

    speed: np.ndarray  # (F, 5) |v|, heights per second
    velocity: np.ndarray  # (F, 5, 3) world axes
    heading_velocity: np.ndarray  # (F, 5, 3) in the clip's axes (heading_axes)
    outer: np.ndarray  # (F, 5, 3, 3) v v^T of heading_velocity
    jerk: np.ndarray  # (F, 5) |da/dt|, heights per second cubed
    shape: np.ndarray  # (F, 3) sideways, vertical, depth RMS distances of the end nodes
    frame_time: float

    @property
    def num_frames(self) -> int:
        return int(self.speed.shape[0])


def _derivative(x: np.ndarray, dt: float) -> np.ndarray:
    if len(x) < 2:
        return np.zeros_like(x)
    return np.gradient(x, dt, axis=0, edge_order=2 if len(x) >= 3 else 1)


def gaussian_kernels(sigma: float) -> np.ndarray:
    """(4, 2r+1) correlation kernels giving the smoothed signal and its first three
    derivatives (per frame) from samples k = -r..r, with r = 6 sigma.

    They are the Gaussian times Hermite-like polynomials (1, k, k^2 - a, k^3 - b k), each
    scaled so that its discrete moments are exact: kernel n maps k^n / n! to 1 and every
    lower power to 0. So a constant velocity gives exactly that velocity and zero
    acceleration and jerk, whatever the truncation or the sampling of the Gaussian.
    """
    r = max(1, int(np.ceil(_TRUNCATE * sigma)))
    k = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    m = {p: float(np.sum(g * k**p)) for p in (0, 2, 4, 6)}
    w0 = g / m[0]
    w1 = k * g / m[2]
    w2 = (k**2 - m[2] / m[0]) * g
    w2 = w2 / np.sum(w2 * k**2 / 2.0)
    w3 = (k**3 - (m[4] / m[2]) * k) * g
    w3 = w3 / np.sum(w3 * k**3 / 6.0)
    return np.stack([w0, w1, w2, w3])


def _gaussian_derivatives(
    x: np.ndarray, sigma: float, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """First three time derivatives (per second) and the smoothed signal, by correlating
    with the kernels of `gaussian_kernels` (sigma in frames).

    Filtering and differentiating in one step is exact for the smoothed signal, where
    finite differences of a smoothed signal lose a frequency-dependent factor at low frame
    rates (central differences see sin(w dt)/(w dt) per order: 0.7 for 4 Hz jerk at 30 fps).
    The ends are extended by point reflection (x(-t) = 2 x(0) - x(t)), which keeps the
    velocity at the ends instead of pulling it to zero as a flat extension would.
    """
    # scipy is imported when first used: about a second of CPU that every process
    # naming the engines (the server, each engine host at its start) would pay.
    from scipy.ndimage import correlate1d

    kernels = gaussian_kernels(sigma)
    r = kernels.shape[1] // 2
    pad = min(len(x) - 1, r)
    head = 2.0 * x[:1] - x[1 : pad + 1][::-1]
    tail = 2.0 * x[-1:] - x[-pad - 1 : -1][::-1]
    ext = np.concatenate([head, x, tail])
    out = [
        correlate1d(ext, kernels[k], axis=0, mode="nearest")[pad : pad + len(x)] / dt**k
        for k in (1, 2, 3, 0)
    ]
    return out[0], out[1], out[2], out[3]


def hip_frame(
    left_hip: np.ndarray, right_hip: np.ndarray, up_i: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the body's horizontal unit axes: sideways along the hip line (left hip -
    right hip, flattened) and the facing axis across it. Shared by Shape here and by the
    descriptors so both measure in the same body frame. Where the hips stand on top of each
    other the hip line has no direction; the first horizontal world axis stands in."""
    others = [k for k in range(3) if k != up_i]
    hips = left_hip - right_hip
    hips[:, up_i] = 0.0
    norm = np.linalg.norm(hips, axis=1, keepdims=True)
    fallback = np.zeros(3)
    fallback[others[0]] = 1.0
    s = np.where(norm > 1e-9, hips / np.maximum(norm, 1e-12), fallback)
    u = np.zeros(3)
    u[up_i] = 1.0
    d = np.cross(s, u)  # horizontal, across the hip line: the facing axis
    return s, d


def heading_axes(left_hip: np.ndarray, right_hip: np.ndarray, up_i: int) -> np.ndarray:
    """(3, 3) rows: the clip's sideways axis (the principal horizontal direction of its
    hip line over the frames), up, and the horizontal axis across them. Space's
    covariance is measured in these axes, so that its 1-norm does not depend on which
    way in the world the performer faced. The eigenvector is found up to sign, which
    no absolute value of the covariance sees; a hip line that turns evenly through every
    direction leaves the axes to the eigen solver (and Space then hardly depends on them)."""
    hips = np.asarray(left_hip - right_hip, dtype=np.float64).copy()
    hips[:, up_i] = 0.0
    _, vecs = np.linalg.eigh(hips.T @ hips)
    side = vecs[:, -1]
    side[up_i] = 0.0
    norm = float(np.linalg.norm(side))
    if not norm > 1e-12:  # no hip line at all: the world's first horizontal axis
        side = np.zeros(3)
        side[[k for k in range(3) if k != up_i][0]] = 1.0
    else:
        side = side / norm
    u = np.zeros(3)
    u[up_i] = 1.0
    return np.stack([side, u, np.cross(side, u)])


def frame_quantities(
    positions: np.ndarray,
    frame_time: float,
    nodes: EndNodes,
    height: float,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    shape_frame: str = "body",
    up: int | None = None,
) -> FrameQuantities:
    """The per-frame terms of eqs. 6.1-6.7 from world positions (F, J, 3) in file units.

    smoothing: Gaussian sigma in seconds (at least one frame) of the derivative filters;
    0 = the paper's plain finite differences (np.gradient, second order at the ends).
    shape_frame: "body" measures sideways and depth across and along the body's facing
    (the horizontal hip line) and Space's covariance in the clip's heading axes
    (heading_axes), "world" uses the world axes for both (the paper's literal x and z).
    up: the world up axis, found from the positions if None.
    """
    if not height > 0:
        raise InvalidArgument(f"body height must be positive, got {height}")
    if not frame_time > 0:
        raise InvalidArgument(f"frame_time must be positive, got {frame_time}")
    if smoothing < 0:
        raise InvalidArgument(f"smoothing must be >= 0 seconds, got {smoothing}")
    if shape_frame not in ("body", "world"):
        raise InvalidArgument(f"shape_frame must be 'body' or 'world', got {shape_frame!r}")
    positions = np.asarray(positions, dtype=np.float64)
    keep = [*nodes.nodes, nodes.pelvis, nodes.left_hip, nodes.right_hip]
    p = positions[:, keep] / height  # (F, 8, 3)
    if smoothing > 0 and len(p) > 1:
        # Sampled derivative-of-Gaussian kernels narrower than a frame are no longer
        # derivatives; a clip that coarse gets a one-frame filter.
        sigma = max(smoothing / frame_time, 1.0)
        v, a, j, p = _gaussian_derivatives(p, sigma, frame_time)
        v, a, j = v[:, :5], a[:, :5], j[:, :5]
    else:
        v = _derivative(p[:, :5], frame_time)
        a = _derivative(v, frame_time)
        j = _derivative(a, frame_time)
    ends = p[:, :5]

    up_i = up_axis_index(positions, nodes) if up is None else int(up)
    # The paper's "root" is the pelvis; we take the midpoint of the hip joints, which is
    # the same anatomical point in every rig (root joints sit above, at, or below it).
    rel = ends - 0.5 * (p[:, 6:7] + p[:, 7:8])
    vertical = rel[..., up_i]
    others = [k for k in range(3) if k != up_i]
    if shape_frame == "world":
        side, depth = rel[..., others[0]], rel[..., others[1]]
    else:
        s, d = hip_frame(p[:, 6], p[:, 7], up_i)
        side = np.einsum("fnk,fk->fn", rel, s)
        depth = np.einsum("fnk,fk->fn", rel, d)
    shape = np.sqrt((np.stack([side, vertical, depth], axis=-1) ** 2).mean(axis=1))
    # Space: the world's axes as the paper writes it ("world"), else the clip's own.
    hv = v if shape_frame == "world" else v @ heading_axes(p[:, 6], p[:, 7], up_i).T
    return FrameQuantities(
        speed=np.linalg.norm(v, axis=-1),
        velocity=v,
        heading_velocity=hv,
        outer=hv[..., :, None] * hv[..., None, :],
        jerk=np.linalg.norm(j, axis=-1),
        shape=shape,
        frame_time=float(frame_time),
    )


def range_features(q: FrameQuantities, ranges: np.ndarray) -> np.ndarray:
    """(R, 18) features of frame ranges [start, stop), each from eqs. 6.1-6.7.

    The velocity covariance of eq. 6.2 is the population covariance over the range,
    E[v v^T] - E[v] E[v]^T, so it comes from the same cumulative sums as the means.
    """
    ranges = np.asarray(ranges, dtype=np.int64).reshape(-1, 2)
    f = q.num_frames
    if len(ranges) and (
        ranges.min() < 0 or ranges.max() > f or np.any(ranges[:, 1] <= ranges[:, 0])
    ):
        raise InvalidArgument(f"frame ranges must be non-empty and within 0..{f}")

    def means(x: np.ndarray) -> np.ndarray:
        c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)])
        count = (ranges[:, 1] - ranges[:, 0]).astype(np.float64)
        return (c[ranges[:, 1]] - c[ranges[:, 0]]) / count.reshape(-1, *([1] * (x.ndim - 1)))

    weight = means(q.speed)  # (R, 5)
    mv = means(q.heading_velocity)  # (R, 5, 3)
    cov = means(q.outer) - mv[..., :, None] * mv[..., None, :]
    space = np.abs(cov).sum(axis=-2).max(axis=-1)  # matrix 1-norm: max column sum
    time = means(q.jerk)
    shape = means(q.shape)
    return np.concatenate([weight, space, time, shape], axis=1)


def window_ranges(num_frames: int, frame_time: float, window_seconds: float) -> np.ndarray:
    """(R, 2) frame ranges of windows of `window_seconds`, half overlapping, covering the
    clip (the last one aligned to its end). 0, or a clip no longer than one window: the
    whole clip."""
    size = int(round(window_seconds / frame_time)) if window_seconds > 0 else 0
    if size <= 0 or num_frames <= size:
        return np.array([[0, num_frames]], dtype=np.int64)
    hop = max(1, size // 2)
    starts = list(range(0, num_frames - size + 1, hop))
    if starts[-1] + size < num_frames:
        starts.append(num_frames - size)
    return np.array([[s, s + size] for s in starts], dtype=np.int64)


def body_size(motion: Motion, nodes: EndNodes) -> float:
    """The length features are measured in (skeleton.body_size: hip midpoint to head plus
    hip to ankle, 90th percentile over the frames), cached with the motion's facts."""
    return skeleton.motion_body_size(motion, nodes)


def motion_quantities(
    motion: Motion,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    shape_frame: str = "body",
    nodes: EndNodes | None = None,
) -> FrameQuantities:
    return frame_quantities(
        *motion_frames(motion, nodes), smoothing=smoothing, shape_frame=shape_frame
    )


def motion_frames(
    motion: Motion, nodes: EndNodes | None = None
) -> tuple[np.ndarray, float, EndNodes, float]:
    """What the per-frame measures (frame_quantities, descriptors.frame_terms) read of a
    motion: its positions, frame time, end nodes (found if not given) and body size."""
    nodes = end_nodes(motion) if nodes is None else nodes
    return motion.positions(), motion.frame_time, nodes, body_size(motion, nodes)


def features(
    motion: Motion,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    shape_frame: str = "body",
    nodes: EndNodes | None = None,
) -> np.ndarray:
    """(18,) raw features of a whole motion, in FEATURE_NAMES order."""
    q = motion_quantities(motion, smoothing=smoothing, shape_frame=shape_frame, nodes=nodes)
    return range_features(q, np.array([[0, q.num_frames]]))[0]
