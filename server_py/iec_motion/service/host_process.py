"""One worker process called straight from the event loop: no threads in between.

The engine hosts take a call per Rate and per stream, a hundred a second under load.
Through a ProcessPoolExecutor each call crosses two helper threads (its queue feeder and
its result manager) that take the GIL from the event loop; the loop then waits for them
to hand it back, up to the interpreter's switch interval (5 ms) a call, and every other
client waits with it. Here a call is a length-prefixed pickle on a socket pair that the
event loop reads and writes itself.

What it keeps from workers.WorkerPool: the same interface (`run`, `warm`, `close`,
`epoch`), a bounded queue (the next call is refused, BusyError), the capped address space
and the niceness of the worker (workers.init_worker), a time limit per call (the process
is replaced), and a worker that dies is replaced on the next call (its calls in flight
get MemoryError, as a pool's do). Calls run one at a time, in the order they were sent.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import multiprocessing
import pickle
import socket
import struct
import traceback
from collections.abc import Callable
from typing import Any, TypeVar

from .workers import BusyError, init_worker, warm_worker

log = logging.getLogger("iec_motion.service.host_process")

T = TypeVar("T")
_HEAD = struct.Struct("!Q")


class RemoteTraceback(Exception):
    """The worker's traceback of an error, kept as the error's __cause__ for the log."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class WorkerDiedError(Exception):
    """The worker process ended (killed, out of memory) with this call in flight."""


# ---------------------------------------------------------------- the worker's side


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


def _send(sock: socket.socket, data: bytes) -> None:
    sock.sendall(_HEAD.pack(len(data)))
    sock.sendall(data)


def _reply(call_id: int, fn: Callable[..., Any], args: tuple[Any, ...]) -> bytes:
    try:
        answer: tuple[Any, ...] = (call_id, True, fn(*args), "")
    except BaseException as exc:  # noqa: BLE001 - every error goes back to the caller
        answer = (call_id, False, exc, traceback.format_exc())
    try:
        return pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001 - an answer that does not pickle
        error = RuntimeError(f"the worker's answer could not be sent ({type(exc).__name__})")
        return pickle.dumps((call_id, False, error, traceback.format_exc()))


def _worker_main(sock: socket.socket, init_args: tuple[Any, ...]) -> None:
    init_worker(*init_args)
    with sock:
        while True:
            head = _recv_exact(sock, _HEAD.size)
            if head is None:
                return
            body = _recv_exact(sock, _HEAD.unpack(head)[0])
            if body is None:
                return
            call_id, fn, args = pickle.loads(body)
            _send(sock, _reply(call_id, fn, args))


# ---------------------------------------------------------------- the server's side


class HostProcess:
    def __init__(
        self,
        queue: int = 4,
        memory_bytes: int = 0,
        timeout_s: float = 120.0,
        *,
        nice: int = 0,
        setup: Callable[..., None] | None = None,
        setup_args: tuple[Any, ...] = (),
        busy_message: str = "the server is busy; retry in a few seconds",
    ) -> None:
        self.timeout_s = timeout_s
        self.busy_message = busy_message
        self._init_args = (memory_bytes, nice, setup, setup_args)
        # Bumped whenever the process is replaced: whatever it held is gone.
        self.epoch = 0
        self._slots = asyncio.Semaphore(1 + max(0, queue))
        self._ids = itertools.count()
        self._pending: dict[int, asyncio.Future[tuple[bool, Any, str]]] = {}
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reading: asyncio.Task[None] | None = None
        self._starting = asyncio.Lock()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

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
        """Hand each answer to its caller, until the worker's end closes."""
        try:
            while True:
                head = await reader.readexactly(_HEAD.size)
                body = await reader.readexactly(_HEAD.unpack(head)[0])
                call_id, ok, value, tb = pickle.loads(body)
                future = self._pending.pop(call_id, None)
                if future is not None and not future.done():
                    future.set_result((ok, value, tb))
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        except Exception:  # noqa: BLE001 - an answer that does not unpickle here
            log.exception("reading the worker's answers failed")
        if proc is self._proc:
            self._replace("the worker died")

    def _replace(self, why: str) -> None:
        """Kill the process; the next call starts a fresh one. Calls in flight fail."""
        if self._proc is None:
            return
        log.warning("worker process replaced: %s", why)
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

    async def run(self, fn: Callable[..., T], *args: Any, timeout_s: float | None = None) -> T:
        if self._slots.locked():
            raise BusyError(self.busy_message)
        limit = timeout_s or self.timeout_s
        async with self._slots:
            writer = await self._started()
            call_id = next(self._ids)
            future: asyncio.Future[tuple[bool, Any, str]] = (
                asyncio.get_running_loop().create_future()
            )
            self._pending[call_id] = future
            body = pickle.dumps((call_id, fn, args), protocol=pickle.HIGHEST_PROTOCOL)
            try:
                writer.write(_HEAD.pack(len(body)))
                writer.write(body)
                await writer.drain()
                ok, value, tb = await asyncio.wait_for(asyncio.shield(future), limit)
            except TimeoutError:
                self._replace("a job ran past its time limit")
                raise BusyError(
                    f"the request took longer than {limit:g} s of work and was stopped"
                ) from None
            except (WorkerDiedError, ConnectionError):
                self._replace("the worker died")
                raise MemoryError("the worker ran out of memory or died") from None
            finally:
                self._pending.pop(call_id, None)
            if ok:
                return value
            # The job's own error, raised again here: its traceback then ends on a
            # `raise` (errors.py reads that as a deliberate refusal); the worker's
            # traceback stays in __cause__ for the log.
            raise value from RemoteTraceback(tb)

    def close(self) -> None:
        if self._reading is not None:
            self._reading.cancel()
        self._end()
