"""The server's background preparation of per-options work (Generate's transition
tables, engines/preparation.py's PerOptions): off the request path.

Tables are built in the background worker pool (readiness.background_pool: nice 19),
never on the event loop or the request executor. A generate CreateSession
goes ahead when its table is on disk; asked for the default clips while that table
builds, it takes the last complete table whose clips are all still there; else it
answers UNAVAILABLE with the progress in the message. GetLibraryStatus reports the same
progress.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import os
from collections.abc import Mapping
from typing import Any

from .. import engines, errors
from ..engines.preparation import PerOptions
from ..library import Library
from ..progress import Progress
from .workers import WorkerPool, channel_progress

log = logging.getLogger("iec_motion.service")

__all__ = ["TablePreparer", "Unavailable"]

#: A table build's time limit (the worker is replaced past it).
BUILD_TIMEOUT_S = 6 * 3600.0
#: A table of at most the work's `small_cost` (coarse windows) is awaited by the
#: CreateSession that needs it (a second or two, in the worker process); a larger one
#: answers UNAVAILABLE. $IEC_MOTION_AWAIT_TABLE_WINDOWS overrides it (0: prepare every
#: table in the background, answering UNAVAILABLE meanwhile).
AWAIT_ENV = "IEC_MOTION_AWAIT_TABLE_WINDOWS"


class Unavailable(errors.Unavailable):
    """The table a session needs is being prepared (UNAVAILABLE; try again)."""


def _work(name: str) -> PerOptions:
    work = engines.preparation_work(name)
    assert isinstance(work, PerOptions), name
    return work


def _build(name: str, recipe: dict[str, Any], o: dict[str, Any]) -> str:
    """In a background worker: build and store the artefact of `o`; its key. The worker
    loads the library itself (from its snapshot: a fraction of a second), rather than
    being sent the clips' motions (hundreds of megabytes pickled in the server's
    process)."""
    return _work(name).build(Library(**recipe), o, channel_progress())


class TablePreparer:
    """Builds generate tables in a background worker process and tracks their progress.
    Every method runs on the event loop."""

    # The preparation Generate's sessions wait for (EngineSession.preparation).
    name = "transition_table"

    def __init__(self, library: Library, progress: Progress, pool: WorkerPool) -> None:
        self.library = library
        self.progress = progress
        self._small_env = os.environ.get(AWAIT_ENV, "")
        self.pool = pool  # the background pool (readiness.background_pool)
        self._building: dict[str, asyncio.Task[str]] = {}
        # Per family: the clip ids of the last table known complete.
        self._last: dict[str, list[str]] = {}
        self._closed = False

    # The engine's work is looked up when first needed, not when the server starts:
    # finding it imports every engine (scipy, pywt: seconds under load), which must not
    # delay the port's first answer (readiness.Readiness.import_engines does it in a
    # thread once the server listens).
    @functools.cached_property
    def work(self) -> PerOptions:
        return _work(self.name)

    @property
    def task(self) -> str:
        return self.work.task

    @functools.cached_property
    def small(self) -> int:
        env = self._small_env
        return int(env) if env.strip().isdigit() else self.work.small_cost

    # -------------------------------------------------------------- asking

    async def ready_options(
        self, options: Mapping[str, Any], named: bool | None = None, build: bool = True
    ) -> dict[str, Any]:
        """The options to create a generate session with, once its table is on disk, or
        Unavailable. A small table (a few minutes of motion: a second or two) is awaited;
        a large one is not: the session then takes the last complete table of the same
        options if the request named no clips (`named`; default: options has no
        motion_ids), or the caller is told to come back. `build=False`: Unavailable
        unless the table is on disk, and nothing is started (a warm-up's question)."""
        if named is None:
            named = options.get("motion_ids") is not None
        # Hashes and a file check, off the event loop.
        o, on_disk, small, stand_in = await asyncio.to_thread(self._look, options, named)
        if on_disk:
            return dict(options)
        if not build:
            raise Unavailable("Generate's transition table is not prepared")
        build_task = self.submit(o)
        if small:
            await asyncio.shield(build_task)
            return dict(options)
        if stand_in is not None:
            return {**dict(options), "motion_ids": stand_in}
        raise Unavailable(
            "Generate's transition table is being prepared "
            f"({self.progress.summary()}); try again in a few seconds (GetLibraryStatus "
            "reports the progress)"
        )

    def _look(
        self, options: Mapping[str, Any], named: bool
    ) -> tuple[dict[str, Any], bool, bool, list[str] | None]:
        """(resolved options, table on disk, small enough to await, a stand-in's clips)."""
        work = self.work
        o = work.resolve(self.library, options)
        family = work.family(o)
        if work.built(self.library, o):
            self._last[family] = list(o["motion_ids"])
            return o, True, True, None
        small = work.cost(self.library, o) <= self.small
        last = self._last.get(family)
        stand_in = None
        if not named and last and all(i in self.library for i in last):
            if work.built(self.library, dict(o, motion_ids=last)):
                stand_in = last
        return o, False, small, stand_in

    def submit(self, o: Mapping[str, Any]) -> asyncio.Task[str]:
        """Build the table of resolved options `o` (or join the build under way)."""
        if self._closed:
            raise Unavailable("the server is shutting down")
        key = self.work.key(self.library, o)
        found = self._building.get(key)
        if found is not None:
            return found
        self.progress.start(self.task, 0, "starting")
        task = asyncio.get_running_loop().create_task(
            self._build(key, self.work.family(o), list(o["motion_ids"]), dict(o))
        )
        self._building[key] = task
        return task

    async def _build(self, key: str, family: str, ids: list[str], o: dict[str, Any]) -> str:
        try:
            await self.pool.run(
                _build,
                self.name,
                self.library.recipe(),
                o,
                timeout_s=BUILD_TIMEOUT_S,
                progress=self._reported,
            )
        except errors.ClientError as exc:
            # Clips this table cannot be built from: the request's to fix (its caller is
            # told why); the library's own preparation did not fail for anyone else.
            log.info("a transition table was refused: %s", exc)
            self._building.pop(key, None)
            if not self._building:
                self.progress.finish(self.task)
            raise
        except Exception as exc:
            log.error("preparing a transition table failed: %s", exc)
            self.progress.fail(self.task, f"failed: {type(exc).__name__}")
            raise
        finally:
            self._building.pop(key, None)
        self._last[family] = ids
        # Every build reports under the one task: it is ready when none is left running.
        if not self._building:
            self.progress.finish(self.task)
        return key

    async def start_default(self, clips: Any = None) -> None:
        """Start preparing the default generate table (all defaults; the largest group of
        `clips`, a library-like view, default: the library) in the background if it is
        large and not on disk (a small one is built when first asked for)."""

        def look() -> tuple[dict[str, Any], bool, bool]:
            work = self.work
            o = work.default_options(self.library, clips if clips is not None else self.library)
            return o, work.built(self.library, o), work.cost(self.library, o) > self.small

        try:
            o, on_disk, large = await asyncio.to_thread(look)
        except ValueError as exc:  # e.g. an empty library: nothing to prepare
            self.progress.fail(self.task, str(exc))
            return
        if on_disk:
            self._last[self.work.family(o)] = list(o["motion_ids"])
            self.progress.finish(self.task)
        elif large:
            self.submit(o)

    def status(self) -> tuple[list[Any], bool]:
        tasks = self.progress.snapshot()
        return tasks, all(t.ready for t in tasks)

    # -------------------------------------------------------------- internals

    def _reported(self, method: str, args: tuple[Any, ...]) -> None:
        """A change the build reported: its sub-steps are shown under the one task."""
        name, *rest = args
        if method == "start":
            self.progress.start(self.task, rest[0], f"{name} {rest[1]}".strip())
        elif method == "advance":
            task = self.progress.get(self.task)
            if task is not None and task.total:
                self.progress.advance(self.task, rest[0], rest[1] or task.message)
        # A sub-step's "fail" is not passed on: whether the build failed, and for whom,
        # is said when it ends (a refused request fails nobody else).

    def close(self) -> None:
        self._closed = True
        for task in self._building.values():
            task.cancel()
