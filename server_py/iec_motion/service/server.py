"""The grpc.aio server: starts LibraryService and SessionService over the engines.

This module wires the parts together and owns their lifetimes (Running.stop). The
servicers are library_service.py and session_service.py; they validate requests, check
tokens and secrets and move bytes; engine work and conversion run in the engine hosts
(hosts.py), store calls on a thread pool, and uploads are parsed in worker processes
(workers.py). What a request may cost is checked at the door (limits.py), streams are
bounded (streams.py), errors mapped in errors.py, callers identified in auth.py, the
configuration is config.py and the checks of the environment before serving startup.py.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from .. import engines
from ..library import Library
from ..progress import Progress
from ..proto import iec_motion_pb2 as pb
from ..proto import iec_motion_pb2_grpc as rpc
from . import identity, wire_spool
from .auth import GuardInterceptor, Tokens, is_loopback
from .config import ADMIN_TOKEN_ENV, TOKEN_ENV, ServerConfig, StartError
from .hosts import EngineHosts
from .library_service import LibraryOnly, LibraryServicer, collect_uploads
from .preparation import TablePreparer
from .readiness import Readiness, background_pool
from .session_service import SessionServicer
from .sessions import Sessions
from .startup import check_data_dir, check_port, connection_limit, tls_credentials
from .store import Store
from .streams import StreamGate
from .workers import WorkerPool

log = logging.getLogger("iec_motion.service")

MiB = 1 << 20
DAY = 86400.0

__all__ = [
    "ADMIN_TOKEN_ENV",
    "TOKEN_ENV",
    "Running",
    "ServerConfig",
    "StartError",
    "is_loopback",
    "start",
]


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
    check_data_dir(config.data_dir)
    try:
        server_id = identity.server_id(config.data_dir)
    except (OSError, UnicodeError) as exc:
        raise StartError(
            f"cannot read or write the server id in {config.data_dir}: {exc}"
        ) from None
    creds = tls_credentials(config)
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
    check_port(config.host, config.port, address)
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

    async def start_hosts() -> None:
        """The engine hosts start beside the library's load, not after it: each
        process starts and imports its engines now; each loads its library copy as soon
        as the folder's snapshot is on disk (at once on a restart), beside the server's
        own load. A host never parses the library's files itself."""
        try:
            await hosts.spawn()
            await readiness.snapshot_ready.wait()
            await hosts.warm(gated=False)
        except Exception:  # noqa: BLE001 - a host that failed starts again on its next call
            log.warning("starting the engine hosts failed", exc_info=True)
        await readiness.loaded.wait()
        readiness.hosts_up.set()
        # The default generate table (the server's own clips): loaded if prepared
        # (iec-motion index), else a large one is built in the background.
        await readiness.engines_imported.wait()
        await tables.start_default(LibraryOnly(library))
        # What the start made (the library's entries, modules, gRPC's tables: ~60,000
        # objects) lives as long as the server: out of the cycle collector's way, a full
        # collection (after a cancelled stream, or Python's own every so often) takes
        # ~1 ms of the GIL instead of 35-50 ms, during which every call waited.
        gc.collect()
        gc.freeze()
        # Then each engine's default sessions warmed in every host, in short steps
        # while the host is idle (a burst of creations otherwise made the shared
        # blends and loaded the tables itself: seconds of its first generations).
        try:
            await sessions.warm_hosts(LibraryOnly(library))
        except Exception:  # noqa: BLE001 - only a head start: sessions make it all anyway
            log.warning("warming the engines failed", exc_info=True)

    # Everything below runs beside serving: the port answers (health, GetLibraryStatus)
    # from now on, whatever the library's size.
    running.tasks.append(readiness.start_engines())
    if library.loaded:
        readiness.loaded_already()
    else:
        running.tasks.append(readiness.start())
    running.tasks.append(asyncio.create_task(start_hosts()))
    idle_s = config.session_idle_days * DAY
    await sessions.expire(idle_s)
    await collect_uploads(sessions, library)
    running.tasks.append(asyncio.create_task(_expire_loop(sessions, library, idle_s)))
    for name in names[:2] + [""]:
        await health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return running
