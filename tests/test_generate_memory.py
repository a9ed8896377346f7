"""What Generate keeps in memory per option: prepared tables are bounded by the bytes
their joiners hold (not by a count: eight of them took a host from 97 MB to 782 MB),
tables that cut the clips alike share one joiner, and per-table features go with their
table."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator
from pathlib import Path

import pytest

from iec_motion.engines.generate import engine
from iec_motion.engines.generate import shared_tables as gt
from iec_motion.engines.generate.options import resolve_generate_options
from iec_motion.library import Library

WALKS = ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library.default(cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture()
def fresh() -> Iterator[None]:
    """An empty prepared-table cache, no joiner an earlier test in this process left
    (warmed, not yet collected), the bound as it was afterwards."""
    bound = gt.PREPARED_BYTES
    gt._PREPARED.clear()
    gt._JOINERS.clear()
    gc.collect()
    yield
    gt._PREPARED.clear()
    gt.PREPARED_BYTES = bound


def options(library: Library, **kw: object) -> dict[str, object]:
    return resolve_generate_options(library, {"motion_ids": WALKS, **kw})


@pytest.mark.usefixtures("fresh")
def test_prepared_tables_are_bounded_by_bytes_and_shared_by_cut(library: Library) -> None:
    first, joiner = gt.prepared(library, options(library))
    cold = gt.held_bytes(joiner)
    joiner.warm()  # every blend made, with the rotations of the clips they read
    size = gt.held_bytes(joiner)
    # The clips, their rotations and blends: megabytes. (How much of that is there before
    # warm() depends on what earlier tests in this process read of the same clips.)
    assert size > 1 << 20 and size > cold
    # Another blend over the same table (no rebuild): another joiner, and with room for
    # one only, the older one is let go.
    gt.PREPARED_BYTES = size
    gone = weakref.ref(joiner)
    del joiner
    _, other = gt.prepared(library, options(library, blend="euler_lerp"))
    assert len(gt._PREPARED) == 1
    assert sum(gt.held_bytes(j) for _, j in gt._PREPARED.values()) <= gt.PREPARED_BYTES
    gc.collect()
    assert gone() is None  # nothing else kept it
    # Asked again, the same options are one entry, not two.
    assert gt.prepared(library, options(library, blend="euler_lerp"))[1] is other
    # A threshold that keeps the same transitions cuts alike: the same joiner serves it.
    gt.PREPARED_BYTES = 1 << 40
    a_table, a = gt.prepared(library, options(library, threshold=1.0))
    b_table, b = gt.prepared(library, options(library, threshold=1.0 + 1e-9))
    assert a_table is not b_table and len(gt._PREPARED) == 3
    assert a_table.edge_distance.keys() == b_table.edge_distance.keys()
    assert a is b


@pytest.mark.usefixtures("fresh")
def test_features_go_with_their_table(library: Library) -> None:
    table, joiner = gt.prepared(library, options(library))
    engine.segment_features(table, joiner.clips)
    key = id(table)
    assert key in engine._SEGMENT_FEATURES
    gt._PREPARED.clear()
    del table, joiner
    gc.collect()
    assert key not in engine._SEGMENT_FEATURES


def test_held_bytes_counts_each_array_once() -> None:
    import numpy as np

    a = np.zeros(1000)
    assert gt.held_bytes({"a": a, "view": a[10:], "again": [a, (a,)]}) == a.nbytes
    assert gt.held_bytes(Path(".")) == 0
