"""The engine hosts, seen from the server: which host holds a session, and calls to it.

Each host is one worker process (workers.Worker) running engine_host.py: calls to one
host run one at a time, in order; different hosts run in parallel on different cores.
A session always goes to the same host (its id's hash), so its engine stays warm there.
A host's queue is bounded (a full one answers UNAVAILABLE "busy, retry"), its memory is
capped and each call has a time limit; a host that dies or overruns is replaced, and its
sessions are restored from the store on their next call.

Two lanes per host, so that one client's heavy request never holds up the others: a
host's light lane is the process above, and takes calls of at most LIGHT_WORK
joint-frames (a few tenths of a second of a core); a session whose one generation is
more (its engine's work estimates: one generation, EngineSession.work, or its
preparation there, setup_work), or a library motion longer than that, is found
OverBound there before any of that work starts (engines.base.bounded) and goes to the
host's heavy lane: a second process, started when first needed, at a lower priority,
and ended when it holds no heavy session. Heavy work then waits only for other heavy
work; a Rate in the light lane waits at most for another light call.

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

from ..engines.base import MAX_GENERATION_JOINT_FRAMES, OverBound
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
#: The most joint-frames one call in a light lane builds: 1/16 of what one generation may
#: (about 0.4 s of a quiet core). Default sessions on the bundled library need a tenth of
#: it; an Edit of a long upload, or population 64, goes to the heavy lane.
LIGHT_WORK = MAX_GENERATION_JOINT_FRAMES // 16
#: The heavy lanes' niceness: on a busy machine light work gets the cores first.
HEAVY_NICE = 5
#: One step of warming an engine in a host (warm_engine): a call that arrives while a
#: step runs waits at most about this long.
WARM_STEP_S = 0.05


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

        def lane(work_limit: int, nice: int) -> Worker:
            return Worker(
                queue=QUEUE,
                memory_bytes=memory_bytes,
                timeout_s=CALL_TIMEOUT_S,
                nice=nice,
                setup=engine_host.start,
                setup_args=(library.recipe(), per_host, self.spool_prefix, work_limit),
                busy_message="the server is busy (too many requests waiting for their "
                "sessions' engine work); retry in a few seconds",
            )

        # Lane i is host i's light lane, lane count + i its heavy lane.
        self._lanes = [lane(LIGHT_WORK, 0) for _ in range(self.count)]
        self._lanes += [lane(0, HEAVY_NICE) for _ in range(self.count)]
        # Sessions that live in their host's heavy lane (found OverBound by the light one).
        self._heavy: set[str] = set()
        # Per lane: (process epoch, library changes it has replayed).
        self._synced: list[tuple[int, int]] = [(0, 0)] * len(self._lanes)
        # Creations under way, one at a time per engine and lane (create).
        self._creating: dict[tuple[str, int], asyncio.Lock] = {}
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

    def lane(self, session_id: str) -> int:
        """The lane a session's calls go to now."""
        host = self.of(session_id)
        return host + self.count if session_id in self._heavy else host

    async def call(self, host: int, method: str, *args: Any) -> Any:
        """`Host.<method>(*args)` on `host`: in its light lane, or its heavy one if the
        light one finds the work heavy (a long library motion)."""
        try:
            return await self._run(host, method, args)
        except OverBound:
            pass
        try:
            return await self._run(host + self.count, method, args)
        finally:
            self._rest(host)

    async def session(self, session_id: str, method: str, *args: Any) -> Any:
        """`Host.<method>(session_id, *args)` in the session's lane; one the light lane
        finds heavy (restoring it after a restart) lives in the heavy lane from then on."""
        try:
            return await self._run(self.lane(session_id), method, (session_id, *args))
        except OverBound:
            self._heavy.add(session_id)
        return await self._run(self.lane(session_id), method, (session_id, *args))

    async def create(self, session_id: str, kind: str, *args: Any) -> Any:
        """`Host.create`, one creation at a time per engine and lane: a cold cache
        (tables, indexes) is then built once there, and a burst of creations leaves
        room between them for the lane's other calls. A heavy one waits only for the
        heavy lane's creations."""
        host = self.of(session_id)
        async with self._creating.setdefault((kind, host), asyncio.Lock()):
            try:
                return await self._run(host, "create", (session_id, kind, *args))
            except OverBound:
                self._heavy.add(session_id)
        try:
            async with self._creating.setdefault((kind, host + self.count), asyncio.Lock()):
                return await self._run(host + self.count, "create", (session_id, kind, *args))
        except BaseException:
            self._heavy.discard(session_id)
            self._rest(host)
            raise

    async def _run(self, lane: int, method: str, args: tuple[Any, ...], gated: bool = True) -> Any:
        if gated and self.gate is not None:
            await self.gate()
        process = self._lanes[lane]
        epoch = process.epoch
        synced_epoch, synced = self._synced[lane]
        seen = synced if synced_epoch == epoch else 0  # a new process replays them all
        version = self.library.version
        result = await process.run(engine_host.call, self.library.changes_since(seen), method, args)
        if process.epoch == epoch:
            synced_epoch, synced = self._synced[lane]
            self._synced[lane] = (epoch, max(version, synced if synced_epoch == epoch else 0))
        return unspool(result)

    def _rest(self, host: int) -> None:
        """End the host's heavy lane once it is idle and holds no heavy session: what
        its work took (gigabytes, for the heaviest) goes back to the system."""
        heavy = self._lanes[host + self.count]
        if heavy.pid is None or heavy.busy:
            return
        if any(self.of(s) == host for s in self._heavy):
            return
        heavy.recycle("it holds no heavy session")

    async def forget(self, session_id: str) -> None:
        host = self.of(session_id)
        if self._lanes[self.lane(session_id)].pid is not None:  # else it holds nothing
            try:
                await self.session(session_id, "forget")
            except Exception:  # noqa: BLE001 - a dead host holds nothing anyway
                pass
        if session_id in self._heavy:
            self._heavy.discard(session_id)
            self._rest(host)

    async def spawn(self) -> None:
        """Start every light lane's process now (its interpreter and engines: seconds
        under load), beside the server's own start; each loads its library copy when
        `warm` (or its first call) asks. Heavy lanes start when first needed."""
        await asyncio.gather(*(lane.run(engine_host.started) for lane in self._lanes[: self.count]))

    async def warm(self, gated: bool = True) -> None:
        """Have every light lane load its library copy (and the code its engines import
        where first used) now, not in its first call.
        gated=False: without waiting for the gate (the caller knows the library's
        snapshot is on disk, so the copies load from it beside the server's own)."""
        await asyncio.gather(
            *(self._run(host, "get_ready", (), gated) for host in range(self.count))
        )

    async def warm_engine(self, kind: str, options: dict[str, Any]) -> None:
        """Warm what `kind`'s sessions of `options` share (Host.warm) in every light
        lane, one short step at a time and only while the lane has no other call, so
        that a burst of CreateSessions finds it made and no Rate waits behind more than
        a step of it. A host replaced later starts cold again."""
        await asyncio.gather(*(self._warm_lane(h, kind, options) for h in range(self.count)))

    async def _warm_lane(self, host: int, kind: str, options: dict[str, Any]) -> None:
        lane = self._lanes[host]
        while True:
            while lane.busy:
                await asyncio.sleep(WARM_STEP_S)
            if await self._run(host, "warm", (kind, options, WARM_STEP_S)):
                return

    def close(self) -> None:
        for process in self._lanes:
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
