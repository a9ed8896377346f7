"""The Retrieve engine's options and their defaults (validation, proto and docs come from
them: engines/options.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .laban import DEFAULT_SMOOTHING
from .options import option, specs
from .retrieve_index import NORMALISATIONS

__all__ = ["DEFAULTS", "DESCRIPTORS", "RetrieveOptions"]

DESCRIPTORS = ("motion", "lma")


@dataclass(frozen=True)
class RetrieveOptions:
    """The Retrieve engine's options (engines/options.py: validation, proto, docs)."""

    results: int = option(9, "results a generation (= the GA population)", low=1, high=64)
    descriptor: str = option(
        "motion",
        "what is compared: the rich motion descriptor (engines/descriptors.py, whitened "
        "over the searched entries, each family of statistics alone) or the paper's 18 LMA "
        "features alone, scaled by `normalisation`",
        choices=DESCRIPTORS,
    )
    normalisation: str = option(
        "log-zscore",
        'how the `"lma"` descriptor is scaled before cosine similarity (`"raw"`: the paper)',
        choices=NORMALISATIONS,
    )
    window_seconds: float = option(
        0.0,
        "0: whole clips; else clips indexed as windows this long (>= 0.25), half overlap",
        low=0.0,
        high=600.0,
    )
    smoothing: float = option(
        DEFAULT_SMOOTHING,
        "derivative filter sigma in seconds; 0: plain finite differences (the paper)",
        low=0.0,
        high=1.0,
    )
    shape_frame: str = option(
        "body",
        'axes of the Shape features; `"world"`: the paper\'s fixed axes',
        choices=("body", "world"),
    )
    # Roulette needs non-negative fitness; "bad" keeps a small chance (a quarter of an
    # unrated result), "good" four times an unrated one. bad_fitness=0 forbids bad ones.
    bad_fitness: float = option(
        0.25, "fitness of a bad result (bad <= normal <= good, good > 0)", low=0.0, high=1e6
    )
    normal_fitness: float = option(1.0, "fitness of a normal result", low=0.0, high=1e6)
    good_fitness: float = option(4.0, "fitness of a good result", low=0.0, high=1e6)
    entries: list[str] | None = option(
        None, "the library ids searched (snapshotted); automatic: every entry at creation"
    )


DEFAULTS: dict[str, Any] = {
    name: spec.default for name, (spec, _) in specs(RetrieveOptions).items()
}
