"""The retrieve engine end to end on the default library: results, narrowing from
ratings, exact replay, distinct results, windows, options and rating errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from iec_motion import engines
from iec_motion.engines import laban, retrieve_index
from iec_motion.engines.ga import GaOptions, PreconditionError
from iec_motion.engines.retrieve import RetrieveSession
from iec_motion.engines.retrieve_index import CosineIndex, Normaliser, build_index
from iec_motion.library import Library


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def lib(cache: Path) -> Library:
    return Library.default(cache_dir=cache)


def session(lib: Library, seed: int = 1, ga: dict | None = None, **options: object):
    s = engines.create("retrieve", lib, options, ga, seed)
    assert isinstance(s, RetrieveSession)
    return s


def shown(s: RetrieveSession, g: int | None = None) -> list[tuple[str, float, float]]:
    g = s.evolution.current if g is None else g
    return [(c.motion_id, c.start_time, c.end_time) for c in s.candidates(g)]


def rate_towards(s: RetrieveSession, target: str) -> list[str]:
    """A person looking for `target`: the three results most like it are good, the three
    least like it bad, the rest left unrated (normal)."""
    cands = s.candidates(s.evolution.current)
    sims = np.array([s.similarity(target, c.motion_id) for c in cands])
    order = np.argsort(-sims)
    ratings = ["normal"] * len(cands)
    for i in order[:3]:
        ratings[i] = "good"
    for i in order[-3:]:
        ratings[i] = "bad"
    return ratings


# ------------------------------------------------------------------ results


def test_first_generation(lib: Library) -> None:
    s = session(lib)
    assert s.kind == "retrieve" and s.rating_kind == "levels"
    assert s.ga_options.population == 9 == s.options["results"]
    assert s.options["entries"] == lib.ids and len(s.index) == 15
    cands = s.candidates(0)
    assert len(cands) == 9
    ids = [c.motion_id for c in cands]
    assert len(set(ids)) == 9 and set(ids) <= set(lib.ids)
    for c in cands:
        entry = lib.get(c.motion_id)
        assert c.motion is entry.motion  # whole clips, as the library holds them
        assert (c.start_time, c.end_time) == (0.0, pytest.approx(entry.duration))
        assert c.label.startswith(c.motion_id)
    # first generation: random motions, each gene all 18 features of one entry, so each
    # distinct gene finds exactly its own motion
    for gene, c in zip(s.evolution.get(0).genes, cands, strict=True):
        if len(set(s.evolution.get(0).genes)) == 9:
            assert s.index.clip_ids[gene[0]] == c.motion_id
    assert s.info()["feature_names"] == list(laban.FEATURE_NAMES)


def test_narrowing_from_ratings(lib: Library) -> None:
    """Rated towards a walk, later generations show motions more like it than a session
    whose results are never rated (all normal), over several seeds."""
    target = "cmu/mb/02_01"
    rated, control, found = [], [], 0
    for seed in range(4):
        # the plain GA on the 18 features, whose cosines this test's margins were set on
        # (the preference model's test is below)
        ga = {"preference": False}
        s = session(lib, seed, ga, descriptor="lma")
        c = session(lib, seed, ga, descriptor="lma")
        for _ in range(8):
            s.rate(s.evolution.current, rate_towards(s, target))
            c.rate(c.evolution.current, [])
        for sess, out in ((s, rated), (c, control)):
            cands = sess.candidates(sess.evolution.current)
            out.append(np.mean([sess.similarity(target, x.motion_id) for x in cands]))
        found += target in [x.motion_id for x in s.candidates(s.evolution.current)]
        # the genes themselves moved towards the target's feature vector
        unit = s.normaliser(s.gene_vectors(s.evolution.get(s.evolution.current).genes))
        goal = s.normaliser(s.clip_raw[s.index.clip_ids.index(target)])[0]
        start = s.normaliser(s.gene_vectors(s.evolution.get(0).genes))
        assert (unit @ goal).mean() > (start @ goal).mean() + 0.2
    assert np.mean(rated) > np.mean(control) + 0.15
    assert found == 4


def test_no_duplicates_within_a_generation(lib: Library) -> None:
    for options in ({}, {"window_seconds": 2.0}):
        s = session(lib, 3, **options)
        for _ in range(6):
            cands = s.candidates(s.evolution.current)
            assert len(cands) == 9
            spans = sorted((c.motion_id, c.start_time, c.end_time) for c in cands)
            for (m1, _, e1), (m2, s2, _) in zip(spans, spans[1:], strict=False):
                assert m1 != m2 or s2 >= e1 - 1e-9, spans  # distinct, never overlapping
            s.rate(s.evolution.current, ["good"] * 3 + ["normal"] * 6)


def test_replay_is_exact(lib: Library) -> None:
    s = session(lib, 11, window_seconds=3.0, ga={"preset": "paper"})
    for _ in range(3):
        s.rate(s.evolution.current, rate_towards(s, "fair/zombie"))
    s.branch(1)
    s.rate(s.evolution.current, ["bad"] * 9)
    s.rate(s.evolution.current, rate_towards(s, "fair/dab"))
    state = json.loads(json.dumps(s.state()))
    r = engines.restore("retrieve", lib, state)
    assert r.options == s.options and r.ga_options == s.ga_options
    assert len(r.evolution.generations) == len(s.evolution.generations) == 7
    for g in range(7):
        assert r.evolution.get(g).genes == s.evolution.get(g).genes
        assert [c.label for c in r.candidates(g)] == [c.label for c in s.candidates(g)]
        assert shown(r, g) == shown(s, g)
    # the same seed and ratings give the same session; another seed another one
    other = session(lib, 12, window_seconds=3.0, ga={"preset": "paper"})
    assert shown(other, 0) != shown(s, 0)


def test_restore_after_the_library_grew(lib: Library, tmp_path: Path) -> None:
    """A saved session searches the entries it was created with, uploads or not."""
    s = session(lib, 5)
    s.rate(0, rate_towards(s, "cmu/mb/02_01"))
    state = json.loads(json.dumps(s.state()))
    grown = Library.default(uploads_dir=tmp_path / "up", cache_dir=lib.cache_dir)
    text = (Path(lib.get("cmu/mb/02_01").path)).read_text()
    added = grown.add("another_walk.bvh", text).id
    r = engines.restore("retrieve", grown, state)
    assert r.index.clip_ids == s.index.clip_ids
    assert shown(r, 1) == shown(s, 1)
    fresh = session(grown, 5)
    assert added.startswith("uploads/another_walk-") and added in fresh.index.clip_ids
    assert fresh.similarity(added, "cmu/mb/02_01") == pytest.approx(1.0)


def test_windows(lib: Library, cache: Path) -> None:
    s = session(lib, 2, window_seconds=2.0)
    assert s.info()["windowed"] and len(s.index) > 100
    for c in s.candidates(0):
        entry = lib.get(c.motion_id)
        assert 0 <= c.start_time < c.end_time <= entry.duration + 1e-9
        assert c.motion.num_frames == round((c.end_time - c.start_time) / entry.frame_time)
        if entry.duration > 2.0:
            assert c.end_time - c.start_time == pytest.approx(2.0, abs=entry.frame_time)
            assert f"{c.start_time:.1f}-{c.end_time:.1f}s" in c.label
    # the index is computed once per library content and options, and kept on disk
    files = list((cache / "laban").glob("*.npz"))
    assert len(files) >= 2
    again = build_index(lib, window_seconds=2.0)
    assert again is build_index(lib, window_seconds=2.0)
    retrieve_index._MEMO.clear()
    from_disk = build_index(lib, window_seconds=2.0)
    assert from_disk is not again
    np.testing.assert_array_equal(from_disk.raw, again.raw)
    assert from_disk.clip_ids == again.clip_ids


@pytest.mark.parametrize("normalisation", ["raw", "zscore", "log-zscore"])
def test_normalisations(lib: Library, normalisation: str) -> None:
    s = session(lib, 4, normalisation=normalisation)
    assert s.similarity("cmu/mb/02_01", "cmu/mb/02_01") == pytest.approx(1.0, abs=1e-6)
    s.rate(0, rate_towards(s, "fair/dab"))
    assert len({c.motion_id for c in s.candidates(1)}) == 9
    if normalisation != "raw":
        walk = s.similarity("cmu/mb/02_01", "cmu/mb/unidentified_walk")
        assert walk > s.similarity("cmu/mb/02_01", "fair/wave_hello")


def test_similarity_and_search(lib: Library) -> None:
    s = session(lib)
    ids = s.index.clip_ids
    walk = s.similarity("cmu/mb/02_01", "cmu/mb/unidentified_walk")
    assert walk > 0.25  # cosines of 153 whitened statistics are smaller than of 18
    assert all(
        walk >= s.similarity("cmu/mb/02_01", b)
        for b in ids
        if "walk" not in b[-20:] and b != "cmu/mb/02_01"
    )
    with pytest.raises(LookupError, match="not searched"):
        s.similarity("cmu/mb/02_01", "nope")


@pytest.mark.parametrize("n, k", [(5000, 9), (100_003, 9), (100_003, 80), (50, 50)])
def test_cosine_index_matches_brute_force(n: int, k: int) -> None:
    rng = np.random.default_rng(n + k)
    rows = rng.normal(size=(n, 18))
    # crowd the best matches of the first query into one block and the short last one
    rows[1000:1100] = rows[1000:1100] * 0.01 + 1.0
    rows[-3:] = 1.0
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    index = CosineIndex(rows)
    q = np.vstack([np.ones(18), rng.normal(size=(2, 18))])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    idx, sims = index.nearest(q, k)
    exact = (q @ rows.T).astype(np.float32)
    for row in range(3):
        expect = np.sort(exact[row])[::-1][:k]
        np.testing.assert_allclose(sims[row], expect, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(exact[row, idx[row]], sims[row], rtol=1e-5, atol=1e-6)
        assert len(set(idx[row].tolist())) == k
    assert np.all(np.diff(sims, axis=1) <= 0)
    with pytest.raises(ValueError, match="k must be"):
        index.nearest(q, 0)


def test_normaliser_statistics() -> None:
    rng = np.random.default_rng(1)
    raw = np.exp(rng.normal(size=(200, 18)) * np.linspace(0.2, 3, 18))
    for method in ("zscore", "log-zscore", "raw"):
        unit = Normaliser(raw, method)(raw)
        assert unit.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(unit, axis=1), 1.0, rtol=1e-5)
    n = Normaliser(raw, "zscore")
    np.testing.assert_allclose(n.mean, raw.mean(axis=0))
    with pytest.raises(ValueError, match="normalisation"):
        Normaliser(raw, "minmax")


# ------------------------------------------------------------ ratings, options


def test_fitness_values(lib: Library) -> None:
    s = session(lib)
    f = s.fitness(["bad", "normal", "good"], s.ga_options)
    np.testing.assert_allclose(f, [0.25, 1.0, 4.0])
    strict = session(lib, bad_fitness=0.0, good_fitness=10.0)
    np.testing.assert_allclose(strict.fitness(["bad", "good"], GaOptions()), [0.0, 10.0])
    # roulette (the paper preset) with every result bad still breeds (uniformly)
    paper = session(lib, ga={"preset": "paper"}, bad_fitness=0.0)
    paper.rate(0, ["bad"] * 9)
    assert len(paper.candidates(1)) == 9


def test_rating_errors(lib: Library) -> None:
    s = session(lib)
    with pytest.raises(ValueError, match="expected 9 ratings"):
        s.rate(0, ["good"] * 3)
    with pytest.raises(ValueError, match="rating 1 is 'great'"):
        s.rate(0, ["good", "great"] + ["normal"] * 7)
    with pytest.raises(ValueError, match="use one of"):
        s.rate(0, [5] * 9)
    assert s.rate(0, []) == 1  # nothing clicked: all normal
    with pytest.raises(PreconditionError):
        s.rate(0, [])


@pytest.mark.parametrize(
    "options, ga, message",
    [
        ({"colour": 1}, None, "unknown retrieve options"),
        ({"results": 16}, None, "must not exceed the 15"),
        ({"results": 0}, None, "results must be within 1..64"),
        ({"results": "9"}, None, "results must be an integer"),
        ({"results": 8}, {"population": 9}, "differ"),
        ({"normalisation": "l2"}, None, "normalisation must be one of"),
        ({"window_seconds": 0.1}, None, "at least 0.25"),
        ({"window_seconds": -1.0}, None, "window_seconds must be within"),
        ({"smoothing": "a"}, None, "smoothing must be a number"),
        ({"shape_frame": "hips"}, None, "shape_frame"),
        ({"bad_fitness": 2.0}, None, "bad <= normal <= good"),
        ({"good_fitness": -1.0}, None, "good_fitness must be within 0"),
        ({"entries": ["cmu/mb/02_01", "nope"]}, None, "nope"),
        ({"entries": "cmu/mb/02_01"}, None, "list of library ids"),
    ],
)
def test_option_errors(lib: Library, options: dict, ga: dict | None, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        session(lib, 1, ga, **options)


def test_population_from_ga_and_subsets(lib: Library) -> None:
    s = session(lib, ga={"population": 6})
    assert s.options["results"] == 6 and len(s.candidates(0)) == 6
    few = ["cmu/mb/02_01", "cmu/mb/unidentified_walk", "fair/dab", "fair/zombie"]
    sub = session(lib, results=4, entries=few)
    assert sorted(c.motion_id for c in sub.candidates(0)) == sorted(few)


# ------------------------------------------------------- following the person


def _entries_shown(s: RetrieveSession, g: int) -> list[int]:
    return [e for e, _ in s.pick(s.evolution.get(g).genes)]


def _distances(s: RetrieveSession, rows: list[int]) -> np.ndarray:
    """(E, len(rows)) search-space distances of every entry to the given ones."""
    x = np.asarray(s.vectors, dtype=np.float64)
    return np.linalg.norm(x[:, None, :] - x[None, rows, :], axis=-1)


def test_what_was_rated_good_comes_first_and_brings_its_neighbours(lib: Library) -> None:
    """One entry rated good, the rest bad: the next generation shows the good one first,
    and the entries it has not shown before lie nearer the good one than the unseen
    entries it left out (the places that follow the ratings)."""
    for seed in range(3):
        s = session(lib, seed, results=6)
        gen = s.evolution.current
        before = _entries_shown(s, gen)
        levels = ["bad"] * len(before)
        levels[seed % len(before)] = "good"
        good = before[seed % len(before)]
        nxt = _entries_shown(s, s.rate(gen, levels))
        assert nxt[0] == good
        new = [e for e in nxt if e not in before]
        left = [e for e in range(len(s.index)) if e not in before and e not in nxt]
        assert new and left
        d = _distances(s, [good])[:, 0]
        assert d[new].mean() < d[left].mean(), (d[new], d[left])


def test_before_anything_is_good_every_place_explores(lib: Library) -> None:
    """Windows of one clip are near twins. A generation rated normal and bad (nothing
    good): the next one shows no entry within the radius of one rated while enough
    others are left, none twice; half of it lies round the normal ones (nearer one
    than most unseen entries are), the other half far from all shown."""
    s = session(lib, 2, results=9, window_seconds=1.0)
    assert len(s.index) > 100  # windows: many entries, near twins among them
    gen = s.evolution.current
    before = _entries_shown(s, gen)
    levels = ["normal" if i % 2 else "bad" for i in range(len(before))]
    nxt = [int(g[0]) for g in s.evolution.get(s.rate(gen, levels)).genes]
    assert len(set(nxt)) == len(nxt) and not set(nxt) & set(before)
    radius = s._neighbours().radius_at(s.EXPLORE_K)
    assert radius > 0
    d = _distances(s, before)
    assert (~(d < radius).any(axis=1)).sum() >= len(nxt)  # enough beyond the radius
    assert not (d[nxt] < radius).any(), d[nxt].min(axis=1)
    normal = [i for i, lv in enumerate(levels) if lv == "normal"]
    to_normal = d[:, normal].min(axis=1)
    unseen = np.setdiff1d(np.arange(len(s.index)), before)
    related = np.sort(to_normal[nxt])[: (len(nxt) + 1) // 2]
    assert related.max() <= np.median(to_normal[unseen]), (related, np.median(to_normal))
    far = np.sort(d[nxt].min(axis=1))[-(len(nxt) // 2) :]
    assert far.min() >= np.median(d[unseen].min(axis=1)), far


def test_the_first_place_is_a_good_one(lib: Library) -> None:
    """With something rated good, the first place is an entry the person has rated
    (the best good one, or the model's likeliest if rated), or one not shown yet only
    when the model finds it FIRST_UNSEEN_MARGIN likelier than every good one."""
    s = session(lib, 3, results=9, window_seconds=1.0)
    gen = s.evolution.current
    rated: set[int] = set()
    good: set[int] = set()
    for k in range(4):
        entries = _entries_shown(s, gen)
        levels = ["normal" if i % 3 else "bad" for i in range(len(entries))]
        levels[(k * 5 + 2) % len(entries)] = "good"
        rated |= set(entries)
        good = (good - set(entries)) | {entries[(k * 5 + 2) % len(entries)]}
        gen = s.rate(gen, levels)
        first = _entries_shown(s, gen)[0]
        if first not in rated:
            model = s.ideal_point()
            logp = model.log_posterior(list(model._terms.values()))
            assert first == int(np.argmax(logp))
            assert logp[first] - max(logp[list(good)]) >= s.FIRST_UNSEEN_MARGIN


def test_the_first_place_stays_with_what_the_person_called_good(lib: Library) -> None:
    """Each generation the two results farthest apart are rated good, the rest bad: the
    model's one ideal point then lies between them, away from both, yet the first place
    goes to an entry the person has rated good, or one within the radius of a good one
    (the label rater's class was found and its first place went elsewhere for three
    generations)."""
    saw_a_far_guess = False
    for seed in range(3):
        s = session(lib, seed, results=9, window_seconds=1.0)
        gen = s.evolution.current
        ever_good: set[int] = set()
        latest: dict[int, str] = {}
        for _ in range(4):
            entries = _entries_shown(s, gen)
            d = _distances(s, entries)[entries]
            i, j = np.unravel_index(int(np.argmax(d)), d.shape)
            levels = ["bad"] * len(entries)
            levels[i] = levels[j] = "good"
            ever_good |= {entries[i], entries[j]}
            latest.update(zip(entries, levels, strict=True))
            gen = s.rate(gen, levels)
            first = _entries_shown(s, gen)[0]
            good = np.array([e for e, lv in latest.items() if lv == "good"])
            model = s.ideal_point()
            logp = model.log_posterior(list(model._terms.values()))
            best = int(np.argmax(logp))
            saw_a_far_guess |= best not in latest and not s._neighbours().near(best, good)
            assert first in ever_good or s._neighbours().near(first, good), (seed, first)
    # The case the rule is for happened: the model's likeliest lay away from the good ones.
    assert saw_a_far_guess
