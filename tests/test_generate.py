"""The Generate engine: gene operators keep the table (property tests), seams stay smooth,
sessions evolve from ratings and replay exactly, candidates export as BVH."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iec_motion import bvh, engines
from iec_motion.engines import legacy
from iec_motion.engines.generate import transitions as tr
from iec_motion.engines.generate.engine import GenerateOps, GenerateSession
from iec_motion.engines.generate.seams import joint_accelerations, source_acceleration_p99
from iec_motion.library import Library

_CACHE: dict[str, object] = {}


def _library() -> Library:
    # Hypothesis tests cannot take function-scoped fixtures; one library serves all.
    if "library" not in _CACHE:
        import tempfile

        _CACHE["library"] = Library.default(cache_dir=tempfile.mkdtemp(prefix="iec-gen-"))
    return _CACHE["library"]  # type: ignore[return-value]


def _session(**options: object) -> GenerateSession:
    return GenerateSession(_library(), dict(options), None, 11)


@pytest.fixture(scope="module")
def session() -> GenerateSession:
    return _session()


# --------------------------------------------------------- property tests


def _assert_valid(ops: GenerateOps, gene: tuple[int, ...]) -> None:
    assert len(gene) == ops.length
    assert ops.check(gene) is None, ops.check(gene)
    t = ops.table
    assert all(t.follows[x, y] for x, y in zip(gene[:-1], gene[1:], strict=True))
    assert not any(t.is_head[s] for s in gene[1:])
    assert not any(t.is_tail[s] for s in gene[:-1])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    length=st.integers(1, 12),
    steps=st.lists(st.sampled_from(["cross", "mutate"]), min_size=1, max_size=12),
)
def test_operators_on_the_default_table_never_break_it(
    seed: int, length: int, steps: list[str]
) -> None:
    table = _session().table
    ops = GenerateOps(table, length)
    rng = np.random.default_rng(seed)
    pool = [ops.random(rng) for _ in range(4)]
    for g in pool:
        _assert_valid(ops, g)
    for step in steps:
        i, j = rng.integers(len(pool), size=2)
        if step == "cross":
            c1, c2 = ops.crossover(pool[i], pool[j], rng)
            _assert_valid(ops, c1)
            _assert_valid(ops, c2)
            pool += [c1, c2]
        else:
            m = ops.mutate(pool[i], rng)
            _assert_valid(ops, m)
            pool.append(m)
        assert ops.decode(ops.encode(pool[-1])) == pool[-1]


@st.composite
def tables(draw: st.DrawFn) -> tr.TransitionTable:
    """Arbitrary tables: clips cut into 1..5 sub-motions, random transitions from the end
    of any non-final sub-motion to the start of any non-initial one."""
    cuts = draw(st.lists(st.integers(1, 5), min_size=1, max_size=5))
    seg_clip, seg_start, seg_stop, frames = [], [], [], []
    for c, n in enumerate(cuts):
        for k in range(n):
            seg_clip.append(c)
            seg_start.append(100 * k)
            seg_stop.append(100 * (k + 1))
        frames.append(100 * n)
    seg_clip_a = np.array(seg_clip)
    start_a, stop_a = np.array(seg_start), np.array(seg_stop)
    frames_a = np.array(frames)
    n = len(seg_clip)
    heads = start_a == 0
    tails = stop_a == frames_a[seg_clip_a]
    sources = [s for s in range(n) if not tails[s]]
    targets = [s for s in range(n) if not heads[s]]
    edges: dict[tuple[int, int], float] = {}
    if sources and targets:
        pairs = draw(
            st.lists(st.tuples(st.sampled_from(sources), st.sampled_from(targets)), max_size=3 * n)
        )
        edges = {p: 0.0 for p in pairs}
    follows = np.zeros((n, n), dtype=bool)
    for a in range(n - 1):
        if seg_clip[a] == seg_clip[a + 1]:
            follows[a, a + 1] = True
    for a, b in edges:
        follows[a, b] = True
    return tr.TransitionTable(
        clip_ids=[f"c{i}" for i in range(len(cuts))],
        clip_frames=frames_a,
        seg_clip=seg_clip_a,
        seg_start=start_a,
        seg_stop=stop_a,
        follows=follows,
        edge_distance=edges,
        threshold=1.0,
        metric="point_cloud",
        window=10,
        stride=4,
        blend_frames=40,
        frame_time=1 / 120,
    )


@settings(max_examples=150, deadline=None)
@given(table=tables(), length=st.integers(1, 9), seed=st.integers(0, 2**32 - 1))
def test_operators_on_any_table_never_break_it(
    table: tr.TransitionTable, length: int, seed: int
) -> None:
    try:
        ops = GenerateOps(table, length)
    except tr.TableError:
        # Only when truly no walk of that length exists (checked by brute force).
        can = {s: 1 for s in range(len(table))}
        for _ in range(length - 1):
            can = {s: 1 for s in range(len(table)) if any(b in can for b in table.successors(s))}
        assert not can
        return
    rng = np.random.default_rng(seed)
    genes = [ops.random(rng) for _ in range(6)]
    for _ in range(20):
        a, b = genes[rng.integers(len(genes))], genes[rng.integers(len(genes))]
        c1, c2 = ops.crossover(a, b, rng)
        m = ops.mutate(c1, rng)
        for g in (c1, c2, m):
            _assert_valid(ops, g)
        genes += [c1, c2, m]


def test_crossover_cuts_only_where_the_splice_is_in_the_table(session: GenerateSession) -> None:
    ops = session.ops
    rng = np.random.default_rng(5)
    spliced = 0
    for _ in range(200):
        a, b = ops.random(rng), ops.random(rng)
        c1, _ = ops.crossover(a, b, rng)
        if c1 != a:
            f = session.table.follows
            assert any(c1 == a[:q] + b[q:] and f[a[q - 1], b[q]] for q in range(1, ops.length))
            spliced += 1
    assert spliced > 20


def test_point_mutation_changes_one_element_that_fits_both_neighbours(
    session: GenerateSession,
) -> None:
    ops = GenerateOps(session.table, session.ops.length, mutation="point")
    rng = np.random.default_rng(6)
    changed = 0
    for _ in range(100):
        g = ops.random(rng)
        m = ops.mutate(g, rng)
        diff = [i for i in range(len(g)) if g[i] != m[i]]
        if ops.alternatives(g).any():
            assert len(diff) == 1
            changed += 1
    assert changed > 50


def test_segment_mutation_rewalks_one_run_between_its_neighbours(
    session: GenerateSession,
) -> None:
    ops = session.ops
    assert ops.mutation == "segment"
    rng = np.random.default_rng(8)
    sizes = []
    for _ in range(200):
        g = ops.random(rng)
        m = ops.mutate(g, rng)
        _assert_valid(ops, m)
        assert m != g
        diff = [i for i in range(len(g)) if g[i] != m[i]]
        sizes.append(diff[-1] - diff[0] + 1)
    # Runs up to ceil(L/2) = 3 elements, mostly; the rare fallback walks a whole tail.
    assert np.mean(np.array(sizes) <= 3) > 0.9
    assert max(sizes) >= 2
    # A one-element change rarely has any alternative in a table of continuations: the
    # segment mutation changes more than one element in a good share of mutations.
    assert np.mean(np.array(sizes) >= 2) > 0.3


def test_mutation_option_is_checked() -> None:
    with pytest.raises(ValueError, match="mutation"):
        GenerateOps(_session().table, 4, mutation="flip")


# ---------------------------------------------------------------- quality


def test_seams_stay_within_the_sources_99th_percentile(session: GenerateSession) -> None:
    table, clips = session.table, session.joiner.clips
    step = table.stride
    p99 = source_acceleration_p99(clips, step)
    rng = np.random.default_rng(21)
    seams = 0
    worst = 0.0
    for _ in range(40):
        joined = session.joiner.build(session.ops.random(rng))
        acc = joint_accelerations(joined.motion, step).max(axis=1)
        for s0, s1 in joined.seams:
            worst = max(worst, float(acc[s0 - step : s1 + step].max()) / p99)
            seams += 1
    assert seams > 50
    assert worst <= 1.0


def test_genes_mix_clips(session: GenerateSession) -> None:
    """The default library's takes share few close poses: with one global threshold only
    2 of 64 transitions joined different clips and a random gene almost never left its
    take. Each pair of clips now keeps its own best (screened) transitions."""
    info = session.info()
    assert info["cross_clip_transitions"] >= 30
    assert info["pair_threshold"] > info["threshold"]
    rng = np.random.default_rng(5)
    genes = [session.ops.random(rng) for _ in range(100)]
    t = session.table
    mixed = sum(len({int(t.seg_clip[s]) for s in g}) > 1 for g in genes)
    assert mixed >= 25
    single = _session(pair_transitions=0)
    assert single.info()["cross_clip_transitions"] < 8


def test_a_state_saved_before_pair_transitions_restores_on_its_table() -> None:
    """An earlier release's state without the options (format 1) migrates to the table
    its genes index (engines/legacy.py)."""
    lib = _library()
    old = engines.create("generate", lib, {"pair_transitions": 0, "mutation": "point"}, None, 4)
    gen = old.rate(0, [1, 2, 3, 4, 5, 1, 2, 3])
    state = json.loads(json.dumps(old.state()))
    del state["format"]
    for key in ("pair_transitions", "pair_threshold", "mutation"):
        del state["engine_options"][key]
    again = engines.restore("generate", lib, legacy.migrate(state))
    assert again.options["pair_transitions"] == 0 and again.options["mutation"] == "point"
    assert again.evolution.get(gen).genes == old.evolution.get(gen).genes


def test_candidates_are_motions_on_the_reference_skeleton(session: GenerateSession) -> None:
    cands = session.candidates(0)
    assert len(cands) == 8
    ref = _library().get(session.options["motion_ids"][0]).motion
    for c, gene in zip(cands, session.evolution.get(0).genes, strict=True):
        assert c.motion.joint_names == ref.joint_names
        assert np.array_equal(c.motion.offsets, ref.offsets)
        assert c.label.count(" > ") == len(gene) - 1
        assert np.isfinite(c.motion.values).all()
        # Every element keeps its length: a blend replaces the first frames of the
        # entered sub-motion by a mix of them and the frames after the left one.
        t = session.table
        frames = sum(int(t.seg_stop[s] - t.seg_start[s]) for s in gene)
        assert c.motion.num_frames == frames


def test_candidate_exports_as_bvh_and_reads_back(session: GenerateSession) -> None:
    motion = session.candidates(0)[3].motion
    back = bvh.loads(bvh.dumps(motion))
    assert np.allclose(back.positions(), motion.positions(), atol=1e-5)


# --------------------------------------------------------- sessions, replay


def test_evolve_replay_and_branch_through_the_service_entry_points() -> None:
    lib = _library()
    s = engines.create("generate", lib, {"gene_length": 5}, {"preset": "default"}, 99)
    assert s.kind == "generate" and s.rating_kind == "scores"
    ids = [0]
    rng = np.random.default_rng(0)
    for _ in range(3):
        ids.append(s.rate(ids[-1], [int(r) for r in rng.integers(1, 6, size=8)]))
    s.branch(1)
    shown = {g: [c.motion.values.copy() for c in s.candidates(g)] for g in range(len(ids) + 1)}
    state = json.loads(json.dumps(s.state()))
    again = engines.restore("generate", lib, state)
    for g, values in shown.items():
        got = [c.motion.values for c in again.candidates(g)]
        assert all(np.array_equal(a, b) for a, b in zip(values, got, strict=True))
    assert again.evolution.current == s.evolution.current
    # A gene the table does not hold, in the saved state, is refused.
    state["generations"][2]["genes"][0] = [0] * 5
    with pytest.raises(ValueError):
        engines.restore("generate", lib, state)


def test_ratings_steer_the_population() -> None:
    # The plain GA: its whole population drifts towards what is liked (the preference
    # model keeps exploring beside the best; tests/test_preference.py).
    s = GenerateSession(_library(), {"gene_length": 4}, {"preference": False}, 11)
    favourite = s.evolution.get(0).genes[2]
    gen = 0
    for _ in range(4):
        genes = s.evolution.get(gen).genes
        # The rater likes genes sharing elements with the favourite.
        ratings = [1 + min(4, 2 * len(set(g) & set(favourite))) for g in genes]
        gen = s.rate(gen, ratings)
    final = s.evolution.get(gen).genes
    share = np.mean([len(set(g) & set(favourite)) > 0 for g in final])
    assert share >= 0.75


@pytest.mark.parametrize(
    "options, message",
    [
        ({"colour": "red"}, "unknown generate options"),
        ({"metric": "cosine"}, "metric"),
        ({"blend": "cubic"}, "blend"),
        ({"gene_length": 0}, "gene_length"),
        ({"gene_length": 2.5}, "gene_length"),
        ({"threshold": -1}, "threshold"),
        ({"pair_threshold": 0}, "pair_threshold"),
        ({"pair_transitions": -1}, "pair_transitions"),
        ({"pair_transitions": 2.5}, "pair_transitions"),
        ({"pair_transitions": True}, "pair_transitions"),
        ({"mutation": "flip"}, "mutation"),
        ({"search": "fast"}, r"search must be one of \['auto', 'index', 'exhaustive'\]"),
        ({"blend_frames": 1}, "blend_frames"),
        ({"motion_ids": ["cmu/mb/01_01", "cmu/max/131_01"]}, "cannot share"),
        ({"motion_ids": ["nope"]}, "lacks"),
        ({"motion_ids": ["cmu/mb/unidentified_walk"], "gene_length": 3}, "no sequence"),
    ],
)
def test_bad_options_are_refused_clearly(options: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _session(**options)


def test_bad_ratings_are_refused(session: GenerateSession) -> None:
    with pytest.raises(ValueError, match="expected 8"):
        session.rate(session.evolution.current, [3] * 7)
    with pytest.raises(ValueError, match="1..5"):
        session.rate(session.evolution.current, [3] * 7 + [6])


def test_the_papers_options_run(session: GenerateSession) -> None:
    paper = _session(
        metric="paper",
        blend="euler_lerp",
        alignment="root",
        seam_limit=0,
        pair_transitions=0,
        transitions_per_cut=0,
    )
    assert paper.table.metric == "paper" and len(paper.table) > 1
    assert paper.table.meta["transitions_per_cut"] == 0
    cands = paper.candidates(0)
    assert len(cands) == 8 and all(np.isfinite(c.motion.values).all() for c in cands)


def test_another_skeleton_group_with_other_euler_orders() -> None:
    lib = _library()
    ids = [i for i in lib.ids if i.startswith("cmu/max/")]
    s = _session(motion_ids=ids, gene_length=3)
    assert s.info()["sub_motions"] >= 3
    assert len(s.candidates(0)) == 8
