"""Progress of long preparation work, shared by the command line and the service.

A `Progress` holds named tasks (work units done of total, ready or not, a short line).
Workers report into it from any thread; `snapshot()` gives a consistent copy for
GetLibraryStatus; with `bars=True` each task also drives a tqdm bar (the command line).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

__all__ = ["Progress", "Task"]


@dataclass(frozen=True)
class Task:
    name: str
    done: int = 0
    total: int = 0  # 0 = not known yet
    ready: bool = False
    message: str = ""

    def line(self) -> str:
        """'library: 1,234 of 3,000 files read' or 'transitions: ready'."""
        if self.ready:
            return f"{self.name}: ready"
        count = f"{self.done:,} of {self.total:,}" if self.total else f"{self.done:,}"
        return f"{self.name}: {count}" + (f" {self.message}" if self.message else "")


class Progress:
    """Thread-safe named tasks; optionally mirrored onto tqdm bars."""

    def __init__(self, *, bars: bool = False) -> None:
        self._lock = threading.Lock()
        self._tasks: dict[str, Task] = {}
        self._bars: dict[str, Any] = {}
        self._use_bars = bars

    def start(self, name: str, total: int = 0, message: str = "") -> None:
        """(Re)start a task at 0 of `total`."""
        with self._lock:
            self._tasks[name] = Task(name, 0, int(total), False, message)
            if self._use_bars:
                from tqdm import tqdm

                old = self._bars.pop(name, None)
                if old is not None:
                    old.close()
                self._bars[name] = tqdm(total=total or None, desc=name, unit="unit")

    def advance(self, name: str, n: int = 1, message: str | None = None) -> None:
        with self._lock:
            task = self._tasks.get(name) or Task(name)
            self._tasks[name] = replace(
                task, done=task.done + n, message=task.message if message is None else message
            )
            bar = self._bars.get(name)
            if bar is not None:
                bar.update(n)
                if message:
                    bar.set_postfix_str(message, refresh=False)

    def finish(self, name: str, message: str = "") -> None:
        with self._lock:
            task = self._tasks.get(name) or Task(name)
            total = task.total or task.done
            self._tasks[name] = Task(name, total, total, True, message)
            bar = self._bars.pop(name, None)
            if bar is not None:
                bar.n = total
                bar.refresh()
                bar.close()

    def fail(self, name: str, message: str) -> None:
        """The task stopped without a result (it may be started again)."""
        with self._lock:
            task = self._tasks.get(name) or Task(name)
            self._tasks[name] = replace(task, ready=False, message=message)
            bar = self._bars.pop(name, None)
            if bar is not None:
                bar.close()

    def get(self, name: str) -> Task | None:
        with self._lock:
            return self._tasks.get(name)

    def snapshot(self) -> list[Task]:
        with self._lock:
            return list(self._tasks.values())

    def summary(self) -> str:
        """One line over the tasks not ready, for an UNAVAILABLE message."""
        return "; ".join(t.line() for t in self.snapshot() if not t.ready) or "ready"

    @contextmanager
    def task(self, name: str, total: int = 0, message: str = "") -> Iterator[Progress]:
        """Start a task, finish it on success, mark it failed on an exception."""
        self.start(name, total, message)
        try:
            yield self
        except BaseException as exc:
            self.fail(name, f"stopped: {type(exc).__name__}")
            raise
        self.finish(name)
