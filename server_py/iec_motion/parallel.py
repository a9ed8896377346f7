"""Where a batch of independent work items runs: here, in worker processes, or as Dask
tasks on a cluster, with the same results in the same order.

A map is called as `run(fn, shared, items, files=...)` and yields `fn(shared, item)` for
every item, in item order whatever order they finish in. `shared` is what every item
reads (large and read-only: a prepared search, say); each map sends it to its workers
once, not once per item. `files` says how to send it through files instead of a pipe:
worker processes then map the arrays read-only rather than each unpickling its own copy
(local and Dask maps ignore it).

Pure Python, no gRPC: the command line's table build uses these; so can the server.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Protocol

__all__ = ["Files", "Map", "dask_map", "local_map", "process_map"]


@dataclass(frozen=True)
class Files:
    """How a shared object travels through a folder: dump(obj, folder) writes it and
    returns a small picklable spec; load(folder, spec) rebuilds it. Both must be
    module-level functions (a spawned worker imports them by name)."""

    dump: Callable[[Any, Path], Any]
    load: Callable[[Path, Any], Any]


#: What a map runs for each item: fn(shared, item).
Work = Callable[[Any, Any], Any]


class Map(Protocol):
    def __call__(
        self, fn: Work, shared: Any, items: Sequence[Any], *, files: Files | None = None
    ) -> Iterator[Any]: ...


def local_map(
    fn: Work, shared: Any, items: Sequence[Any], *, files: Files | None = None
) -> Iterator[Any]:
    """Here, one item after the other."""
    for item in items:
        yield fn(shared, item)


# What a worker process holds: the function and the shared object, set once by _init.
_WORKER: tuple[Work, Any] | None = None


def _init(
    fn: Work,
    shared: Any,
    files: Files | None,
    folder: Path | None,
    spec: Any,
    nice: int,
) -> None:
    global _WORKER
    if files is not None and folder is not None:
        shared = files.load(folder, spec)
    _WORKER = (fn, shared)
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass


def _run(item: Any) -> Any:
    assert _WORKER is not None
    fn, shared = _WORKER
    return fn(shared, item)


def process_map(workers: int, nice: int = 0) -> Map:
    """Items on `workers` worker processes (spawned: safe beside threads), at `nice`
    added niceness; with one worker, here (no process to start)."""

    def run(
        fn: Work, shared: Any, items: Sequence[Any], *, files: Files | None = None
    ) -> Iterator[Any]:
        if workers <= 1:
            yield from local_map(fn, shared, items)
            return
        folder = Path(tempfile.mkdtemp(prefix="iec-motion-shared-")) if files else None
        try:
            spec = None
            if files is not None and folder is not None:
                spec = files.dump(shared, folder)
                shared = None  # the workers read the files, not a pickled copy
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=get_context("spawn"),
                initializer=_init,
                initargs=(fn, shared, files, folder, spec, nice),
            ) as pool:
                yield from pool.map(_run, items)
        finally:
            if folder is not None:
                shutil.rmtree(folder, ignore_errors=True)

    return run


def dask_map(client: Any) -> Map:
    """Items as Dask tasks on a distributed.Client's cluster: the shared object is
    scattered to the workers once, each item is one task."""

    def run(
        fn: Work, shared: Any, items: Sequence[Any], *, files: Files | None = None
    ) -> Iterator[Any]:
        [scattered] = client.scatter([shared], broadcast=True)
        futures = client.map(fn, [scattered] * len(items), list(items), pure=True)
        # In item order, whatever order they finish in.
        for fut in futures:
            yield fut.result()

    return run
