"""The rating scales: scores low..high and the levels bad / normal / good, checked and
normalised (RatingsCheck), and scores mapped to fitness (FitnessMap)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import InvalidArgument
from .ga_options import GaOptions

RatingsCheck = Callable[[Sequence[Any], int], list[Any]]
FitnessMap = Callable[[Sequence[Any], GaOptions], np.ndarray]


def check_scores(low: int, high: int) -> RatingsCheck:
    """Ratings that are integers within low..high, one per candidate."""

    def check(ratings: Sequence[Any], count: int) -> list[Any]:
        if len(ratings) != count:
            raise InvalidArgument(
                f"expected {count} ratings, one per candidate, got {len(ratings)}"
            )
        out = []
        for i, r in enumerate(ratings):
            if isinstance(r, bool) or not isinstance(r, (int, np.integer)):
                raise InvalidArgument(f"rating {i} must be an integer {low}..{high}, got {r!r}")
            if not low <= int(r) <= high:
                raise InvalidArgument(f"rating {i} is {r}; ratings must be within {low}..{high}")
            out.append(int(r))
        return out

    return check


LEVELS = ("bad", "normal", "good")


def check_levels(ratings: Sequence[Any], count: int) -> list[Any]:
    """Ratings bad / normal / good; an empty list means all normal (nothing clicked)."""
    if len(ratings) == 0:
        return ["normal"] * count
    if len(ratings) != count:
        raise InvalidArgument(
            f"expected {count} ratings, one per result (or none for all normal), got {len(ratings)}"
        )
    out = []
    for i, r in enumerate(ratings):
        if r not in LEVELS:
            raise InvalidArgument(f"rating {i} is {r!r}; use one of {LEVELS}")
        out.append(str(r))
    return out


def score_fitness(ratings: Sequence[Any], options: GaOptions) -> np.ndarray:
    """Scores 1..5 to fitness. The paper uses the score itself in eq. 3.1; our default
    squares (score - 1) so a 5 counts 16 times a 2 and a 1 is never chosen while
    anything better is rated (a flat 1..5 roulette barely prefers the best)."""
    scores = np.asarray(ratings, dtype=np.float64)
    if options.preset == "paper":
        return scores
    return (scores - 1.0) ** 2
