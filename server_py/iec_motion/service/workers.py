"""A small pool of worker processes for heavy one-off jobs, with admission control.

Engine work runs on threads and holds the GIL, so anything heavy enough to be felt by
every other session (parsing a 16 MB upload: seconds and gigabytes) runs here instead,
in another process: the event loop keeps answering health checks and streams, and a job
that runs out of memory or time takes only its worker down.

- Bounded: at most `workers` jobs run and `queue` more wait; the next one is refused at
  once (`BusyError`, RESOURCE_EXHAUSTED "busy, retry") rather than queued without end.
- Each worker's address space is capped (RLIMIT_AS), so a job that would take the
  machine's memory gets MemoryError in its own process.
- A job over its time limit has its pool torn down (the processes are killed) and a fresh
  one started; the caller gets `BusyError`.
- Workers are started with "spawn" (gRPC's threads do not survive fork) and warmed at
  start, so the first upload does not pay for numpy's import.

Generic on purpose: any picklable top-level function can be submitted.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

log = logging.getLogger("iec_motion.service.workers")

T = TypeVar("T")
GiB = 1 << 30


class BusyError(Exception):
    """The pool is full, or a job overran (RESOURCE_EXHAUSTED: retry later)."""


def init_worker(
    memory_bytes: int, nice: int, setup: Callable[..., None] | None, setup_args: tuple[Any, ...]
) -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    die_with_parent()
    try:
        import resource

        if memory_bytes > 0:
            resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    except (ImportError, ValueError, OSError):  # pragma: no cover - not POSIX
        pass
    try:
        if nice:
            os.nice(nice)  # e.g. uploads below interactive work
    except OSError:  # pragma: no cover
        pass
    if setup is not None:
        setup(*setup_args)


def die_with_parent() -> None:
    """Linux: the kernel kills this worker when the server dies, even by SIGKILL, so no
    orphan keeps its memory or an old copy of the library. Ctrl-C, which a terminal sends
    to its whole process group, is left to the server: it ends its workers itself, and
    each would otherwise print a KeyboardInterrupt traceback."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the server died before the call above
            os._exit(1)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def warm_worker() -> int:
    from .. import bvh  # noqa: F401 - imports numpy, pandas: the slow part of a start

    return os.getpid()


class WorkerPool:
    def __init__(
        self,
        workers: int = 1,
        queue: int = 4,
        memory_bytes: int = 4 * GiB,
        timeout_s: float = 120.0,
        *,
        nice: int = 5,
        setup: Callable[..., None] | None = None,
        setup_args: tuple[Any, ...] = (),
        busy_message: str = "the server is busy with other heavy requests (uploads); retry "
        "in a few seconds",
    ) -> None:
        self.workers = max(1, workers)
        self.memory_bytes = memory_bytes
        self.timeout_s = timeout_s
        self.nice = nice
        self.setup = setup
        self.setup_args = setup_args
        self.busy_message = busy_message
        # Bumped whenever the processes are replaced: whatever they held is gone.
        self.epoch = 0
        self._slots = asyncio.Semaphore(self.workers + max(0, queue))
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=init_worker,
            initargs=(self.memory_bytes, self.nice, self.setup, self.setup_args),
        )

    async def warm(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            await asyncio.gather(
                *(loop.run_in_executor(self._pool, warm_worker) for _ in range(self.workers))
            )
        except Exception:  # noqa: BLE001 - only a head start; a job spawns its worker
            log.warning("warming the worker pool failed", exc_info=True)

    async def run(self, fn: Callable[..., T], *args: Any, timeout_s: float | None = None) -> T:
        if self._slots.locked():
            raise BusyError(self.busy_message)
        async with self._slots:
            loop = asyncio.get_running_loop()
            pool = self._pool
            try:
                future = loop.run_in_executor(pool, fn, *args)
            except BrokenProcessPool:
                # A worker died while idle (killed, out of memory): nothing of this job
                # ran, so it goes to a fresh pool.
                self._restart(pool, "a worker had died")
                pool = self._pool
                future = loop.run_in_executor(pool, fn, *args)
            try:
                return await asyncio.wait_for(future, timeout_s or self.timeout_s)
            except TimeoutError:
                self._restart(pool, "a job ran past its time limit")
                raise BusyError(
                    f"the request took longer than {timeout_s or self.timeout_s:g} s of work "
                    "and was stopped"
                ) from None
            except BrokenProcessPool:
                self._restart(pool, "a worker died")
                raise MemoryError("the worker ran out of memory or died") from None
            except Exception as exc:  # noqa: BLE001
                # The job's own error, raised again here: its traceback then ends on a
                # `raise` (errors.py reads that as a deliberate refusal); the worker's
                # traceback stays in __cause__ for the log.
                raise exc.with_traceback(None)  # noqa: B904

    def _restart(self, pool: ProcessPoolExecutor, why: str) -> None:
        if pool is not self._pool:
            return  # another job already replaced it
        log.warning("worker pool restarted: %s", why)
        self.epoch += 1
        self._pool = self._new_pool()
        _kill(pool)

    def close(self) -> None:
        _kill(self._pool)


def _kill(pool: ProcessPoolExecutor) -> None:
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.kill()
