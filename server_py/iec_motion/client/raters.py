"""Rater policies: what a simulated person wants, and how they rate what they see.

Plain classes, no transport: a driver (drivers.py) streams a generation, asks the rater
for its ratings, and sends them. Every rater gives each shown candidate a similarity in
0..1 to what it wants (1 = exactly that) and rates from it:

- ProfileRater: a hidden library motion, similarity of a feature profile (features.py):
  the paper's Laban features (`laban`, the notion the engines share) or the plain
  pose-and-speed histograms (`pose`, a notion no engine computes). Rates like a person
  comparing what is on screen side by side: scores spread 1..5 from the least to the
  most similar candidate; levels mark the most similar quarter good and the least
  similar quarter bad, the rest normal.
- LabelRater: a wanted class, given as labels (a file mapping motion id -> labels):
  good when the shown motion has all the wanted labels, normal when some, bad when none
  (absolute judgements, not relative ones); similarity = the share of wanted labels.
- EditRater: the result of hidden band weights on the session's motion, similarity
  exp(-mean joint distance / 5 cm).

Noise (`noisy_scores`, `noisy_levels`): an honest but imprecise person.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .api import Shown
from .bodies import Bodies
from .features import Featurizer, Profile

__all__ = [
    "LEVEL_ORDER",
    "EditRater",
    "LabelRater",
    "ProfileRater",
    "Rater",
    "levels_for",
    "load_labels",
    "noise_rng",
    "noisy_levels",
    "noisy_scores",
    "scores_for",
]

EDIT_SCALE_M = 0.05
LEVEL_ORDER = ("bad", "normal", "good")


def scores_for(sims: Sequence[float]) -> list[int]:
    """1..5 spread from the least to the most similar (all alike: all 3)."""
    s = np.asarray(sims, dtype=np.float64)
    spread = s.max() - s.min()
    if spread < 1e-9:
        return [3] * len(s)
    return [int(x) for x in 1 + np.rint(4 * (s - s.min()) / spread)]


def levels_for(sims: Sequence[float]) -> list[str]:
    """The most similar quarter good, the least similar quarter bad, the rest normal."""
    s = np.asarray(sims, dtype=np.float64)
    k = max(1, len(s) // 4)
    order = np.argsort(-s, kind="stable")
    out = ["normal"] * len(s)
    if s.max() - s.min() < 1e-9:
        return out
    for i in order[:k]:
        out[int(i)] = "good"
    for i in order[len(s) - k :]:
        if out[int(i)] == "normal":
            out[int(i)] = "bad"
    return out


def noisy_scores(scores: Sequence[int], noise: float, rng: np.random.Generator) -> list[int]:
    """An honest but imprecise person: each score is off by one (up or down, within 1..5)
    with probability `noise`, and a random score with probability noise / 4."""
    out = []
    for x in scores:
        u = rng.random()
        if u < noise / 4:
            x = int(rng.integers(1, 6))
        elif u < noise / 4 + noise:
            x = int(np.clip(x + rng.choice((-1, 1)), 1, 5))
        out.append(int(x))
    return out


def noisy_levels(levels: Sequence[str], noise: float, rng: np.random.Generator) -> list[str]:
    """As noisy_scores, on the three levels bad < normal < good."""
    idx = noisy_scores([LEVEL_ORDER.index(x) + 2 for x in levels], noise, rng)
    return [LEVEL_ORDER[int(np.clip(i - 2, 0, 2))] for i in idx]


def noise_rng(seed: int, generation: int) -> np.random.Generator:
    return np.random.default_rng([seed, 13, generation])


class Rater:
    """What a simulated person wants; subclasses say how close a shown candidate is."""

    def similarities(self, shown: Sequence[Shown]) -> list[float]:
        raise NotImplementedError

    def wanted(self, s: Shown) -> bool:
        """Whether `s` is what the person is after (the target clip, a class member)."""
        return False

    def levels(self, shown: Sequence[Shown], sims: Sequence[float]) -> list[str]:
        return levels_for(sims)

    def scores(self, shown: Sequence[Shown], sims: Sequence[float]) -> list[int]:
        return scores_for(sims)

    def rank(self, shown: Sequence[Shown]) -> int | None:
        """1-based place of the first wanted candidate shown; None if none is."""
        return next((i + 1 for i, s in enumerate(shown) if self.wanted(s)), None)

    def share(self, shown: Sequence[Shown]) -> float:
        """The share of the shown candidates that are wanted."""
        return sum(self.wanted(s) for s in shown) / max(1, len(shown))

    def describe(self) -> str:
        raise NotImplementedError


@dataclass
class ProfileRater(Rater):
    """A hidden library motion, judged by a feature profile (features.LABAN / POSE)."""

    motion_id: str
    profile: Profile
    featurize: Featurizer
    bodies: Bodies = field(default_factory=Bodies)
    cache: dict[tuple[str, float, float, str], float] = field(default_factory=dict)

    def similarities(self, shown: Sequence[Shown]) -> list[float]:
        target = self.profile.features[self.motion_id]
        out = []
        for s in shown:
            # Retrieve shows library motions again and again: remember them.
            key = (s.motion_id, s.start_time, s.end_time, "" if s.motion_id else s.label)
            if key not in self.cache:
                f = self.featurize(s, self.bodies)
                self.cache[key] = self.profile.similarity(f, target)
            out.append(self.cache[key])
        return out

    def wanted(self, s: Shown) -> bool:
        return s.motion_id == self.motion_id

    def describe(self) -> str:
        return self.motion_id


def load_labels(path: Path) -> dict[str, frozenset[str]]:
    """A labels file: JSON {motion id: [label, ...]}."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the labels file {path}: {exc}") from None
    if not isinstance(data, dict) or not all(
        isinstance(v, list) and all(isinstance(x, str) for x in v) for v in data.values()
    ):
        raise ValueError(f"{path}: a labels file maps motion ids to lists of labels")
    return {str(k): frozenset(v) for k, v in data.items()}


@dataclass
class LabelRater(Rater):
    """A wanted class: good when all wanted labels match, normal when some, bad when none.
    Motions the labels file does not name have no labels (bad)."""

    labels: Mapping[str, frozenset[str]]
    want: frozenset[str]

    def __post_init__(self) -> None:
        if not self.want:
            raise ValueError("a label rater needs at least one wanted label")
        known = set().union(*self.labels.values()) if self.labels else set()
        unknown = sorted(self.want - known)
        if unknown:
            raise ValueError(f"no motion has the wanted labels {unknown}")

    def _matched(self, s: Shown) -> float:
        return len(self.want & self.labels.get(s.motion_id, frozenset())) / len(self.want)

    def similarities(self, shown: Sequence[Shown]) -> list[float]:
        return [self._matched(s) for s in shown]

    def levels(self, shown: Sequence[Shown], sims: Sequence[float]) -> list[str]:
        return ["good" if x >= 1.0 else "normal" if x > 0 else "bad" for x in sims]

    def scores(self, shown: Sequence[Shown], sims: Sequence[float]) -> list[int]:
        return [int(1 + round(4 * x)) for x in sims]

    def wanted(self, s: Shown) -> bool:
        return self._matched(s) >= 1.0

    def describe(self) -> str:
        return ",".join(sorted(self.want))


@dataclass
class EditRater(Rater):
    """The hidden edit's positions (F, J, 3) metres; similarity by mean joint distance."""

    weights: np.ndarray
    positions: np.ndarray

    def similarities(self, shown: Sequence[Shown]) -> list[float]:
        out = []
        for s in shown:
            n = min(len(s.positions), len(self.positions))
            err = np.linalg.norm(s.positions[:n] - self.positions[:n], axis=-1).mean()
            out.append(float(np.exp(-err / EDIT_SCALE_M)))
        return out

    def describe(self) -> str:
        return "weights " + " ".join(f"{w:.2f}" for w in self.weights)
