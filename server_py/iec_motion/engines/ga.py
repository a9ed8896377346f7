"""The IEC core: a genetic algorithm whose fitness is a person's ratings.

Shared by the three engines. An engine supplies its gene operators (GeneOps) and the map
from ratings to fitness; this module keeps the history (generations, ratings,
branches), breeds through the preference model, and persists it. The options are in
ga_options.py, selection and breeding in breeding.py, the rating scales in
rating_scales.py; all are importable from here.

Determinism: generation g of a session is bred with numpy's Generator seeded by
(session seed, g). A session is restored from its stored genes (`Evolution.from_state`),
never bred again: what it goes on with depends only on what is stored.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol

import numpy as np

from ..errors import FailedPrecondition, InvalidArgument, NotFound
from .breeding import (
    G,
    GeneOps,
    breed,
    breed_pool,
    elite_indices,
    gene_key,
    roulette_select,
    tournament_select,
)
from .ga_options import MAX_POPULATION, PRESETS, GaOptions, resolve_options
from .options import specs
from .rating_scales import (
    LEVELS,
    FitnessMap,
    RatingsCheck,
    check_levels,
    check_scores,
    score_fitness,
)

__all__ = [
    "LEVELS",
    "MAX_POPULATION",
    "MODEL_WINDOW",
    "PRESETS",
    "Evolution",
    "FitnessMap",
    "GaOptions",
    "GeneOps",
    "Generation",
    "PreconditionError",
    "PreferenceHooks",
    "RatingsCheck",
    "UnknownGenerationError",
    "breed",
    "breed_pool",
    "check_levels",
    "check_scores",
    "elite_indices",
    "resolve_options",
    "roulette_select",
    "score_fitness",
    "tournament_select",
]


class PreconditionError(FailedPrecondition):
    """The request is well-formed but the state does not allow it (e.g. re-rating)."""


class UnknownGenerationError(NotFound):
    pass


#: The model learns from the ratings of the most recent generations, at most this many
#: ratings (whole generations, the one just rated always): the GP's cost grows with the
#: cube of what it learns from (65 ms a generation at 150 generations of 8). 60
#: generations of 8 is above every convergence run (at most 20 generations), so the
#: model's choices there are the same as with every rating.
MODEL_WINDOW = 480


class PreferenceHooks(Protocol[G]):
    """What the preference model needs from an engine."""

    def describe(self, genes: Sequence[G], shown: bool) -> np.ndarray:
        """(N, D) descriptors of what the genes show. shown=True: a generation as it was
        shown (Retrieve's picks depend on the whole generation); False: each gene alone."""
        ...

    def utility(self, ratings: Sequence[Any]) -> np.ndarray:
        """Ratings as numbers, higher = liked more."""
        ...

    def keep(self, genes: Sequence[G], index: int) -> G:
        """A gene that shows again exactly what genes[index] showed in its generation."""
        ...

    def choose(
        self,
        generations: Sequence[Generation[G]],
        population: int,
        exploration: float,
        rng: np.random.Generator,
    ) -> list[G] | None:
        """The next generation's genes from an engine's own model of the whole session
        (Retrieve: every library entry scored directly), or None: the GA's pool and GP."""
        ...


#: Share of the offspring pool that is fresh random genes (exploration far from the rated;
#: the model, not the share, decides how many are shown). Measured 0.25 / 0.5 / 0.75 on
#: Generate over 2,000 clips, noise 0.2: 51.6 / 50.8 / 34.8 ratings (Edit: the same
#: either way); docs/iec-core.md.
POOL_RANDOM_SHARE = 0.75
#: Rounds of breeding to fill the pool with distinct genes.
POOL_ROUNDS = 3


def _recent(rated: list[Generation[G]], last: Generation[G], window: int) -> list[Generation[G]]:
    """The rated generations the model learns from: all (window 0, or all fit), else the
    most recent ones holding at most `window` ratings, `last` (just rated) always."""
    if window <= 0 or sum(len(g.genes) for g in rated) <= window:
        return rated
    kept = [last]
    count = len(last.genes)
    for g in reversed(rated):
        if g is last:
            continue
        if count + len(g.genes) > window:
            break
        kept.append(g)
        count += len(g.genes)
    return kept[::-1]


# ------------------------------------------------------------------- history


@dataclass
class Generation(Generic[G]):
    id: int
    parent: int | None  # bred from (or copied from, for a branch) this generation
    depth: int
    genes: list[G]
    origin: str  # "initial", "bred" or "branch"
    ratings: list[Any] | None = None

    @property
    def rated(self) -> bool:
        return self.ratings is not None


@dataclass
class Evolution(Generic[G]):
    """One session's population history: every generation, its ratings, its branches.

    `check_ratings(ratings, n)` validates and normalises a generation's ratings (raising
    ValueError); `fitness(ratings, options)` maps them to non-negative fitness values.
    """

    ops: GeneOps[G]
    options: GaOptions
    seed: int
    check_ratings: RatingsCheck
    fitness: FitnessMap
    generations: list[Generation[G]] = field(default_factory=list)
    current: int = 0
    hooks: PreferenceHooks[G] | None = None
    _described: dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.generations:
            rng = self.rng_for(0)
            genes = [self.ops.random(rng) for _ in range(self.options.population)]
            self.generations.append(Generation(0, None, 0, genes, "initial"))

    def rng_for(self, generation_id: int) -> np.random.Generator:
        return np.random.default_rng([self.seed & (2**63 - 1), generation_id])

    def get(self, generation_id: int) -> Generation[G]:
        if not 0 <= generation_id < len(self.generations):
            raise UnknownGenerationError(
                f"generation {generation_id} does not exist; this session has generations "
                f"0..{len(self.generations) - 1}"
            )
        return self.generations[generation_id]

    def rate(self, generation_id: int, ratings: Sequence[Any]) -> Generation[G]:
        """Record the ratings of the current generation and breed the next one."""
        gen = self.get(generation_id)
        if generation_id != self.current:
            raise PreconditionError(
                f"generation {generation_id} is not the current generation "
                f"({self.current}); branch from it first to rate it again"
            )
        if gen.rated:
            raise PreconditionError(f"generation {generation_id} is already rated")
        normalised = self.check_ratings(ratings, len(gen.genes))
        gen.ratings = normalised
        fitness = self.fitness(normalised, self.options)
        child_id = len(self.generations)
        rng = self.rng_for(child_id)
        if self.options.preference and self.hooks is not None:
            genes = self._breed_by_preference(gen, fitness, rng)
        else:
            genes = breed(gen.genes, fitness, self.ops, self.options, rng)
        child = Generation(child_id, gen.id, gen.depth + 1, genes, "bred")
        self.generations.append(child)
        self.current = child_id
        return child

    def _shown_descriptors(self, gen: Generation[G]) -> np.ndarray:
        assert self.hooks is not None
        if gen.id not in self._described:
            self._described[gen.id] = np.asarray(
                self.hooks.describe(gen.genes, True), dtype=np.float64
            )
        return self._described[gen.id]

    def _breed_by_preference(
        self, gen: Generation[G], fitness: np.ndarray, rng: np.random.Generator
    ) -> list[G]:
        """The next generation: the best of `gen` unchanged, then the offspring a GP fitted
        on every rating of the session rates highest by batch UCB (engines/preference.py)."""
        from .preference import fit as fit_preference
        from .preference import lengthscale, select

        hooks = self.hooks
        assert hooks is not None
        o = self.options
        chosen = hooks.choose(self.generations, o.population, float(o.exploration), rng)
        if chosen is not None:
            return chosen
        rated = [g for g in self.generations if g.rated]
        # The pool: bred without refusing duplicates (refusals cost up to 20 tries a
        # child once a population has converged: 190 ms of a Generate generation), the
        # duplicates dropped, and the gap bred again, a few rounds.
        pool: list[G] = []
        keys: set[str] = set()
        for _round in range(POOL_ROUNDS):
            need = o.offspring - len(pool)
            if need <= 0:
                break
            batch = breed_pool(
                gen.genes, fitness, self.ops, o, need, int(round(need * POOL_RANDOM_SHARE)), rng
            )
            for child in batch:
                key = gene_key(self.ops, child)
                if key not in keys:
                    keys.add(key)
                    pool.append(child)
        pool_x = np.asarray(hooks.describe(pool, False), dtype=np.float64)
        # Nothing shown already (by what it shows, not by its gene), nothing twice.
        seen = {row.tobytes() for g in rated for row in self._shown_descriptors(g)}
        fresh = []
        for i, row in enumerate(pool_x):
            key = row.tobytes()
            if key not in seen:
                seen.add(key)
                fresh.append(i)
        mine = self._shown_descriptors(gen)
        fit = _recent(rated, gen, MODEL_WINDOW)
        x = np.concatenate([self._shown_descriptors(g) for g in fit])
        y = np.concatenate([hooks.utility(g.ratings or []) for g in fit])
        groups = np.concatenate([np.full(len(g.genes), g.id) for g in fit])
        post = fit_preference(x, y, groups, scale=lengthscale(np.vstack([x, pool_x])))
        # The best of this generation stay, unchanged: every top-rated one (scores often
        # tie: two 5s), at most `kept_places`, the model's favourite first.
        ratings = hooks.utility(gen.ratings or [])
        top = np.flatnonzero(ratings == ratings.max())
        mu_mine, _ = post.predict(mine[top])
        kept = [int(top[i]) for i in np.argsort(-mu_mine, kind="stable")]
        kept = kept[: o.kept_places(all_alike=len(top) == len(ratings))]
        mu, cov = post.predict(np.vstack([mine[kept], pool_x[fresh]]))
        picks = select(mu, cov, o.population, beta=float(o.exploration), given=range(len(kept)))
        genes = [hooks.keep(gen.genes, i) for i in kept]
        genes += [pool[fresh[i - len(kept)]] for i in picks[len(kept) :]]
        while len(genes) < o.population:  # a pool with too few new genes: random ones
            genes.append(self.ops.random(rng))
        return genes

    def branch(self, generation_id: int) -> Generation[G]:
        """An unrated copy of an earlier generation becomes the current one."""
        source = self.get(generation_id)
        copy = Generation(
            len(self.generations), source.id, source.depth, list(source.genes), "branch"
        )
        self.generations.append(copy)
        self.current = copy.id
        return copy

    # ---------------------------------------------------------- persistence

    def to_state(self) -> dict[str, Any]:
        """Plain data: options, seed, the current generation and every generation's
        lineage (parent, origin, depth), genes and ratings. Nothing else is needed to go
        on: generation g is bred by `rng_for(g)`, and the preference model is a function
        of the stored genes and ratings (hooks.describe), rebuilt when first needed."""
        return {
            "options": self.options.to_dict(),
            "seed": int(self.seed),
            "current": self.current,
            "generations": [
                {
                    "id": g.id,
                    "parent": g.parent,
                    "origin": g.origin,
                    "depth": g.depth,
                    "ratings": g.ratings,
                    "genes": [self.ops.encode(x) for x in g.genes],
                }
                for g in self.generations
            ],
        }

    @classmethod
    def from_state(
        cls,
        ops: GeneOps[G],
        state: Mapping[str, Any],
        check_ratings: RatingsCheck,
        fitness: FitnessMap,
        hooks: PreferenceHooks[G] | None = None,
    ) -> Evolution[G]:
        """The session a state describes, from its stored genes: nothing is bred again,
        so it restores whatever the machine's floating-point sums (another CPU, BLAS or
        numpy), and on the machine that saved it goes on exactly as if never stopped.
        A state that is not a consistent history is ValueError, saying what is wrong."""
        known = set(specs(GaOptions))
        stored = dict(state["options"])
        unknown = sorted(set(stored) - known)
        if unknown or known - set(stored):
            raise InvalidArgument(
                f"the state's GA options {sorted(stored)} are not this version's "
                f"{sorted(known)}; migrate it first (engines/legacy.py)"
            )
        options = GaOptions(**stored).validate()
        records = state["generations"]
        if not records:
            raise InvalidArgument("the state has no generations")
        generations: list[Generation[G]] = []
        for i, record in enumerate(records):
            gen_id, parent, origin = record["id"], record["parent"], record["origin"]
            if gen_id != i:
                raise InvalidArgument(f"generation {i} of the state is numbered {gen_id}")
            if (i == 0) != (origin == "initial") or origin not in ("initial", "bred", "branch"):
                raise InvalidArgument(f"generation {i} has origin {origin!r}")
            if i > 0 and not (isinstance(parent, int) and 0 <= parent < i):
                raise InvalidArgument(f"generation {i} has parent {parent!r}")
            if origin == "bred" and records[parent]["ratings"] is None:
                raise InvalidArgument(f"generation {i} is bred from unrated generation {parent}")
            depth = int(record["depth"])
            expected = 0 if parent is None else generations[parent].depth
            if depth != expected + (origin == "bred"):
                raise InvalidArgument(
                    f"generation {i} has depth {depth}, its lineage says otherwise"
                )
            genes = [ops.decode(x) for x in record["genes"]]
            if len(genes) != options.population:
                raise InvalidArgument(
                    f"generation {i} has {len(genes)} genes; the population is {options.population}"
                )
            ratings = record["ratings"]
            if ratings is not None:
                ratings = check_ratings(ratings, len(genes))
            generations.append(Generation(i, parent, depth, genes, origin, ratings))
        current = int(state["current"])
        if not 0 <= current < len(generations):
            raise InvalidArgument(f"the current generation {current} does not exist")
        return cls(
            ops, options, int(state["seed"]), check_ratings, fitness, generations, current, hooks
        )
