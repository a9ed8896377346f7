"""Work estimates refused before any work (issue 25): what one generation of Generate
and Retrieve would build is estimated from the options (and Generate's table on disk),
like Edit's, and a request over the limit is RESOURCE_EXHAUSTED saying what to ask for
instead. The limit is lowered here to just below each estimate (the real one is reached
only with long uploads)."""

from __future__ import annotations

import math

import pytest

from iec_motion.engines import base
from iec_motion.engines.generate import shared_tables as gt
from iec_motion.engines.generate.engine import GenerateSession
from iec_motion.engines.generate.options import resolve_generate_options
from iec_motion.engines.retrieve import RetrieveSession
from iec_motion.errors import ResourceExhausted
from iec_motion.library import Library

WALKS = ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library.default(cache_dir=tmp_path_factory.mktemp("cache"))


def test_generate_work_is_its_longest_genes(
    library: Library, monkeypatch: pytest.MonkeyPatch
) -> None:
    o = resolve_generate_options(library, {"motion_ids": WALKS, "gene_length": 6})
    table, _ = gt.prepared(library, o)  # on disk now, as a server prepares it
    longest = int((table.seg_stop - table.seg_start).max()) + table.blend_frames
    joints = library.get(WALKS[0]).motion.num_joints
    expected = 16 * 6 * longest * joints
    session = GenerateSession(library, {"motion_ids": WALKS, "gene_length": 6}, None, 1)
    assert session.work(16) == expected
    monkeypatch.setattr(base, "MAX_GENERATION_JOINT_FRAMES", expected - 1)
    with pytest.raises(ResourceExhausted, match="gene_length"):
        GenerateSession(library, {"motion_ids": WALKS, "gene_length": 6}, {"population": 16}, 1)
    monkeypatch.setattr(base, "MAX_GENERATION_JOINT_FRAMES", expected)
    GenerateSession(library, {"motion_ids": WALKS, "gene_length": 6}, {"population": 16}, 1)


def test_retrieve_work_is_its_largest_windows(
    library: Library, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Windows are made in the host; whole clips are shared wire forms (no work here)."""
    sizes = sorted(
        (
            min(e.motion.num_frames, math.ceil(2.0 / e.motion.frame_time) + 1) * e.motion.num_joints
            for e in library.entries
        ),
        reverse=True,
    )
    expected = sum(sizes[:5])
    monkeypatch.setattr(base, "MAX_GENERATION_JOINT_FRAMES", expected - 1)
    with pytest.raises(ResourceExhausted, match="fewer results"):
        RetrieveSession(library, {"results": 5, "window_seconds": 2.0}, None, 1)
    monkeypatch.setattr(base, "MAX_GENERATION_JOINT_FRAMES", 0)
    whole = RetrieveSession.__new__(RetrieveSession)  # only its estimate, no index
    whole.library = library
    whole.options = whole.resolve({"results": 5})
    assert whole.work(5) == 0
