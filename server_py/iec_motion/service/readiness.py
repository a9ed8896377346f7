"""The library's preparation in the background: the server answers from its first second.

The server listens before the library is loaded, and before it imports any engine:
the engines' code (seconds of CPU under load) is imported on a thread once it listens
(`start_engines`; requests that read an engine's declarations wait for it, `need_engines`),
and the engine hosts start beside it (server.py), each loading its copy of the library as
soon as the folder's snapshot is on disk (`snapshot_ready`). Everything slow runs in background
worker processes (one WorkerPool at the lowest niceness, 19: requests come first, and
the kernel still gives it a share of a busy machine, so it is never starved), in stages
that GetLibraryStatus shows as progress tasks:

1. "library": every file read, its skeleton analysed, its motion cached (the pool's
   workers share the files); then one worker groups the skeletons ("skeletons") and
   writes the folder's snapshot (library/snapshot.py); then this process, and each
   engine host as it starts, loads that snapshot (a fraction of a second).
2. What the engines' sessions wait for (EngineSession.preparation names it): Retrieve's
   feature index (IndexPreparer, "retrieve index") and Generate's transition table
   (preparation.TablePreparer, "transitions"), side by side.

Every stage is resumable and cached: a restart finds the motion cache, the snapshot, the
index and the table on disk and skips what is done.

A request that needs a stage not finished answers UNAVAILABLE at once, saying what it
waits for and how far along that is; except on a small library (SMALL_ENTRIES files or
fewer), where the wait is a second or two and the request waits instead.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import os
from pathlib import Path
from typing import Any

from .. import engines
from ..engines.preparation import PerLibrary
from ..library import GROUP_TASK, LOAD_TASK, Library, loading, snapshot
from ..progress import Progress
from .preparation import Unavailable
from .workers import GiB, WorkerPool, channel_progress

log = logging.getLogger("iec_motion.service.readiness")

__all__ = ["SMALL_ENTRIES", "Readiness", "Unavailable"]

#: A library of at most this many files is awaited (seconds); a larger one answers
#: UNAVAILABLE while it is prepared. $IEC_MOTION_AWAIT_ENTRIES overrides it (0: every
#: request that needs unfinished preparation answers UNAVAILABLE).
SMALL_ENTRIES = 200
AWAIT_ENV = "IEC_MOTION_AWAIT_ENTRIES"
#: The background workers: their niceness, memory cap, and time limit a job. Nice 19,
#: not SCHED_IDLE: the kernel then owes the worker a share of a saturated machine (CFS
#: weight 15 against a request's 1024; SCHED_IDLE's is 3) and an unprivileged process
#: cannot leave SCHED_IDLE again; measured on a saturated machine the worker got a
#: little more CPU time, a request beside it the same latency within the noise
#: (docs/service.md, "Never blocked on preparation").
NICE = 19
MEMORY = 6 * GiB
TIMEOUT_S = 6 * 3600.0


def background_pool(workers: int = 0) -> WorkerPool:
    """The pool every background preparation runs in (0 workers: one per core, at most
    two: the library's files are read in parallel; the index and the table side by
    side)."""
    count = workers or max(1, min(2, len(os.sched_getaffinity(0))))
    return WorkerPool(
        workers=count,
        queue=64,
        memory_bytes=MEMORY,
        timeout_s=TIMEOUT_S,
        nice=NICE,
        busy_message="too much preparation is queued; retry in a minute",
    )


# ---------------------------------------------------------------- in the workers


def read_files(recipe: dict[str, Any], paths: list[str]) -> int:
    """Parse and cache these files of the library (those the motion cache lacks)."""
    library = Library(**recipe, load=False)
    library.read_files([Path(p) for p in paths], channel_progress())
    return len(paths)


def load_and_snapshot(recipe: dict[str, Any]) -> int:
    """Load the library (every motion cached by now), group it, say which engines can
    use each entry, and write its snapshot (which records both)."""
    library = Library(**recipe, support=engines.support, load=False)
    library.load(channel_progress())
    return len(library)


def _work(name: str) -> PerLibrary:
    work = engines.preparation_work(name)
    assert isinstance(work, PerLibrary), name
    return work


def build_library_work(name: str, recipe: dict[str, Any]) -> str:
    """The work `name` for the library as stored now, into the disk cache."""
    return _work(name).build(Library(**recipe), channel_progress())


def import_engines() -> None:
    """Import every engine and what the door checks of their options (limits.py): what
    the server's requests need of the engines' code. Seconds under load (scipy, pywt),
    so run on a thread once the server listens, never before."""
    from . import limits

    for kind in engines.KINDS:
        engines.engine_class(kind)
    limits.option_ranges()


# ---------------------------------------------------------------- in the server


class Readiness:
    """The background preparation's stages, their progress, and the gate requests
    pass (`need_library`; `index` for Retrieve's). Runs on the event loop."""

    def __init__(self, library: Library, pool: WorkerPool, progress: Progress) -> None:
        self.library = library
        self.pool = pool
        self.progress = progress
        env = os.environ.get(AWAIT_ENV, "")
        self.small = int(env) if env.strip().isdigit() else SMALL_ENTRIES
        self.files = 0  # in the folder, once listed
        self.loaded = asyncio.Event()
        # Set once the folder's snapshot is on disk (found at the start, or written by
        # the background workers): a copy of the library (an engine host) may load
        # from it then, beside the server's own load, never parse files itself.
        self.snapshot_ready = asyncio.Event()
        # Set once the engines' code is imported in this process (import_engines).
        self.engines_imported = asyncio.Event()
        # Set once the engine hosts have started on the loaded library (server.py): a
        # session made before would wait for a host's start (seconds, more under load).
        self.hosts_up = asyncio.Event()
        self._loading: asyncio.Task[None] | None = None
        self.index = IndexPreparer(self)

    # ------------------------------------------------------------ stages

    def loaded_already(self) -> None:
        """The library was loaded before the server started (in-process callers)."""
        self.files = len(self.library)
        self.progress.finish(LOAD_TASK, f"{self.files} files read")
        self.snapshot_ready.set()
        self.loaded.set()
        self.library_changed()

    def start(self) -> asyncio.Task[None]:
        """Start loading the library (then each engine's preparation)."""
        self._loading = asyncio.get_running_loop().create_task(self._load())
        return self._loading

    def start_engines(self) -> asyncio.Task[None]:
        """Start importing the engines' code on a thread (the event loop keeps
        answering: the import lets go of the GIL every switch interval)."""
        return asyncio.get_running_loop().create_task(self._import_engines())

    async def _import_engines(self) -> None:
        try:
            await asyncio.to_thread(import_engines)
        except Exception:  # noqa: BLE001 - a request importing it again says what fails
            log.exception("importing the engines failed")
        self.engines_imported.set()

    async def _load(self) -> None:
        lib = self.library
        try:
            files = await asyncio.to_thread(loading.bvh_files, lib.folder)
            self.files = len(files)
            self.progress.start(LOAD_TASK, len(files), "files read")
            key = await asyncio.to_thread(snapshot.listing_key, lib.folder, files)
            if lib.use_cache:
                if not snapshot.exists(lib.cache_dir, lib.folder, key):
                    await self._read_in_workers(files)
                self.snapshot_ready.set()
            # From the snapshot now: quick, and the GIL is let go between files.
            await asyncio.to_thread(lib.load, _Mirror(self.progress))
        except Exception as exc:  # noqa: BLE001 - shown in the status; the log has it
            log.exception("loading the library failed")
            self.progress.fail(LOAD_TASK, f"failed: {type(exc).__name__}: {exc}")
            return
        for err in lib.errors:
            log.warning("library: skipped %s", err)
        self.snapshot_ready.set()  # without a cache: the copies then read the files too
        self.loaded.set()
        self.library_changed()

    async def _read_in_workers(self, files: list[Path]) -> None:
        recipe = self.library.recipe()
        n = len(self.pool.workers)
        counted = _Counted(self.progress, LOAD_TASK)
        await asyncio.gather(
            *(
                self.pool.run(read_files, recipe, [str(p) for p in files[i::n]], progress=counted)
                for i in range(n)
                if files[i::n]
            )
        )
        self.progress.start(GROUP_TASK, 0, "motions grouped by skeleton")
        await self.pool.run(load_and_snapshot, recipe, progress=_Only(self.progress, {GROUP_TASK}))

    def library_changed(self) -> None:
        """What depends on the library's content, prepared again (after the load, and
        after an upload)."""
        self.index.library_changed()

    # ------------------------------------------------------------ the gate

    def is_small(self) -> bool:
        return 0 < self.files <= self.small or (self.files == 0 and self.small > 0)

    async def library_loaded(self) -> None:
        """need_library without the hosts (what a host's start waits for)."""
        await self.need_library(hosts=False)

    async def need_engines(self) -> None:
        """Return once the engines' code is imported here (what every call that reads
        an engine's declarations waits for: importing it on the event loop would stall
        every other call for seconds), or raise Unavailable at once (a small library's
        request waits: seconds)."""
        if self.engines_imported.is_set():
            return
        if self.is_small():
            await self.engines_imported.wait()
            return
        raise Unavailable(
            "the server is starting (the engines' code is being loaded); try again in a few seconds"
        )

    async def need_library(self, hosts: bool = True) -> None:
        """Return once the library is loaded (and, with `hosts`, the engine hosts have
        started on it), or raise Unavailable at once with how far that is (a small
        library is awaited)."""
        if self.loaded.is_set():
            if not hosts or self.hosts_up.is_set():
                return
            if self.is_small():
                await self.hosts_up.wait()
                return
            raise Unavailable(
                "the engine processes are being started (each loads the library); try again "
                "in a few seconds"
            )
        if self._loading is not None and self._loading.done():
            task = self.progress.get(LOAD_TASK)
            why = task.message if task is not None else "failed"
            raise Unavailable(f"the motion library could not be loaded ({why}); see the server log")
        if self.is_small():
            await self.loaded.wait()
            await self.need_library(hosts)
            return
        # Every task may already read as done while this process finishes its own copy
        # (uploads, skeleton groups): say so rather than "(ready)".
        summary = self.progress.summary()
        if summary == "ready":
            summary = "every file read; finishing"
        raise Unavailable(
            f"the motion library is being loaded ({summary}); try again in a few "
            "seconds (GetLibraryStatus reports the progress)"
        )


class IndexPreparer:
    """Retrieve's default feature index, built in the background pool once the library
    is loaded and again after each upload; what Retrieve's sessions wait for."""

    # The preparation Retrieve's sessions wait for (EngineSession.preparation).
    name = "retrieve_index"
    title = "Retrieve's feature index"

    def __init__(self, readiness: Readiness) -> None:
        self.readiness = readiness
        self._job: asyncio.Task[None] | None = None

    @functools.cached_property
    def work(self) -> PerLibrary:
        """Looked up when first needed: finding it imports every engine."""
        return _work(self.name)

    def library_changed(self) -> None:
        """(Re)start the build for the library as it is now, after the one running."""
        self._job = asyncio.get_running_loop().create_task(self._build(self._job))

    async def _build(self, previous: asyncio.Task[None] | None) -> None:
        if previous is not None:
            await asyncio.gather(previous, return_exceptions=True)
        r = self.readiness
        await r.engines_imported.wait()
        task = self.work.task
        if await asyncio.to_thread(self.work.built, r.library):
            r.progress.finish(task)
            return
        r.progress.start(task, len(r.library.all_entries), "starting")
        try:
            await r.pool.run(
                build_library_work,
                self.name,
                r.library.recipe(),
                progress=_Only(r.progress, {task}),
            )
        except Exception as exc:  # noqa: BLE001 - a session then builds it in its host
            log.warning("preparing %s failed: %s", self.title, exc)
            r.progress.fail(task, f"failed: {type(exc).__name__}")
            return
        r.progress.finish(task)

    async def ready_options(
        self, options: dict[str, Any], named: bool, build: bool = True
    ) -> dict[str, Any]:
        """The options, once the index is built; Unavailable at once while it is (a
        small library's is awaited; with `build=False`, a warm-up's question, never)."""
        await self.readiness.need_library()
        job = self._job
        if job is None or job.done():
            return options  # built, or failed: the session then computes it itself
        if build and self.readiness.is_small():
            await asyncio.shield(job)
            return options
        raise Unavailable(
            f"{self.title} is being prepared ({self.readiness.progress.summary()}); try again "
            "in a few seconds (GetLibraryStatus reports the progress)"
        )


class _Mirror(Progress):
    """The server's own load reported on the shared progress, but for its restart of
    LOAD_TASK: that task already counts the files the workers read."""

    def __init__(self, target: Progress) -> None:
        super().__init__()
        self._target = target

    def start(self, name: str, total: int = 0, message: str = "") -> None:
        if name != LOAD_TASK:
            self._target.start(name, total, message)

    def advance(self, name: str, n: int = 1, message: str | None = None) -> None:
        self._target.advance(name, n, message)

    def finish(self, name: str, message: str = "") -> None:
        self._target.finish(name, message)

    def fail(self, name: str, message: str) -> None:
        self._target.fail(name, message)


class _Counted:
    """A worker's reports of one task that several workers share: only their advances
    count (each worker starts and finishes its own share)."""

    def __init__(self, target: Progress, name: str) -> None:
        self.target = target
        self.name = name

    def __call__(self, method: str, args: tuple[Any, ...]) -> None:
        if method == "advance" and args[0] == self.name:
            self.target.advance(self.name, int(args[1]), None)


class _Only:
    """A worker's reports of the named tasks, passed on as they are."""

    def __init__(self, target: Progress, names: set[str]) -> None:
        self.target = target
        self.names = names

    def __call__(self, method: str, args: tuple[Any, ...]) -> None:
        if args and args[0] in self.names:
            getattr(self.target, method)(*args)
