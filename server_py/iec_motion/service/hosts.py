"""The engine hosts, seen from the server: which host holds a session, and calls to it.

Each host is one worker process (workers.Worker) running engine_host.py: calls to one
host run one at a time, in order; different hosts run in parallel on different cores.
A session always goes to the same host (its id's hash), so its engine stays warm there.
A host's queue is bounded (a full one answers RESOURCE_EXHAUSTED "busy"), its memory is
capped and each call has a time limit; a host that dies or overruns is replaced, and its
sessions are restored from the store on their next call.

Every call carries the library changes that host has not seen (Library.changes_since),
so an upload is in every host before any session asks for it. Large wire forms come back
spooled in shared memory (engine_host.SpooledWire) and are read back here at once.
"""

from __future__ import annotations

import asyncio
import dataclasses
import hashlib
import os
from collections.abc import Awaitable, Callable
from typing import Any

from ..library import Library
from . import engine_host, wire_spool
from .engine_host import Shown
from .wire_spool import SpooledWire
from .workers import GiB, Worker

#: Each call's time limit. A generation takes milliseconds; restoring a long session or
#: building an uncached engine index takes seconds; past this the host is replaced.
CALL_TIMEOUT_S = 300.0
#: Calls waiting per host beyond the one running: a burst of users waits, a flood is
#: told to retry.
QUEUE = 256


def default_count() -> int:
    """One host per core the process may use (at least one)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, cores)


class EngineHosts:
    def __init__(
        self,
        library: Library,
        count: int = 0,
        cache_sessions: int = 1024,
        memory_bytes: int = 8 * GiB,
    ) -> None:
        self.library = library
        self.count = count if count > 0 else default_count()
        per_host = -(-cache_sessions // self.count)
        self.spool_prefix = wire_spool.prefix_for_this_server()
        wire_spool.sweep()
        self._hosts = [
            Worker(
                queue=QUEUE,
                memory_bytes=memory_bytes,
                timeout_s=CALL_TIMEOUT_S,
                nice=0,
                setup=engine_host.start,
                setup_args=(library.recipe(), per_host, self.spool_prefix),
                busy_message="the server is busy (too many requests waiting for their "
                "sessions' engine work); retry in a few seconds",
            )
            for _ in range(self.count)
        ]
        # Per host: (process epoch, library changes it has replayed).
        self._synced: list[tuple[int, int]] = [(0, 0)] * self.count
        self._next = 0
        # Awaited before every call: a host starts by loading its copy of the library,
        # which must not happen before the library is prepared (readiness.py); raises
        # Unavailable meanwhile.
        self.gate: Callable[[], Awaitable[None]] | None = None

    def of(self, session_id: str) -> int:
        """The host of a session: stable across restarts of the server."""
        return host_of(session_id, self.count)

    def any(self) -> int:
        """A host for work that belongs to no session (library motions): in turn."""
        self._next = (self._next + 1) % self.count
        return self._next

    async def call(self, host: int, method: str, *args: Any) -> Any:
        if self.gate is not None:
            await self.gate()
        process = self._hosts[host]
        epoch = process.epoch
        synced_epoch, synced = self._synced[host]
        seen = synced if synced_epoch == epoch else 0  # a new process replays them all
        version = self.library.version
        result = await process.run(engine_host.call, self.library.changes_since(seen), method, args)
        if process.epoch == epoch:
            synced_epoch, synced = self._synced[host]
            self._synced[host] = (epoch, max(version, synced if synced_epoch == epoch else 0))
        return unspool(result)

    async def session(self, session_id: str, method: str, *args: Any) -> Any:
        """`Host.<method>(session_id, *args)` on the session's host."""
        return await self.call(self.of(session_id), method, session_id, *args)

    async def forget(self, session_id: str) -> None:
        if self._hosts[self.of(session_id)].pid is None:
            return  # not started: it holds nothing
        try:
            await self.session(session_id, "forget")
        except Exception:  # noqa: BLE001 - a dead host holds nothing anyway
            pass

    async def warm(self) -> None:
        """Start every host now (loading the library copy), not on its first call."""
        await asyncio.gather(*(self.call(host, "forget", "") for host in range(self.count)))

    def close(self) -> None:
        for process in self._hosts:
            process.close()
        wire_spool.sweep(0.0)


def host_of(session_id: str, count: int) -> int:
    """Which of `count` hosts holds a session: a hash of its id."""
    digest = hashlib.blake2b(session_id.encode("utf-8"), digest_size=8).digest()
    return int.from_bytes(digest, "big") % count


def unspool(result: Any) -> Any:
    """A host's answer with every spooled wire form read back (and its file deleted)."""
    if isinstance(result, SpooledWire):
        return result.load()
    if isinstance(result, Shown):
        return dataclasses.replace(result, wires=[unspool(w) for w in result.wires])
    if isinstance(result, tuple):
        return tuple(unspool(x) for x in result)
    return result
