"""The IEC core: a genetic algorithm whose fitness is a person's ratings.

Shared by the three engines. An engine supplies its gene operators (GeneOps) and the map
from ratings to fitness; this module does selection, breeding, history and persistence.

Determinism: generation g of a session is bred with numpy's Generator seeded by
(session seed, g). A session is restored from its stored genes (`Evolution.from_state`),
never bred again: what it goes on with depends only on what is stored.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from ..errors import FailedPrecondition, InvalidArgument, NotFound
from .options import PRESET_NAMES, check_value, option, resolve, specs

G = TypeVar("G")


#: Candidates a generation may have: each is built, converted and streamed, so this
#: bounds one Rate's work (the service's outer option ranges use it too).
MAX_POPULATION = 64


class PreconditionError(FailedPrecondition):
    """The request is well-formed but the state does not allow it (e.g. re-rating)."""


class UnknownGenerationError(NotFound):
    pass


# ------------------------------------------------------------------- options


#: The model learns from the ratings of the most recent generations, at most this many
#: ratings (whole generations, the one just rated always): the GP's cost grows with the
#: cube of what it learns from (65 ms a generation at 150 generations of 8). 60
#: generations of 8 is above every convergence run (at most 20 generations), so the
#: model's choices there are the same as with every rating.
MODEL_WINDOW = 480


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


# ----------------------------------------------------------------- operators


class GeneOps(Protocol[G]):
    """What an engine knows about its genes."""

    def random(self, rng: np.random.Generator) -> G: ...

    def crossover(self, a: G, b: G, rng: np.random.Generator) -> tuple[G, G]: ...

    def mutate(self, gene: G, rng: np.random.Generator) -> G: ...

    def encode(self, gene: G) -> Any:
        """The gene as plain JSON data."""
        ...

    def decode(self, data: Any) -> G: ...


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


def roulette_select(fitness: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices drawn with p_i = f_i / sum_k f_k (eq. 3.1). All zero: uniform."""
    fitness = np.asarray(fitness, dtype=np.float64)
    if np.any(fitness < 0) or not np.all(np.isfinite(fitness)):
        raise InvalidArgument("roulette selection needs finite, non-negative fitness values")
    total = fitness.sum()
    p = fitness / total if total > 0 else np.full(len(fitness), 1.0 / len(fitness))
    return rng.choice(len(fitness), size=count, p=p)


def tournament_select(
    fitness: np.ndarray, count: int, size: int, rng: np.random.Generator
) -> np.ndarray:
    """Each pick is the fittest of `size` drawn without replacement (ties: random)."""
    fitness = np.asarray(fitness, dtype=np.float64)
    n = len(fitness)
    size = min(size, n)
    picks = np.empty(count, dtype=np.int64)
    for i in range(count):
        entrants = rng.choice(n, size=size, replace=False)
        best = fitness[entrants].max()
        winners = entrants[fitness[entrants] == best]
        picks[i] = winners[rng.integers(len(winners))]
    return picks


def elite_indices(fitness: np.ndarray, k: int) -> list[int]:
    """The k fittest, earliest first among equals."""
    order = np.argsort(-np.asarray(fitness, dtype=np.float64), kind="stable")
    return [int(i) for i in order[:k]]


def breed(
    genes: Sequence[G],
    fitness: np.ndarray,
    ops: GeneOps[G],
    options: GaOptions,
    rng: np.random.Generator,
) -> list[G]:
    """The next generation: elites, immigrants (fresh random genes), then children of
    selected parents."""
    population = options.population
    fitness = np.asarray(fitness, dtype=np.float64)
    children: list[G] = [genes[i] for i in elite_indices(fitness, options.elitism)]
    seen = {_key(ops, g) for g in children}
    for _ in range(options.immigrants):
        # Fresh genes keep exploring where the rated ones have not been; a few tries
        # for one that is not already there.
        for _try in range(8):
            immigrant = ops.random(rng)
            key = _key(ops, immigrant)
            if key not in seen or not options.unique_children:
                break
        children.append(immigrant)
        seen.add(key)
    attempts = 0
    while len(children) < population:
        attempts += 1
        if options.selection == "roulette":
            pa, pb = roulette_select(fitness, 2, rng)
        else:
            pa, pb = tournament_select(fitness, 2, options.tournament_size, rng)
        a, b = genes[int(pa)], genes[int(pb)]
        if rng.random() < options.crossover_rate:
            a, b = ops.crossover(a, b, rng)
        for child in (a, b):
            if rng.random() < options.mutation_rate:
                steps = 1
                if options.mutation_steps > 1:
                    steps = int(rng.integers(1, options.mutation_steps + 1))
                for _ in range(steps):
                    child = ops.mutate(child, rng)
            key = _key(ops, child)
            if options.unique_children and key in seen:
                # Too many repeats means the population has collapsed: a fresh mutant
                # (or, failing that, a random gene) restores some diversity.
                if attempts < 20 * population:
                    continue
                child = ops.mutate(child, rng)
                key = _key(ops, child)
                if key in seen:
                    child = ops.random(rng)
                    key = _key(ops, child)
            if len(children) < population:
                children.append(child)
                seen.add(key)
    return children


def breed_pool(
    genes: Sequence[G],
    fitness: np.ndarray,
    ops: GeneOps[G],
    options: GaOptions,
    count: int,
    immigrants: int,
    rng: np.random.Generator,
) -> list[G]:
    """`count` offspring for the preference model to choose from: `immigrants` fresh
    random genes, then children of tournament (or roulette) parents with the GA's
    crossover and mutation, duplicates allowed (the caller drops them).

    `breed` draws each tournament with its own rng.choice; here every random number a
    batch needs is drawn at once (a tenth of the time of the pool: 160 tournaments cost
    3-8 ms one by one)."""
    out = [ops.random(rng) for _ in range(immigrants)]
    pairs = -(-(count - len(out)) // 2)
    if pairs <= 0:
        return out[:count]
    fitness = np.asarray(fitness, dtype=np.float64)
    n = len(fitness)
    if options.selection == "roulette":
        total = fitness.sum()
        p = fitness / total if total > 0 else np.full(n, 1.0 / n)
        parents = rng.choice(n, size=2 * pairs, p=p)
    else:
        size = min(options.tournament_size, n)
        # Entrants without replacement: the first `size` of a random permutation per
        # tournament; the fittest wins, ties broken by a random key.
        entrants = np.argsort(rng.random((2 * pairs, n)), axis=1)[:, :size]
        keys = np.lexsort((rng.random(entrants.shape), fitness[entrants]), axis=1)[:, -1]
        parents = entrants[np.arange(2 * pairs), keys]
    cross = rng.random(pairs) < options.crossover_rate
    mutate = rng.random(2 * pairs) < options.mutation_rate
    steps = (
        rng.integers(1, options.mutation_steps + 1, size=2 * pairs)
        if options.mutation_steps > 1
        else np.ones(2 * pairs, dtype=np.int64)
    )
    for k in range(pairs):
        a, b = genes[int(parents[2 * k])], genes[int(parents[2 * k + 1])]
        if cross[k]:
            a, b = ops.crossover(a, b, rng)
        for j, child in ((2 * k, a), (2 * k + 1, b)):
            if mutate[j]:
                for _ in range(int(steps[j])):
                    child = ops.mutate(child, rng)
            out.append(child)
    return out[:count]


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


def _key(ops: GeneOps[Any], gene: Any) -> str:
    return repr(ops.encode(gene))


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


RatingsCheck = Callable[[Sequence[Any], int], list[Any]]
FitnessMap = Callable[[Sequence[Any], GaOptions], np.ndarray]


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
                key = _key(self.ops, child)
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


# ----------------------------------------------------------- rating scales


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
