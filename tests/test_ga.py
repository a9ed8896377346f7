"""The IEC core: selection, breeding, history, restore, rating checks."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iec_motion.engines import ga


class BitOps:
    """Genes of 12 bits: small enough to reason about, large enough to evolve."""

    n = 12

    def random(self, rng: np.random.Generator) -> tuple[int, ...]:
        return tuple(int(b) for b in rng.integers(0, 2, self.n))

    def crossover(self, a: Any, b: Any, rng: np.random.Generator) -> tuple[Any, Any]:
        cut = int(rng.integers(1, self.n))
        return a[:cut] + b[cut:], b[:cut] + a[cut:]

    def mutate(self, gene: Any, rng: np.random.Generator) -> Any:
        i = int(rng.integers(self.n))
        return gene[:i] + (1 - gene[i],) + gene[i + 1 :]

    def encode(self, gene: Any) -> list[int]:
        return list(gene)

    def decode(self, data: Any) -> Any:
        return tuple(data)


def make(preset: str = "default", seed: int = 7) -> ga.Evolution[Any]:
    options = ga.resolve_options({"preset": preset})
    return ga.Evolution(BitOps(), options, seed, ga.check_scores(1, 5), ga.score_fitness)


def ones_rater(gene: tuple[int, ...]) -> int:
    return 1 + round(4 * sum(gene) / len(gene))


def test_roulette_matches_eq_3_1() -> None:
    rng = np.random.default_rng(0)
    fitness = np.array([1.0, 3.0, 0.0, 6.0])
    picks = ga.roulette_select(fitness, 20000, rng)
    freq = np.bincount(picks, minlength=4) / 20000
    assert np.allclose(freq, fitness / fitness.sum(), atol=0.015)
    assert freq[2] == 0.0


def test_roulette_rejects_negative_fitness() -> None:
    with pytest.raises(ValueError, match="non-negative"):
        ga.roulette_select(np.array([1.0, -1.0]), 1, np.random.default_rng(0))


def test_elites_survive_unchanged() -> None:
    evo = make()
    first = evo.generations[0]
    ratings = [ones_rater(g) for g in first.genes]
    child = evo.get(evo.rate(0, ratings).id)
    best = int(np.argmax(ratings))
    assert first.genes[best] in child.genes


@pytest.mark.parametrize(("preset", "floor"), [("paper", 7.0), ("default", 9.0)])
def test_evolution_improves_on_a_simulated_rater(preset: str, floor: float) -> None:
    means = []
    for seed in range(8):
        evo = make(preset, seed)
        for _ in range(12):
            gen = evo.generations[evo.current]
            evo.rate(gen.id, [ones_rater(g) for g in gen.genes])
        last = evo.generations[evo.current]
        means.append(np.mean([sum(g) for g in last.genes]))
    assert np.mean(means) > floor  # random genes average 6 ones out of 12


def test_default_converges_faster_than_paper() -> None:
    def best_after(preset: str, seed: int) -> float:
        evo = make(preset, seed)
        for _ in range(10):
            gen = evo.generations[evo.current]
            evo.rate(gen.id, [ones_rater(g) for g in gen.genes])
        return max(sum(g) for g in evo.generations[evo.current].genes)

    paper = np.mean([best_after("paper", s) for s in range(20)])
    ours = np.mean([best_after("default", s) for s in range(20)])
    assert ours > paper


def test_rating_errors() -> None:
    evo = make()
    with pytest.raises(ValueError, match="expected 8 ratings"):
        evo.rate(0, [3] * 7)
    with pytest.raises(ValueError, match="within 1..5"):
        evo.rate(0, [3] * 7 + [6])
    with pytest.raises(ValueError, match="integer"):
        evo.rate(0, [3] * 7 + ["3"])
    with pytest.raises(ga.UnknownGenerationError):
        evo.rate(5, [3] * 8)
    evo.rate(0, [3] * 8)
    with pytest.raises(ga.PreconditionError, match="not the current"):
        evo.rate(0, [3] * 8)


def test_unknown_options_are_named() -> None:
    with pytest.raises(ValueError, match="mutation_prob"):
        ga.resolve_options({"mutation_prob": 0.1})
    with pytest.raises(ValueError, match="preset"):
        ga.resolve_options({"preset": "fast"})
    with pytest.raises(ValueError, match="elitism"):
        ga.resolve_options({"elitism": 8})


def test_levels() -> None:
    assert ga.check_levels([], 3) == ["normal"] * 3
    with pytest.raises(ValueError, match="use one of"):
        ga.check_levels(["great", "bad", "good"], 3)


def _restored(evo: ga.Evolution[Any]) -> ga.Evolution[Any]:
    state = json.loads(json.dumps(evo.to_state()))
    return ga.Evolution.from_state(BitOps(), state, ga.check_scores(1, 5), ga.score_fitness)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32),
    actions=st.lists(st.tuples(st.booleans(), st.integers(0, 50), st.booleans()), max_size=12),
)
def test_a_restored_session_goes_on_as_if_never_stopped(
    seed: int, actions: list[tuple[bool, int, bool]]
) -> None:
    """Ratings, branches and restarts (from the state as JSON) at random points: the
    restarted session ends equal to the one that never stopped."""
    evo, restarted = make(seed=seed), make(seed=seed)
    for do_branch, pick, restart in actions:
        if restart:
            restarted = _restored(restarted)
        for e in (evo, restarted):
            if do_branch:
                e.branch(pick % len(e.generations))
            else:
                gen = e.generations[e.current]
                e.rate(gen.id, [int(x) for x in np.random.default_rng(pick).integers(1, 6, 8)])
    assert _restored(restarted).to_state() == evo.to_state()
    assert restarted.to_state() == evo.to_state()


def test_restore_takes_the_stored_genes_without_breeding() -> None:
    """Genes no breeding would give (an edited state) restore as stored: the state is
    the truth, not a recipe."""
    evo = make()
    evo.rate(0, [1, 2, 3, 4, 5, 1, 2, 3])
    state = evo.to_state()
    state["generations"][1]["genes"][0][0] ^= 1
    again = ga.Evolution.from_state(BitOps(), state, ga.check_scores(1, 5), ga.score_fitness)
    assert again.to_state() == state
    assert again.rate(1, [3] * 8).id == 2


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: s["generations"][1].update(parent=5), "parent"),
        (lambda s: s["generations"][1].update(depth=4), "depth"),
        (lambda s: s["generations"][1].update(id=3), "numbered"),
        (lambda s: s["generations"][1].update(origin="grown"), "origin"),
        (lambda s: s["generations"][0].update(ratings=[9] * 8), "rating"),
        (lambda s: s["generations"][1]["genes"].pop(), "population"),
        (lambda s: s.update(current=7), "current"),
        (lambda s: s["options"].update(pool_breeding=2), "migrate"),
    ],
)
def test_a_state_that_is_no_consistent_history_is_refused(change: Any, message: str) -> None:
    evo = make()
    evo.rate(0, [1, 2, 3, 4, 5, 1, 2, 3])
    state = json.loads(json.dumps(evo.to_state()))
    change(state)
    with pytest.raises(ValueError, match=message):
        ga.Evolution.from_state(BitOps(), state, ga.check_scores(1, 5), ga.score_fitness)


def test_presets_keep_the_paper_faithful() -> None:
    paper = ga.resolve_options({"preset": "paper"})
    assert (paper.selection, paper.crossover_rate, paper.elitism) == ("roulette", 1.0, 0)
    assert (paper.immigrants, paper.mutation_steps, paper.unique_children) == (0, 1, False)
    ours = ga.resolve_options({})
    assert ours.immigrants == 1 and ours.elitism == 1
    # An engine can adjust a preset (Generate turns immigrants off in its default).
    tuned = ga.resolve_options({}, engine_presets={"default": {"immigrants": 0}})
    assert tuned.immigrants == 0


def test_immigrants_are_fresh_random_genes_after_the_elites() -> None:
    options = ga.resolve_options(
        {"immigrants": 3, "crossover_rate": 0.0, "mutation_rate": 0.0, "unique_children": False}
    )
    evo = ga.Evolution(BitOps(), options, 5, ga.check_scores(1, 5), ga.score_fitness)
    parents = evo.generations[0].genes
    ratings = [ones_rater(g) for g in parents]
    child = evo.rate(0, ratings)
    rng = evo.rng_for(child.id)
    expected = [BitOps().random(rng) for _ in range(3)]
    assert child.genes[1:4] == expected
    # The rest are copies of selected parents (no crossover, no mutation here).
    assert child.genes[0] == parents[int(np.argmax(ratings))]
    assert all(g in parents for g in child.genes[4:])


def test_mutation_steps_change_several_elements() -> None:
    def largest_change(steps: int) -> int:
        options = ga.resolve_options(
            {"crossover_rate": 0.0, "mutation_rate": 1.0, "mutation_steps": steps, "immigrants": 0}
        )
        evo = ga.Evolution(BitOps(), options, 3, ga.check_scores(1, 5), ga.score_fitness)
        parents = evo.generations[0].genes
        child = evo.rate(0, [3] * 8)
        return max(
            min(sum(x != y for x, y in zip(c, p, strict=True)) for p in parents)
            for c in child.genes[1:]
        )

    assert largest_change(1) == 1
    assert largest_change(6) >= 3


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"immigrants": 8}, "immigrants"),
        ({"immigrants": -1}, "immigrants"),
        ({"immigrants": "2"}, "immigrants"),
        ({"mutation_steps": 0}, "mutation_steps"),
        ({"mutation_steps": 1.5}, "mutation_steps"),
    ],
)
def test_new_options_are_validated(options: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ga.resolve_options(options)
