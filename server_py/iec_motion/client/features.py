"""What the profile raters measure on streamed positions: the paper's 18 Laban features
(engines/laban.py, the engine's own notion), or a plain pose-and-speed descriptor that
no engine uses (histograms of limb angles and extensions, and of the root's speed).

Both are computed from the world positions a client receives, so a remote rater and
the in-process driver measure the same thing."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .api import Shown
from .bodies import Bodies

__all__ = ["LABAN", "POSE", "Featurizer", "Profile", "laban_features", "pose_features"]

Featurizer = Callable[[Shown, Bodies], np.ndarray]


def laban_features(s: Shown, bodies: Bodies) -> np.ndarray:
    """(18,) the paper's Laban features of the whole candidate."""
    from ..engines import laban

    nodes, size = bodies.of(s)
    q = laban.frame_quantities(s.positions, s.frame_time, nodes, size)
    return laban.range_features(q, np.array([[0, q.num_frames]]))[0]


#: Histogram bins of each pose quantity: angles in degrees from up (0 = straight up),
#: extensions in body sizes, speeds in body sizes per second.
ANGLE_BINS = np.linspace(0.0, 180.0, 10)
EXTENSION_BINS = np.linspace(0.0, 0.8, 9)
SPEED_BINS = np.array([0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, np.inf])


def _histogram(values: np.ndarray, bins: np.ndarray) -> np.ndarray:
    h, _ = np.histogram(np.clip(values, bins[0], bins[-1]), bins=bins)
    return h / max(1, len(values))


def pose_features(s: Shown, bodies: Bodies) -> np.ndarray:
    """Normalised histograms over the frames of: each limb's direction from its base
    (hands from the chest, feet from the hip midpoint, the chest from the hips), as its
    angle from up; each limb's extension (base-to-tip distance in body sizes); and the
    root's horizontal speed. A person's plain notion of "what pose, how fast", blind to
    timing and jerk; none of it is in engines/laban.py or engines/descriptors.py."""
    nodes, size = bodies.of(s)
    p = s.positions
    up = np.array([0.0, 1.0, 0.0])  # the wire is Y-up
    hips = 0.5 * (p[:, nodes.left_hip] + p[:, nodes.right_hip])
    limbs = [
        (p[:, nodes.chest], p[:, nodes.left_hand]),
        (p[:, nodes.chest], p[:, nodes.right_hand]),
        (hips, p[:, nodes.left_foot]),
        (hips, p[:, nodes.right_foot]),
        (hips, p[:, nodes.chest]),
        (p[:, nodes.chest], p[:, nodes.head]),
    ]
    parts = []
    for base, tip in limbs:
        v = tip - base
        length = np.linalg.norm(v, axis=1)
        cos = (v @ up) / np.maximum(length, 1e-9)
        parts.append(_histogram(np.degrees(np.arccos(np.clip(cos, -1, 1))), ANGLE_BINS))
        parts.append(_histogram(length / size, EXTENSION_BINS))
    root = hips[:, [0, 2]]
    if len(root) > 1:
        speed = np.linalg.norm(np.diff(root, axis=0), axis=1) / (s.frame_time * size)
    else:
        speed = np.zeros(1)
    parts.append(_histogram(speed, SPEED_BINS))
    return np.concatenate(parts)


@dataclass
class Profile:
    """Every library motion's features under one featurizer, and the similarity in 0..1
    that the rater uses (1 = the same features)."""

    features: dict[str, np.ndarray]
    metric: str  # "zscore": Laban features, z-scored L2; "l1": histograms, L1
    scale: np.ndarray

    @classmethod
    def build(
        cls,
        ids: Sequence[str],
        shown_of: Callable[[str], Shown],
        featurize: Featurizer,
        bodies: Bodies,
        metric: str,
    ) -> Profile:
        feats = {}
        for motion_id in ids:
            try:
                feats[motion_id] = featurize(shown_of(motion_id), bodies)
            except ValueError:
                continue  # not a humanoid the features understand
        if not feats:
            raise ValueError("no library motion has the rater's features")
        stack = np.array(list(feats.values()))
        if metric == "zscore":
            mean = stack.mean(axis=0)
            scale = np.maximum(stack.std(axis=0), 1e-6 + 1e-3 * np.abs(mean))
        else:
            # One number: the median L1 distance between library motions (a fixed,
            # evenly spaced subset of pairs), so similarity 1/e is a typical pair.
            sub = stack[np.linspace(0, len(stack) - 1, min(len(stack), 200)).astype(int)]
            d = np.abs(sub[:, None] - sub[None]).sum(axis=-1)[np.triu_indices(len(sub), 1)]
            scale = np.array([float(np.median(d)) if len(d) and np.median(d) > 0 else 1.0])
        return cls(feats, metric, scale)

    def similarity(self, a: np.ndarray, b: np.ndarray) -> float:
        if self.metric == "zscore":
            d = float(np.linalg.norm((a - b) / self.scale)) / np.sqrt(len(a))
        else:
            d = float(np.abs(a - b).sum() / self.scale[0])
        return float(np.exp(-d))


#: (featurizer, metric) of each profile rater.
LABAN: tuple[Featurizer, str] = (laban_features, "zscore")
POSE: tuple[Featurizer, str] = (pose_features, "l1")
