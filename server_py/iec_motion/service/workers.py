"""The service's one way to run work in another process: `Worker`, and `WorkerPool` of them.

Engine work, uploads and the library's preparation are Python and numpy that hold the
GIL. Run in the server's own process they would make every health check, stream and
Rate wait behind them, so all of it runs in worker processes, each one a `Worker`:

- spawned (gRPC's threads do not survive fork), killed by the kernel when the server
  dies, even by SIGKILL (`die_with_parent`), so no orphan keeps its memory;
- its address space capped (RLIMIT_AS): a job that would take the machine's memory gets
  MemoryError in its own process; a worker that dies takes only its calls down
  (WorkerLost, UNAVAILABLE "retry", to their callers) and is replaced on the next call;
- at a niceness (background preparation: 19, readiness.NICE), and optionally
  SCHED_IDLE;
- each call with a time limit: past it the process is replaced and the caller gets
  OverTimeError (RESOURCE_EXHAUSTED, "ask for less");
- a bounded queue: the next call past it is refused at once (BusyError: UNAVAILABLE,
  "retry") rather than queued without end;
- recycled before it grows (a pool's workers: after `max_jobs` calls, or once its
  resident memory passes `recycle_bytes`, while idle): a worker's heap keeps what its
  largest job took (a 16 MB upload peaks at gigabytes; glibc returns little of it);
- a progress channel: a job may report progress (`channel_progress()`, a Progress whose
  changes reach the caller's `progress` callback while the call runs).

A call is a length-prefixed pickle on a socket pair that the event loop reads and writes
itself: no helper threads between the loop and the worker (a ProcessPoolExecutor's take
the GIL from the loop at every call). Calls to one Worker run one at a time, in order;
`WorkerPool` runs up to `workers` at once, each on its own Worker.

Generic on purpose: any picklable top-level function can be called.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import multiprocessing
import os
import pickle
import socket
import struct
import threading
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

from ..errors import ResourceExhausted, Unavailable
from ..progress import Progress

log = logging.getLogger("iec_motion.service.workers")

T = TypeVar("T")
GiB = 1 << 30
_HEAD = struct.Struct("!Q")

#: What a worker reports while a call runs: (Progress method name, its arguments).
ProgressEvent = tuple[str, tuple[Any, ...]]
OnProgress = Callable[[str, tuple[Any, ...]], None]


class BusyError(Unavailable):
    """The worker's queue is full: not the request's fault, and not lasting (UNAVAILABLE,
    "retry in a few seconds", what gRPC's status guide names for a retry)."""


class OverTimeError(ResourceExhausted):
    """A job ran past its time limit and was stopped: more work than this server gives
    one request (RESOURCE_EXHAUSTED: ask for less)."""


class RemoteTraceback(Exception):
    """The worker's traceback of an error, kept as the error's __cause__ for the log."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class WorkerLost(Unavailable):
    """The worker process ended (killed, or the machine out of memory) with the call in
    flight. Not the request's fault: the worker is replaced, and the same request again
    is answered (a request too big for a worker gets MemoryError inside it instead)."""

    def __init__(self, what: str = "the request") -> None:
        super().__init__(
            f"the worker process running {what} stopped (killed, or the machine ran out "
            "of memory) and was replaced; retry the request"
        )


class WorkerDiedError(Exception):
    """The worker process ended (killed, out of memory) with this call in flight."""


# ---------------------------------------------------------------- the worker's side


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


def init_worker(
    memory_bytes: int,
    nice: int,
    setup: Callable[..., None] | None,
    setup_args: tuple[Any, ...],
    idle: bool = False,
) -> None:
    """A worker process's limits, then its own setup (e.g. loading a library copy)."""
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
            os.nice(nice)
    except OSError:  # pragma: no cover
        pass
    if idle:
        # Background preparation: at nice 10 alone it still took a tenth of a contended
        # core, and other sessions' Rate p99 rose 30-160 %.
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except (AttributeError, OSError):  # not Linux: the niceness alone
            pass
    if setup is not None:
        setup(*setup_args)


def warm_worker() -> int:
    from .. import bvh  # noqa: F401 - imports numpy: the slow part of a start

    return os.getpid()


class _Channel:
    """The worker's end of the socket, shared by answers and progress reports."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.call_id = -1
        self._lock = threading.Lock()  # a job's own threads may report too

    def send(self, message: tuple[Any, ...]) -> None:
        try:
            data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - an answer that does not pickle
            error = RuntimeError(f"the worker's answer could not be sent ({type(exc).__name__})")
            data = pickle.dumps((message[0], "err", error, traceback.format_exc()))
        with self._lock:
            self.sock.sendall(_HEAD.pack(len(data)))
            self.sock.sendall(data)


_CHANNEL: _Channel | None = None


class _ChannelProgress(Progress):
    """A Progress in a worker whose every change goes to the caller, as it happens."""

    def __init__(self, channel: _Channel) -> None:
        super().__init__()
        self._channel = channel

    def _send(self, method: str, *args: Any) -> None:
        self._channel.send((self._channel.call_id, "progress", (method, args), ""))

    def start(self, name: str, total: int = 0, message: str = "") -> None:
        self._send("start", name, total, message)

    def advance(self, name: str, n: int = 1, message: str | None = None) -> None:
        self._send("advance", name, n, message)

    def finish(self, name: str, message: str = "") -> None:
        self._send("finish", name, message)

    def fail(self, name: str, message: str) -> None:
        self._send("fail", name, message)


def channel_progress() -> Progress:
    """In a job: a Progress whose changes reach the caller's `progress` callback (a
    plain Progress when not running in a worker)."""
    return _ChannelProgress(_CHANNEL) if _CHANNEL is not None else Progress()


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        k = sock.recv_into(view[got:])
        if k == 0:
            return None  # the server closed its end: time to go
        got += k
    return bytes(buf)


def _worker_main(sock: socket.socket, init_args: tuple[Any, ...]) -> None:
    global _CHANNEL
    init_worker(*init_args)
    channel = _CHANNEL = _Channel(sock)
    with sock:
        while True:
            head = _recv_exact(sock, _HEAD.size)
            if head is None:
                return
            body = _recv_exact(sock, _HEAD.unpack(head)[0])
            if body is None:
                return
            call_id, fn, args = pickle.loads(body)
            channel.call_id = call_id
            try:
                answer: tuple[Any, ...] = (call_id, "ok", fn(*args), "")
            except BaseException as exc:  # noqa: BLE001 - every error goes back
                answer = (call_id, "err", exc, traceback.format_exc())
            channel.send(answer)


# ---------------------------------------------------------------- the server's side


class Worker:
    """One worker process, called from the event loop."""

    def __init__(
        self,
        queue: int = 4,
        memory_bytes: int = 0,
        timeout_s: float = 120.0,
        *,
        nice: int = 0,
        idle: bool = False,
        setup: Callable[..., None] | None = None,
        setup_args: tuple[Any, ...] = (),
        busy_message: str = "the server is busy; retry in a few seconds",
    ) -> None:
        self.timeout_s = timeout_s
        self.busy_message = busy_message
        self._init_args = (memory_bytes, nice, setup, setup_args, idle)
        # Bumped whenever the process is replaced: whatever it held is gone.
        self.epoch = 0
        self._slots = asyncio.Semaphore(1 + max(0, queue))
        self._ids = itertools.count()
        self._pending: dict[int, asyncio.Future[tuple[str, Any, str]]] = {}
        self._progress: dict[int, OnProgress] = {}
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reading: asyncio.Task[None] | None = None
        self._starting = asyncio.Lock()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def busy(self) -> bool:
        """A call is running or waiting."""
        return bool(self._pending)

    async def _started(self) -> asyncio.StreamWriter:
        async with self._starting:
            if self._proc is not None and not self._proc.is_alive():
                # Died while idle (killed, out of memory): nothing of this call ran yet.
                self._replace("the worker had died")
            if self._writer is None:
                ctx = multiprocessing.get_context("spawn")  # gRPC's threads do not fork
                mine, theirs = socket.socketpair()
                proc = ctx.Process(target=_worker_main, args=(theirs, self._init_args))
                proc.start()
                theirs.close()
                reader, writer = await asyncio.open_unix_connection(sock=mine)
                self._proc, self._writer = proc, writer
                self._reading = asyncio.get_running_loop().create_task(self._read(reader, proc))
            return self._writer

    async def _read(
        self, reader: asyncio.StreamReader, proc: multiprocessing.process.BaseProcess
    ) -> None:
        """Hand each answer to its caller (and each report to its callback), until the
        worker's end closes."""
        try:
            while True:
                head = await reader.readexactly(_HEAD.size)
                body = await reader.readexactly(_HEAD.unpack(head)[0])
                call_id, tag, value, tb = pickle.loads(body)
                if tag == "progress":
                    on_progress = self._progress.get(call_id)
                    if on_progress is not None:
                        try:
                            on_progress(*value)
                        except Exception:  # noqa: BLE001 - a report must not end the reader
                            log.exception("a progress callback failed")
                    continue
                future = self._pending.pop(call_id, None)
                if future is not None and not future.done():
                    future.set_result((tag, value, tb))
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        except Exception:  # noqa: BLE001 - an answer that does not unpickle here
            log.exception("reading the worker's answers failed")
        if proc is self._proc:
            self._replace("the worker died")

    def _replace(self, why: str, *, quiet: bool = False) -> None:
        """Kill the process; the next call starts a fresh one. Calls in flight fail."""
        if self._proc is None:
            return
        (log.info if quiet else log.warning)("worker process replaced: %s", why)
        self.epoch += 1
        pending, self._pending = self._pending, {}
        for future in pending.values():
            if not future.done():
                future.set_exception(WorkerDiedError(why))
        self._end()

    def _end(self) -> None:
        """Close the socket and kill the process, if there is one."""
        proc, writer = self._proc, self._writer
        self._proc = self._writer = None
        if writer is not None:
            writer.close()
        if proc is not None:
            if proc.is_alive():
                proc.kill()
            proc.join(timeout=1.0)

    async def warm(self) -> None:
        try:
            await self.run(warm_worker)
        except Exception:  # noqa: BLE001 - only a head start; the first call starts it
            log.warning("warming the worker failed", exc_info=True)

    async def run(
        self,
        fn: Callable[..., T],
        *args: Any,
        timeout_s: float | None = None,
        progress: OnProgress | None = None,
    ) -> T:
        """`fn(*args)` in the worker. `progress(method, args)`: each change the job
        reports through channel_progress()."""
        if self._slots.locked():
            raise BusyError(self.busy_message)
        limit = timeout_s or self.timeout_s
        async with self._slots:
            writer = await self._started()
            call_id = next(self._ids)
            future: asyncio.Future[tuple[str, Any, str]] = (
                asyncio.get_running_loop().create_future()
            )
            self._pending[call_id] = future
            if progress is not None:
                self._progress[call_id] = progress
            body = pickle.dumps((call_id, fn, args), protocol=pickle.HIGHEST_PROTOCOL)
            try:
                writer.write(_HEAD.pack(len(body)))
                writer.write(body)
                await writer.drain()
                tag, value, tb = await asyncio.wait_for(asyncio.shield(future), limit)
            except TimeoutError:
                self._replace("a job ran past its time limit")
                raise OverTimeError(
                    f"the request took longer than {limit:g} s of work and was stopped; "
                    "ask for less (a smaller population, a shorter motion)"
                ) from None
            except (WorkerDiedError, ConnectionError):
                self._replace("the worker died")
                raise WorkerLost() from None
            finally:
                self._pending.pop(call_id, None)
                self._progress.pop(call_id, None)
            if tag == "ok":
                return value
            # The job's own error; the worker's traceback stays in __cause__ for the log.
            raise value from RemoteTraceback(tb)

    def recycle(self, why: str) -> None:
        """Replace the (idle) process: the next call starts a fresh one."""
        self._replace(f"recycled ({why})", quiet=True)

    def close(self) -> None:
        if self._reading is not None:
            self._reading.cancel()
        self._end()


class WorkerPool:
    """Up to `workers` jobs at once, each on its own Worker; `queue` more wait, and the
    next one is refused at once (BusyError)."""

    def __init__(
        self,
        workers: int = 1,
        queue: int = 4,
        memory_bytes: int = 4 * GiB,
        timeout_s: float = 120.0,
        *,
        nice: int = 5,
        idle: bool = False,
        setup: Callable[..., None] | None = None,
        setup_args: tuple[Any, ...] = (),
        busy_message: str = "the server is busy with other heavy requests (uploads); retry "
        "in a few seconds",
        max_jobs: int = 16,
        recycle_bytes: int = 1 * GiB,
    ) -> None:
        self.max_jobs = max_jobs
        self.recycle_bytes = recycle_bytes
        self._jobs: dict[int, int] = {}  # per worker (its index): calls since it started
        self._warming: set[asyncio.Task[None]] = set()
        self.workers = [
            Worker(
                0,
                memory_bytes,
                timeout_s,
                nice=nice,
                idle=idle,
                setup=setup,
                setup_args=setup_args,
                busy_message=busy_message,
            )
            for _ in range(max(1, workers))
        ]
        self.busy_message = busy_message
        self._slots = asyncio.Semaphore(len(self.workers) + max(0, queue))
        self._idle: asyncio.Queue[Worker] = asyncio.Queue()
        for worker in self.workers:
            self._idle.put_nowait(worker)

    @property
    def epoch(self) -> int:
        """Bumped whenever one of the processes is replaced."""
        return sum(w.epoch for w in self.workers)

    async def warm(self) -> None:
        await asyncio.gather(*(self._warm_one() for _ in self.workers))

    async def _warm_one(self) -> None:
        """Warm an idle worker, out of the idle queue meanwhile: a call that comes then
        waits for it (in the pool's queue) instead of finding it busy and refused."""
        worker = await self._idle.get()
        try:
            await worker.warm()
        finally:
            self._idle.put_nowait(worker)

    async def run(
        self,
        fn: Callable[..., T],
        *args: Any,
        timeout_s: float | None = None,
        progress: OnProgress | None = None,
    ) -> T:
        if self._slots.locked():
            raise BusyError(self.busy_message)
        async with self._slots:
            worker = await self._idle.get()
            try:
                return await worker.run(fn, *args, timeout_s=timeout_s, progress=progress)
            finally:
                if self._recycle(worker):
                    # Back in the idle queue once warm (the next call waits for it).
                    task = asyncio.get_running_loop().create_task(self._rewarm(worker))
                    self._warming.add(task)
                    task.add_done_callback(self._warming.discard)
                else:
                    self._idle.put_nowait(worker)

    def _recycle(self, worker: Worker) -> bool:
        """Replace an idle worker's process once it did `max_jobs` calls or holds more
        than `recycle_bytes` (True: replaced; the new one is to be warmed now, not by the
        next upload)."""
        key = self.workers.index(worker)
        self._jobs[key] = self._jobs.get(key, 0) + 1
        pid = worker.pid
        if worker.busy or pid is None:
            return False
        if self._jobs[key] >= self.max_jobs:
            why = f"after {self._jobs[key]} jobs"
        elif resident_bytes(pid) > self.recycle_bytes:
            why = "its memory had grown"
        else:
            return False
        self._jobs[key] = 0
        worker.recycle(why)
        return True

    async def _rewarm(self, worker: Worker) -> None:
        try:
            await worker.warm()
        finally:
            self._idle.put_nowait(worker)

    def close(self) -> None:
        for worker in self.workers:
            worker.close()


def resident_bytes(pid: int) -> int:
    """A process's resident memory (Linux; 0 where it cannot be read)."""
    try:
        with open(f"/proc/{pid}/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0
