"""engine_host.Host in this process: the LRU of engines, built candidates dropped for
all but the most recent sessions, and what crosses back to the server."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest
from mocap import MOCAP

from iec_motion import engines
from iec_motion.engines.generate import shared_tables
from iec_motion.engines.generate.engine import GenerateSession
from iec_motion.library import Library
from iec_motion.service import convert, engine_host
from iec_motion.service.engine_host import Host, NotHosted
from iec_motion.service.hosts import unspool


@pytest.fixture()
def host(tmp_path: Path) -> Host:
    recipe = Library(MOCAP, cache_dir=tmp_path / "cache").recipe()
    return Host(recipe, cache_size=3)


def test_older_sessions_drop_their_candidates_not_their_engines(
    host: Host, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(engine_host, "KEEP_BUILT", 1)
    options = {"motion_id": "cmu/mb/02_01"}
    host.create("a", "edit", options, {}, 1)
    first = host.candidates("a", None, convert.EVERY_FRAME)
    scores = [1 + i % 5 for i in range(len(first.headers))]
    new_id, state, view, labels, shown = host.rate("a", 0, scores)
    assert view.current == new_id and shown.generation_id == new_id
    assert [g["id"] for g in state["generations"]] == [0, new_id]  # only what changed
    host.create("b", "edit", options, {}, 2)
    # "a" is no longer among the most recent: its candidates went, its engine stayed.
    assert not host.sessions["a"].wire and not host.sessions["a"].engine._built
    again = host.candidates("a", 0, convert.EVERY_FRAME)
    assert [w.positions for w in again.wires] == [w.positions for w in first.wires]
    # Everything that goes back to the server pickles (wire motions' skeletons too).
    assert pickle.loads(pickle.dumps(again)).headers == again.headers


def test_engines_beyond_the_cache_are_not_hosted(host: Host) -> None:
    for name in "abcd":
        host.create(name, "edit", {"motion_id": "cmu/mb/02_01"}, {}, 1)
    with pytest.raises(NotHosted):
        host.view("a")
    assert host.view("d")[0].kind == "edit"


def test_library_clips_cross_as_references(host: Host) -> None:
    """Retrieve shows library clips unchanged: only references cross to the server,
    which keeps their wire forms itself (library_wires.py); edited motions cross whole."""
    host.create("r", "retrieve", {"results": 4}, {}, 1)
    shown = host.candidates("r", None, convert.EVERY_FRAME)
    assert shown.wires and all(isinstance(w, engine_host.LibraryWire) for w in shown.wires)
    assert shown.nbytes == 0
    ref = shown.wires[0]
    assert isinstance(ref, engine_host.LibraryWire)
    wire = host.stream_motion(ref.motion_id, ref.step)
    assert wire.num_frames == host.library.get(ref.motion_id).motion.num_frames
    host.create("e", "edit", {"motion_id": "cmu/mb/02_01"}, {}, 1)
    edited = host.candidates("e", None, convert.EVERY_FRAME)
    assert not any(isinstance(w, engine_host.LibraryWire) for w in edited.wires)
    assert edited.nbytes > 0


def test_large_wire_forms_come_back_through_shared_memory(
    host: Host, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from iec_motion.service import hosts, wire_spool

    monkeypatch.setattr(wire_spool, "PREFIX", str(tmp_path / "spool-"))
    host.create("e", "edit", {"motion_id": "cmu/mb/02_01"}, {}, 1)
    shown = host.candidates("e", None, convert.EVERY_FRAME)
    spooled = [w for w in shown.wires if isinstance(w, wire_spool.SpooledWire)]
    assert spooled and all(Path(w.path).is_file() for w in spooled)
    back = hosts.unspool(pickle.loads(pickle.dumps(shown)))
    assert not any(Path(w.path).exists() for w in spooled)  # read once, then gone
    direct = host.sessions["e"].wires(0, convert.EVERY_FRAME, host.library)
    assert [w.positions for w in back.wires] == [w.positions for w in direct]

    # A dead server's leftovers are swept; a live one's fresh files are not.
    monkeypatch.setattr(wire_spool, "DIR", tmp_path)
    monkeypatch.setattr(wire_spool, "NAME", "spool-")
    dead = tmp_path / "spool-999999999-1-x"
    mine = tmp_path / f"spool-{os.getpid()}-1-y"
    dead.write_bytes(b"x")
    mine.write_bytes(b"y")
    wire_spool.sweep()
    assert not dead.exists() and mine.exists()


def test_a_light_lane_hands_heavy_sessions_on_before_any_of_their_work(tmp_path: Path) -> None:
    """A host with a work bound (a light lane, service/hosts.py) finds a session over it
    OverBound before its preparation runs, both made and restored; without a bound (a
    heavy lane) the same session is made."""
    from iec_motion.engines import edit
    from iec_motion.engines.base import OverBound

    recipe = Library(MOCAP, cache_dir=tmp_path / "cache").recipe()
    heavy = Host(recipe, cache_size=3)
    state, _, _ = heavy.create("a", "edit", {"motion_id": "cmu/mb/01_03"}, {}, 1)
    edit._CACHE.clear()
    light = Host(recipe, cache_size=3, work_limit=2_000_000)  # hosts.LIGHT_WORK
    with pytest.raises(OverBound):
        light.create("b", "edit", {"motion_id": "cmu/mb/01_03"}, {}, 1)
    with pytest.raises(OverBound):
        light.restore("a", "edit", state)
    assert len(edit._CACHE) == 0 and not light.sessions  # nothing prepared, nothing kept
    # A short clip is light: made here.
    light.create("c", "edit", {"motion_id": "cmu/mb/02_01"}, {}, 1)
    assert "c" in light.sessions


def test_warming_makes_the_shared_blends_in_steps_and_changes_no_candidate(
    tmp_path: Path,
) -> None:
    """Host.warm (what a server runs in each host after its start) makes Generate's
    clip positions and every transition's blend a step at a time, and a session's
    candidates are the same bytes as a cold host's."""
    library = Library(MOCAP, cache_dir=tmp_path / "cache")
    # Two short walks: a table of a tenth of a second.
    given = {"motion_ids": ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]}
    options = engines.engine_class("generate").with_own_defaults(given, library)
    form = convert.StreamForm(60.0, convert.INT16)

    def shown(host: Host) -> tuple[list[bytes], list[bytes]]:
        host.create("g", "generate", options, {}, 5)
        got = host.candidates("g", None, form)
        return got.headers, [unspool(w).positions for w in got.wires]  # type: ignore[union-attr]

    cold = shown(Host(library.recipe(), cache_size=3))
    # Hosts in one process share the tables and joiners (shared_tables): a fresh start.
    shared_tables._PREPARED.clear()
    shared_tables._JOINERS.clear()
    warm = Host(library.recipe(), cache_size=3)
    steps = 1
    while not warm.warm("generate", options, 0.0):  # each step makes one thing at least
        steps += 1
    assert not warm.warming and not warm.sessions  # no session's, and gone once done
    assert shown(warm) == cold
    engine = warm.sessions["g"].engine
    assert isinstance(engine, GenerateSession)
    joiner = engine.joiner
    assert steps > len(joiner.table.edge_distance) // 2  # resumed, not all at once
    assert len(joiner._blocks) >= len(joiner.table.edge_distance)
    assert all(b.positions is not None for b in joiner._blocks.values())
