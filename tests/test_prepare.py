"""Preparing tables: per-clip units, resumable query blocks, worker processes and a Dask
cluster giving the same result, `iec-motion index` then `serve` on the folder."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pytest
from service_harness import SERVER_PY, Client, Server

from iec_motion import ops, parallel
from iec_motion.engines.generate import table as prepare
from iec_motion.engines.generate import transition_index as ti
from iec_motion.engines.generate import transitions as tr
from iec_motion.library import Library
from iec_motion.progress import Progress
from iec_motion.proto import iec_motion_pb2 as pb


@pytest.fixture(scope="module")
def group(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    library = Library.default(cache_dir=tmp_path_factory.mktemp("cache"))
    ids = tr.default_motion_ids(library)
    clips = tr.reference_clips(library, ids)
    return library, ids, clips, tr.Params.of(clips[0].frame_time)


def _same(a: tr.Candidates, b: tr.Candidates) -> None:
    for name in ("clip_a", "frame_a", "clip_b", "frame_b", "distance", "quantiles"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def _keyset(c: tr.Candidates, sel: np.ndarray | None = None) -> set:
    sel = np.ones(len(c), dtype=bool) if sel is None else sel
    cols = (c.clip_a[sel], c.frame_a[sel], c.clip_b[sel], c.frame_b[sel])
    return set(zip(*(x.tolist() for x in cols), strict=True))


def _fresh(library: Library, tmp: Path) -> Library:
    # The same clips, another cache folder: nothing cached yet.
    view = prepare.LibraryView(library, library.ids)
    view.cache_dir = tmp
    return view  # type: ignore[return-value]


def test_interrupted_build_resumes_with_the_blocks_it_lacks(
    group: tuple, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    library, ids, clips, params = group
    monkeypatch.setattr(ti, "BLOCK_WINDOWS", 400)
    whole = prepare.index_candidates(
        _fresh(library, tmp_path / "a"), ids, clips, params, Progress(), None
    )
    view = _fresh(library, tmp_path / "b")
    ran: list[tuple[int, int]] = []

    def interrupted(prep: ti.Prepared, blocks: list) -> Iterable:
        for n, b in enumerate(blocks):
            if n == 2:
                raise KeyboardInterrupt
            ran.append(b)
            yield ti.run_block(prep, b)

    with pytest.raises(KeyboardInterrupt):
        prepare.index_candidates(view, ids, clips, params, Progress(), interrupted)
    assert len(ran) == 2
    again: list[tuple[int, int]] = []

    def counting(prep: ti.Prepared, blocks: list) -> Iterable:
        again.extend(blocks)
        return [ti.run_block(prep, b) for b in blocks]

    progress = Progress()
    resumed = prepare.index_candidates(view, ids, clips, params, progress, counting)
    assert again and not set(again) & set(ran)
    _same(whole, resumed)
    task = progress.get("transitions")
    assert task is not None and task.done == task.total == len(again) + 2


def test_worker_processes_and_a_dask_cluster_give_the_local_result(
    group: tuple, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    distributed = pytest.importorskip("distributed")
    library, ids, clips, params = group
    monkeypatch.setattr(ti, "BLOCK_WINDOWS", 700)
    local = prepare.index_candidates(
        _fresh(library, tmp_path / "l"), ids, clips, params, Progress(), None
    )
    procs = prepare.index_candidates(
        _fresh(library, tmp_path / "p"),
        ids,
        clips,
        params,
        Progress(),
        prepare.blocks_on(parallel.process_map(2)),
    )
    _same(local, procs)
    with (
        distributed.LocalCluster(
            n_workers=1,
            threads_per_worker=2,
            processes=False,
            protocol="tcp",
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        # Reached by its address, as `iec-motion index --scheduler` does.
        distributed.Client(cluster.scheduler_address) as client,
    ):
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        on_dask = prepare.index_candidates(
            _fresh(library, tmp_path / "d"),
            ids,
            clips,
            params,
            Progress(),
            prepare.blocks_on(parallel.dask_map(client)),
        )
    _same(local, on_dask)


def test_the_shared_search_files_rebuild_the_same_search(group: tuple, tmp_path: Path) -> None:
    # What a worker process maps (parallel.process_map): the same blocks' results, bit
    # for bit, from read-only arrays (a focus, as an upload's search has, included).
    library, ids, clips, params = group
    units = [
        prepare.clip_unit(library, c, ids[0], m, params) for c, m in zip(ids, clips, strict=True)
    ]
    prep = ti.prepare(
        [u[0] for u in units],
        [u[1] for u in units],
        window=params.window,
        min_gap=params.margin,
        margin=params.margin,
        levels=tr.QUANTILE_LEVELS,
        focus=[False] * (len(ids) - 1) + [True],
    )
    spec = ti.share_prepared(prep, tmp_path / "shared")
    again = ti.load_shared(tmp_path / "shared", spec)
    assert not again.space.xzy.flags.writeable and again.focus_index is not None
    found = 0
    for block in prep.blocks(1500):
        want, got = ti.run_block(prep, block), ti.run_block(again, block)
        assert all(np.array_equal(w, g) for w, g in zip(want, got, strict=True))
        found += len(want[0])
    assert found > 0


def test_a_cached_table_is_the_built_one(group: tuple, tmp_path: Path) -> None:
    library, ids, clips, params = group
    from iec_motion.engines.generate.options import resolve_generate_options

    view = _fresh(library, tmp_path)
    o = resolve_generate_options(library, {})
    built = prepare.generate_table(view, o)
    assert built is not None
    loaded = prepare.load_table(prepare.table_path(view, prepare.table_key(view, o)))
    assert loaded is not None
    table = built[0]
    for name in ("clip_frames", "seg_clip", "seg_start", "seg_stop", "follows"):
        assert np.array_equal(getattr(table, name), getattr(loaded, name)), name
    assert loaded.edge_distance == table.edge_distance
    assert loaded.clip_ids == table.clip_ids and loaded.meta == table.meta
    # And generate_table now only loads it.
    assert prepare.generate_table(view, o, cached_only=True) is not None


def test_clips_on_the_reference_are_read_back_as_they_were_made(
    group: tuple, tmp_path: Path
) -> None:
    """A session loading a cached table reads its clips on the reference from the cache:
    the same channel values, names and facts as retargeting them again."""
    library, ids, clips, _params = group
    view = _fresh(library, tmp_path)
    made = prepare.reference_clips(view, ids)  # retargeted, and kept
    assert len(list((tmp_path / "onto").glob("*.npz"))) == len(ids)
    read = prepare.reference_clips(view, ids)  # read back
    for want, a, b in zip(clips, made, read, strict=True):
        for m in (a, b):
            assert np.array_equal(m.values, want.values), want.name
            assert m.name == want.name and m.joint_names == want.joint_names
            assert m.channels == want.channels and m.meta == want.meta
            assert np.array_equal(m.offsets, want.offsets)


def test_index_command_then_serve_starts_prepared(tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import archive

    folder = tmp_path / "archive"
    archive.build(folder, clips=12, frames=12 * 90, seed=1)
    data = tmp_path / "data"
    env = {"PYTHONPATH": str(SERVER_PY)}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "iec_motion",
            "index",
            str(folder),
            "--workers",
            "1",
            "--quiet",
            "--data-dir",
            str(data),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert "prepared 12 motions" in done.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "iec_motion", "index", str(tmp_path / "nope"), "--quiet"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert bad.returncode == 2 and "cannot load" in bad.stderr and "Traceback" not in bad.stderr
    # Every table in the background: only a prepared folder answers at once.
    with Server(
        data, "--library", str(folder), env={"IEC_MOTION_AWAIT_TABLE_WINDOWS": "0"}
    ) as server:
        c = Client(server.address)
        # Loaded from the folder's snapshot: seconds, nothing built.
        deadline = time.monotonic() + 30
        status = c.library.GetLibraryStatus(pb.GetLibraryStatusRequest())
        while not status.ready:
            assert time.monotonic() < deadline, status
            time.sleep(0.1)
            status = c.library.GetLibraryStatus(pb.GetLibraryStatusRequest())
        assert status.motion_count == 12
        assert all(t.name != "transitions" or t.done == t.total for t in status.tasks)
        made = c.create(pb.ENGINE_GENERATE, seed=4)
        assert made.session.engine == pb.ENGINE_GENERATE
        c.close()


def test_adding_a_clip_searches_only_its_pairs_removing_searches_nothing(
    group: tuple, tmp_path: Path
) -> None:
    library, ids, clips, params = group
    view = _fresh(library, tmp_path / "inc")
    seen: list[list[bool] | None] = []

    def watching(prep: ti.Prepared, blocks: list) -> Iterable:
        f = prep.space.focus
        seen.append(None if f is None else f.tolist())
        return [ti.run_block(prep, b) for b in blocks]

    first = prepare.index_candidates(view, ids[:3], clips[:3], params, Progress(), watching)
    assert seen == [None]  # nothing cached: everything searched
    grown = prepare.index_candidates(view, ids, clips, params, Progress(), watching)
    assert seen[-1] == [False, False, False, True]  # only the new clip's pairs
    # The pairs among the first three are kept as they were ...
    old = _keyset(first)
    assert {k for k in _keyset(grown) if k[0] < 3 and k[2] < 3} == old
    # ... and the new clip's pairs are about what a search of all four finds.
    full = prepare.index_candidates(
        _fresh(library, tmp_path / "full"), ids, clips, params, Progress(), None
    )
    limit = tr.auto_threshold(full, "point_cloud", ops.height(clips[0]))

    def new_pairs(c: tr.Candidates) -> set:
        return _keyset(c, ((c.clip_a == 3) | (c.clip_b == 3)) & (c.distance <= limit))

    want = new_pairs(full)
    assert want and len(new_pairs(grown) & want) >= 0.9 * len(want)
    # Removing a clip: no search at all, the remaining pairs as they were.
    n_calls = len(seen)
    shrunk = prepare.index_candidates(view, ids[:2], clips[:2], params, Progress(), watching)
    assert len(seen) == n_calls
    assert _keyset(shrunk) == {k for k in old if k[0] < 2 and k[2] < 2}
