"""The server's background preparation of generate tables: off the request path.

Tables are built in the background worker pool (readiness.background_pool: a low
priority, SCHED_IDLE), never on the event loop or the request executor. A generate CreateSession
goes ahead when its table is on disk; asked for the default clips while that table
builds, it takes the last complete table whose clips are all still there; else it
answers UNAVAILABLE with the progress in the message. GetLibraryStatus reports the same
progress.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import os
from collections.abc import Mapping
from typing import Any

from .. import errors
from ..engines.generate import table as prepare
from ..engines.generate import transitions as tr
from ..engines.generate.options import resolve_generate_options
from ..engines.generate.transitions import default_motion_ids
from ..library import Library
from ..progress import Progress
from .workers import WorkerPool, channel_progress

log = logging.getLogger("iec_motion.service")

__all__ = ["TablePreparer", "Unavailable"]

#: A table build's time limit (the worker is replaced past it).
BUILD_TIMEOUT_S = 6 * 3600.0
#: A table over at most this many coarse windows is awaited by the CreateSession that
#: needs it (a second or two, in the worker process); a larger one answers UNAVAILABLE.
#: $IEC_MOTION_AWAIT_TABLE_WINDOWS overrides it (0: prepare every table in the
#: background, answering UNAVAILABLE meanwhile).
SMALL_WINDOWS = tr.EXHAUSTIVE_MAX_WINDOWS
AWAIT_ENV = "IEC_MOTION_AWAIT_TABLE_WINDOWS"
TASK = "transitions"


class Unavailable(errors.Unavailable):
    """The table a session needs is being prepared (UNAVAILABLE; try again)."""


def _build(recipe: dict[str, Any], o: dict[str, Any]) -> str:
    """In a background worker: build and cache the table; its key. The worker loads
    the library itself (from its snapshot: a fraction of a second), rather than being
    sent the clips' motions (hundreds of megabytes pickled in the server's process)."""
    library = Library(**recipe)
    view = prepare.LibraryView(library, o["motion_ids"])
    prepare.generate_table(view, o, progress=channel_progress())
    return prepare.table_key(view, o)


def _windows(library: Any, o: Mapping[str, Any]) -> int:
    """About how many coarse windows the table's search goes through."""
    ft = library.get(o["motion_ids"][0]).frame_time
    stride = tr.coarse_stride(ft)
    return sum(int(round(library.get(i).duration / (ft * stride))) for i in o["motion_ids"])


def _family(o: Mapping[str, Any]) -> str:
    """The options but the clips: tables of one family can stand in for each other
    (the same search too: a stand-in found another way would differ)."""
    rest = {k: o[k] for k in prepare.TABLE_OPTIONS}
    rest["search"] = o.get("search", "auto")
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


class TablePreparer:
    """Builds generate tables in a background worker process and tracks their progress.
    Every method runs on the event loop."""

    # The preparation Generate's sessions wait for (EngineSession.preparation).
    name = "transition_table"

    def __init__(self, library: Library, progress: Progress, pool: WorkerPool) -> None:
        self.library = library
        self.progress = progress
        env = os.environ.get(AWAIT_ENV, "")
        self.small = int(env) if env.strip().isdigit() else SMALL_WINDOWS
        self.pool = pool  # the background pool (readiness.background_pool)
        self._building: dict[str, asyncio.Task[str]] = {}
        # Per family: the clip ids of the last table known complete.
        self._last: dict[str, list[str]] = {}
        self._closed = False

    # -------------------------------------------------------------- asking

    async def ready_options(
        self, options: Mapping[str, Any], named: bool | None = None
    ) -> dict[str, Any]:
        """The options to create a generate session with, once its table is on disk, or
        Unavailable. A small table (a few minutes of motion: a second or two) is awaited;
        a large one is not: the session then takes the last complete table of the same
        options if the request named no clips (`named`; default: options has no
        motion_ids), or the caller is told to come back."""
        if named is None:
            named = options.get("motion_ids") is not None
        # Hashes and a file check, off the event loop.
        o, on_disk, small, stand_in = await asyncio.to_thread(self._look, options, named)
        if on_disk:
            return dict(options)
        build = self.submit(o)
        if small:
            await asyncio.shield(build)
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
        o = resolve_generate_options(self.library, options)
        family = _family(o)
        if prepare.table_path(self.library, prepare.table_key(self.library, o)).is_file():
            self._last[family] = list(o["motion_ids"])
            return o, True, True, None
        small = _windows(self.library, o) <= self.small
        last = self._last.get(family)
        stand_in = None
        if not named and last and all(i in self.library for i in last):
            key = prepare.table_key(self.library, dict(o, motion_ids=last))
            if prepare.table_path(self.library, key).is_file():
                stand_in = last
        return o, False, small, stand_in

    def submit(self, o: Mapping[str, Any]) -> asyncio.Task[str]:
        """Build the table of resolved options `o` (or join the build under way)."""
        if self._closed:
            raise Unavailable("the server is shutting down")
        key = prepare.table_key(self.library, o)
        found = self._building.get(key)
        if found is not None:
            return found
        self.progress.start(TASK, 0, "starting")
        task = asyncio.get_running_loop().create_task(
            self._build(key, _family(o), list(o["motion_ids"]), dict(o))
        )
        self._building[key] = task
        return task

    async def _build(self, key: str, family: str, ids: list[str], o: dict[str, Any]) -> str:
        try:
            await self.pool.run(
                _build, self.library.recipe(), o, timeout_s=BUILD_TIMEOUT_S, progress=self._reported
            )
        except errors.ClientError as exc:
            # Clips this table cannot be built from: the request's to fix (its caller is
            # told why); the library's own preparation did not fail for anyone else.
            log.info("a transition table was refused: %s", exc)
            self._building.pop(key, None)
            if not self._building:
                self.progress.finish(TASK)
            raise
        except Exception as exc:
            log.error("preparing a transition table failed: %s", exc)
            self.progress.fail(TASK, f"failed: {type(exc).__name__}")
            raise
        finally:
            self._building.pop(key, None)
        self._last[family] = ids
        # Every build reports under the one task: it is ready when none is left running.
        if not self._building:
            self.progress.finish(TASK)
        return key

    async def start_default(self, clips: Any = None) -> None:
        """Start preparing the default generate table (all defaults; the largest group of
        `clips`, a library-like view, default: the library) in the background if it is
        large and not on disk (a small one is built when first asked for)."""

        def look() -> tuple[dict[str, Any], bool, bool]:
            ids = default_motion_ids(clips if clips is not None else self.library)
            o = resolve_generate_options(self.library, {"motion_ids": ids})
            on_disk = prepare.table_path(self.library, prepare.table_key(self.library, o))
            return o, on_disk.is_file(), _windows(self.library, o) > self.small

        try:
            o, on_disk, large = await asyncio.to_thread(look)
        except ValueError as exc:  # e.g. an empty library: nothing to prepare
            self.progress.fail(TASK, str(exc))
            return
        if on_disk:
            self._last[_family(o)] = list(o["motion_ids"])
            self.progress.finish(TASK)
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
            self.progress.start(TASK, rest[0], f"{name} {rest[1]}".strip())
        elif method == "advance":
            task = self.progress.get(TASK)
            if task is not None and task.total:
                self.progress.advance(TASK, rest[0], rest[1] or task.message)
        # A sub-step's "fail" is not passed on: whether the build failed, and for whom,
        # is said when it ends (a refused request fails nobody else).

    def close(self) -> None:
        self._closed = True
        for task in self._building.values():
            task.cancel()
