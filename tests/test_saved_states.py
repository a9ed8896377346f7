"""Sessions saved by earlier releases still restore: their ratings replay to the very
genes that were saved (ga.Evolution.replay checks every generation).

tests/data/states/<commit>.json holds, per engine, the state a session of that commit's
default preset saved after four rated generations on tests/data/mocap (made with that
commit's code; 7275b52's was rated with more ties at the top than half a generation,
which GaOptions.keep_share and retrieve's `keep` then changed). A change to breeding
that would alter what they replay to must come with an option whose old value keeps the
old behaviour (GaOptions.pool_breeding, for one).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mocap import MOCAP

from iec_motion import engines
from iec_motion.library import Library

STATES = sorted((Path(__file__).parent / "data" / "states").glob("*.json"))


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library(MOCAP, cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.mark.parametrize("path", STATES, ids=[p.stem for p in STATES])
@pytest.mark.parametrize("kind", ["generate", "edit", "retrieve"])
def test_an_earlier_releases_session_restores(library: Library, path: Path, kind: str) -> None:
    state = json.loads(path.read_text(encoding="utf-8"))[kind]
    engine = engines.restore(kind, library, state)
    assert engine.evolution.current == state["current"]
    assert engine.state()["generations"] == state["generations"]
    # And it goes on: the current generation can be rated and bred.
    gen = engine.evolution.get(engine.evolution.current)
    ratings = ["good"] * len(gen.genes) if engine.rating_kind == "levels" else [3] * len(gen.genes)
    assert engine.rate(gen.id, ratings) == gen.id + 1


def test_new_sessions_breed_their_pool_the_current_way(library: Library) -> None:
    engine = engines.create("edit", library, {"motion_id": "cmu/mb/02_01"}, {}, 1)
    assert engine.ga_options.pool_breeding == 2
