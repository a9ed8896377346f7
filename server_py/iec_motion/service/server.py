"""The grpc.aio server: LibraryService and SessionService over the engines.

This layer validates requests, checks tokens and secrets, maps errors to statuses and
moves bytes; engine work and conversion run on a thread pool, off the event loop.
"""

from __future__ import annotations

import asyncio
import functools
import hmac
import ipaddress
import json
import logging
import math
import os
from collections.abc import AsyncIterator, Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from .. import bvh
from ..engines import ga
from ..library import Library
from ..proto import iec_motion_pb2 as pb
from ..proto import iec_motion_pb2_grpc as rpc
from . import convert
from .sessions import (
    Loaded,
    NotFoundError,
    PermissionDeniedError,
    ResourceExhaustedError,
    Sessions,
)
from .store import Store

log = logging.getLogger("iec_motion.service")

TOKEN_ENV = "IEC_MOTION_TOKEN"
MiB = 1 << 20


@dataclass
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 50051
    library_dir: Path | None = None  # None = the default library shipped in the package
    data_dir: Path = Path("iec-motion-data")
    cache_dir: Path | None = None  # None = data_dir / "cache"
    token: str | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    max_upload_bytes: int = 16 * MiB
    max_sessions: int = 1000
    cache_sessions: int = 128
    workers: int = max(2, min(8, os.cpu_count() or 2))

    def check(self) -> None:
        if not is_loopback(self.host) and not self.token:
            raise ValueError(
                f"binding {self.host!r} (not loopback) needs a token: pass --token or set "
                f"{TOKEN_ENV}"
            )
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("TLS needs both --tls-cert and --tls-key")
        if self.max_upload_bytes <= 0 or self.max_sessions <= 0:
            raise ValueError("limits must be positive")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


# ------------------------------------------------------------------ errors


class ClientError(Exception):
    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(message)
        self.code = code


def _status(exc: BaseException) -> tuple[grpc.StatusCode, str]:
    if isinstance(exc, ClientError):
        return exc.code, str(exc)
    if isinstance(exc, ga.PreconditionError):
        return grpc.StatusCode.FAILED_PRECONDITION, str(exc)
    if isinstance(exc, PermissionDeniedError):
        return grpc.StatusCode.PERMISSION_DENIED, str(exc)
    if isinstance(exc, ResourceExhaustedError):
        return grpc.StatusCode.RESOURCE_EXHAUSTED, str(exc)
    if isinstance(exc, (NotFoundError, ga.UnknownGenerationError, KeyError)):
        return grpc.StatusCode.NOT_FOUND, str(exc.args[0] if exc.args else exc)
    if isinstance(exc, ValueError):
        return grpc.StatusCode.INVALID_ARGUMENT, str(exc)
    log.exception("internal error", exc_info=exc)
    return grpc.StatusCode.INTERNAL, f"internal error ({type(exc).__name__}: {exc}); logged"


async def _abort(context: grpc.aio.ServicerContext, exc: BaseException) -> None:
    code, message = _status(exc)
    if isinstance(exc, bvh.BvhError) and exc.line is not None:
        context.set_trailing_metadata(
            (("bvh-line", str(exc.line)), ("bvh-column", str(exc.column or 0)))
        )
    await context.abort(code, message)


R = TypeVar("R")


def unary(
    fn: Callable[[Any, Any, grpc.aio.ServicerContext], Awaitable[R]],
) -> Callable[[Any, Any, grpc.aio.ServicerContext], Awaitable[R]]:
    @functools.wraps(fn)
    async def wrapper(self: Any, request: Any, context: grpc.aio.ServicerContext) -> R:
        try:
            return await fn(self, request, context)
        except Exception as exc:  # noqa: BLE001 - every error gets a real status
            await _abort(context, exc)
            raise  # unreachable: abort raises

    return wrapper


def streaming(
    fn: Callable[[Any, Any, grpc.aio.ServicerContext], AsyncIterator[R]],
) -> Callable[[Any, Any, grpc.aio.ServicerContext], AsyncIterator[R]]:
    @functools.wraps(fn)
    async def wrapper(
        self: Any, request: Any, context: grpc.aio.ServicerContext
    ) -> AsyncIterator[R]:
        try:
            async for item in fn(self, request, context):
                yield item
        except Exception as exc:  # noqa: BLE001
            await _abort(context, exc)

    return wrapper


# ------------------------------------------------------------------ auth


class TokenInterceptor(grpc.aio.ServerInterceptor):
    """Every call must carry `authorization: Bearer <token>` (compared in constant time)."""

    def __init__(self, token: str) -> None:
        self._expected = f"Bearer {token}".encode()

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        given = b""
        for key, value in handler_call_details.invocation_metadata or ():
            if key == "authorization":
                given = value.encode() if isinstance(value, str) else bytes(value)
        handler = await continuation(handler_call_details)
        if hmac.compare_digest(given, self._expected):
            return handler
        message = (
            "missing or wrong token: send metadata 'authorization: Bearer <token>' with "
            "the server's token"
        )
        return _refusal(handler, grpc.StatusCode.UNAUTHENTICATED, message)


def _refusal(
    handler: grpc.RpcMethodHandler | None, code: grpc.StatusCode, message: str
) -> grpc.RpcMethodHandler:
    async def deny(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(code, message)

    async def deny_stream(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(code, message)
        yield  # pragma: no cover - makes this an async generator

    if handler is None:
        return grpc.unary_unary_rpc_method_handler(deny)
    kw = dict(
        request_deserializer=handler.request_deserializer,
        response_serializer=handler.response_serializer,
    )
    if handler.request_streaming and handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(deny_stream, **kw)
    if handler.request_streaming:
        return grpc.stream_unary_rpc_method_handler(deny, **kw)
    if handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(deny_stream, **kw)
    return grpc.unary_unary_rpc_method_handler(deny, **kw)


def _max_frame_rate(value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(
            f"max_frame_rate is {value}; give frames per second (> 0), or 0 for every frame"
        )
    return float(value)


# ------------------------------------------------------------------ library


class LibraryServicer(rpc.LibraryServiceServicer):
    def __init__(self, library: Library, sessions: Sessions, config: ServerConfig) -> None:
        self.library = library
        self.sessions = sessions
        self.config = config
        self._lock = asyncio.Lock()

    @unary
    async def ListMotions(
        self, request: pb.ListMotionsRequest, context: grpc.aio.ServicerContext
    ) -> pb.ListMotionsResponse:
        return pb.ListMotionsResponse(motions=[convert.motion_info(e) for e in self.library])

    @unary
    async def GetMotion(
        self, request: pb.GetMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.MotionInfo:
        return convert.motion_info(self.library.get(request.motion_id))

    @streaming
    async def StreamMotion(
        self, request: pb.StreamMotionRequest, context: grpc.aio.ServicerContext
    ) -> AsyncIterator[pb.MotionChunk]:
        entry = self.library.get(request.motion_id)
        step = convert.frame_step(entry.motion.frame_time, _max_frame_rate(request.max_frame_rate))
        wire = await self.sessions.run(convert.wire_motion, entry.motion, step)
        header = pb.CandidateHeader(label=entry.name, motion_id=entry.id)
        for chunk in convert.motion_chunks(
            wire,
            header,
            index=0,
            count=1,
            generation_id=0,
            max_frames=request.max_frames_per_chunk,
        ):
            yield chunk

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
            raise ValueError("the upload is empty: send the BVH file's bytes in 'bvh'")
        name = request.name or "upload"
        async with self._lock:
            entry = await self.sessions.run(self.library.add, name, request.bvh)
        return convert.motion_info(entry)

    @unary
    async def RemoveMotion(
        self, request: pb.RemoveMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.RemoveMotionResponse:
        entry = self.library.get(request.motion_id)
        if entry.source != "upload":
            raise ga.PreconditionError(
                f"{entry.id!r} is part of the server's library; only uploads can be removed"
            )
        async with self._lock:
            await self.sessions.run(self.library.remove, entry.id)
        return pb.RemoveMotionResponse()

    @unary
    async def ExportMotion(
        self, request: pb.GetMotionRequest, context: grpc.aio.ServicerContext
    ) -> pb.ExportCandidateResponse:
        entry = self.library.get(request.motion_id)
        text = await self.sessions.run(bvh.export_text, entry.motion)
        return pb.ExportCandidateResponse(filename=f"{entry.name}.bvh", bvh=text)


# ------------------------------------------------------------------ sessions


def generation_info(loaded: Loaded, gen_id: int, labels: list[str] | None) -> pb.GenerationInfo:
    engine = loaded.engine
    gen = engine.evolution.get(gen_id)
    info = pb.GenerationInfo(
        generation_id=gen.id,
        depth=gen.depth,
        candidate_count=len(gen.genes),
        rated=gen.rated,
        labels=labels or [],
    )
    if gen.parent is not None:
        info.parent_id = gen.parent
    if gen.ratings is not None:
        if engine.rating_kind == "levels":
            info.levels.extend(convert.LEVEL_ENUMS[str(r)] for r in gen.ratings)
        else:
            info.scores.extend(int(r) for r in gen.ratings)
    return info


def session_state(loaded: Loaded, current_labels: list[str]) -> pb.SessionState:
    engine = loaded.engine
    current = engine.evolution.current
    state = pb.SessionState(
        session_id=loaded.row.id,
        engine=convert.ENGINE_ENUMS[engine.kind],
        seed=int(engine.seed),
        current_generation_id=current,
        created_at=loaded.row.created_at,
    )
    convert.fill_message(state.ga, engine.ga_options.to_dict())
    convert.fill_message(getattr(state, engine.kind), engine.options)
    for gen in engine.evolution.generations:
        labels = current_labels if gen.id == current else None
        state.generations.append(generation_info(loaded, gen.id, labels))
    info = engine.info()
    if "band_count" in info:
        state.band_count = int(info["band_count"])
    for key, value in info.items():
        state.engine_info[str(key)] = json.dumps(value, default=str)
    if engine.rating_kind == "scores":
        state.min_score, state.max_score = 1, 5
    return state


class SessionServicer(rpc.SessionServiceServicer):
    def __init__(self, sessions: Sessions) -> None:
        self.sessions = sessions

    async def _state(self, loaded: Loaded) -> pb.SessionState:
        labels = await self.sessions.labels(loaded, loaded.engine.evolution.current)
        return session_state(loaded, labels)

    @unary
    async def CreateSession(
        self, request: pb.CreateSessionRequest, context: grpc.aio.ServicerContext
    ) -> pb.CreateSessionResponse:
        kind = convert.ENGINE_KINDS.get(request.engine)
        if kind is None:
            raise ValueError("engine must be ENGINE_GENERATE, ENGINE_EDIT or ENGINE_RETRIEVE")
        options = convert.engine_options(request, kind)
        overrides = convert.ga_overrides(request.ga)
        seed = request.seed if request.HasField("seed") else None
        loaded, secret = await self.sessions.create(kind, options, overrides, seed)
        return pb.CreateSessionResponse(session=await self._state(loaded), secret=secret)

    @unary
    async def GetSession(
        self, request: pb.SessionRef, context: grpc.aio.ServicerContext
    ) -> pb.SessionState:
        loaded = await self.sessions.get(request.session_id, request.secret)
        return await self._state(loaded)

    @unary
    async def ListSessions(
        self, request: pb.ListSessionsRequest, context: grpc.aio.ServicerContext
    ) -> pb.ListSessionsResponse:
        out = pb.ListSessionsResponse()
        for ref in request.sessions:
            try:
                loaded = await self.sessions.get(ref.session_id, ref.secret)
            except (NotFoundError, PermissionDeniedError, ValueError):
                continue  # a client sees only sessions it holds the secret of
            out.sessions.append(await self._state(loaded))
        return out

    @unary
    async def DeleteSession(
        self, request: pb.SessionRef, context: grpc.aio.ServicerContext
    ) -> pb.DeleteSessionResponse:
        await self.sessions.delete(request.session_id, request.secret)
        return pb.DeleteSessionResponse()

    @streaming
    async def StreamGeneration(
        self, request: pb.StreamGenerationRequest, context: grpc.aio.ServicerContext
    ) -> AsyncIterator[pb.MotionChunk]:
        gen = request.generation_id if request.HasField("generation_id") else None
        rate = _max_frame_rate(request.max_frame_rate)
        _, gen_id, cands, wires = await self.sessions.candidates(
            request.session_id, request.secret, gen, rate
        )
        for index, (cand, wire) in enumerate(zip(cands, wires, strict=True)):
            for chunk in convert.motion_chunks(
                wire,
                convert.candidate_header(cand),
                index=index,
                count=len(cands),
                generation_id=gen_id,
                max_frames=request.max_frames_per_chunk,
            ):
                yield chunk

    @unary
    async def Rate(
        self, request: pb.RateRequest, context: grpc.aio.ServicerContext
    ) -> pb.GenerationInfo:
        row = await self.sessions.authorise(request.session_id, request.secret)
        loaded = await self.sessions.get(row.id, request.secret)
        ratings = convert.ratings(row.kind, loaded.engine.rating_kind, request)
        loaded, new_id, labels = await self.sessions.rate(
            request.session_id, request.secret, request.generation_id, ratings
        )
        return generation_info(loaded, new_id, labels)

    @unary
    async def Branch(
        self, request: pb.BranchRequest, context: grpc.aio.ServicerContext
    ) -> pb.GenerationInfo:
        loaded, new_id, labels = await self.sessions.branch(
            request.session_id, request.secret, request.generation_id
        )
        return generation_info(loaded, new_id, labels)

    @unary
    async def ExportCandidate(
        self, request: pb.CandidateRef, context: grpc.aio.ServicerContext
    ) -> pb.ExportCandidateResponse:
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

    async def stop(self, grace: float | None = 1.0) -> None:
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace)
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.store.close()


def load_library(config: ServerConfig) -> Library:
    uploads = config.data_dir / "uploads"
    cache = config.cache_dir or config.data_dir / "cache"
    if config.library_dir is None:
        return Library.default(uploads_dir=uploads, cache_dir=cache)
    return Library(config.library_dir, uploads_dir=uploads, cache_dir=cache)


async def start(config: ServerConfig, library: Library | None = None) -> Running:
    config.check()
    config.data_dir.mkdir(parents=True, exist_ok=True)
    executor = ThreadPoolExecutor(max_workers=config.workers, thread_name_prefix="engine")
    loop = asyncio.get_running_loop()
    if library is None:
        library = await loop.run_in_executor(executor, load_library, config)
    for err in library.errors:
        log.warning("library: skipped %s", err)
    store = Store(config.data_dir / "sessions.sqlite3")
    sessions = Sessions(
        library,
        store,
        executor,
        max_sessions=config.max_sessions,
        cache_size=config.cache_sessions,
    )
    limit = config.max_upload_bytes + MiB  # room for the other fields of the request
    options = [
        ("grpc.max_receive_message_length", limit),
        ("grpc.max_send_message_length", 256 * MiB),
        ("grpc.so_reuseport", 0),
    ]
    interceptors = [TokenInterceptor(config.token)] if config.token else []
    server = grpc.aio.server(options=options, interceptors=interceptors)
    rpc.add_LibraryServiceServicer_to_server(LibraryServicer(library, sessions, config), server)
    rpc.add_SessionServiceServicer_to_server(SessionServicer(sessions), server)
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
    if config.tls_cert is not None and config.tls_key is not None:
        creds = grpc.ssl_server_credentials(
            [(config.tls_key.read_bytes(), config.tls_cert.read_bytes())]
        )
        port = server.add_secure_port(address, creds)
    else:
        port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"cannot bind {address}")
    await server.start()
    for name in names[:2] + [""]:
        await health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return Running(server, port, sessions, health_servicer, executor, store)
