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
import time
from collections import Counter, OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any, TypeVar

from .. import bvh
from ..engines import base, ga
from ..engines.base import Candidate, EngineSession
from ..library import Library
from . import convert, limits
from .store import SessionRow, Store

T = TypeVar("T")


class NotFoundError(LookupError):
    """Unknown session / candidate (NOT_FOUND)."""


class PermissionDeniedError(Exception):
    """A session's secret is missing or wrong (PERMISSION_DENIED)."""


class ResourceExhaustedError(Exception):
    """A configured limit was reached (RESOURCE_EXHAUSTED)."""


class DeadlineError(Exception):
    """The client's deadline passed before the work was stored (DEADLINE_EXCEEDED)."""


class _Tainted(Exception):
    """The engine changed but the store write failed (carries the store's error)."""

    def __init__(self, error: BaseException) -> None:
        super().__init__(str(error))
        self.error = error


def secret_hash(secret: str) -> bytes:
    return hashlib.sha256(secret.encode("utf-8")).digest()


KEEP_WIRES = 2
MAX_CREATE_WAITING = 256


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
        max_sessions_per_client: int = 250,
        cache_size: int = 128,
    ) -> None:
        self.library = library
        self.store = store
        self.executor = executor
        self.max_sessions = max_sessions
        self.max_sessions_per_client = max_sessions_per_client
        self.cache_size = cache_size
        self._touched: dict[str, float] = {}
        self._create_waiting = 0
        self._reserved: Counter[str] = Counter()  # creations under way, by owner
        self._kind_locks: dict[str, asyncio.Lock] = {}
        self._cache: OrderedDict[str, Loaded] = OrderedDict()
        self._locks: dict[str, asyncio.Lock] = {}
        self._create_lock = asyncio.Lock()

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self.executor, fn, *args)

    def lock(self, session_id: str) -> asyncio.Lock:
        return self._locks.setdefault(session_id, asyncio.Lock())

    # ------------------------------------------------------------ access

    async def authorise(self, session_id: str, secret: str, owner: str | None = None) -> SessionRow:
        """The session's row if `secret` is its secret. `owner`: an identity allowed in
        without the secret (a token client's own session, or an admin's "*")."""
        if not session_id:
            raise ValueError("session_id is empty")
        # Ids this server issues are 22 characters: a longer one is unknown without a
        # lookup, and is never quoted back whole.
        if len(session_id) > limits.MAX_TEXT_CHARS or len(secret) > limits.MAX_TEXT_CHARS:
            raise NotFoundError(f"no session {limits.excerpt(session_id)}")
        loaded = self._cache.get(session_id)
        row = loaded.row if loaded is not None else await self.run(self.store.row, session_id)
        if row is None:
            raise NotFoundError(
                f"no session {limits.excerpt(session_id)} (deleted, expired, or never created here)"
            )
        if not secret and owner is not None and (owner == "*" or owner == row.owner):
            return row
        # Constant time: a client must not learn a secret byte by byte from timings.
        if not hmac.compare_digest(secret_hash(secret), row.secret_sha256):
            raise PermissionDeniedError(
                f"wrong or missing secret for session {limits.excerpt(session_id)}; use the "
                "secret CreateSession returned"
            )
        self._touch(row.id)
        return row

    def _touch(self, session_id: str) -> None:
        """Note a use for idle expiry; stored at most once an hour a session."""
        now = time.time()
        if now - self._touched.get(session_id, 0.0) < 3600:
            return
        self._touched[session_id] = now
        if len(self._touched) > 100_000:
            self._touched.clear()
        self.executor.submit(self.store.touch, session_id, now)

    async def expire(self, idle_seconds: float) -> list[str]:
        """Delete sessions idle longer than `idle_seconds` (not those in use now)."""
        gone = await self.run(self.store.expire, time.time() - idle_seconds)
        for session_id in gone:
            self.forget(session_id)
            self._locks.pop(session_id, None)
        return gone

    async def owned(self, owner: str, limit: int) -> list[SessionRow]:
        return await self.run(self.store.owned, owner, limit)

    def referenced_motions(self) -> set[str]:
        """Library ids any stored session was made from (blocking: the executor)."""
        out: set[str] = set()
        for head in self.store.heads():
            options = head.get("engine_options", {})
            for key in ("motion_ids", "entries"):
                value = options.get(key)
                if isinstance(value, list):
                    out.update(str(v) for v in value)
            if isinstance(options.get("motion_id"), str):
                out.add(options["motion_id"])
        return out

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
        self,
        kind: str,
        options: dict[str, Any],
        ga_overrides: dict[str, Any],
        seed: int | None,
        owner: str = "",
    ) -> tuple[Loaded, str]:
        if seed is None:
            seed = secrets.randbits(63)
        # Creations run one at a time; a bounded queue of them, not an unbounded one.
        if self._create_waiting >= MAX_CREATE_WAITING:
            raise ResourceExhaustedError(
                f"{MAX_CREATE_WAITING} sessions are being created already; retry in a moment"
            )
        self._create_waiting += 1
        try:
            return await self._create(kind, options, ga_overrides, seed, owner)
        finally:
            self._create_waiting -= 1

    async def _create(
        self,
        kind: str,
        options: dict[str, Any],
        ga_overrides: dict[str, Any],
        seed: int,
        owner: str,
    ) -> tuple[Loaded, str]:
        async with self._create_lock:  # the quota check and a reservation, nothing slow
            held = await self.run(self.store.count_owned, owner) + self._reserved[owner]
            if held >= self.max_sessions_per_client:
                raise ResourceExhaustedError(
                    f"this client holds its limit of {self.max_sessions_per_client} sessions; "
                    "delete some (DeleteSession; ListSessions with no refs lists a token "
                    "client's own) or wait for idle ones to expire"
                )
            if await self.run(self.store.count) + sum(self._reserved.values()) >= (
                self.max_sessions
            ):
                raise ResourceExhaustedError(
                    f"this server holds its limit of {self.max_sessions} sessions; delete "
                    "some (DeleteSession), wait for idle ones to expire, or start it with a "
                    "larger --max-sessions"
                )
            self._reserved[owner] += 1
        try:
            # One creation at a time per engine: a cold cache (tables, indexes) is then
            # built once, not by every waiting session; other engines go on meanwhile.
            async with self._kind_locks.setdefault(kind, asyncio.Lock()):
                engine = await self.run(
                    base.create, kind, self.library, options, ga_overrides, seed
                )
            session_id = secrets.token_urlsafe(16)
            secret = secrets.token_urlsafe(32)
            state = engine.state()
            created = await self.run(
                self.store.create, session_id, kind, secret_hash(secret), state, owner
            )
        finally:
            self._reserved[owner] -= 1
            if self._reserved[owner] <= 0:
                del self._reserved[owner]
        row = SessionRow(session_id, kind, secret_hash(secret), created, int(engine.seed), owner)
        loaded = Loaded(row, engine)
        self._remember(loaded)
        return loaded, secret

    async def get(self, session_id: str, secret: str) -> Loaded:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            return await self._loaded(row)

    async def delete(self, session_id: str, secret: str, owner: str | None = None) -> None:
        await self.authorise(session_id, secret, owner)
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
        self,
        session_id: str,
        secret: str,
        generation_id: int,
        ratings: list[Any],
        request_id: str = "",
        deadline: float | None = None,
    ) -> tuple[Loaded, int, list[str]]:
        """Rate, store (committed), then build and convert the next generation, which the
        client streams right after: one job on the executor, so a Rate waits in the
        executor's queue once, not once per step behind every other session's steps.

        `request_id`: a Rate already stored under it answers with what it produced (a
        retry after a lost reply). `deadline` (time.monotonic()): past it, the Rate is
        not stored and the caller gets DeadlineError, so a client told DEADLINE_EXCEEDED
        by this server knows nothing changed."""
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            loaded = await self._loaded(row)
            engine = loaded.engine
            if request_id:
                done = await self.run(self.store.rate_request, session_id, request_id)
                if done is not None:
                    rated, produced = done
                    if rated != generation_id:
                        raise ValueError(
                            f"request_id {limits.excerpt(request_id)} was used to rate "
                            f"generation {rated}, not {generation_id}; use a new id per Rate"
                        )
                    labels = await self.run(self._prepared, loaded, produced)
                    return loaded, produced, labels
            request = None

            def work() -> tuple[int, list[str]]:
                nonlocal request
                new_id = engine.rate(generation_id, ratings)
                if deadline is not None and time.monotonic() > deadline:
                    raise DeadlineError(
                        "the call's deadline passed before the rating was stored; nothing "
                        "was stored: rate again"
                    )
                if request_id:
                    request = (request_id, generation_id, new_id)
                self._store_or_taint(session_id, engine, [generation_id, new_id], request)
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

    def _store_or_taint(
        self,
        session_id: str,
        engine: EngineSession,
        gens: list[int],
        request: tuple[str, int, int] | None = None,
    ) -> None:
        try:
            self.store.update(session_id, engine.state(), gens, request)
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
