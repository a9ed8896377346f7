"""The grpc.aio server: LibraryService and SessionService over the engines.

This layer validates requests, checks tokens and secrets, maps errors to statuses and
moves bytes; engine work and conversion run in the engine hosts (hosts.py), store calls
on a thread pool, and uploads are parsed in worker processes (workers.py). What a
request may cost is checked at the door (limits.py), streams are bounded (streams.py),
errors mapped in errors.py, callers identified in auth.py.
"""

from __future__ import annotations

import asyncio
import errno
import json
import logging
import math
import os
import socket
import ssl
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from .. import engines
from ..engines import ga
from ..errors import InvalidArgument
from ..library import Entry, Library
from ..names import entry_names
from ..progress import Progress
from ..proto import iec_motion_pb2 as pb
from ..proto import iec_motion_pb2_grpc as rpc
from . import convert, identity, limits, uploads, wire_spool
from .auth import Caller, GuardInterceptor, Tokens, check_token, is_loopback
from .engine_host import SessionView
from .errors import unary
from .hosts import EngineHosts
from .preparation import TablePreparer
from .readiness import Readiness, background_pool
from .sessions import (
    Held,
    NotFoundError,
    PermissionDeniedError,
    ResourceExhaustedError,
    Sessions,
)
from .store import Store
from .streams import StreamGate
from .workers import WorkerPool

log = logging.getLogger("iec_motion.service")

TOKEN_ENV = "IEC_MOTION_TOKEN"
ADMIN_TOKEN_ENV = "IEC_MOTION_ADMIN_TOKEN"
MiB = 1 << 20
DAY = 86400.0
#: Refs one ListSessions call may present (each can cost a session replay).
MAX_LIST_REFS = 100

__all__ = [
    "ADMIN_TOKEN_ENV",
    "TOKEN_ENV",
    "Running",
    "ServerConfig",
    "StartError",
    "is_loopback",
    "start",
]


class StartError(Exception):
    """The server cannot start as configured; one line saying what to do."""


@dataclass
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 50051
    library_dir: Path | None = None  # None = the default library shipped in the package
    data_dir: Path = Path("iec-motion-data")
    cache_dir: Path | None = None  # None = data_dir / "cache"
    tokens: Sequence[str] = ()
    admin_tokens: Sequence[str] = ()
    tls_cert: Path | None = None
    tls_key: Path | None = None
    motion_limits: limits.MotionLimits = field(default_factory=limits.MotionLimits)
    max_sessions: int = 1000
    max_sessions_per_client: int = 250
    max_uploads_per_client: int = 100
    session_idle_days: float = 30.0
    cache_sessions: int = 1024  # engines kept in the hosts, in all (engine_host.py)
    max_streams: int = 256
    max_streams_per_client: int = 128
    #: Open connections in all; 0 = as many as this process's file limit allows (raised
    #: to its hard limit at start), less a reserve for the store, caches and workers.
    max_connections: int = 0
    #: A connection must finish its handshake (TLS, then HTTP/2 SETTINGS) within this.
    handshake_timeout_s: float = 5.0
    #: A connection with no call for this long is closed (the client reconnects).
    connection_idle_s: float = 120.0
    stream_idle_s: float = 120.0
    upload_workers: int = 1
    engine_processes: int = 0  # 0 = one per core (hosts.py)
    switch_interval_s: float = float(os.environ.get("IEC_MOTION_SWITCH_INTERVAL", "0.001"))
    workers: int = max(2, min(8, os.cpu_count() or 2))

    @property
    def max_upload_bytes(self) -> int:
        return self.motion_limits.max_bytes

    def check(self) -> None:
        for token in self.tokens:
            check_token(token)
        for token in self.admin_tokens:
            check_token(token, "admin token")
        if not is_loopback(self.host) and not (self.tokens or self.admin_tokens):
            raise ValueError(
                f"binding {limits.excerpt(self.host)} (not loopback: 127.0.0.0/8, ::1, "
                f"localhost) needs a token: pass --token or set {TOKEN_ENV}"
            )
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("TLS needs both --tls-cert and --tls-key")
        if self.max_upload_bytes <= 0 or self.max_sessions <= 0:
            raise ValueError("limits must be positive")
        if self.max_sessions_per_client <= 0 or not self.session_idle_days > 0:
            raise ValueError("--max-sessions-per-client and --session-idle-days must be positive")
        if self.max_streams <= 0 or self.max_streams_per_client <= 0:
            raise ValueError("--max-streams must be positive (streams sent at once)")
        if self.max_connections < 0:
            raise ValueError("--max-connections must be positive (0: from the file limit)")
        if not (self.handshake_timeout_s > 0 and self.connection_idle_s > 0):
            raise ValueError("the handshake and idle timeouts must be positive")


def _max_frame_rate(value: float) -> float:
    return limits.check_frame_rate(value)


def _encoding(value: int) -> int:
    return limits.check_encoding(value)


def _motion_id(value: str) -> str:
    limits.check_text("motion_id", value)
    return value


# ------------------------------------------------------------------ library


class LibraryServicer(rpc.LibraryServiceServicer):
    def __init__(
        self,
        library: Library,
        sessions: Sessions,
        config: ServerConfig,
        tokens: Tokens,
        pool: WorkerPool,
        gate: StreamGate,
        readiness: Readiness,
    ) -> None:
        self.library = library
        self.sessions = sessions
        self.config = config
        self.tokens = tokens
        self.pool = pool
        self.gate = gate
        self.readiness = readiness
        self._lock = asyncio.Lock()

    def _info(
        self, entry: Entry, caller: Caller, names: dict[str, str] | None = None
    ) -> pb.MotionInfo:
        """`names`: entry_names over the library, computed once for a whole list."""
        info = convert.motion_info(entry)
        info.name = (names or self._names()).get(entry.id, entry.name)
        info.content_hash = entry.content_hash
        info.owned_by_caller = (
            entry.source == "upload" and bool(entry.owner) and (entry.owner == caller.identity)
        )
        return info

    def _names(self) -> dict[str, str]:
        """The names a user reads: "mb/01_01" where two entries are called "01_01"."""
        return entry_names(self.library.all_entries)

    async def _visible(self, motion_id: str) -> Entry:
        await self.readiness.need_library()
        entry = self.library.get(_motion_id(motion_id))
        if self.library.is_removed(entry.id):
            raise NotFoundError(f"no motion {limits.excerpt(motion_id)} in the library (removed)")
        return entry

    async def _pinned(self, motion_id: str) -> Entry:
        """Any motion a session may use, removed uploads still in use included (a client
        of such a session can still fetch the motion it was made from)."""
        await self.readiness.need_library()
        return self.library.get(_motion_id(motion_id))

    @unary
    async def ListMotions(
        self, request: pb.ListMotionsRequest, context: grpc.aio.ServicerContext
    ) -> pb.ListMotionsResponse:
        await self.readiness.need_library()
        caller = self.tokens.caller(context)
        names = self._names()
        return pb.ListMotionsResponse(motions=[self._info(e, caller, names) for e in self.library])

    @unary
    async def GetMotion(
        self, request: pb.GetMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.MotionInfo:
        return self._info(await self._pinned(request.motion_id), self.tokens.caller(context))

    @unary
    async def StreamMotion(
        self, request: pb.StreamMotionRequest, context: grpc.aio.ServicerContext
    ) -> None:
        entry = await self._pinned(request.motion_id)
        step = convert.frame_step(entry.motion.frame_time, _max_frame_rate(request.max_frame_rate))
        encoding = _encoding(request.position_encoding)
        async with self.gate.slot(self.tokens.caller(context)):
            hosts = self.sessions.hosts
            wire = await self.sessions.library_wires.get(
                entry.id, entry.content_hash, step, hosts.any(), encoding
            )
            label = self._names().get(entry.id, entry.name)
            header = pb.CandidateHeader(label=label, motion_id=entry.id)
            await self.gate.send(
                context,
                convert.motion_chunks(
                    wire,
                    header,
                    index=0,
                    count=1,
                    generation_id=0,
                    max_frames=request.max_frames_per_chunk,
                ),
            )

    @unary
    async def UploadMotion(
        self, request: pb.UploadMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.MotionInfo:
        limit = self.config.max_upload_bytes
        if len(request.bvh) > limit:
            raise ResourceExhaustedError(
                f"the upload is {len(request.bvh)} bytes; this server takes at most {limit} "
                "(--max-upload-mb)"
            )
        if not request.bvh.strip():
            raise InvalidArgument("the upload is empty: send the BVH file's bytes in 'bvh'")
        limits.check_text("name", request.name)
        await self.readiness.need_library()
        caller = self.tokens.caller(context)
        # Every upload kept on disk counts, removed ones that sessions still use included
        # (they are deleted when the last such session is).
        listed = [e for e in self.library.entries if e.source == "upload"]
        kept = [self.library.get(i) for i in self.library.removed]
        held = sum(1 for e in listed if e.owner == caller.identity)
        pinned = sum(1 for e in kept if e.owner == caller.identity)
        if held + pinned >= self.config.max_uploads_per_client:
            extra = (
                f"; {pinned} of them are removed but still used by sessions, and count "
                "until those sessions are deleted"
                if pinned
                else ""
            )
            raise ResourceExhaustedError(
                f"this client holds its limit of {self.config.max_uploads_per_client} uploads"
                f"{extra}; remove some (RemoveMotion) first"
            )
        name = request.name or "upload"
        data = bytes(request.bvh)
        # Parsed in a worker process: seconds and gigabytes for a big file, none of it
        # on this process's event loop or GIL.
        motion, flags = uploads.unpack(
            await self.pool.run(uploads.parse_upload, data, name, self.config.motion_limits)
        )
        async with self._lock:
            known = set(self.library.ids)
            try:
                entry = await self.sessions.run(
                    self.library.add_parsed, name, data, motion, flags, caller.identity
                )
            except OSError as exc:
                if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                    raise
                raise ResourceExhaustedError(
                    "the server's disk is full: the upload was not stored; free space "
                    "(remove uploads or sessions) and retry"
                ) from None
        if entry.id not in known:
            self.readiness.library_changed()
        return self._info(entry, caller)

    @unary
    async def RemoveMotion(
        self, request: pb.RemoveMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.RemoveMotionResponse:
        entry = await self._visible(request.motion_id)
        if entry.source != "upload":
            raise ga.PreconditionError(
                f"{entry.id!r} is part of the server's library; only uploads can be removed"
            )
        caller = self.tokens.caller(context)
        if not caller.admin and entry.owner != caller.identity:
            raise PermissionDeniedError(
                f"{entry.id!r} was uploaded by another client; only its uploader (the same "
                "token) or an admin token may remove it"
            )
        async with self._lock:
            await self.sessions.run(self.library.remove, entry.id)
            await collect_uploads(self.sessions, self.library)
        return pb.RemoveMotionResponse()

    @unary
    async def ExportMotion(
        self, request: pb.GetMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.ExportCandidateResponse:
        entry = await self._pinned(request.motion_id)
        hosts = self.sessions.hosts
        text = await hosts.call(hosts.any(), "export_motion", entry.id)
        return pb.ExportCandidateResponse(filename=f"{entry.name}.bvh", bvh=text)

    # Set by start(): the data dir's identity (service/identity.py).
    server_id: str = ""

    @unary
    async def GetLibraryStatus(
        self, request: pb.GetLibraryStatusRequest, context: grpc.aio.ServicerContext
    ) -> pb.LibraryStatus:
        tasks = self.readiness.progress.snapshot()
        ready = self.readiness.loaded.is_set() and all(t.ready for t in tasks)
        return pb.LibraryStatus(
            motion_count=len(self.library),
            tasks=[
                pb.PreparationTask(
                    name=t.name, done=t.done, total=t.total, ready=t.ready, message=t.message
                )
                for t in tasks
            ],
            ready=ready,
            server_id=self.server_id,
        )


async def collect_uploads(sessions: Sessions, library: Library) -> None:
    """Delete removed uploads no stored session refers to (their bytes, their cache)."""
    if not library.removed:
        return  # the common case: no store scan
    if sessions.creating:
        # A session being created may use a removed upload before its row is stored;
        # the next deletion, removal or expiry sweep collects it instead.
        return
    referenced = await sessions.run(sessions.referenced_motions)
    gone = await sessions.run(library.collect, referenced)
    if gone:
        log.info("uploads collected: %s", ", ".join(gone))


# ------------------------------------------------------------------ sessions


def generation_info(view: SessionView, gen_id: int, labels: list[str] | None) -> pb.GenerationInfo:
    gen = view.generation(gen_id)
    info = pb.GenerationInfo(
        generation_id=gen.id,
        depth=gen.depth,
        candidate_count=gen.candidate_count,
        rated=gen.rated,
        labels=labels or [],
    )
    if gen.parent is not None:
        info.parent_id = gen.parent
    if gen.ratings is not None:
        if view.rating_kind == "levels":
            info.levels.extend(convert.LEVEL_ENUMS[str(r)] for r in gen.ratings)
        else:
            info.scores.extend(int(r) for r in gen.ratings)
    return info


def session_state(held: Held, current_labels: list[str]) -> pb.SessionState:
    view = held.view
    state = pb.SessionState(
        session_id=held.row.id,
        engine=convert.ENGINE_ENUMS[view.kind],
        seed=view.seed,
        current_generation_id=view.current,
        created_at=held.row.created_at,
    )
    convert.fill_message(state.ga, ga.GaOptions, view.ga_options)
    convert.fill_message(getattr(state, view.kind), engines.options_class(view.kind), view.options)
    for gen in view.generations:
        labels = current_labels if gen.id == view.current else None
        state.generations.append(generation_info(view, gen.id, labels))
    if "band_count" in view.info:
        state.band_count = int(view.info["band_count"])
    for key, value in view.info.items():
        state.engine_info[str(key)] = json.dumps(value, default=str)
    if view.rating_kind == "scores":
        state.min_score, state.max_score = 1, 5
    return state


class _LibraryOnly:
    """The server's own library without uploads, for the defaults of new sessions
    (EngineSession.with_own_defaults) and the default transition table: an upload joins a
    session only when named, so one client's upload never changes (or forces a rebuild of
    the transition tables of) everyone's default sessions."""

    def __init__(self, library: Library) -> None:
        self.entries = [e for e in library.entries if e.source != "upload"]
        self.get = library.get


def _page_start(token: str) -> tuple[float, str] | None:
    """A next_page_token back: (created_at, id) of the last session listed."""
    if not token:
        return None
    limits.check_text("page_token", token)
    when, _, session_id = token.partition("/")
    try:
        since = float(when)
    except ValueError:
        since = math.nan
    if not (math.isfinite(since) and session_id):
        raise InvalidArgument(
            f"page_token {limits.excerpt(token)} is not one this server gave; pass a "
            "ListSessions answer's next_page_token"
        )
    return since, session_id


def _check_ref(session_id: str, secret: str) -> None:
    if len(session_id) > limits.MAX_TEXT_CHARS:
        raise NotFoundError(f"no session {limits.excerpt(session_id)}")
    if len(secret) > limits.MAX_TEXT_CHARS:
        raise PermissionDeniedError("the secret is far longer than any this server issues")


class SessionServicer(rpc.SessionServiceServicer):
    def __init__(
        self,
        sessions: Sessions,
        library: Library,
        tokens: Tokens,
        gate: StreamGate,
        readiness: Readiness,
    ) -> None:
        self.sessions = sessions
        self.library = library
        self.tokens = tokens
        self.gate = gate
        self.readiness = readiness

    def _owner_key(self, caller: Caller) -> str | None:
        """Who may reach a session without its secret: an admin any, a token client its
        own; a peer identity is shared (all of loopback), so it always needs the secret."""
        if caller.admin:
            return "*"
        return caller.identity if caller.by_token else None

    @unary
    async def CreateSession(
        self, request: pb.CreateSessionRequest, context: grpc.aio.ServicerContext
    ) -> pb.CreateSessionResponse:
        kind = convert.ENGINE_KINDS.get(request.engine)
        if kind is None:
            raise InvalidArgument("engine must be ENGINE_GENERATE, ENGINE_EDIT or ENGINE_RETRIEVE")
        options = convert.engine_options(request, kind)
        limits.check_options(type(getattr(request, kind)).__name__, options)
        overrides = convert.ga_overrides(request.ga)
        limits.check_options("GaOptions", overrides)
        # The library first: UNAVAILABLE at once, with the progress, while it is being
        # loaded (readiness.py).
        await self.readiness.need_library()
        engine = engines.engine_class(kind)
        named = engine.named_motions(options)
        for motion_id in named:
            if self.library.is_removed(motion_id):
                raise NotFoundError(
                    f"motion {limits.excerpt(motion_id)} was removed; new sessions cannot use it"
                )
        options = await self.sessions.run(
            engine.with_own_defaults, options, _LibraryOnly(self.library)
        )
        prepare = self.sessions.preparations.get(engine.preparation)
        if prepare is not None:
            # What the session needs is built in a background worker (a transition table,
            # an index): UNAVAILABLE with the progress until it is, never built in the
            # engine's host.
            options = await prepare(options, bool(named))
        seed = request.seed if request.HasField("seed") else None
        caller = self.tokens.caller(context)
        held, secret, labels = await self.sessions.create(
            kind, options, overrides, seed, owner=caller.identity
        )
        return pb.CreateSessionResponse(session=session_state(held, labels), secret=secret)

    @unary
    async def GetSession(
        self, request: pb.SessionRef, context: grpc.aio.ServicerContext
    ) -> pb.SessionState:
        held, labels = await self.sessions.get(request.session_id, request.secret)
        return session_state(held, labels)

    @unary
    async def ListSessions(
        self, request: pb.ListSessionsRequest, context: grpc.aio.ServicerContext
    ) -> pb.ListSessionsResponse:
        out = pb.ListSessionsResponse()
        if len(request.sessions) > MAX_LIST_REFS:
            raise limits.CostError(
                f"{len(request.sessions)} session refs; at most {MAX_LIST_REFS} a call "
                "(ask again for the rest)"
            )
        if not request.sessions:
            # No refs: a token client's own sessions (ids and options, no secrets), a
            # page at a time.
            caller = self.tokens.caller(context)
            if caller.by_token:
                after = _page_start(request.page_token)
                rows = await self.sessions.owned(caller.identity, MAX_LIST_REFS + 1, after)
                for row in rows[:MAX_LIST_REFS]:
                    out.sessions.append(
                        pb.SessionState(
                            session_id=row.id,
                            engine=convert.ENGINE_ENUMS[row.kind],
                            seed=row.seed,
                            created_at=row.created_at,
                        )
                    )
                if len(rows) > MAX_LIST_REFS:
                    last = rows[MAX_LIST_REFS - 1]
                    out.next_page_token = f"{last.created_at!r}/{last.id}"
            return out
        for ref in request.sessions:
            try:
                _check_ref(ref.session_id, ref.secret)
                held, labels = await self.sessions.get(ref.session_id, ref.secret)
            except (NotFoundError, PermissionDeniedError, InvalidArgument):
                continue  # a client sees only sessions it holds the secret of
            out.sessions.append(session_state(held, labels))
        return out

    @unary
    async def DeleteSession(
        self, request: pb.SessionRef, context: grpc.aio.ServicerContext
    ) -> pb.DeleteSessionResponse:
        _check_ref(request.session_id, request.secret)
        owner = self._owner_key(self.tokens.caller(context))
        await self.sessions.delete(request.session_id, request.secret, owner)
        await collect_uploads(self.sessions, self.library)
        return pb.DeleteSessionResponse()

    @unary
    async def StreamGeneration(
        self, request: pb.StreamGenerationRequest, context: grpc.aio.ServicerContext
    ) -> None:
        _check_ref(request.session_id, request.secret)
        gen = request.generation_id if request.HasField("generation_id") else None
        form = convert.StreamForm(
            _max_frame_rate(request.max_frame_rate), _encoding(request.position_encoding)
        )
        async with self.gate.slot(self.tokens.caller(context)):
            gen_id, headers, wires = await self.sessions.candidates(
                request.session_id, request.secret, gen, form
            )

            def chunks() -> Any:
                for index, (header, wire) in enumerate(zip(headers, wires, strict=True)):
                    yield from convert.motion_chunks(
                        wire,
                        header,
                        index=index,
                        count=len(headers),
                        generation_id=gen_id,
                        max_frames=request.max_frames_per_chunk,
                    )

            await self.gate.send(context, chunks())

    @unary
    async def Rate(
        self, request: pb.RateRequest, context: grpc.aio.ServicerContext
    ) -> pb.GenerationInfo:
        _check_ref(request.session_id, request.secret)
        limits.check_text("request_id", request.request_id)
        if len(request.scores) + len(request.levels) > limits.MAX_LIST:
            raise limits.CostError(f"more than {limits.MAX_LIST} ratings")
        row = await self.sessions.authorise(request.session_id, request.secret)
        ratings = convert.ratings(row.kind, engines.rating_kind(row.kind), request)
        remaining = context.time_remaining()
        deadline = None if remaining is None else time.monotonic() + remaining
        held, new_id, labels = await self.sessions.rate(
            request.session_id,
            request.secret,
            request.generation_id,
            ratings,
            request_id=request.request_id,
            deadline=deadline,
        )
        return generation_info(held.view, new_id, labels)

    @unary
    async def Branch(
        self, request: pb.BranchRequest, context: grpc.aio.ServicerContext
    ) -> pb.GenerationInfo:
        _check_ref(request.session_id, request.secret)
        held, new_id, labels = await self.sessions.branch(
            request.session_id, request.secret, request.generation_id
        )
        return generation_info(held.view, new_id, labels)

    @unary
    async def ExportCandidate(
        self, request: pb.CandidateRef, context: grpc.aio.ServicerContext
    ) -> pb.ExportCandidateResponse:
        _check_ref(request.session_id, request.secret)
        filename, text = await self.sessions.export(
            request.session_id, request.secret, request.generation_id, request.candidate_index
        )
        return pb.ExportCandidateResponse(filename=filename, bvh=text)


# ------------------------------------------------------------------ assembly


@dataclass
class Running:
    server: grpc.aio.Server
    port: int
    sessions: Sessions
    health: health.aio.HealthServicer
    executor: ThreadPoolExecutor
    store: Store
    pool: WorkerPool
    hosts: EngineHosts
    background: WorkerPool
    tables: TablePreparer
    readiness: Readiness
    tasks: list[asyncio.Task[None]] = field(default_factory=list)

    async def stop(self, grace: float | None = 1.0) -> None:
        for task in self.tasks:
            task.cancel()
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace)
        self.pool.close()
        self.hosts.close()
        self.tables.close()
        self.background.close()
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.store.close()


def load_library(config: ServerConfig, load: bool = True) -> Library:
    """The configured library; load=False: empty, to be loaded in the background
    (readiness.py)."""
    uploads_dir = config.data_dir / "uploads"
    cache = config.cache_dir or config.data_dir / "cache"
    # Each entry lists the engines that can use it, as each engine says (ListMotions).
    return Library(
        config.library_dir,
        uploads_dir=uploads_dir,
        cache_dir=cache,
        support=engines.support,
        load=load,
    )


def _check_data_dir(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StartError(f"cannot create the data dir {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise StartError(
            f"the data dir {path} is not writable by this user: give the server a "
            "writable --data-dir"
        )


def _tls_credentials(config: ServerConfig) -> grpc.ServerCredentials | None:
    if config.tls_cert is None or config.tls_key is None:
        return None
    try:
        cert, key = config.tls_cert.read_bytes(), config.tls_key.read_bytes()
    except OSError as exc:
        raise StartError(f"cannot read the TLS files: {exc}") from None
    # gRPC only reports a bad pair as "Failed to bind": check it with ssl first.
    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(
            config.tls_cert, config.tls_key
        )
    except (ssl.SSLError, ValueError) as exc:
        raise StartError(
            f"--tls-cert {config.tls_cert} and --tls-key {config.tls_key} are not a "
            f"certificate and its private key in PEM ({getattr(exc, 'reason', None) or exc})"
        ) from None
    return grpc.ssl_server_credentials([(key, cert)])


def _check_port(host: str, port: int, address: str) -> None:
    """Try the address with a plain socket first: gRPC only logs a core error line and
    returns 0 for a port in use."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise StartError(f"cannot listen on {address}: {exc.strerror or exc}") from None
    for family, kind, proto, _, sockaddr in infos[:1]:
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(sockaddr)
            except OSError as exc:
                raise StartError(
                    f"cannot listen on {address}: {exc.strerror or exc} (is another server "
                    "running there? pick another --port)"
                ) from None


#: File descriptors kept for everything but connections: the store, library files,
#: worker pipes, the spool.
FD_RESERVE = 512


def connection_limit(configured: int) -> int:
    """The open-connection cap: `configured`, or what the file limit allows.

    The soft limit on open files is raised to the hard one first (often 1,024 -> 524,288):
    each connection is a descriptor, and one program should not be able to take the
    last of a small soft limit. Connections also end on their own (handshake and idle
    timeouts above), so holding many takes a steady stream of new ones."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        want = hard if hard != resource.RLIM_INFINITY else 1 << 20
        if soft != resource.RLIM_INFINITY and soft < want:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
    except (ImportError, ValueError, OSError):  # pragma: no cover - not POSIX
        soft = 1024
    available = max(64, min(soft, 1 << 20) - FD_RESERVE)
    return min(configured, available) if configured > 0 else min(available, 65536)


async def _expire_loop(sessions: Sessions, library: Library, idle_s: float) -> None:
    while True:
        try:
            gone = await sessions.expire(idle_s)
            if gone:
                log.info("expired %d idle sessions", len(gone))
            await collect_uploads(sessions, library)  # also what a creation deferred
            wire_spool.sweep()
        except Exception:  # noqa: BLE001 - a failed sweep is retried next time
            log.exception("session expiry failed")
        await asyncio.sleep(min(3600.0, max(1.0, idle_s / 10)))


async def start(config: ServerConfig, library: Library | None = None) -> Running:
    """Start serving. Any configuration or environment problem is StartError (or
    ValueError for a bad option) with a one-line message."""
    config.check()
    if config.switch_interval_s > 0:
        # Engine threads hold the GIL in 5 ms slices by default; the event loop thread
        # (health checks, streams, token checks) then waits up to that per step.
        sys.setswitchinterval(config.switch_interval_s)
    _check_data_dir(config.data_dir)
    try:
        server_id = identity.server_id(config.data_dir)
    except (OSError, UnicodeError) as exc:
        raise StartError(
            f"cannot read or write the server id in {config.data_dir}: {exc}"
        ) from None
    creds = _tls_credentials(config)
    try:
        store = Store(config.data_dir / "sessions.sqlite3")
    except Exception as exc:  # StoreError: already one clear line
        raise StartError(str(exc)) from None
    executor = ThreadPoolExecutor(max_workers=config.workers, thread_name_prefix="engine")
    try:
        # Empty for now: it is loaded in the background while the server answers.
        if library is None:
            library = load_library(config, load=False)
    except (OSError, ValueError) as exc:
        store.close()
        executor.shutdown()
        raise StartError(f"cannot load the motion library: {exc}") from None
    background = background_pool()
    tables = TablePreparer(library, Progress(), background)
    readiness = Readiness(library, background, tables.progress)
    hosts = EngineHosts(library, config.engine_processes, config.cache_sessions)
    # No host starts (loading its copy of the library) before the library is loaded.
    hosts.gate = readiness.library_loaded
    sessions = Sessions(
        store,
        executor,
        hosts,
        max_sessions=config.max_sessions,
        max_sessions_per_client=config.max_sessions_per_client,
    )
    pool = WorkerPool(workers=config.upload_workers)
    tokens = Tokens(config.tokens, config.admin_tokens)
    gate = StreamGate(config.max_streams, config.max_streams_per_client, config.stream_idle_s)
    limit = config.max_upload_bytes + MiB  # room for the other fields of the request
    options = [
        ("grpc.max_receive_message_length", limit),
        ("grpc.max_send_message_length", 256 * MiB),
        ("grpc.so_reuseport", 0),
        # Metadata up to 64 KiB reaches the token check (an over-long token is then
        # UNAUTHENTICATED, not gRPC's RESOURCE_EXHAUSTED "metadata size exceeds").
        ("grpc.max_metadata_size", 64 * 1024),
        ("grpc.absolute_max_metadata_size", 64 * 1024),
        # Per connection: far above what a client needs (the gate below refuses with a
        # clear status first); a client bursting past it before SETTINGS arrive would
        # get REFUSED_STREAM (UNAVAILABLE) instead.
        ("grpc.max_concurrent_streams", 1000),
        # A connection that opens and then says nothing (or only the HTTP/2 preface)
        # holds a slot until its handshake times out: gRPC's default is 120 s, time
        # enough for one program to hold every slot. A real client's SETTINGS arrive
        # within milliseconds.
        ("grpc.max_allowed_incoming_connections", connection_limit(config.max_connections)),
        ("grpc.server_handshake_timeout_ms", int(config.handshake_timeout_s * 1000)),
        ("grpc.max_connection_idle_ms", int(config.connection_idle_s * 1000)),
        ("grpc.http2.max_pings_without_data", 0),
    ]
    server = grpc.aio.server(options=options, interceptors=[GuardInterceptor(tokens)])
    library_servicer = LibraryServicer(library, sessions, config, tokens, pool, gate, readiness)
    session_servicer = SessionServicer(sessions, library, tokens, gate, readiness)
    library_servicer.server_id = server_id

    # What each engine's sessions wait for, by the name the engine gives
    # (EngineSession.preparation): built in the background pool, never in a host.
    sessions.preparations = {
        tables.name: tables.ready_options,
        readiness.index.name: readiness.index.ready_options,
    }
    rpc.add_LibraryServiceServicer_to_server(library_servicer, server)
    rpc.add_SessionServiceServicer_to_server(session_servicer, server)
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    names = [
        pb.DESCRIPTOR.services_by_name["LibraryService"].full_name,
        pb.DESCRIPTOR.services_by_name["SessionService"].full_name,
        health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
        reflection.SERVICE_NAME,
    ]
    reflection.enable_server_reflection(names, server)
    address = f"{config.host}:{config.port}"
    if ":" in config.host and not config.host.startswith("["):
        address = f"[{config.host}]:{config.port}"
    _check_port(config.host, config.port, address)
    try:
        port = (
            server.add_secure_port(address, creds)
            if creds is not None
            else server.add_insecure_port(address)
        )
    except RuntimeError:
        port = 0
    if port == 0:
        store.close()
        executor.shutdown()
        pool.close()
        hosts.close()
        tables.close()
        background.close()
        raise StartError(
            f"cannot listen on {address}: the port is in use, or the address is not one of "
            "this machine's"
        )
    await server.start()
    running = Running(
        server,
        port,
        sessions,
        health_servicer,
        executor,
        store,
        pool,
        hosts,
        background,
        tables,
        readiness,
    )
    # Warm the worker in the background: serving starts now, the first upload finds
    # numpy imported.
    running.tasks.append(asyncio.create_task(pool.warm()))

    async def after_load() -> None:
        await readiness.loaded.wait()
        try:
            await hosts.warm()
        except Exception:  # noqa: BLE001 - a host that failed starts again on its next call
            log.warning("starting the engine hosts failed", exc_info=True)
        readiness.hosts_up.set()
        # The default generate table (the server's own clips): loaded if prepared
        # (iec-motion index), else a large one is built in the background.
        await tables.start_default(_LibraryOnly(library))

    if library.loaded:
        readiness.loaded_already()
    else:
        running.tasks.append(readiness.start())
    running.tasks.append(asyncio.create_task(after_load()))
    idle_s = config.session_idle_days * DAY
    await sessions.expire(idle_s)
    await collect_uploads(sessions, library)
    running.tasks.append(asyncio.create_task(_expire_loop(sessions, library, idle_s)))
    for name in names[:2] + [""]:
        await health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return running
