"""Retrieve's genes: 18 library entry numbers, chromosome i = the entry LMA feature i
(and its group of descriptor statistics) comes from (the paper, section 6)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidArgument
from .retrieve_index import NUM_FEATURES

__all__ = ["RetrieveGenes"]


class RetrieveGenes:
    """Genes: tuples of 18 index entries (chromosome i = the entry feature i comes from)."""

    def __init__(self, size: int) -> None:
        self.size = size

    def random(self, rng: np.random.Generator) -> tuple[int, ...]:
        # The paper's first generation: random motions, i.e. all 18 features of one entry.
        return (int(rng.integers(self.size)),) * NUM_FEATURES

    def crossover(
        self, a: tuple[int, ...], b: tuple[int, ...], rng: np.random.Generator
    ) -> tuple[tuple[int, ...], tuple[int, ...]]:
        cut = int(rng.integers(1, NUM_FEATURES))
        return a[:cut] + b[cut:], b[:cut] + a[cut:]

    def mutate(self, gene: tuple[int, ...], rng: np.random.Generator) -> tuple[int, ...]:
        # Each chromosome with probability 1/18, at least one: a small change of the gene.
        mask = rng.random(NUM_FEATURES) < 1.0 / NUM_FEATURES
        mask[rng.integers(NUM_FEATURES)] = True
        fresh = rng.integers(self.size, size=NUM_FEATURES)
        return tuple(int(f) if m else g for g, f, m in zip(gene, fresh, mask, strict=True))

    def encode(self, gene: tuple[int, ...]) -> list[int]:
        return [int(g) for g in gene]

    def decode(self, data: Any) -> tuple[int, ...]:
        gene = tuple(int(g) for g in data)
        if len(gene) != NUM_FEATURES or not all(0 <= g < self.size for g in gene):
            raise InvalidArgument(
                f"a retrieve gene is {NUM_FEATURES} entry numbers within 0..{self.size - 1}"
            )
        return gene
