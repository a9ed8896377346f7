"""The preference model (engines/preference.py) and the default preset that uses it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from iec_motion import engines
from iec_motion.engines import ga, legacy, preference
from iec_motion.engines.base import EngineSession
from iec_motion.library import Library


@pytest.fixture(scope="module")
def lib() -> Library:
    return Library.default()


def test_gp_learns_a_trend_across_generations_with_their_own_levels() -> None:
    """Ratings are relative: each generation is shifted by its own level, yet the model
    recovers the shared trend from the differences within generations."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(40, 2))
    truth = -(x**2).sum(axis=1)
    groups = np.repeat(np.arange(5), 8)
    y = truth + np.array([3.0, -2.0, 0.5, 4.0, -1.0])[groups]  # generation levels
    post = preference.fit(x, y, groups)
    probe = np.array([[0.0, 0.0], [0.5, 0.5], [0.9, -0.9]])
    mu, cov = post.predict(probe)
    assert mu[0] > mu[1] > mu[2]
    assert np.all(np.diag(cov) >= -1e-9)
    # far from every rating the model is unsure
    _, far = post.predict(np.array([[8.0, 8.0]]))
    assert far[0, 0] > 5 * max(np.diag(cov))


def test_batch_ucb_spreads_its_picks() -> None:
    """Two equally promising clusters: the second pick goes to the other cluster."""
    rng = np.random.default_rng(1)
    a = rng.normal(0, 0.01, size=(5, 2))
    b = rng.normal(0, 0.01, size=(5, 2)) + 3.0
    pool = np.vstack([a, b])
    post = preference.fit(np.zeros((0, 2)), np.zeros(0), np.zeros(0), scale=1.0)
    mu, cov = post.predict(pool)
    picks = preference.select(mu, cov, 2, beta=1.0)
    assert {p // 5 for p in picks} == {0, 1}
    assert preference.select(mu, cov, 3, beta=1.0, given=[7])[0] == 7


def _edit(lib: Library, seed: int, ga_options: dict | None = None) -> EngineSession:
    return engines.create("edit", lib, {"motion_id": "cmu/mb/02_01"}, ga_options, seed)


def _rate_edit(s: EngineSession, goal: np.ndarray, generations: int) -> list[float]:
    """A rater who likes weights near `goal`: best similarity of each generation shown."""
    best = []
    gen = s.evolution.current
    for _ in range(generations):
        genes = np.array(s.evolution.get(gen).genes)
        sims = np.exp(-np.linalg.norm(genes - goal, axis=1))
        best.append(float(sims.max()))
        spread = sims.max() - sims.min()
        scores = [int(x) for x in 1 + np.rint(4 * (sims - sims.min()) / max(spread, 1e-12))]
        gen = s.rate(gen, scores)
    return best


def test_default_preset_keeps_the_best_and_learns(lib: Library) -> None:
    s = _edit(lib, 3)
    o = s.ga_options
    assert o.preset == "default" and o.preference and o.offspring >= 100
    goal = np.full(s.band_count, 1.6)  # type: ignore[attr-defined]
    best = _rate_edit(s, goal, 8)
    assert all(b2 >= b1 for b1, b2 in zip(best, best[1:], strict=False))  # never falls
    # the top-rated gene of each generation is shown again unchanged, first
    for g in s.evolution.generations[1:]:
        parent = s.evolution.get(g.parent)
        assert parent.ratings is not None
        assert g.genes[0] == parent.genes[int(np.argmax(parent.ratings))] or (
            parent.ratings.count(max(parent.ratings)) > 1
            and g.genes[0]
            in [
                x
                for x, r in zip(parent.genes, parent.ratings, strict=True)
                if r == max(parent.ratings)
            ]
        )
    # and it finds the goal faster than the paper's GA on the same seeds
    paper = [_rate_edit(_edit(lib, k, {"preset": "paper"}), goal, 8)[-1] for k in range(3)]
    ours = [_rate_edit(_edit(lib, k), goal, 8)[-1] for k in range(3)]
    assert np.mean(ours) > np.mean(paper)


def test_preference_sessions_are_deterministic_and_restore(lib: Library) -> None:
    goal = np.full(3, 0.5)
    a, b = _edit(lib, 9), _edit(lib, 9)
    _rate_edit(a, np.resize(goal, a.band_count), 4)  # type: ignore[attr-defined]
    _rate_edit(b, np.resize(goal, b.band_count), 4)  # type: ignore[attr-defined]
    assert [g.genes for g in a.evolution.generations] == [g.genes for g in b.evolution.generations]
    again = engines.restore("edit", lib, a.state())
    assert [g.genes for g in again.evolution.generations] == [
        g.genes for g in a.evolution.generations
    ]


def test_the_model_learns_from_a_bounded_window_of_recent_ratings(
    lib: Library, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A long session's model step costs what its 60th generation did, not more: the GP
    learns from the most recent ratings only (whole generations)."""
    sizes: list[int] = []
    real = preference.fit

    def recording(x, y, groups, **kw):  # type: ignore[no-untyped-def]
        sizes.append(len(x))
        return real(x, y, groups, **kw)

    monkeypatch.setattr(preference, "fit", recording)
    assert ga.MODEL_WINDOW == 480
    goal = np.full(3, 0.8)
    runs = {}
    for window in (0, 10_000, 10):
        monkeypatch.setattr(ga, "MODEL_WINDOW", window)
        s = _edit(lib, 4)
        sizes.clear()
        _rate_edit(s, np.resize(goal, s.band_count), 8)  # type: ignore[attr-defined]
        runs[window] = ([g.genes for g in s.evolution.generations], list(sizes))
    # A window that holds every rating changes nothing.
    assert runs[0] == runs[10_000]
    population = len(runs[10][0][0])
    every, narrow = runs[0][1], runs[10][1]
    assert every[-1] == 8 * population  # all 8 generations' ratings
    assert max(narrow) <= 10 and narrow[-1] == population * (10 // population)
    assert runs[10][0] != runs[0][0]  # it does learn from less


def test_a_state_saved_before_the_preference_model_goes_on_without_it(lib: Library) -> None:
    """An earlier release's state without the model's options (format 1) migrates to
    the GA it was made with (engines/legacy.py), its genes as stored."""
    old = _edit(lib, 5, {"preference": False, "offspring": 0})
    _rate_edit(old, np.full(old.band_count, 1.2), 3)  # type: ignore[attr-defined]
    state = old.state()
    del state["format"]
    for key in ("preference", "offspring", "exploration"):
        del state["options"][key]
    assert state["options"]["preset"] == "default"
    again = engines.restore("edit", lib, legacy.migrate(state))
    assert not again.ga_options.preference
    assert [g.genes for g in again.evolution.generations] == [
        g.genes for g in old.evolution.generations
    ]
    gen = again.evolution.current
    assert again.rate(gen, [5, 1, 3, 2]) == gen + 1


def test_options_are_checked() -> None:
    with pytest.raises(ValueError, match="offspring"):
        ga.resolve_options({"offspring": 4})
    with pytest.raises(ValueError, match="exploration"):
        ga.resolve_options({"exploration": -1})
    with pytest.raises(ValueError, match="preference"):
        replace(ga.GaOptions(), preference="yes").validate()  # type: ignore[arg-type]
    assert not ga.resolve_options({"preset": "paper"}).preference


def test_retrieve_finds_the_target_and_keeps_it_first(lib: Library) -> None:
    from test_retrieve import rate_towards

    target = "fair/wave_hello"
    for seed in range(3):
        s = engines.create("retrieve", lib, {"results": 4}, None, seed)
        first = None
        for gen in range(8):
            shown = [c.motion_id for c in s.candidates(s.evolution.current)]
            if target in shown and first is None:
                first = gen
            if first is not None and gen > first:
                assert shown[0] == target  # the best rated stays, first
            s.rate(s.evolution.current, rate_towards(s, target))  # type: ignore[arg-type]
        assert first is not None and first <= 5


# ------------------------------------------------------------ the ideal-point model


def test_ordinal_likelihood_prefers_the_ideal_that_explains_the_order() -> None:
    """Five shown points on a line rated by closeness to 0.3: the candidate at 0.3 explains
    every comparison; one slip costs a bounded amount, not the hypothesis."""
    shown = np.array([[0.0], [0.25], [0.5], [0.75], [1.0]])
    cands = np.linspace(0, 1, 21)[:, None]
    dist = np.abs(cands - shown.T)
    utility = np.array([0.0, 1.0, 0.0, -1.0, -1.0])  # 0.25 good, far ones bad
    ll = preference.ordinal_loglik(dist, utility, tau=0.01)
    assert 0.2 <= cands[int(np.argmax(ll))][0] <= 0.35
    slipped = utility.copy()
    slipped[1] = -1.0  # the best one clicked "bad" by mistake
    ll2 = preference.ordinal_loglik(dist, slipped, tau=0.01)
    assert np.all(np.isfinite(ll2)) and ll2.max() - ll2.min() < 20
    assert np.all(preference.ordinal_loglik(dist, np.zeros(5), tau=0.01) == 0)


def test_ideal_point_picks_the_space_the_ratings_follow() -> None:
    """Two spaces over the same candidates; the ratings follow the second: its posterior
    wins and the target becomes the most likely candidate."""
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(300, 5)), rng.normal(size=(300, 3))
    model = preference.IdealPoint([a, b])
    target = 17
    terms = []
    for g in range(6):
        shown = rng.choice(300, size=9, replace=False)
        d = np.linalg.norm(b[shown] - b[target], axis=1)
        u = np.zeros(9)
        u[np.argsort(d)[:2]], u[np.argsort(d)[-2:]] = 1.0, -1.0
        terms.append(model.term(g, shown, u))
    logp = model.log_posterior(terms)
    assert int(np.argsort(-logp)[:3].tolist().count(target)) == 1
    from scipy.special import logsumexp

    per_space = logsumexp(np.sum(terms, axis=0), axis=1)
    assert per_space[1] > per_space[0]


def test_retrieve_model_scores_every_entry_and_restores(lib: Library) -> None:
    """The default Retrieve model shows entries no gene was bred towards (it scores the
    whole index), keeps the best rated and restores exactly."""
    from test_retrieve import rate_towards

    target = "cmu/mb/unidentified_walk"
    s = engines.create("retrieve", lib, {"results": 6}, None, 2)
    found = None
    for gen in range(6):
        shown = [c.motion_id for c in s.candidates(s.evolution.current)]
        if target in shown and found is None:
            found = gen
        if found is not None and gen > found:
            assert target in shown[:2]  # kept among the best rated
        s.rate(s.evolution.current, rate_towards(s, target))  # type: ignore[arg-type]
    assert found is not None and found <= 3
    again = engines.restore("retrieve", lib, s.state())
    assert [g.genes for g in again.evolution.generations] == [
        g.genes for g in s.evolution.generations
    ]
    gen = again.rate(again.evolution.current, rate_towards(again, target))  # type: ignore[arg-type]
    assert gen == s.rate(s.evolution.current, rate_towards(s, target))  # type: ignore[arg-type]
    assert again.state() == s.state()
    with pytest.raises(ValueError, match="model"):
        engines.create("retrieve", lib, {"model": "bayes"}, None, 1)


def test_retrieve_model_on_a_library_smaller_than_the_results() -> None:
    """Seven entries, nine results: the model repeats its likeliest entries, as the GA
    would, instead of failing."""
    from mocap import MOCAP

    small = Library(MOCAP / "quirks")
    s = engines.create("retrieve", small, {}, None, 2)
    gen = s.evolution.current
    for _ in range(3):
        n = len(s.evolution.get(gen).genes)
        gen = s.rate(gen, (["good", "bad"] + ["normal"] * n)[:n])
    assert len(s.candidates(gen)) == len(s.evolution.get(gen).genes)


# ------------------------------------------------------------ the best rated stays shown


def test_every_top_rated_candidate_stays_shown_unchanged(lib: Library) -> None:
    """Scores tied at the top: every tied candidate is kept (one place always left for
    something new)."""
    rng = np.random.default_rng(7)
    for seed in range(3):
        s = _edit(lib, seed)
        assert s.ga_options.kept_places() == s.ga_options.population - 1
        gen = s.evolution.current
        for _ in range(5):
            n = len(s.evolution.get(gen).genes)
            scores = [int(x) for x in rng.integers(1, 6, size=n)]
            scores[int(rng.integers(n))] = 1  # at least one below the top
            parent = s.evolution.get(gen)
            gen = s.rate(gen, scores)
            shown = s.evolution.get(gen).genes
            top = [g for g, r in zip(parent.genes, scores, strict=True) if r == max(scores)]
            assert all(g in shown for g in top), (scores, top, shown)
    # Rated all alike: no best to keep, so half stay and half are new.
    s = _edit(lib, 5)
    parent = s.evolution.get(s.evolution.current)
    shown = s.evolution.get(s.rate(parent.id, [4] * len(parent.genes))).genes
    assert sum(g in parent.genes for g in shown) == len(shown) // 2
    assert ga.GaOptions(population=1).kept_places() == 1
    with pytest.raises(ValueError, match="keep_share"):  # not an option (always every tie)
        ga.resolve_options({"keep_share": 1.5})


def test_retrieve_shows_every_entry_rated_good_again(lib: Library) -> None:
    """Whatever the person rated "good" in a generation is shown in the next one (up to
    half the results), even where the model thinks another entry likelier (random
    ratings: the model's best shown would keep only some of them)."""
    rng = np.random.default_rng(3)
    for seed in range(4):
        s = engines.create("retrieve", lib, {"results": 6}, None, seed)
        gen = s.evolution.current
        for _ in range(5):
            shown = [c.motion_id for c in s.candidates(gen)]
            levels = [str(x) for x in rng.choice(["bad", "normal", "good"], size=len(shown))]
            if "good" not in levels:
                levels[0] = "good"
            if all(x == "good" for x in levels):
                levels[-1] = "bad"
            gen = s.rate(gen, levels)
            again = [c.motion_id for c in s.candidates(gen)]
            good = [m for m, x in zip(shown, levels, strict=True) if x == "good"]
            assert sum(m in again for m in good) >= min(len(good), len(shown) // 2), (
                levels,
                shown,
                again,
            )
    with pytest.raises(ValueError, match="keep"):
        engines.create("retrieve", lib, {"keep": "best"}, None, 1)
    for bad in (1, 2.5, True):
        with pytest.raises(ValueError, match="contenders"):
            engines.create("retrieve", lib, {"contenders": bad}, None, 1)
