"""A restored session is the session that never stopped: random sessions of every engine
(ratings, branches, restarts from the state as JSON at random points) end equal to the
same session run without a restart, state and candidates alike."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mocap import MOCAP

from iec_motion import engines
from iec_motion.engines.base import EngineSession
from iec_motion.library import Library

OPTIONS: dict[str, dict[str, Any]] = {
    "generate": {"gene_length": 3, "motion_ids": ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]},
    "edit": {"motion_id": "cmu/mb/02_01"},
    "retrieve": {"results": 6},
}


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library(MOCAP, cache_dir=Path(tmp_path_factory.mktemp("cache")))


def ratings(engine: EngineSession, pick: int) -> list[Any]:
    n = len(engine.evolution.get(engine.evolution.current).genes)
    draws = np.random.default_rng(pick).integers(0, 5, n)
    if engine.rating_kind == "levels":
        return [["bad", "normal", "normal", "good", "good"][int(d)] for d in draws]
    return [int(d) + 1 for d in draws]


def labels(engine: EngineSession) -> list[str]:
    return [c.label for c in engine.candidates(engine.evolution.current)]


@settings(max_examples=12, deadline=None)
@given(
    kind=st.sampled_from(sorted(OPTIONS)),
    preset=st.sampled_from(["default", "paper"]),
    seed=st.integers(0, 2**64 - 1),
    actions=st.lists(
        st.tuples(st.sampled_from(["rate", "rate", "branch"]), st.integers(0, 999), st.booleans()),
        min_size=1,
        max_size=6,
    ),
)
def test_a_restored_session_equals_the_uninterrupted_one(
    library: Library, kind: str, preset: str, seed: int, actions: list[tuple[str, int, bool]]
) -> None:
    ga = {"preset": preset}
    steady = engines.create(kind, library, OPTIONS[kind], ga, seed)
    restarted = engines.create(kind, library, OPTIONS[kind], ga, seed)
    for action, pick, restart in actions:
        if restart:
            restarted = engines.restore(kind, library, json.loads(json.dumps(restarted.state())))
            assert labels(restarted) == labels(steady)
        for engine in (steady, restarted):
            if action == "branch":
                engine.branch(pick % len(engine.evolution.generations))
            else:
                engine.rate(engine.evolution.current, ratings(engine, pick))
    assert restarted.state() == steady.state()
    assert labels(restarted) == labels(steady)
