"""LibraryService: list, fetch, stream, upload and remove motions; the library's status.

Thin over the library (library/) and the service's parts: uploads are parsed in a worker
process (uploads.py, workers.py), motions are turned into wire frames in an engine host
(hosts.py), streams are bounded (streams.py), callers identified in auth.py.
"""

from __future__ import annotations

import asyncio
import errno
import logging

import grpc

from ..engines import ga
from ..errors import InvalidArgument
from ..library import Entry, Library
from ..names import entry_names
from ..proto import iec_motion_pb2 as pb
from ..proto import iec_motion_pb2_grpc as rpc
from . import convert, limits, uploads
from .auth import Caller, Tokens
from .config import ServerConfig
from .errors import unary
from .readiness import Readiness
from .sessions import NotFoundError, PermissionDeniedError, ResourceExhaustedError, Sessions
from .streams import StreamGate
from .workers import WorkerPool

log = logging.getLogger("iec_motion.service")


def _motion_id(value: str) -> str:
    limits.check_text("motion_id", value)
    return value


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
        step = convert.frame_step(
            entry.motion.frame_time, limits.check_frame_rate(request.max_frame_rate)
        )
        encoding = limits.check_encoding(request.position_encoding)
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
        motion, flags, support = uploads.unpack(
            await self.pool.run(uploads.parse_upload, data, name, self.config.motion_limits)
        )
        async with self._lock:
            known = set(self.library.ids)
            try:
                entry = await self.sessions.run(
                    self.library.add_parsed,
                    name,
                    data,
                    motion,
                    flags,
                    caller.identity,
                    support,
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


class LibraryOnly:
    """The server's own library without uploads, for the defaults of new sessions
    (EngineSession.with_own_defaults) and the default transition table: an upload joins a
    session only when named, so one client's upload never changes (or forces a rebuild of
    the transition tables of) everyone's default sessions."""

    def __init__(self, library: Library) -> None:
        self.entries = [e for e in library.entries if e.source != "upload"]
        self.get = library.get
