"""An engine host: one worker process holding a shard of the engine sessions.

Engine work (breeding, the preference model, building candidates, forward kinematics
for the wire) is pure Python and numpy that holds the GIL. Run in the server's own
process, fifty users' generations queue on one core and the event loop (health checks,
streams, token checks) waits behind them. So every session lives in one host process,
chosen by its id (hosts.py); the server's process keeps only the gRPC side: checking
secrets, the session store, streaming bytes.

A host keeps a copy of the library, loaded from the same folders, and replays the
original's changes (uploads, removals) that each call carries (Library.apply). It keeps
the engines of its sessions in an LRU cache; a session it does not hold is `NotHosted`,
and the server restores it from the store. What it returns is plain data (views of the
session, wire-ready candidates), never an engine. Its errors cross back as the client
errors they are, or, for anything unexpected, as `HostInternalError` with a log id (the
traceback is logged here, where it still exists).

Every function here runs in the host process; the module's one global is the host.
Large wire forms go back through shared memory (wire_spool.py).
"""

from __future__ import annotations

import functools
import gc
import logging
import os
import secrets
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .. import bvh, engines
from ..engines import ga
from ..engines.base import Candidate, EngineSession, OverBound, bounded
from ..errors import ClientError, NotFound
from ..library import Change, Library
from ..lru import Lru
from . import convert, limits, wire_spool
from .heap import give_back_freed
from .wire_spool import SpooledWire, spool

log = logging.getLogger("iec_motion.service.engine_host")

#: Wire-ready generations kept per session (what a viewer streams, and the next one).
KEEP_WIRES = 2
#: Library motions kept wire-ready per host (StreamMotion of the same clip again).
KEEP_MOTION_WIRES = 8
#: Sessions per host that keep their built candidates and wire forms (megabytes each);
#: the others keep only their engine (genes, GA state, preference model: a restore would
#: replay every rating) and build their candidates again when next asked.
KEEP_BUILT = 64


class NotHosted(Exception):
    """This host does not hold the session (never did, evicted, or restarted)."""


class HostInternalError(Exception):
    """Something failed that is not the client's doing (INTERNAL; the message has the
    log id the host logged the traceback under)."""


@dataclass(frozen=True)
class GenerationView:
    id: int
    depth: int
    candidate_count: int
    rated: bool
    parent: int | None
    ratings: tuple[Any, ...] | None


@dataclass(frozen=True)
class SessionView:
    """What the server needs to answer about a session, without its engine."""

    kind: str
    rating_kind: str
    seed: int
    current: int
    ga_options: dict[str, Any]
    options: dict[str, Any]
    info: dict[str, Any]
    generations: tuple[GenerationView, ...]

    def generation(self, gen_id: int) -> GenerationView:
        for gen in self.generations:
            if gen.id == gen_id:
                return gen
        raise ga.UnknownGenerationError(f"no generation {gen_id} in this session")


@dataclass(frozen=True)
class LibraryWire:
    """A candidate that is a library motion, unchanged (retrieve's): the server keeps
    those wire forms itself (library_wires.py), so only this reference crosses."""

    motion_id: str
    content_hash: str
    step: int
    encoding: int = convert.FLOAT32


@dataclass(frozen=True)
class Shown:
    """A generation ready to stream: serialized candidate headers (protobuf messages do
    not pickle) and wire-ready motions (or references to library ones), in one stream
    form (max frame rate and position encoding)."""

    generation_id: int
    form: convert.StreamForm
    headers: list[bytes]
    wires: list[convert.WireMotion | LibraryWire | SpooledWire]

    @property
    def nbytes(self) -> int:
        return sum(len(w.positions) for w in self.wires if isinstance(w, convert.WireMotion))


#: What Rate and Branch return: (new generation, the state to store, the session's view,
#: the new generation's labels, the new generation ready to stream).
Changed = tuple[int, dict[str, Any], SessionView, list[str], Shown]


@dataclass
class Loaded:
    """A hosted engine session and its wire-ready candidates."""

    engine: EngineSession
    # Wire-ready candidates by (generation, stream form): what a viewer streams.
    wire: Lru[tuple[int, convert.StreamForm], list[convert.WireMotion | LibraryWire]] = field(
        default_factory=lambda: Lru(KEEP_WIRES)
    )
    # The form of the session's last stream: Rate and Branch convert the next generation
    # in it, so the stream that follows finds it ready.
    stream_form: convert.StreamForm = convert.EVERY_FRAME

    def build(self, gen_id: int) -> list[Candidate]:
        return self.engine.candidates(gen_id)

    def wires(
        self, gen_id: int, form: convert.StreamForm, library: Library
    ) -> list[convert.WireMotion | LibraryWire]:
        """Each candidate's wire form in `form`, or a reference where it is a library
        clip shown unchanged (the server keeps those: library_wires.py). The frame step
        is each candidate's own (retrieve mixes 120 and 30 fps clips)."""
        key = (gen_id, form)
        found = self.wire.get(key)
        if found is None:
            found = []
            for c in self.build(gen_id):
                step = convert.frame_step(c.frame_time, form.max_frame_rate)
                entry = library.get(c.motion_id) if c.motion_id in library else None
                # (A candidate built on demand is never the library's: no build to ask.)
                if entry is not None and c.positions is None and entry.motion is c.motion:
                    found.append(LibraryWire(entry.id, entry.content_hash, step, form.encoding))
                else:
                    found.append(convert.encoded(convert.candidate_wire(c, step), form.encoding))
            self.wire.put(key, found)
        return found

    def view(self) -> SessionView:
        engine = self.engine
        gens = tuple(
            GenerationView(
                id=g.id,
                depth=g.depth,
                candidate_count=len(g.genes),
                rated=g.rated,
                parent=g.parent,
                ratings=None if g.ratings is None else tuple(g.ratings),
            )
            for g in engine.evolution.generations
        )
        return SessionView(
            kind=engine.kind,
            rating_kind=engine.rating_kind,
            seed=int(engine.seed),
            current=engine.evolution.current,
            ga_options=engine.ga_options.to_dict(),
            options=dict(engine.options),
            info=dict(engine.info()),
            generations=gens,
        )

    def labels(self, gen_id: int) -> list[str]:
        return [c.label for c in self.build(gen_id)]

    def drop_built(self) -> None:
        self.wire.clear()
        self.engine.drop_built()

    def shown(self, gen_id: int, form: convert.StreamForm, library: Library) -> Shown:
        cands = self.build(gen_id)
        headers = [convert.candidate_header(c).SerializeToString() for c in cands]
        wires: list[convert.WireMotion | LibraryWire | SpooledWire] = [
            w if isinstance(w, LibraryWire) else spool(w) for w in self.wires(gen_id, form, library)
        ]
        return Shown(gen_id, form, headers, wires)


def stored_part(state: dict[str, Any], gen_ids: Sequence[int]) -> dict[str, Any]:
    """The state's head and only the named generations: what the store writes (the
    others are stored already), so that a Rate does not send the whole history back."""
    wanted = set(gen_ids)
    gens = [g for g in state.get("generations", []) if int(g["id"]) in wanted]
    return {**state, "generations": gens}


class Host:
    def __init__(
        self,
        recipe: dict[str, Any],
        cache_size: int,
        work_limit: int = 0,
        own_process: bool = False,
    ) -> None:
        # The library copy is loaded by the first call (`library`), not here: the process
        # starts, and imports its engines, while the server's library is still being
        # prepared; the server calls it once the library's snapshot is on disk.
        self.recipe = recipe
        # A light lane's bound on one call's work (joint-frames; 0 in a heavy lane: none):
        # a session or a library motion over it is OverBound, before any of that work,
        # and the server sends it to the host's heavy lane (hosts.py).
        self.work_limit = work_limit
        # A host in a process of its own (start) freezes what lives as long as it out of
        # the cycle collector's way; one made in another process (a test's) must not:
        # gc.freeze is the whole process's, and what it froze is never collected.
        self.own_process = own_process
        # Every engine's modules (scipy among them: seconds under load) imported while
        # the host starts, not in the first CreateSession it serves.
        engines.engine_class(engines.KINDS[0])
        self.applied = 0  # the original library's changes replayed so far
        self.cache_size = max(1, cache_size)
        self.sessions: OrderedDict[str, Loaded] = OrderedDict()
        self.motion_wires: Lru[tuple[str, int], convert.WireMotion] = Lru(KEEP_MOTION_WIRES)
        # Engines being warmed (warm), by engine kind: sessions of no one.
        self.warming: dict[str, EngineSession] = {}

    @functools.cached_property
    def library(self) -> Library:
        """This host's copy of the library, loaded when first asked for (from the
        folder's snapshot: its arrays mapped, no file parsed)."""
        library = Library(**self.recipe)
        if self.own_process:
            # It lives as long as the host: out of the cycle collector's way (as what
            # the host imported, start), a full collection does not walk it each time.
            gc.collect()
            gc.freeze()
        return library

    def get_ready(self) -> None:
        """Load the library copy and import what the engines import where first used:
        before the host is offered sessions (EngineHosts.warm), not in the first one."""
        _ = self.library
        engines.import_deferred()

    def sync(self, changes: Sequence[tuple[int, Change]]) -> None:
        for number, change in changes:
            if number > self.applied:
                self.library.apply(change)
                self.applied = number
                self.motion_wires.clear()  # cheap to rebuild; ids may now mean other bytes

    # ------------------------------------------------------------ sessions

    def _get(self, session_id: str) -> Loaded:
        loaded = self.sessions.get(session_id)
        if loaded is None:
            raise NotHosted(session_id)
        self._used(session_id)
        return loaded

    def _light(self, joint_frames: int, what: str) -> None:
        if self.work_limit and joint_frames > self.work_limit:
            raise OverBound(f"{what}: {joint_frames:,} joint-frames, over {self.work_limit:,}")

    def _keep(self, session_id: str, engine: EngineSession) -> Loaded:
        loaded = Loaded(engine)
        self.sessions[session_id] = loaded
        self._used(session_id)
        while len(self.sessions) > self.cache_size:
            self.sessions.popitem(last=False)
        return loaded

    def _used(self, session_id: str) -> None:
        self.sessions.move_to_end(session_id)
        if len(self.sessions) > KEEP_BUILT:
            # The session that just fell out of the most recent KEEP_BUILT.
            older = list(self.sessions)[-KEEP_BUILT - 1]
            self.sessions[older].drop_built()

    def create(
        self,
        session_id: str,
        kind: str,
        options: dict[str, Any],
        ga_overrides: dict[str, Any],
        seed: int,
    ) -> tuple[dict[str, Any], SessionView, list[str]]:
        with bounded(self.work_limit):
            engine = engines.create(kind, self.library, options, ga_overrides, seed)
        loaded = self._keep(session_id, engine)
        return engine.state(), loaded.view(), loaded.labels(engine.evolution.current)

    def restore(self, session_id: str, kind: str, state: dict[str, Any]) -> dict[str, Any] | None:
        """Restore a stored session here; its state if the restore changed what is to be
        stored (a migrated layout, Generate genes mapped onto a table cut otherwise), so
        that the server stores it once, else None."""
        try:
            with bounded(self.work_limit):
                engine = engines.restore(kind, self.library, state)
        except ClientError as exc:
            raise ga.PreconditionError(
                f"session {limits.excerpt(session_id)} cannot be restored: {exc}"
            ) from exc
        self._keep(session_id, engine)
        now = engine.state()
        return None if now == state else now

    def forget(self, session_id: str) -> None:
        if self.sessions.pop(session_id, None) is not None:
            give_back_freed()

    def warm(self, kind: str, options: dict[str, Any], seconds: float) -> bool:
        """Warm what `kind`'s sessions of these (a server's default) options share in
        this host (EngineSession.warm) for about `seconds`, so that a burst of new
        sessions does not make it in their first generations; True once it is all
        made. Called again, it goes on. The first call also loads the engine's table or
        index, as the first CreateSession would."""
        engine = self.warming.get(kind)
        if engine is None:
            with bounded(self.work_limit):
                engine = engines.create(kind, self.library, options, {}, 0)
            self.warming[kind] = engine
        done = engine.warm(time.perf_counter() + seconds)
        if done:
            del self.warming[kind]
        return done

    def view(self, session_id: str) -> tuple[SessionView, list[str]]:
        loaded = self._get(session_id)
        return loaded.view(), loaded.labels(loaded.engine.evolution.current)

    def labels(self, session_id: str, gen_id: int) -> list[str]:
        return self._get(session_id).labels(gen_id)

    def rate(self, session_id: str, gen_id: int, ratings: list[Any]) -> Changed:
        """Rate, then build and convert the next generation at the session's last stream
        rate: the stream that follows then needs no second call here. The engine has
        changed when this returns: the server forgets the session here if it cannot
        store the state."""
        return self._change(
            session_id, lambda e: e.rate(gen_id, ratings), lambda new_id: [gen_id, new_id]
        )

    def branch(self, session_id: str, gen_id: int) -> Changed:
        return self._change(session_id, lambda e: e.branch(gen_id), lambda new_id: [new_id])

    def _change(
        self,
        session_id: str,
        change: Callable[[EngineSession], int],
        to_store: Callable[[int], list[int]],
    ) -> Changed:
        """Apply `change` (the new generation's id) to the session's engine; then its
        state's generations `to_store(new id)` and the new generation, ready to stream."""
        loaded = self._get(session_id)
        try:
            new_id = change(loaded.engine)
        except ClientError:
            raise  # refused before anything changed
        except BaseException:
            self.forget(session_id)
            raise
        try:
            state = stored_part(loaded.engine.state(), to_store(new_id))
            shown = loaded.shown(new_id, loaded.stream_form, self.library)
            return new_id, state, loaded.view(), loaded.labels(new_id), shown
        except BaseException:
            self.forget(session_id)  # changed but not stored: replay what was
            raise

    def candidates(self, session_id: str, gen_id: int | None, form: convert.StreamForm) -> Shown:
        loaded = self._get(session_id)
        gen = loaded.engine.evolution.current if gen_id is None else gen_id
        loaded.stream_form = form
        return loaded.shown(gen, form, self.library)

    def export(self, session_id: str, gen_id: int, index: int) -> str:
        cands = self._get(session_id).build(gen_id)
        if not 0 <= index < len(cands):
            raise NotFound(f"generation {gen_id} has candidates 0..{len(cands) - 1}, not {index}")
        return bvh.export_text(cands[index].motion)

    # ------------------------------------------------------------ library motions

    def stream_motion(self, motion_id: str, step: int) -> convert.WireMotion | SpooledWire:
        return spool(self._motion_wire(motion_id, step))

    def _motion_wire(self, motion_id: str, step: int) -> convert.WireMotion:
        key = (motion_id, step)
        found = self.motion_wires.get(key)
        if found is None:
            motion = self.library.get(motion_id).motion
            self._light(-(-motion.num_frames // step) * motion.num_joints, motion_id)
            found = convert.wire_motion(motion, step)
            self.motion_wires.put(key, found)
        return found

    def export_motion(self, motion_id: str) -> str:
        motion = self.library.get(motion_id).motion
        self._light(motion.num_frames * motion.num_joints, motion_id)
        return bvh.export_text(motion)


# ---------------------------------------------------------------- the process

_HOST: Host | None = None

#: Errors sent back as they are: refusals (the client's doing, or a limit), and the
#: host's own "not held here" signal. Anything else is a bug, logged here with a log id.
_PASSED_BACK: tuple[type[BaseException], ...] = (NotHosted, OverBound, ClientError, MemoryError)


def start(
    recipe: dict[str, Any], cache_size: int, spool_prefix: str | None = None, work_limit: int = 0
) -> None:
    """The host process's initializer (its library copy is loaded by the first call)."""
    global _HOST
    wire_spool.PREFIX = spool_prefix
    logging.basicConfig(format=f"%(asctime)s host {os.getpid()} %(levelname)s %(message)s")
    _HOST = Host(recipe, cache_size, work_limit, own_process=True)
    # What the host imported lives as long as it: out of the cycle collector's way
    # (server.py does the same; the library copy, Host.library, once loaded).
    gc.collect()
    gc.freeze()


def started() -> int:
    """Nothing but an answer once the host has started (its engines imported, its
    library not yet loaded): what EngineHosts.spawn calls."""
    return os.getpid()


def call(changes: Sequence[tuple[int, Change]], method: str, args: tuple[Any, ...]) -> Any:
    """Run `Host.<method>(*args)` after replaying the library's new changes."""
    if _HOST is None:  # pragma: no cover - the initializer always runs first
        raise HostInternalError("the engine host did not start")
    try:
        _HOST.sync(changes)
        fn: Callable[..., Any] = getattr(_HOST, method)
        return fn(*args)
    except _PASSED_BACK:
        raise
    except Exception as exc:  # noqa: BLE001 - logged here, where the traceback is
        raise _internal(exc) from None


def _internal(exc: BaseException) -> HostInternalError:
    log_id = secrets.token_hex(4)
    log.error("engine work failed [log id %s]", log_id, exc_info=exc)
    return HostInternalError(f"internal error (log id {log_id}: the server's log has the details)")
