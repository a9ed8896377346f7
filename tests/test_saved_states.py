"""Sessions saved by earlier releases restore, keep the genes that were stored, and go on;
and a restore does not depend on the machine's floating-point sums.

tests/data/states/<commit>.json holds, per engine, the state a session of that commit's
default preset saved after four rated generations on tests/data/mocap (made with that
commit's code, state format 1). engines/legacy.migrate brings them to the current format
(the store runs it when it opens); restoring takes the stored genes as they are, so none
of this depends on how a generation is bred today, nor on the CPU or BLAS that bred it.

A format-1 Generate gene is indices into the transition table it was saved against, and
this release cuts 7275b52's table otherwise (quirk files under a static reference root
are read as the body alone since issue 21). tests/data/states/7275b52-tables/ holds what
that release left in its library cache, the table it cut (made with its code): the
restore finds it there (generate/table.saved_table_key), so it knows what the indices named, and
maps them onto today's table (engines/generate/records.py).
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap import MOCAP

from iec_motion import engines
from iec_motion.engines import legacy
from iec_motion.engines.base import EngineSession
from iec_motion.errors import FailedPrecondition
from iec_motion.library import Library
from iec_motion.service import store as store_module
from iec_motion.service.store import Store

DATA = Path(__file__).parent / "data" / "states"
STATES = sorted(DATA.glob("*.json"))
KINDS = ["generate", "edit", "retrieve"]
#: Saved Generate sessions whose table this release cuts otherwise.
TABLE_CHANGED = {("generate", "7275b52")}


def cases() -> list[Any]:
    """(path, kind) for every saved state."""
    return [pytest.param(path, kind, id=f"{kind}-{path.stem}") for kind in KINDS for path in STATES]


def saved_tables(cache: Path) -> list[Path]:
    """The tables earlier releases left in a library's cache, put into `cache`."""
    (cache / "tables").mkdir(parents=True, exist_ok=True)
    out = []
    for found in sorted(DATA.glob("*-tables/*.npz")):
        out.append(Path(shutil.copy(found, cache / "tables" / found.name)))
    return out


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    cache = tmp_path_factory.mktemp("cache")
    saved_tables(cache)
    return Library(MOCAP, cache_dir=cache)


def saved(path: Path, kind: str) -> dict[str, Any]:
    state: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))[kind]
    return state


def some_ratings(engine: EngineSession, generation: int, salt: int = 0) -> list[Any]:
    """Ratings that differ within the generation (so the model has something to learn)."""
    n = len(engine.evolution.get(generation).genes)
    rng = np.random.default_rng(generation + 100 * salt)
    if engine.rating_kind == "levels":
        return [["bad", "normal", "good"][int(i)] for i in rng.integers(0, 3, n)]
    return [int(i) for i in rng.integers(1, 6, n)]


def assert_valid_generation(engine: EngineSession, generation: int) -> None:
    """Every gene is one the engine's decoder accepts, and the candidates build."""
    ops = engine.evolution.ops
    genes = engine.evolution.get(generation).genes
    assert len(genes) == engine.ga_options.population
    for gene in genes:
        assert ops.decode(ops.encode(gene)) == gene
    assert len(engine.candidates(generation)) == len(genes)


def go_on(engine: EngineSession, generations: int = 2) -> None:
    for i in range(generations):
        current = engine.evolution.current
        new = engine.rate(current, some_ratings(engine, current, i))
        assert new == len(engine.evolution.generations) - 1
        assert_valid_generation(engine, new)


@pytest.mark.parametrize(("path", "kind"), cases())
def test_an_earlier_releases_session_restores_and_goes_on(
    library: Library, path: Path, kind: str
) -> None:
    state = saved(path, kind)
    migrated = legacy.migrate(state)
    assert migrated["format"] == legacy.STATE_FORMAT
    engine = engines.restore(kind, library, migrated)
    assert engine.evolution.current == state["current"]
    restored = engine.state()["generations"]
    # The genes, ratings and lineage are what was stored, generation by generation; a
    # Generate session whose table is cut anew shows what its genes named then.
    for old, new in zip(state["generations"], restored, strict=True):
        if (kind, path.stem) in TABLE_CHANGED:
            assert new["genes"] != old["genes"]
            assert shown_sub_motions(new) == was_shown(library, state, new["id"])
            old = {k: v for k, v in old.items() if k != "genes"}
        assert {k: new[k] for k in old} == old
    assert [g["depth"] for g in restored] == [0, 1, 2, 3, 4]
    go_on(engine)
    # And what it became restores equal to itself.
    again = engines.restore(kind, library, json.loads(json.dumps(engine.state())))
    assert again.state() == engine.state()


def shown_sub_motions(record: dict[str, Any]) -> list[list[tuple[str, int, int]]]:
    """A stored Generate generation's genes as the sub-motions it showed."""
    shown = record.get("shown")
    if shown is not None:
        subs = [(str(c), int(a), int(b)) for c, a, b in shown["sub_motions"]]
        return [[subs[i] for i in g] for g in shown["genes"]]
    named = {i: (str(c), int(a), int(b)) for i, c, a, b in record["sub_motions"]}
    return [[named[i] for i in g] for g in record["genes"]]


def was_shown(
    library: Library, state: dict[str, Any], generation: int
) -> list[list[tuple[str, int, int]]]:
    """What a format-1 Generate generation's indices named on the table the release that
    saved it cut: the table it left in the library's cache (read here directly)."""
    from iec_motion.engines.generate.table import load_table, saved_table_key, table_path

    o = state["engine_options"]
    hashes = [library.get(c).content_hash for c in o["motion_ids"]]
    table = load_table(table_path(library, saved_table_key(o, hashes, 2)))
    assert table is not None
    return [
        [
            (o["motion_ids"][table.seg_clip[s]], int(table.seg_start[s]), int(table.seg_stop[s]))
            for s in g
        ]
        for g in state["generations"][generation]["genes"]
    ]


def test_a_changed_table_without_the_saved_one_is_refused_saying_why(library: Library) -> None:
    """The old table gone from the cache, what the old indices named is not known: the
    restore says so (FAILED_PRECONDITION), it never shows other sub-motions instead."""
    state = legacy.migrate(saved(DATA / "7275b52.json", "generate"))
    tables = saved_tables(Path(library.cache_dir))
    for path in tables:
        path.unlink()
    try:
        with pytest.raises(FailedPrecondition, match="cuts otherwise"):
            engines.restore("generate", library, state)
    finally:
        saved_tables(Path(library.cache_dir))


def test_migration_keeps_what_the_genes_mean_and_drops_replay_switches() -> None:
    old = saved(STATES[0], "retrieve")  # 2df9b11: before descriptor's "scaling" and "model"
    new = legacy.migrate(old)
    assert "model" not in new["engine_options"] and "scaling" not in new["engine_options"]
    assert "pool_breeding" not in new["options"]
    assert new["engine_options"]["descriptor"] == "motion"  # stored: kept
    generate = saved(STATES[0], "generate")
    del generate["engine_options"]["pair_transitions"]
    # A session saved before pair transitions was made without them: its genes index
    # that table, so the option that built it is kept.
    assert legacy.migrate(generate)["engine_options"]["pair_transitions"] == 0
    assert legacy.migrate(new) == new  # a current state is left as it is
    with pytest.raises(ValueError, match="newer"):
        legacy.migrate({**new, "format": legacy.STATE_FORMAT + 1})


def test_the_store_migrates_an_earlier_releases_sessions_when_it_opens(
    library: Library, tmp_path: Path
) -> None:
    """A data dir of an earlier release (schema 2, states of format 1) opens, and its
    sessions restore and go on."""
    path = tmp_path / "sessions.sqlite3"
    store = Store(path)
    for kind in KINDS:
        store.create(f"s-{kind}", kind, b"\0" * 32, saved(STATES[0], kind))
    store.close()
    with sqlite3.connect(path) as db:  # as the earlier release left it
        db.execute("UPDATE meta SET value='2' WHERE key='schema'")
    store = Store(path)
    for kind in KINDS:
        state = store.state(f"s-{kind}")
        assert state["format"] == legacy.STATE_FORMAT
        engine = engines.restore(kind, library, state)
        go_on(engine, 1)
    store.close()
    with sqlite3.connect(path) as db:
        found = db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()[0]
        assert found == str(store_module.SCHEMA_VERSION)


# ------------------------------------------------------------ other numerics


@pytest.fixture
def other_sums(monkeypatch: pytest.MonkeyPatch) -> None:
    """The preference models' inputs and outputs as another CPU or BLAS might compute
    them: every descriptor, GP prediction and ideal-point posterior off by a relative 1e-9 (sums in
    another order differ by about 1e-16; this is far more)."""
    from iec_motion.engines import preference

    rng = np.random.default_rng(5)

    def noisy(x: Any) -> Any:
        x = np.asarray(x, dtype=np.float64)
        return x * (1.0 + 1e-9 * rng.standard_normal(x.shape))

    for cls in {engines.engine_class(kind) for kind in KINDS}:
        describe = cls.describe_genes
        monkeypatch.setattr(
            cls, "describe_genes", lambda self, g, shown, d=describe: noisy(d(self, g, shown))
        )
    predict = preference.Posterior.predict

    def noisy_predict(self: Any, x: Any) -> Any:
        mu, cov = predict(self, x)
        return noisy(mu), cov

    monkeypatch.setattr(preference.Posterior, "predict", noisy_predict)
    log_posterior = preference.IdealPoint.log_posterior
    monkeypatch.setattr(
        preference.IdealPoint,
        "log_posterior",
        lambda self, terms: noisy(log_posterior(self, terms)),
    )


@pytest.mark.parametrize(("path", "kind"), cases())
def test_a_session_restores_and_goes_on_under_other_numerics(
    library: Library, path: Path, kind: str, other_sums: None
) -> None:
    migrated = legacy.migrate(saved(path, kind))
    engine = engines.restore(kind, library, migrated)
    restored = engine.state()["generations"]
    if (kind, path.stem) in TABLE_CHANGED:
        for g in restored:
            assert shown_sub_motions(g) == was_shown(library, migrated, g["id"])
    else:
        assert [g["genes"] for g in restored] == [g["genes"] for g in migrated["generations"]]
    go_on(engine)


_CHILD = """
import json, sys
from iec_motion import engines
from iec_motion.library import Library
sys.path.insert(0, {tests!r})
from mocap import MOCAP
library = Library(MOCAP, cache_dir={cache!r})
out = {{}}
for kind, state in json.load(sys.stdin).items():
    engine = engines.restore(kind, library, state)
    gen = engine.evolution.current
    n = len(engine.evolution.get(gen).genes)
    ratings = ["good", "bad"] * n if engine.rating_kind == "levels" else [5, 1] * n
    new = engine.rate(gen, ratings[:n])
    engine.candidates(new)
    out[kind] = engine.state()
print(json.dumps(out))
"""


def test_a_session_restores_in_a_process_with_other_thread_counts(
    library: Library, tmp_path: Path
) -> None:
    """Sessions made here restore in a process whose BLAS and OpenMP use other thread
    counts (other summation orders in the model's matrix products), and go on there."""
    states = {}
    for kind in KINDS:
        engine = engines.restore(kind, library, legacy.migrate(saved(STATES[-1], kind)))
        go_on(engine, 1)
        states[kind] = engine.state()
    env = {
        **os.environ,
        "OPENBLAS_NUM_THREADS": "3",
        "OMP_NUM_THREADS": "3",
        "MKL_NUM_THREADS": "3",
        "PYTHONPATH": os.pathsep.join(sys.path),
    }
    child = _CHILD.format(tests=str(Path(__file__).parent), cache=str(library.cache_dir))
    done = subprocess.run(
        [sys.executable, "-c", child],
        input=json.dumps(states),
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=True,
    )
    there = json.loads(done.stdout)
    for kind in KINDS:
        before, after = states[kind]["generations"], there[kind]["generations"]
        assert after[: len(before) - 1] == before[:-1]  # the history as it was stored
        assert after[len(before) - 1]["genes"] == before[-1]["genes"]
        engine = engines.restore(kind, library, there[kind])
        assert_valid_generation(engine, engine.evolution.current)
