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


def secret_hash(secret: str) -> bytes:
    return hashlib.sha256(secret.encode("utf-8")).digest()


@dataclass
class Loaded:
    row: SessionRow
    engine: EngineSession
    # Wire-ready candidates of recently shown generations (small: the current one and
    # the one before, which is what a viewer streams).
    wire: OrderedDict[int, list[convert.WireMotion]] = field(default_factory=OrderedDict)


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
        self, session_id: str, secret: str, generation_id: int | None
    ) -> tuple[Loaded, int, list[Candidate], list[convert.WireMotion]]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            gen_id = loaded.engine.evolution.current if generation_id is None else generation_id
            cands, wires = await self._prepare(loaded, gen_id)
            return loaded, gen_id, cands, wires

    async def _prepare(
        self, loaded: Loaded, gen_id: int
    ) -> tuple[list[Candidate], list[convert.WireMotion]]:
        cands = await self.run(loaded.engine.candidates, gen_id)
        wires = loaded.wire.get(gen_id)
        if wires is None:
            wires = await self.run(lambda: [convert.wire_motion(c.motion) for c in cands])
            loaded.wire[gen_id] = wires
            while len(loaded.wire) > 2:
                loaded.wire.popitem(last=False)
        else:
            loaded.wire.move_to_end(gen_id)
        return cands, wires

    async def rate(
        self, session_id: str, secret: str, generation_id: int, ratings: list[Any]
    ) -> tuple[Loaded, int]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            engine = loaded.engine
            try:
                new_id = await self.run(engine.rate, generation_id, ratings)
                state = engine.state()
                await self.run(self.store.update, session_id, state, [generation_id, new_id])
            except (ValueError, LookupError, ga.PreconditionError):
                raise  # refused before anything changed
            except BaseException:
                # The engine may have changed in memory without the store: forget it, so
                # the next call replays what was stored.
                self.forget(session_id)
                raise
            # Build the next generation now: the client streams it right after.
            await self._prepare(loaded, new_id)
            return loaded, new_id

    async def branch(self, session_id: str, secret: str, generation_id: int) -> tuple[Loaded, int]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            try:
                new_id = await self.run(loaded.engine.branch, generation_id)
                await self.run(self.store.update, session_id, loaded.engine.state(), [new_id])
            except (ValueError, LookupError, ga.PreconditionError):
                raise
            except BaseException:
                self.forget(session_id)
                raise
            await self._prepare(loaded, new_id)
            return loaded, new_id

    async def export(
        self, session_id: str, secret: str, generation_id: int, index: int
    ) -> tuple[str, str]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            cands = await self.run(loaded.engine.candidates, generation_id)
        if not 0 <= index < len(cands):
            raise NotFoundError(
                f"generation {generation_id} has candidates 0..{len(cands) - 1}, not {index}"
            )
        text = await self.run(bvh.dumps, cands[index].motion)
        return f"{row.kind}-{session_id[:8]}-g{generation_id}-c{index}.bvh", text

    async def labels(self, loaded: Loaded, gen_id: int) -> list[str]:
        async with self.lock(loaded.row.id):
            cands = await self.run(loaded.engine.candidates, gen_id)
        return [c.label for c in cands]
