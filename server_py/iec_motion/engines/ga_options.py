"""The GA's options: one declaration (GaOptions), its presets and how a request's
overrides resolve against them (engines/options.py gives the validation and docs)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from ..errors import InvalidArgument
from .options import PRESET_NAMES, check_value, option, resolve, specs

#: Candidates a generation may have: each is built, converted and streamed, so this
#: bounds one Rate's work (the service's outer option ranges use it too).
MAX_POPULATION = 64


@dataclass(frozen=True)
class GaOptions:
    """The GA's options: one declaration (engines/options.py) gives the validation, the
    presets (the paper's GA and ours), the proto GaOptions mapping and the docs' table."""

    preset: str = option(
        "default", "the preset the other defaults come from", choices=PRESET_NAMES, paper="paper"
    )
    population: int = option(
        8, "candidates a generation (engines set their own)", low=1, high=MAX_POPULATION
    )
    selection: str = option(
        "tournament",
        "how parents are drawn: roulette wheel (eq. 3.1) or the fittest of a tournament",
        choices=("roulette", "tournament"),
        paper="roulette",
    )
    tournament_size: int = option(3, "entrants of a tournament (<= population)", low=1, high=64)
    crossover_rate: float = option(
        0.9, "probability that two parents are crossed", low=0.0, high=1.0, paper=1.0
    )
    mutation_rate: float = option(
        0.2, "probability that a child is mutated", low=0.0, high=1.0, paper=0.1
    )
    elitism: int = option(
        1, "the k best of a generation kept unchanged (< population)", low=0, high=63, paper=0
    )
    unique_children: bool = option(
        True,
        "refuse exact duplicate children (a person learns nothing from rating one twice)",
        paper=False,
    )
    immigrants: int = option(
        1,
        "fresh random genes in every bred generation (<= population - elitism; Generate: 0)",
        low=0,
        high=64,
        paper=0,
    )
    mutation_steps: int = option(1, "a mutated child is mutated 1..k times", low=1, high=16)
    preference: bool = option(
        True,
        "a model of the person's taste picks what is shown from `offspring` bred genes",
        paper=False,
    )
    offspring: int = option(
        160,
        "genes bred a generation for the model to choose from (>= population with preference)",
        low=0,
        high=1000,
        paper=0,
    )
    exploration: float = option(
        1.0,
        "the model's beta: how far it looks beyond its best guess (Edit: 2)",
        low=0.0,
        high=10.0,
    )

    def kept_places(self, all_alike: bool = False) -> int:
        """The most top-rated candidates a bred generation keeps: every one tied at the
        top, one place always left for something new. A generation rated all alike says
        nothing of which is best: half of it stays."""
        share = 0.5 if all_alike else 1.0
        return max(1, min(int(share * self.population), self.population - 1))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def validate(self) -> GaOptions:
        """Every option within its declared range, then the checks that tie them together."""
        for name, (spec, hint) in specs(GaOptions).items():
            check_value(name, getattr(self, name), spec, hint)
        if not 1 <= self.tournament_size <= self.population:
            raise InvalidArgument(
                f"tournament_size must be 1..population ({self.population}), "
                f"got {self.tournament_size}"
            )
        if not 0 <= self.elitism < self.population:
            raise InvalidArgument(
                f"elitism must be 0..population-1 ({self.population - 1}), got {self.elitism}"
            )
        if not 0 <= self.immigrants <= self.population - self.elitism:
            raise InvalidArgument(
                f"immigrants must be 0..population - elitism "
                f"({self.population - self.elitism}), got {self.immigrants}"
            )
        if self.preference and self.offspring < self.population:
            raise InvalidArgument(
                f"with preference, offspring ({self.offspring}) must be at least the "
                f"population ({self.population})"
            )
        return self


#: The paper's GA (roulette wheel, eq. 3.1, one-point crossover, no elitism; it names no
#: mutation rate beyond "small") and ours (docs/iec-core.md): the declaration's values.
PRESETS: dict[str, dict[str, Any]] = {
    p: {
        name: spec.default_for(p)
        for name, (spec, _) in specs(GaOptions).items()
        if name not in ("preset", "population")
    }
    for p in PRESET_NAMES
}


def resolve_options(
    overrides: Mapping[str, Any] | None = None,
    *,
    population: int = 8,
    engine_presets: Mapping[str, Mapping[str, Any]] | None = None,
) -> GaOptions:
    """GaOptions from a preset name plus explicit overrides (None / missing = preset's).

    `engine_presets` lets an engine adjust a preset (say, its own default population).
    """
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    preset = overrides.get("preset") or "default"
    if preset not in PRESETS:
        raise InvalidArgument(f"unknown preset {preset!r}; use one of {sorted(PRESETS)}")
    adjust = {"preset": preset, "population": population}
    adjust.update((engine_presets or {}).get(preset, {}))
    return resolve(GaOptions, overrides, label="GA", preset=preset, adjust=adjust).validate()
