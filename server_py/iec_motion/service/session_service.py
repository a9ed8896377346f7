"""SessionService: create, list, delete sessions; stream, rate, branch and export.

Thin over sessions.py (which owns the store, the engine hosts and the locks): this module
checks what a request may cost, turns the wire's messages into engine options and
ratings (convert.py), and the session views back into messages.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import grpc

from .. import engines
from ..engines import ga
from ..errors import InvalidArgument
from ..library import Library
from ..proto import iec_motion_pb2 as pb
from ..proto import iec_motion_pb2_grpc as rpc
from . import convert, limits
from .auth import Caller, Tokens
from .engine_host import SessionView
from .errors import unary
from .library_service import LibraryOnly, collect_uploads
from .readiness import Readiness
from .sessions import Held, NotFoundError, PermissionDeniedError, Sessions
from .streams import StreamGate

#: Refs one ListSessions call may present (each can cost a session replay).
MAX_LIST_REFS = 100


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
        # The options' declarations are the engines' code: imported on a thread after
        # the server's start (UNAVAILABLE until then on a large library).
        await self.readiness.need_engines()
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
            engine.with_own_defaults, options, LibraryOnly(self.library)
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
        await self.readiness.need_engines()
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
        await self.readiness.need_engines()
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
            limits.check_frame_rate(request.max_frame_rate),
            limits.check_encoding(request.position_encoding),
        )
        await self.readiness.need_engines()  # a session restored in its host names its engine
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
        await self.readiness.need_engines()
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
        await self.readiness.need_engines()
        held, new_id, labels = await self.sessions.branch(
            request.session_id, request.secret, request.generation_id
        )
        return generation_info(held.view, new_id, labels)

    @unary
    async def ExportCandidate(
        self, request: pb.CandidateRef, context: grpc.aio.ServicerContext
    ) -> pb.ExportCandidateResponse:
        _check_ref(request.session_id, request.secret)
        await self.readiness.need_engines()
        filename, text = await self.sessions.export(
            request.session_id, request.secret, request.generation_id, request.candidate_index
        )
        return pb.ExportCandidateResponse(filename=filename, bvh=text)
