"""The retrieve index warmed after the library changes, in a worker process.

An upload changes the library's content key, so the next retrieve session would compute
the feature index of every entry again: seconds of numpy holding this process's GIL,
felt by every session's Rate. Instead the server asks a worker process (workers.py) to
load the library from its caches and build the default index into the disk cache; a
retrieve session created meanwhile waits for that job, then reads the file.
(Generate's transition tables are built by preparation.py's TablePreparer.)
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

from ..library import Library
from .workers import WorkerPool

log = logging.getLogger("iec_motion.service.retrieve_warmup")


def warm_retrieve_index(folder: str, uploads_dir: str | None, cache_dir: str) -> str:
    """In a worker: the default retrieve index of the library as stored now, written to
    the disk cache. Returns the content key it was built for."""
    from ..engines import retrieve

    library = Library(Path(folder), uploads_dir=uploads_dir, cache_dir=cache_dir)
    retrieve.build_index(library)
    return library.content_key


class RetrieveWarmer:
    # The preparation Retrieve's sessions wait for (EngineSession.preparation).
    name = "retrieve_index"

    def __init__(self, library: Library, pool: WorkerPool) -> None:
        self.library = library
        self.pool = pool
        self._task: asyncio.Task[None] | None = None

    def library_changed(self) -> None:
        """Start (or restart after the running one) the warm-up for the library now."""
        previous = self._task
        self._task = asyncio.create_task(self._warm(previous))

    async def _warm(self, previous: asyncio.Task[None] | None) -> None:
        if previous is not None:
            await asyncio.gather(previous, return_exceptions=True)
        lib = self.library
        try:
            await self.pool.run(
                warm_retrieve_index,
                str(lib.folder),
                None if lib.uploads_dir is None else str(lib.uploads_dir),
                str(lib.cache_dir),
                timeout_s=600.0,
            )
        except Exception as exc:  # noqa: BLE001 - only a shortcut: the engine computes it
            log.warning("warming the retrieve index failed: %s", exc)

    async def ready(self) -> None:
        """Wait for a warm-up in progress (a retrieve session would redo its work)."""
        if self._task is not None:
            await asyncio.gather(self._task, return_exceptions=True)
