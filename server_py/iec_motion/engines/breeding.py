"""Selection and breeding: the GA's operators over an engine's genes (GeneOps).

`breed` makes a generation the classic way (elites, immigrants, children of selected
parents); `breed_pool` makes the larger pool the preference model chooses from (ga.py).
Every random number comes from the generator passed in, so a generation is a function
of its seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, TypeVar

import numpy as np

from ..errors import InvalidArgument
from .ga_options import GaOptions

G = TypeVar("G")


class GeneOps(Protocol[G]):
    """What an engine knows about its genes."""

    def random(self, rng: np.random.Generator) -> G: ...

    def crossover(self, a: G, b: G, rng: np.random.Generator) -> tuple[G, G]: ...

    def mutate(self, gene: G, rng: np.random.Generator) -> G: ...

    def encode(self, gene: G) -> Any:
        """The gene as plain JSON data."""
        ...

    def decode(self, data: Any) -> G: ...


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
    seen = {gene_key(ops, g) for g in children}
    for _ in range(options.immigrants):
        # Fresh genes keep exploring where the rated ones have not been; a few tries
        # for one that is not already there.
        for _try in range(8):
            immigrant = ops.random(rng)
            key = gene_key(ops, immigrant)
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
            key = gene_key(ops, child)
            if options.unique_children and key in seen:
                # Too many repeats means the population has collapsed: a fresh mutant
                # (or, failing that, a random gene) restores some diversity.
                if attempts < 20 * population:
                    continue
                child = ops.mutate(child, rng)
                key = gene_key(ops, child)
                if key in seen:
                    child = ops.random(rng)
                    key = gene_key(ops, child)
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


def gene_key(ops: GeneOps[Any], gene: Any) -> str:
    return repr(ops.encode(gene))
