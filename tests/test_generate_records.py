"""A Generate session outlives a change of its transition table (engines/generate/records.py).

A stored generation says what its genes' sub-motions are (clip, content, frames), so a
session restored on a table cut otherwise (another cut option, an edited library file)
shows its stored generations as they were shown, from the library's frames, and breeds
on today's table; only a clip gone from the library refuses it, naming the clip.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap import MOCAP

from iec_motion import engines
from iec_motion.engines.base import EngineSession
from iec_motion.engines.generate import records
from iec_motion.errors import FailedPrecondition
from iec_motion.library import Library

CLIPS = ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return _copied(tmp_path_factory.mktemp("two") / "lib")


def _copied(folder: Path) -> Library:
    """A library of the two CLIPS alone (copies: a test may edit them)."""
    for cid in CLIPS:
        target = folder / f"{cid}.bvh"
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(MOCAP / f"{cid}.bvh", target)
    return Library(folder, cache_dir=folder.parent / "cache")


def _options(library: Library) -> dict[str, Any]:
    ids = [e.id for e in library.all_entries]
    return {"gene_length": 3, "motion_ids": [next(i for i in ids if i.endswith(c)) for c in CLIPS]}


def rated(engine: EngineSession, generations: int = 3) -> EngineSession:
    """The session after `generations` Rates with ratings that differ within each."""
    for g in range(generations):
        current = engine.evolution.current
        n = len(engine.evolution.get(current).genes)
        scores = np.random.default_rng(g).integers(1, 6, n)
        engine.rate(current, [int(s) for s in scores])
    return engine


def shown(engine: EngineSession) -> dict[int, list[tuple[str, np.ndarray]]]:
    """Every generation's candidates: label and motion."""
    return {
        g.id: [(c.label, c.motion.values) for c in engine.candidates(g.id)]
        for g in engine.evolution.generations
    }


def assert_shows(engine: EngineSession, before: dict[int, list[tuple[str, np.ndarray]]]) -> None:
    now = shown(engine)
    for g, cands in before.items():
        assert [label for label, _ in now[g]] == [label for label, _ in cands]
        for (_, a), (_, b) in zip(now[g], cands, strict=True):
            assert np.array_equal(a, b)


def assert_goes_on(engine: EngineSession) -> None:
    """Every gene (stored ones mapped) is valid on today's table, and the next Evolve
    breeds valid genes whose candidates build."""
    ops = engine.evolution.ops
    for g in engine.evolution.generations:
        for gene in g.genes:
            assert ops.check(gene) is None
    rated(engine, 2)
    new = engine.evolution.current
    for gene in engine.evolution.get(new).genes:
        assert ops.check(gene) is None
    assert len(engine.candidates(new)) == engine.ga_options.population


def reloaded(engine: EngineSession, library: Library) -> EngineSession:
    return engines.restore("generate", library, json.loads(json.dumps(engine.state())))


@pytest.mark.parametrize("cut", [{"threshold": 0.3}, {"pair_transitions": 0}])
def test_a_session_restored_on_a_table_cut_otherwise_shows_what_it_showed(
    library: Library, cut: dict[str, Any]
) -> None:
    engine = rated(engines.create("generate", library, _options(library), {}, 5))
    before = shown(engine)
    state = json.loads(json.dumps(engine.state()))
    state["engine_options"].update(cut)  # as a release that cuts the table otherwise
    restored = engines.restore("generate", library, state)
    assert records.sub_motions(restored.table) != records.sub_motions(engine.table)
    assert_shows(restored, before)
    stored = restored.state()["generations"]
    # What the genes were is kept where today's indices name something else.
    changed = [g for g in stored if "shown" in g]
    assert changed
    for g in changed:
        was = g["shown"]
        subs = [tuple(tuple(was["sub_motions"][i]) for i in gene) for gene in was["genes"]]
        assert subs == [
            tuple(records.sub_motions(engine.table)[s] for s in gene)
            for gene in engine.evolution.get(g["id"]).genes
        ]
    # Restored again on the same table: the same, byte for byte.
    assert json.dumps(reloaded(restored, library).state()) == json.dumps(restored.state())
    assert_goes_on(restored)


def test_an_unchanged_table_restores_the_session_as_it_was(library: Library) -> None:
    engine = rated(engines.create("generate", library, _options(library), {}, 9))
    again = reloaded(engine, library)
    assert json.dumps(again.state()) == json.dumps(engine.state())
    assert not any("shown" in g for g in again.state()["generations"])
    for g in engine.state()["generations"]:
        named = {i: (c, a, b) for i, c, a, b in g["sub_motions"]}
        assert sorted(named) == sorted({s for gene in g["genes"] for s in gene})
        assert all(named[i] == records.sub_motions(engine.table)[i] for i in named)


def _edit(path: Path, first: int) -> None:
    """The file with its last channel turned 4 degrees from frame `first` on (as a
    person editing the clip might): its frame count kept, its contents changed."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    for i in range(start + first, len(lines)):
        values = lines[i].split()
        if values:
            values[-1] = f"{float(values[-1]) + 4.0:.5f}"
            lines[i] = " ".join(values)
    path.write_text("\n".join(lines) + "\n")


def test_an_edited_library_file_and_a_clip_gone(tmp_path: Path) -> None:
    library = _copied(tmp_path / "lib")
    options = _options(library)
    clips = options["motion_ids"]
    engine = rated(engines.create("generate", library, options, {}, 3))
    before = shown(engine)
    state = json.loads(json.dumps(engine.state()))
    old_hash = library.get(clips[1]).content_hash
    _edit(tmp_path / "lib" / f"{CLIPS[1]}.bvh", 100)
    edited = Library(tmp_path / "lib", cache_dir=tmp_path / "cache")
    assert edited.get(clips[1]).content_hash != old_hash
    restored = engines.restore("generate", edited, state)
    # The generations that showed the edited clip record the content they showed.
    assert any("shown" in g for g in restored.state()["generations"])
    for g in restored.state()["generations"]:
        used = {s[0] for s in records.read_record(g).genes for s in s}
        if "shown" in g:
            assert g["shown"]["clips"].get(clips[1], old_hash) == old_hash
        elif clips[1] in used:
            pytest.fail(f"generation {g['id']} showed the edited clip and does not say so")
    # Shown from the library's frames: the unedited frames as they were.
    now = shown(restored)
    for g, cands in before.items():
        assert [label for label, _ in now[g]] == [label for label, _ in cands]
    assert_goes_on(restored)
    (tmp_path / "lib" / f"{CLIPS[1]}.bvh").unlink()
    gone = Library(tmp_path / "lib", cache_dir=tmp_path / "cache")
    with pytest.raises(FailedPrecondition, match=clips[1]):
        engines.restore("generate", gone, state)


def test_a_host_hands_back_what_a_restore_recovered(library: Library) -> None:
    """What a restore changes (a format-2 session's records, recovered from its table)
    comes back from the engine host, for the server to store once; an unchanged
    restore hands back nothing."""
    from iec_motion.engines import legacy
    from iec_motion.service.engine_host import Host

    host = Host(library.recipe(), cache_size=2)
    engine = rated(engines.create("generate", library, _options(library), {}, 11))
    state = json.loads(json.dumps(engine.state()))
    assert host.restore("now", "generate", state) is None
    old = {**state, "format": 2}  # as format 2 stored it: indices only
    old["generations"] = [
        {k: v for k, v in g.items() if k not in ("sub_motions", "clips")}
        for g in state["generations"]
    ]
    changed = host.restore("old", "generate", legacy.migrate(old))
    assert changed is not None
    assert [
        {k: v for k, v in g.items() if k != "saved_tables"} for g in changed["generations"]
    ] == state["generations"]
