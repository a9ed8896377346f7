"""The session registry: who may touch a session, where its engine runs, and the order
of work (engine, then store) that makes Rate durable before it answers.

Engines run in the engine hosts (hosts.py, engine_host.py), never in this process; here
are the secrets, the store and a view of each session. Each session has an asyncio lock:
calls about one session run one at a time. A session its host does not hold (after a
restart of the server or of the host, or an eviction) is restored there from the store
from its stored genes (engines.restore).
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import logging
import secrets
import time
from collections import Counter, OrderedDict
from collections.abc import Awaitable, Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from .. import engines
from ..engines.base import OverBound
from ..errors import (
    AlreadyExists,
    ClientError,
    DeadlineExceeded,
    InvalidArgument,
    NotFound,
    PermissionDenied,
    ResourceExhausted,
    Unavailable,
)
from ..proto import iec_motion_pb2 as pb
from . import convert, limits
from .engine_host import LibraryWire, NotHosted, SessionView, Shown
from .hosts import EngineHosts
from .library_wires import LibraryWires
from .store import DiskFullError, SessionRow, Store

log = logging.getLogger("iec_motion.service")

T = TypeVar("T")


class Prepare(Protocol):
    """prepare(options, named): the options once what a session needs is built (a
    preparer's wait, server.py); named: whether the request named its clips. build=False:
    Unavailable unless it is built already, and nothing is started."""

    def __call__(
        self, options: dict[str, Any], named: bool, build: bool = True
    ) -> Awaitable[dict[str, Any]]: ...


class NotFoundError(NotFound):
    """Unknown session / candidate (NOT_FOUND)."""


class PermissionDeniedError(PermissionDenied):
    """A session's secret is missing or wrong (PERMISSION_DENIED)."""


class ResourceExhaustedError(ResourceExhausted):
    """A configured limit was reached (RESOURCE_EXHAUSTED)."""


class DeadlineError(DeadlineExceeded):
    """The client's deadline passed before the work was stored (DEADLINE_EXCEEDED)."""


#: The last 1/RESERVE_SHARE of the server's sessions go only to clients holding fewer
#: than 1/LIGHT_SHARE of the per-client quota (10 of 250; docs/service.md, "Quotas").
RESERVE_SHARE = 10
LIGHT_SHARE = 25


def secret_hash(secret: str) -> bytes:
    return hashlib.sha256(secret.encode("utf-8")).digest()


MAX_CREATE_WAITING = 256
#: Session views kept in this process (small: a view is the session's options and its
#: generations' ratings).
KEEP_VIEWS = 4096
#: Bytes of next generations held for the streams that follow their Rate (the oldest
#: dropped first: that stream then asks the host again).
READY_BYTES = 256 << 20


@dataclass
class Held:
    """A session as this process knows it: its stored row and its host's last view."""

    row: SessionRow
    view: SessionView


class Sessions:
    def __init__(
        self,
        store: Store,
        executor: Executor,
        hosts: EngineHosts,
        *,
        max_sessions: int = 1000,
        max_sessions_per_client: int = 250,
    ) -> None:
        self.store = store
        self.executor = executor
        self.hosts = hosts
        self.library_wires = LibraryWires(hosts)
        self.max_sessions = max_sessions
        self.max_sessions_per_client = max_sessions_per_client
        self._touched: dict[str, float] = {}
        self._touch_every = 3600.0  # set from the idle limit by expire()
        self._create_waiting = 0
        # Creations between their host's engine and their store row: the motions they
        # use are not in the store yet, so uploads are not collected meanwhile.
        self.creating = 0
        self._reserved: Counter[str] = Counter()  # creations under way, by owner
        self._views: OrderedDict[str, Held] = OrderedDict()
        self._in_use = Counter[int]()  # sessions of _views per host: how busy each is
        self._ready: OrderedDict[str, Shown] = OrderedDict()
        self._ready_bytes = 0
        self._locks: dict[str, asyncio.Lock] = {}
        self._create_lock = asyncio.Lock()
        # The background preparations a session waits for before it is created or
        # restored in its host, by the name an engine gives (EngineSession.preparation):
        # what they build (a transition table, say) is built by a preparer, never inline
        # in the host. server.py sets them.
        self.preparations: dict[str, Prepare] = {}

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self.executor, fn, *args)

    @staticmethod
    async def _to_the_end(work: Awaitable[T]) -> T:
        """Run `work` to its end even if the caller is cancelled (a client gone, a
        deadline): what the host changed must reach the store, or the host must forget
        it, before anyone else touches the session."""
        return await asyncio.shield(asyncio.ensure_future(work))

    def lock(self, session_id: str) -> asyncio.Lock:
        return self._locks.setdefault(session_id, asyncio.Lock())

    # ------------------------------------------------------------ access

    async def authorise(self, session_id: str, secret: str, owner: str | None = None) -> SessionRow:
        """The session's row if `secret` is its secret. `owner`: an identity allowed in
        without the secret (a token client's own session, or an admin's "*")."""
        if not session_id:
            raise InvalidArgument("session_id is empty")
        # Ids this server issues are 22 characters: a longer one is unknown without a
        # lookup, and is never quoted back whole.
        if len(session_id) > limits.MAX_TEXT_CHARS or len(secret) > limits.MAX_TEXT_CHARS:
            raise NotFoundError(f"no session {limits.excerpt(session_id)}")
        held = self._views.get(session_id)
        row = held.row if held is not None else await self.run(self.store.row, session_id)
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
        """Note a use for idle expiry (a stream is a use); stored at most once an hour a
        session, or ten times per idle period when that is shorter than ten hours, so
        that a session in use is never older than its idle limit in the store."""
        now = time.time()
        if now - self._touched.get(session_id, 0.0) < self._touch_every:
            return
        self._touched[session_id] = now
        if len(self._touched) > 100_000:
            self._touched.clear()
        self.executor.submit(self.store.touch, session_id, now)

    async def expire(self, idle_seconds: float) -> list[str]:
        """Delete sessions idle longer than `idle_seconds` (not those in use now)."""
        self._touch_every = min(3600.0, idle_seconds / 10)
        gone = await self.run(self.store.expire, time.time() - idle_seconds)
        for session_id in gone:
            await self.forget(session_id)
            self._locks.pop(session_id, None)
        return gone

    async def owned(
        self, owner: str, limit: int, after: tuple[float, str] | None = None
    ) -> list[SessionRow]:
        return await self.run(self.store.owned, owner, limit, after)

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

    def _remember(self, row: SessionRow, view: SessionView) -> Held:
        held = Held(row, view)
        if row.id not in self._views:
            self._in_use[self.hosts.of(row.id)] += 1
        self._views[row.id] = held
        self._views.move_to_end(row.id)
        while len(self._views) > KEEP_VIEWS:
            old, _ = self._views.popitem(last=False)
            self._in_use[self.hosts.of(old)] -= 1
        return held

    async def forget(self, session_id: str) -> None:
        """Drop the session from this process and its host (the store keeps it)."""
        if self._views.pop(session_id, None) is not None:
            self._in_use[self.hosts.of(session_id)] -= 1
        self._take_ready(session_id)
        await self.hosts.forget(session_id)

    def _hold_ready(self, session_id: str, shown: Shown) -> None:
        """Keep a Rate's next generation for the stream that follows it."""
        self._take_ready(session_id)
        self._ready[session_id] = shown
        self._ready_bytes += shown.nbytes
        while self._ready_bytes > READY_BYTES and self._ready:
            _, old = self._ready.popitem(last=False)
            self._ready_bytes -= old.nbytes

    def _take_ready(self, session_id: str) -> Shown | None:
        shown = self._ready.pop(session_id, None)
        if shown is not None:
            self._ready_bytes -= shown.nbytes
        return shown

    async def _hosted(self, row: SessionRow, method: str, *args: Any) -> Any:
        """`Host.<method>` for a session, restoring it in its host first if need be.
        Call under the session's lock."""
        try:
            return await self.hosts.session(row.id, method, *args)
        except NotHosted:
            pass
        state = await self.run(self.store.state, row.id)
        prepare = self.preparations.get(engines.engine_class(row.kind).preparation)
        if prepare is not None:
            try:
                await prepare(dict(state.get("engine_options", {})), True)
            except InvalidArgument:
                pass  # options this library cannot resolve now: restore says why
        changed = await self.hosts.session(row.id, "restore", row.kind, state)
        if changed is not None:
            # Stored once, every generation: what a restore recovered (a Generate
            # generation's sub-motions, recovered from a table an earlier release cut)
            # need not be recovered again, from a cache that may be gone by then.
            ids = [int(g["id"]) for g in changed["generations"]]
            try:
                await self.run(self.store.update, row.id, changed, ids)
            except DiskFullError:
                pass  # recovered again at the next restore; the call itself goes on
        return await self.hosts.session(row.id, method, *args)

    async def warm_hosts(self, own: Any) -> None:
        """Warm each engine in every host for the sessions a client gets without
        options (each engine's own defaults on the server's clips, `own`, as
        CreateSession resolves them), so that the first burst of them neither loads
        tables and indexes nor makes shared blends in its first generations. An engine
        without such a session (Edit needs a motion named), one whose preparation is not
        done (a table not built yet: the warm-up builds none), or one too heavy for a
        light lane is not warmed."""
        for kind in engines.KINDS:
            engine = engines.engine_class(kind)
            try:
                options = await self.run(engine.with_own_defaults, {}, own)
                prepare = self.preparations.get(engine.preparation)
                if prepare is not None:
                    # Only what is built already: a warm-up starts no table build.
                    options = await prepare(options, False, build=False)
                started = time.monotonic()
                await self.hosts.warm_engine(kind, options)
                log.info("%s sessions warmed in %.1f s", kind, time.monotonic() - started)
            except (ClientError, OverBound) as exc:
                log.info("%s sessions were not warmed: %s", kind, exc)

    # ------------------------------------------------------------ operations

    async def create(
        self,
        kind: str,
        options: dict[str, Any],
        ga_overrides: dict[str, Any],
        seed: int | None,
        owner: str = "",
    ) -> tuple[Held, str, list[str]]:
        """A new session: (it, its secret, the labels of generation 0)."""
        if seed is None:
            seed = secrets.randbits(63)
        # A bounded queue of creations, not an unbounded one.
        if self._create_waiting >= MAX_CREATE_WAITING:
            # Others' creations, not this request's doing: UNAVAILABLE, retry.
            raise Unavailable(
                f"{MAX_CREATE_WAITING} sessions are being created already; retry in a moment"
            )
        self._create_waiting += 1
        try:
            return await self._to_the_end(self._create(kind, options, ga_overrides, seed, owner))
        finally:
            self._create_waiting -= 1

    async def _create(
        self,
        kind: str,
        options: dict[str, Any],
        ga_overrides: dict[str, Any],
        seed: int,
        owner: str,
    ) -> tuple[Held, str, list[str]]:
        async with self._create_lock:  # the quota check and a reservation, nothing slow
            held = await self.run(self.store.count_owned, owner) + self._reserved[owner]
            if held >= self.max_sessions_per_client:
                raise ResourceExhaustedError(
                    f"this client holds its limit of {self.max_sessions_per_client} sessions; "
                    "delete some (DeleteSession; ListSessions with no refs lists a token "
                    "client's own) or wait for idle ones to expire"
                )
            total = await self.run(self.store.count) + sum(self._reserved.values())
            if total >= self.max_sessions:
                raise ResourceExhaustedError(
                    f"this server holds its limit of {self.max_sessions} sessions; delete "
                    "some (DeleteSession), wait for idle ones to expire, or start it with a "
                    "larger --max-sessions"
                )
            reserve = self.max_sessions // RESERVE_SHARE
            light = max(1, self.max_sessions_per_client // LIGHT_SHARE)
            if held >= light and total >= self.max_sessions - reserve:
                # The last tenth is for clients that hold few: a handful of heavy
                # clients cannot fill the server and lock a newcomer out.
                raise ResourceExhaustedError(
                    f"this server is nearly full ({total} of {self.max_sessions}); its last "
                    f"{reserve} sessions are kept for clients holding fewer than {light}, "
                    f"and this one holds {held}: delete some first"
                )
            self._reserved[owner] += 1
        # A new session goes to the host with the fewest sessions in use: its id is
        # drawn until it lands there (a hash alone leaves one host with 30 of 50).
        host = min(range(self.hosts.count), key=lambda h: (self._in_use[h], h))
        session_id = secrets.token_urlsafe(16)
        while self.hosts.of(session_id) != host:
            session_id = secrets.token_urlsafe(16)
        secret = secrets.token_urlsafe(32)
        self.creating += 1
        self._in_use[host] += 1  # counted now: a burst of creations spreads out
        try:
            state, view, labels = await self.hosts.create(
                session_id, kind, options, ga_overrides, seed
            )
            try:
                created = await self.run(
                    self.store.create, session_id, kind, secret_hash(secret), state, owner
                )
            except BaseException:
                await self.hosts.forget(session_id)
                raise
        finally:
            self.creating -= 1
            self._in_use[host] -= 1  # _remember counts it from here on
            self._reserved[owner] -= 1
            if self._reserved[owner] <= 0:
                del self._reserved[owner]
        row = SessionRow(session_id, kind, secret_hash(secret), created, int(view.seed), owner)
        return self._remember(row, view), secret, labels

    async def get(self, session_id: str, secret: str) -> tuple[Held, list[str]]:
        """The session and the labels of its current generation."""
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            view, labels = await self._hosted(row, "view")
            return self._remember(row, view), labels

    async def delete(self, session_id: str, secret: str, owner: str | None = None) -> None:
        await self.authorise(session_id, secret, owner)
        async with self.lock(session_id):
            await self.run(self.store.delete, session_id)
            await self.forget(session_id)
        self._locks.pop(session_id, None)

    async def candidates(
        self,
        session_id: str,
        secret: str,
        generation_id: int | None,
        form: convert.StreamForm = convert.EVERY_FRAME,
    ) -> tuple[int, list[pb.CandidateHeader], list[convert.WireMotion]]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            shown = self._take_ready(session_id)
            held = self._views.get(session_id)
            wanted = held.view.current if generation_id is None and held else generation_id
            if shown is None or (shown.generation_id, shown.form) != (wanted, form):
                shown = await self._hosted(row, "candidates", generation_id, form)
        headers = [pb.CandidateHeader.FromString(h) for h in shown.headers]
        host = self.hosts.of(session_id)
        wires: list[convert.WireMotion] = []
        for w in shown.wires:
            if isinstance(w, LibraryWire):
                w = await self.library_wires.get(
                    w.motion_id, w.content_hash, w.step, host, w.encoding
                )
            # Spooled ones were read back as the host's answer arrived (EngineHosts.call).
            assert isinstance(w, convert.WireMotion)
            wires.append(w)
        return shown.generation_id, headers, wires

    async def rate(
        self,
        session_id: str,
        secret: str,
        generation_id: int,
        ratings: list[Any],
        request_id: str = "",
        deadline: float | None = None,
    ) -> tuple[Held, int, list[str]]:
        """Rate in the session's host (which also builds and converts the next
        generation, streamed right after), then store (committed) here.

        `request_id`: a Rate already stored under it answers with what it produced (a
        retry after a lost reply). `deadline` (time.monotonic()): past it, the Rate is
        not stored and the caller gets DeadlineError, so a client told DEADLINE_EXCEEDED
        by this server knows nothing changed."""
        row = await self.authorise(session_id, secret)
        return await self._to_the_end(self._rate(row, generation_id, ratings, request_id, deadline))

    async def _rate(
        self,
        row: SessionRow,
        generation_id: int,
        ratings: list[Any],
        request_id: str,
        deadline: float | None,
    ) -> tuple[Held, int, list[str]]:
        session_id = row.id
        async with self.lock(session_id):
            if request_id:
                done = await self.run(self.store.rate_request, session_id, request_id)
                if done is not None:
                    rated, produced = done
                    if rated != generation_id:
                        raise AlreadyExists(
                            f"request_id {limits.excerpt(request_id)} was used to rate "
                            f"generation {rated}, not {generation_id}; use a new id per Rate"
                        )
                    view, _ = await self._hosted(row, "view")
                    # A retry repeats the first answer only for the same ratings: other
                    # ratings under a used id are a client bug, never dropped silently.
                    # The rated generation keeps its ratings, in the store too.
                    kept = view.generation(rated).ratings
                    if kept is not None and [str(r) for r in kept] != [str(r) for r in ratings]:
                        raise AlreadyExists(
                            f"request_id {limits.excerpt(request_id)} was used to rate "
                            f"generation {rated} with other ratings; use a new id per Rate"
                        )
                    labels = await self._hosted(row, "labels", produced)
                    return self._remember(row, view), produced, labels
            new_id, state, view, labels, shown = await self._hosted(
                row, "rate", generation_id, ratings
            )
            request = (request_id, generation_id, new_id) if request_id else None
            await self._store(row, state, [generation_id, new_id], request, deadline)
            self._hold_ready(row.id, shown)
            return self._remember(row, view), new_id, labels

    async def branch(
        self, session_id: str, secret: str, generation_id: int
    ) -> tuple[Held, int, list[str]]:
        row = await self.authorise(session_id, secret)
        return await self._to_the_end(self._branch(row, generation_id))

    async def _branch(self, row: SessionRow, generation_id: int) -> tuple[Held, int, list[str]]:
        async with self.lock(row.id):
            new_id, state, view, labels, shown = await self._hosted(row, "branch", generation_id)
            await self._store(row, state, [new_id])
            self._hold_ready(row.id, shown)
            return self._remember(row, view), new_id, labels

    async def _store(
        self,
        row: SessionRow,
        state: dict[str, Any],
        gens: list[int],
        request: tuple[str, int, int] | None = None,
        deadline: float | None = None,
    ) -> None:
        """Store what the host changed; if it cannot be stored (the deadline passed, the
        disk is full), the host forgets the session, so the next call replays what was
        stored."""
        try:
            if deadline is not None and time.monotonic() > deadline:
                raise DeadlineError(
                    "the call's deadline passed before the rating was stored; nothing was "
                    "stored: rate again"
                )
            await self.run(self.store.update, row.id, state, gens, request)
        except BaseException:
            await self.forget(row.id)
            raise

    async def export(
        self, session_id: str, secret: str, generation_id: int, index: int
    ) -> tuple[str, str]:
        row = await self.authorise(session_id, secret)
        async with self.lock(session_id):
            text = await self._hosted(row, "export", generation_id, index)
        return f"{row.kind}-{session_id[:8]}-g{generation_id}-c{index}.bvh", text
