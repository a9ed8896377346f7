"""The session registry: who may touch a session, the in-memory cache of engine sessions,
and the order of work (engine, then store) that makes Rate durable before it answers.

Engine sessions are not thread-safe, so each session has an asyncio lock: calls about one
session run one at a time, calls about different sessions run in parallel on the
executor. A session not in the cache is restored lazily from the store by replaying its
ratings (base.restore), e.g. after a restart.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import secrets
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any, TypeVar

from .. import bvh
from ..engines import base, ga
from ..engines.base import Candidate, EngineSession
from ..library import Library
from . import convert
from .store import SessionRow, Store

T = TypeVar("T")


class NotFoundError(LookupError):
    """Unknown session / candidate (NOT_FOUND)."""


class PermissionDeniedError(Exception):
    """A session's secret is missing or wrong (PERMISSION_DENIED)."""


class ResourceExhaustedError(Exception):
    """A configured limit was reached (RESOURCE_EXHAUSTED)."""


class _Tainted(Exception):
    """The engine changed but the store write failed (carries the store's error)."""

    def __init__(self, error: BaseException) -> None:
        super().__init__(str(error))
        self.error = error


def secret_hash(secret: str) -> bytes:
    return hashlib.sha256(secret.encode("utf-8")).digest()


KEEP_WIRES = 2


@dataclass
class Loaded:
    row: SessionRow
    engine: EngineSession
    # Wire-ready candidates by (generation, max frame rate): what a viewer streams.
    wire: OrderedDict[tuple[int, float], list[convert.WireMotion]] = field(
        default_factory=OrderedDict
    )
    # The max_frame_rate of the session's last stream: Rate and Branch convert the next
    # generation at it, so the stream that follows finds it ready.
    stream_rate: float = 0.0

    def build(self, gen_id: int) -> list[Candidate]:
        """The generation's candidates. Blocking: call on the executor, under the
        session's lock."""
        return self.engine.candidates(gen_id)

    def wires(self, gen_id: int, max_frame_rate: float) -> list[convert.WireMotion]:
        """Blocking, like build(). The frame step is each candidate's own (retrieve
        mixes 120 and 30 fps clips)."""
        key = (gen_id, float(max_frame_rate))
        found = self.wire.get(key)
        if found is None:
            found = [
                convert.wire_motion(
                    c.motion, convert.frame_step(c.motion.frame_time, max_frame_rate)
                )
                for c in self.build(gen_id)
            ]
            self.wire[key] = found
            while len(self.wire) > KEEP_WIRES:
                self.wire.popitem(last=False)
        else:
            self.wire.move_to_end(key)
        return found


class Sessions:
    def __init__(
        self,
        library: Library,
        store: Store,
        executor: Executor,
        *,
        max_sessions: int = 1000,
        cache_size: int = 128,
    ) -> None:
        self.library = library
        self.store = store
        self.executor = executor
        self.max_sessions = max_sessions
        self.cache_size = cache_size
        self._cache: OrderedDict[str, Loaded] = OrderedDict()
        self._locks: dict[str, asyncio.Lock] = {}
        self._create_lock = asyncio.Lock()

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self.executor, fn, *args)

    def lock(self, session_id: str) -> asyncio.Lock:
        return self._locks.setdefault(session_id, asyncio.Lock())

    # ------------------------------------------------------------ access

    async def authorise(self, session_id: str, secret: str) -> SessionRow:
        if not session_id:
            raise ValueError("session_id is empty")
        loaded = self._cache.get(session_id)
        row = loaded.row if loaded is not None else await self.run(self.store.row, session_id)
        if row is None:
            raise NotFoundError(f"no session {session_id!r} (deleted, or never created here)")
        # Constant time: a client must not learn a secret byte by byte from timings.
        if not hmac.compare_digest(secret_hash(secret), row.secret_sha256):
            raise PermissionDeniedError(
                f"wrong or missing secret for session {session_id!r}; use the secret "
                "CreateSession returned"
            )
        return row

    async def _loaded(self, row: SessionRow) -> Loaded:
        """The session's engine, restored from the store if needed. Call under its lock."""
        loaded = self._cache.get(row.id)
        if loaded is not None:
            self._cache.move_to_end(row.id)
            return loaded
        state = await self.run(self.store.state, row.id)
        try:
            engine = await self.run(base.restore, row.kind, self.library, state)
        except (ValueError, KeyError) as exc:
            raise ga.PreconditionError(f"session {row.id!r} cannot be restored: {exc}") from exc
        loaded = Loaded(row, engine)
        self._remember(loaded)
        return loaded

    def _remember(self, loaded: Loaded) -> None:
        self._cache[loaded.row.id] = loaded
        self._cache.move_to_end(loaded.row.id)
        while len(self._cache) > self.cache_size:
            victim = next((k for k in self._cache if not self.lock(k).locked()), None)
            if victim is None:
                break
            del self._cache[victim]

    def forget(self, session_id: str) -> None:
        self._cache.pop(session_id, None)

    # ------------------------------------------------------------ operations

    async def create(
        self, kind: str, options: dict[str, Any], ga_overrides: dict[str, Any], seed: int | None
    ) -> tuple[Loaded, str]:
        if seed is None:
            seed = secrets.randbits(63)
        async with self._create_lock:
            if await self.run(self.store.count) >= self.max_sessions:
                raise ResourceExhaustedError(
                    f"this server holds its limit of {self.max_sessions} sessions; delete "
                    "some (DeleteSession) or start it with a larger --max-sessions"
                )
            engine = await self.run(base.create, kind, self.library, options, ga_overrides, seed)
            session_id = secrets.token_urlsafe(16)
            secret = secrets.token_urlsafe(32)
            state = engine.state()
            created = await self.run(
                self.store.create, session_id, kind, secret_hash(secret), state
            )
        row = SessionRow(session_id, kind, secret_hash(secret), created, int(engine.seed))
        loaded = Loaded(row, engine)
        self._remember(loaded)
        return loaded, secret

    async def get(self, session_id: str, secret: str) -> Loaded:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            return await self._loaded(row)

    async def delete(self, session_id: str, secret: str) -> None:
        await self.authorise(session_id, secret)
        async with self.lock(session_id):
            await self.run(self.store.delete, session_id)
            self.forget(session_id)
        self._locks.pop(session_id, None)

    async def candidates(
        self, session_id: str, secret: str, generation_id: int | None, max_frame_rate: float = 0
    ) -> tuple[Loaded, int, list[Candidate], list[convert.WireMotion]]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            gen_id = loaded.engine.evolution.current if generation_id is None else generation_id

            def prepare() -> tuple[list[Candidate], list[convert.WireMotion]]:
                return loaded.build(gen_id), loaded.wires(gen_id, max_frame_rate)

            loaded.stream_rate = max_frame_rate

            cands, wires = await self.run(prepare)
            return loaded, gen_id, cands, wires

    async def rate(
        self, session_id: str, secret: str, generation_id: int, ratings: list[Any]
    ) -> tuple[Loaded, int, list[str]]:
        """Rate, store (committed), then build and convert the next generation, which the
        client streams right after: one job on the executor, so a Rate waits in the
        executor's queue once, not once per step behind every other session's steps."""
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            engine = loaded.engine

            def work() -> tuple[int, list[str]]:
                new_id = engine.rate(generation_id, ratings)
                self._store_or_taint(session_id, engine, [generation_id, new_id])
                return new_id, self._prepared(loaded, new_id)

            new_id, labels = await self._engine_job(session_id, work)
            return loaded, new_id, labels

    async def branch(
        self, session_id: str, secret: str, generation_id: int
    ) -> tuple[Loaded, int, list[str]]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            engine = loaded.engine

            def work() -> tuple[int, list[str]]:
                new_id = engine.branch(generation_id)
                self._store_or_taint(session_id, engine, [new_id])
                return new_id, self._prepared(loaded, new_id)

            new_id, labels = await self._engine_job(session_id, work)
            return loaded, new_id, labels

    def _store_or_taint(self, session_id: str, engine: EngineSession, gens: list[int]) -> None:
        try:
            self.store.update(session_id, engine.state(), gens)
        except BaseException as exc:
            raise _Tainted(exc) from exc

    @staticmethod
    def _prepared(loaded: Loaded, gen_id: int) -> list[str]:
        loaded.wires(gen_id, loaded.stream_rate)
        return [c.label for c in loaded.build(gen_id)]

    async def _engine_job(self, session_id: str, work: Callable[[], T]) -> T:
        try:
            return await self.run(work)
        except _Tainted as exc:
            # The engine changed in memory but the store did not: forget it, so the
            # next call replays what was stored.
            self.forget(session_id)
            raise exc.error from None
        except (ValueError, LookupError, ga.PreconditionError):
            raise  # refused before anything changed
        except BaseException:
            self.forget(session_id)
            raise

    async def export(
        self, session_id: str, secret: str, generation_id: int, index: int
    ) -> tuple[str, str]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            cands = await self.run(loaded.build, generation_id)
        if not 0 <= index < len(cands):
            raise NotFoundError(
                f"generation {generation_id} has candidates 0..{len(cands) - 1}, not {index}"
            )
        text = await self.run(bvh.export_text, cands[index].motion)
        return f"{row.kind}-{session_id[:8]}-g{generation_id}-c{index}.bvh", text

    async def labels(self, loaded: Loaded, gen_id: int) -> list[str]:
        async with self.lock(loaded.row.id):
            cands = await self.run(loaded.build, gen_id)
        return [c.label for c in cands]
