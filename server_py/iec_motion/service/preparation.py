"""The server's background preparation of generate tables: off the request path.

Tables are built in a worker process (spawned, at a lower CPU priority), never on the
event loop or the request executor. A generate CreateSession goes ahead when its table
is on disk; asked for the default clips while that table builds, it takes the last
complete table whose clips are all still there; else it answers UNAVAILABLE with the
progress in the message. GetLibraryStatus reports the same progress.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import queue
import threading
from collections.abc import Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from multiprocessing.managers import SyncManager
from typing import Any

from ..engines.generate import table as prepare
from ..engines.generate import transitions as tr
from ..engines.generate.options import resolve_generate_options
from ..engines.generate.transitions import default_motion_ids
from ..progress import Progress
from .workers import die_with_parent

log = logging.getLogger("iec_motion.service")

__all__ = ["TablePreparer", "Unavailable"]

#: The build process runs at this niceness, so that serving keeps the CPU it needs; on
#: Linux it is also SCHED_IDLE: it runs only on CPU time no session wants (at nice 10 it
#: still took a tenth of a contended core, and other sessions' Rate p99 rose 30-160 %).
BUILD_NICE = 10
#: A table over at most this many coarse windows is awaited by the CreateSession that
#: needs it (a second or two, in the worker process); a larger one answers UNAVAILABLE.
#: $IEC_MOTION_AWAIT_TABLE_WINDOWS overrides it (0: prepare every table in the
#: background, answering UNAVAILABLE meanwhile).
SMALL_WINDOWS = tr.EXHAUSTIVE_MAX_WINDOWS
AWAIT_ENV = "IEC_MOTION_AWAIT_TABLE_WINDOWS"
TASK = "transitions"


class Unavailable(Exception):
    """The table a session needs is being prepared (UNAVAILABLE; try again)."""


class _QueueProgress(Progress):
    """A worker process's Progress: every change is sent to the server's."""

    def __init__(self, q: Any) -> None:
        super().__init__()
        self._q = q

    def start(self, name: str, total: int = 0, message: str = "") -> None:
        self._q.put(("start", name, total, message))

    def advance(self, name: str, n: int = 1, message: str | None = None) -> None:
        self._q.put(("advance", name, n, message))

    def finish(self, name: str, message: str = "") -> None:
        self._q.put(("finish", name, message))

    def fail(self, name: str, message: str) -> None:
        self._q.put(("fail", name, message))


def _nice() -> None:
    die_with_parent()
    try:
        os.nice(BUILD_NICE)
    except OSError:
        pass
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux: the niceness alone
        pass


def _build(view: prepare.LibraryView, o: dict[str, Any], q: Any) -> str:
    """In the worker process: build and cache the table; its key."""
    prepare.generate_table(view, o, progress=_QueueProgress(q))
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
    """Builds generate tables in a worker process and tracks their progress."""

    # The preparation Generate's sessions wait for (EngineSession.preparation).
    name = "transition_table"

    def __init__(self, library: Any, progress: Progress | None = None) -> None:
        self.library = library
        self.progress = progress or Progress()
        env = os.environ.get(AWAIT_ENV, "")
        self.small = int(env) if env.strip().isdigit() else SMALL_WINDOWS
        self._ctx = get_context("spawn")
        self._pool: ProcessPoolExecutor | None = None
        self._manager: Any = None
        self._queue: Any = None
        self._lock = threading.Lock()
        self._building: dict[str, Future[str]] = {}
        # Per family: the clip ids of the last table known complete.
        self._last: dict[str, list[str]] = {}
        self._drain: threading.Thread | None = None
        self._closed = False

    # -------------------------------------------------------------- asking

    def ready_options(
        self, options: Mapping[str, Any], named: bool | None = None
    ) -> tuple[dict[str, Any], Future[str] | None]:
        """The options to create a generate session with, and a build to await first
        (None: the table is on disk), or Unavailable. Cheap (hashes, a file check):
        call it on the executor; the build itself runs in the worker process. A small
        table (a few minutes of motion: a second or two) is worth awaiting; a large one
        is not: the session then takes the last complete table of the same options
        if the request named no clips (`named`; default: options has no motion_ids),
        or the caller is told to come back."""
        o = resolve_generate_options(self.library, options)
        key = prepare.table_key(self.library, o)
        family = _family(o)
        if prepare.table_path(self.library, key).is_file():
            self._last[family] = list(o["motion_ids"])
            return dict(options), None
        fut = self.submit(o)
        if _windows(self.library, o) <= self.small:
            return dict(options), fut
        last = self._last.get(family)
        if named is None:
            named = options.get("motion_ids") is not None
        if not named and last and all(i in self.library for i in last):
            stand_in = prepare.table_key(self.library, dict(o, motion_ids=last))
            if prepare.table_path(self.library, stand_in).is_file():
                return {**dict(options), "motion_ids": last}, None
        raise Unavailable(
            "the library's transition table is being prepared "
            f"({self.progress.summary()}); try again in a moment (GetLibraryStatus "
            "reports the progress)"
        )

    def submit(self, o: Mapping[str, Any]) -> Future[str]:
        """Build the table of resolved options `o` (or join the build under way)."""
        key = prepare.table_key(self.library, o)
        with self._lock:
            if self._closed:
                raise Unavailable("the server is shutting down")
            if key in self._building:
                return self._building[key]
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    max_workers=1, mp_context=self._ctx, initializer=_nice
                )
                # The progress queue's own process: started to die with the server too.
                self._manager = SyncManager(ctx=self._ctx)
                self._manager.start(die_with_parent)
                self._queue = self._manager.Queue()
                self._drain = threading.Thread(target=self._drain_loop, daemon=True)
                self._drain.start()
            view = prepare.LibraryView(self.library, o["motion_ids"])
            self.progress.start(TASK, 0, "starting")
            fut = self._pool.submit(_build, view, dict(o), self._queue)
            self._building[key] = fut
            family = _family(o)
            ids = list(o["motion_ids"])
            fut.add_done_callback(lambda f: self._done(key, family, ids, f))
            return fut

    def start_default(self, clips: Any = None) -> None:
        """Start preparing the default generate table (all defaults; the largest group of
        `clips`, a library-like view, default: the library) in the background if it is
        large and not on disk (a small one is built when first asked for)."""
        try:
            ids = default_motion_ids(clips if clips is not None else self.library)
            o = resolve_generate_options(self.library, {"motion_ids": ids})
        except ValueError as exc:  # e.g. an empty library: nothing to prepare
            self.progress.fail(TASK, str(exc))
            return
        if prepare.table_path(self.library, prepare.table_key(self.library, o)).is_file():
            self._last[_family(o)] = list(o["motion_ids"])
            self.progress.finish(TASK)
        elif _windows(self.library, o) > self.small:
            self.submit(o)

    def status(self) -> tuple[list[Any], bool]:
        tasks = self.progress.snapshot()
        return tasks, all(t.ready for t in tasks)

    # -------------------------------------------------------------- internals

    def _done(self, key: str, family: str, ids: list[str], fut: Future[str]) -> None:
        with self._lock:
            self._building.pop(key, None)
        exc = fut.exception()
        if exc is not None:
            log.error("preparing a transition table failed: %s", exc)
            self.progress.fail(TASK, f"failed: {type(exc).__name__}")
            return
        self._last[family] = ids
        self.progress.finish(TASK)

    def _drain_loop(self) -> None:
        while not self._closed:
            try:
                item = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            except (EOFError, OSError, BrokenPipeError):
                return
            kind, name, *rest = item
            # The worker's sub-steps are shown under the one task.
            if kind == "start":
                self.progress.start(TASK, rest[0], f"{name} {rest[1]}".strip())
            elif kind == "advance":
                task = self.progress.get(TASK)
                if task is not None and task.total:
                    self.progress.advance(TASK, rest[0], rest[1] or task.message)
            elif kind == "fail":
                self.progress.fail(TASK, f"{name}: {rest[0]}")

    def close(self) -> None:
        with self._lock:
            self._closed = True
            pool, manager = self._pool, self._manager
            self._pool = None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        if manager is not None:
            manager.shutdown()
