"""What every engine offers the service, whatever its genes.

An engine session is an Evolution (the IEC core) plus a way to turn a generation's genes
into candidates a person can watch. The service knows engines only through this class
and the registry in engines/__init__.py (`create(kind, library, options, ga, seed)`,
`restore(kind, library, state)`, `support(motion)`): it never names one. A state is data,
restored from its stored genes (ga.Evolution.from_state), never re-bred.
"""

from __future__ import annotations

import contextlib
import pickle
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..errors import ResourceExhausted
from ..lru import Lru
from ..motion import Motion
from .ga import (
    Evolution,
    FitnessMap,
    GaOptions,
    GeneOps,
    PreferenceHooks,
    RatingsCheck,
    check_scores,
    resolve_options,
    score_fitness,
)
from .legacy import STATE_FORMAT
from .preference import utility_from_scores

if TYPE_CHECKING:
    from ..library import Library
    from .preparation import Preparation


class Candidate:
    """One thing shown to the user: a motion and what it is.

    `motion` may be given as a function that builds it: Generate's candidates are mostly
    streamed, not exported, and their `positions` come cheaper than forward kinematics
    of the built motion (blend.Joiner.positions). Such a candidate names a `layout`, a
    motion with the same skeleton, frame time and facts, for what the wire needs to know
    before (or without) the motion being built."""

    def __init__(
        self,
        motion: Motion | Callable[[], Motion],
        label: str,  # short, human readable ("walk 0.0-1.2s > jump 3.1-4.0s", "w=[1.0 0.3]")
        motion_id: str = "",  # retrieve: the library entry shown
        start_time: float = 0.0,  # retrieve with windows: the part of the clip shown
        end_time: float = 0.0,
        *,
        # File-space world positions (F', J, 3) of every step-th frame of the motion.
        positions: Callable[[int], np.ndarray] | None = None,
        layout: Motion | None = None,
    ) -> None:
        self._motion: Motion | None = None
        self._build: Callable[[], Motion] | None = None
        if isinstance(motion, Motion):
            self._motion = motion
            layout = layout if layout is not None else motion
        else:
            self._build = motion
        if layout is None:
            raise ValueError("a candidate built on demand needs its layout")
        self.layout: Motion = layout
        self.label = label
        self.motion_id = motion_id
        self.start_time = start_time
        self.end_time = end_time
        self.positions = positions

    @property
    def motion(self) -> Motion:
        """The motion, in file units (the service converts to metres, Y-up for the wire)."""
        if self._motion is None:
            assert self._build is not None
            self._motion = self._build()
        return self._motion

    @property
    def frame_time(self) -> float:
        return float(self.layout.frame_time)


#: The most joint-frames (candidates x frames x joints) one generation may build: about
#: six seconds of one core. Past it, one session's Rate holds its engine host (and every
#: other session there) for a minute; it is refused before any work, saying what to ask
#: for instead.
MAX_GENERATION_JOINT_FRAMES = 32_000_000


def check_work(joint_frames: int, advice: str = "a smaller population or a shorter motion") -> None:
    if joint_frames > MAX_GENERATION_JOINT_FRAMES:
        raise ResourceExhausted(
            f"one generation of this session would build {joint_frames:,} joint-frames "
            f"(candidates x frames x joints); this server builds at most "
            f"{MAX_GENERATION_JOINT_FRAMES:,}: ask for {advice}"
        )


class OverBound(Exception):
    """A session made or restored inside `bounded(n)` whose work is over n: raised before
    any of that work. Not a refusal: the caller makes it elsewhere (a service's light
    engine host hands it to a process of its own, service/hosts.py)."""


_BOUND: ContextVar[int] = ContextVar("iec_motion_work_bound", default=0)


@contextlib.contextmanager
def bounded(joint_frames: int) -> Iterator[None]:
    """Sessions made or restored inside are OverBound if one generation (`work`) or their
    preparation here (`setup_work`) is over `joint_frames` (0: no bound)."""
    token = _BOUND.set(joint_frames)
    try:
        yield
    finally:
        _BOUND.reset(token)


class EngineSession(ABC):
    """Base of the three engines' sessions."""

    kind: ClassVar[str]  # "generate", "edit" or "retrieve"
    rating_kind: ClassVar[str]  # "scores" (1..5) or "levels" (bad / normal / good)
    default_population: ClassVar[int] = 8
    # Per-preset tweaks of the GA options for this engine, e.g. its population size.
    engine_presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    # True when each candidate depends on its own gene alone, so candidates of genes
    # met again can be reused. (Retrieve's picks depend on the whole generation.)
    per_gene: ClassVar[bool] = True
    # Generations whose candidates stay in memory; older ones are rebuilt from genes.
    keep_generations: ClassVar[int] = 3
    # The server's background preparation (service/) a session of this engine waits for
    # before it is created or restored ("": none), by the name its preparer has; so the
    # service asks the engine, and never branches on its kind.
    preparation: ClassVar[str] = ""
    # The engine's options: a dataclass declared with engines/options.option.
    options_class: ClassVar[type]

    @classmethod
    def preparation_work(cls) -> Preparation | None:
        """The work behind `preparation` (engines/preparation.py), which the service runs
        in a background worker; None for an engine with no preparation."""
        return None

    def __init__(
        self,
        library: Library,
        options: Mapping[str, Any],
        ga: Mapping[str, Any] | None,
        seed: int,
        state: Mapping[str, Any] | None = None,
    ) -> None:
        self.library = library
        self.options = self.resolve(options)
        work = None
        if state is None:
            ga_options = resolve_options(
                ga, population=self.default_population, engine_presets=self.engine_presets
            )
            # Refused before any of it is done (a stored session was accepted once).
            work = self.work(ga_options.population)
            check_work(work, self.work_advice)
        self._check_bound(work, state)
        self.prepare()
        ops = self.gene_ops()
        if state is None:
            self.evolution: Evolution[Any] = Evolution(
                ops, ga_options, seed, self.check_ratings, self.fitness, hooks=self.hooks()
            )
        else:
            if state.get("format") != STATE_FORMAT:
                raise ValueError(
                    f"the state has format {state.get('format', 1)}, this version reads "
                    f"{STATE_FORMAT}; migrate it first (engines/legacy.migrate)"
                )
            self.evolution = Evolution.from_state(
                ops, self.loaded_state(state), self.check_ratings, self.fitness, hooks=self.hooks()
            )
        # Candidates of recently shown generations, with the gene key of each.
        self._built: Lru[int, list[tuple[bytes, Candidate]]] = Lru(self.keep_generations)

    # ----------------------------------------------------- for the service

    @classmethod
    def named_motions(cls, options: Mapping[str, Any]) -> list[str]:
        """The library motions a new session's (unresolved) options name: one removed
        from the library refuses the session."""
        return []

    @classmethod
    def with_own_defaults(cls, options: Mapping[str, Any], own: Any) -> dict[str, Any]:
        """A new session's options, with what it takes from the server's own clips
        (`own`: the library without uploads) where the request leaves it out. Uploads
        join a session only when named, so that one client's upload never changes
        everyone's default sessions."""
        return dict(options)

    def work(self, population: int) -> int:
        """At most how many joint-frames one generation of `population` candidates builds
        (forward kinematics and the wire form cost that much), from the resolved options
        alone, before any of it (prepare included) is done; 0: small or unknown."""
        return 0

    # What a request refused by its work estimate should ask for instead.
    work_advice: ClassVar[str] = "a smaller population or a shorter motion"

    def setup_work(self) -> int:
        """What `prepare` costs in this process, in `work`'s units (a joint-frame built),
        estimated from the resolved options before it runs; 0: little, or made
        elsewhere (a preparer's tables) or cached here."""
        return 0

    def _check_bound(self, work: int | None, state: Mapping[str, Any] | None) -> None:
        """OverBound, before `prepare`, if this session is more work than `bounded` lets
        it be here. `work`: one generation's, if known (a restored session's population
        is in its stored GA options)."""
        bound = _BOUND.get()
        if not bound:
            return
        if work is None and state is not None:
            population = dict(state.get("options") or {}).get("population")
            if isinstance(population, int) and population > 0:
                work = self.work(population)
        heaviest = max(work or 0, self.setup_work())
        if heaviest > bound:
            raise OverBound(f"{heaviest:,} joint-frames of work, over {bound:,} here")

    # ----------------------------------------------------- for the engines

    @classmethod
    @abstractmethod
    def unusable(cls, motion: Motion) -> str:
        """Why this engine cannot use a library motion, in plain words; "" if it can.
        The library lists it per entry (Library's `support`, engines.support)."""

    @abstractmethod
    def resolve(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """Validate the engine's options (ValueError naming the bad one), fill defaults."""

    @abstractmethod
    def prepare(self) -> None:
        """Per-session precomputation (tables, decompositions); cached where possible."""

    @abstractmethod
    def gene_ops(self) -> GeneOps[Any]: ...

    @property
    @abstractmethod
    def check_ratings(self) -> RatingsCheck: ...

    @property
    @abstractmethod
    def fitness(self) -> FitnessMap: ...

    @abstractmethod
    def build_candidates(self, genes: list[Any]) -> list[Candidate]:
        """Turn one generation's genes into candidates, in order, one per gene."""

    def info(self) -> dict[str, Any]:
        """Engine facts a client needs (e.g. edit: band_count)."""
        return {}

    def warm(self, deadline: float) -> bool:
        """Make what this process's later sessions of the same options share (the
        engine's own caches), ahead of the first session that needs it, until
        `time.perf_counter()` passes `deadline`; called again, it goes on. True once
        nothing is left. The default: nothing beyond `prepare`, already done."""
        return True

    # A stored state in the engine's own terms (Generate: what its genes' indices are).

    def loaded_state(self, state: Mapping[str, Any]) -> Mapping[str, Any]:
        """A stored state as Evolution.from_state reads it (called after `prepare`)."""
        return state

    def stored_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """The state as stored: `Evolution.to_state`'s, with what the engine adds."""
        return state

    def shown_genes(self, generation_id: int) -> list[Any]:
        """What `build_candidates` builds for a generation: its genes, unless the engine
        keeps another record of what it showed."""
        return list(self.evolution.get(generation_id).genes)

    # The preference model (GA option `preference`, engines/preference.py) needs these.

    def describe_genes(self, genes: Sequence[Any], shown: bool) -> np.ndarray | None:
        """(N, D) descriptors of what the genes show, cheap (no full motions where it
        can be avoided); None: this engine has none, the plain GA breeds."""
        return None

    def utility(self, ratings: Sequence[Any]) -> np.ndarray:
        return utility_from_scores(ratings)

    def keep_gene(self, genes: Sequence[Any], index: int) -> Any:
        """A gene that shows again what genes[index] showed in its generation."""
        return genes[index]

    def choose_genes(
        self, generations: Sequence[Any], population: int, exploration: float, rng: Any
    ) -> list[Any] | None:
        """The next generation from the engine's own model of every rating so far;
        None (the default): the GA breeds a pool and the GP picks from it."""
        return None

    def hooks(self) -> PreferenceHooks[Any] | None:
        if type(self).describe_genes is EngineSession.describe_genes:
            return None
        return _Hooks(self)

    # ----------------------------------------------------- for the service

    @property
    def ga_options(self) -> GaOptions:
        return self.evolution.options

    @property
    def seed(self) -> int:
        return self.evolution.seed

    def candidates(self, generation_id: int) -> list[Candidate]:
        """The generation's candidates. A gene met again (an elite, a child that
        crossover and mutation left unchanged, a branch's copy) reuses the candidate
        built for it recently, when the engine builds each candidate from its own gene
        alone; most of a generation's genes were in the one before."""
        found = self._built.get(generation_id)
        if found is not None:
            return [c for _, c in found]
        genes = self.shown_genes(generation_id)
        keys = [_gene_key(g) for g in genes]
        if self.per_gene:
            known = {k: c for built in self._built.values() for k, c in built}
            # One build per distinct new gene (a generation may hold a gene twice).
            first = {k: i for i, k in reversed(list(enumerate(keys))) if k not in known}
            order = sorted(first.values())
            built = self.build_candidates([genes[i] for i in order])
            for i, cand in zip(order, built, strict=True):
                known[keys[i]] = cand
            cands = [known[k] for k in keys]
        else:
            cands = self.build_candidates(list(genes))
        self._built.put(generation_id, list(zip(keys, cands, strict=True)))
        return cands

    def drop_built(self) -> None:
        """Forget the candidates built so far (memory), keeping everything else: they
        are built again from their genes when asked for."""
        self._built.clear()

    def rate(self, generation_id: int, ratings: list[Any]) -> int:
        return self.evolution.rate(generation_id, ratings).id

    def branch(self, generation_id: int) -> int:
        return self.evolution.branch(generation_id).id

    def state(self) -> dict[str, Any]:
        """Everything needed to restore this session exactly (plain JSON data): the state
        format (engines/legacy.py migrates older ones), the engine's options and the
        Evolution's history."""
        return self.stored_state(
            {
                "format": STATE_FORMAT,
                "kind": self.kind,
                "engine_options": self.options,
                **self.evolution.to_state(),
            }
        )


class ScoredSession(EngineSession):
    """An engine whose candidates are rated on scores 1..5 (generate, edit)."""

    rating_kind: ClassVar[str] = "scores"

    @property
    def check_ratings(self) -> RatingsCheck:
        return check_scores(1, 5)

    @property
    def fitness(self) -> FitnessMap:
        return score_fitness


class _Hooks:
    def __init__(self, engine: EngineSession) -> None:
        self.engine = engine

    def describe(self, genes: Sequence[Any], shown: bool) -> np.ndarray:
        out = self.engine.describe_genes(genes, shown)
        assert out is not None
        return out

    def utility(self, ratings: Sequence[Any]) -> np.ndarray:
        return self.engine.utility(ratings)

    def keep(self, genes: Sequence[Any], index: int) -> Any:
        return self.engine.keep_gene(genes, index)

    def choose(
        self, generations: Sequence[Any], population: int, exploration: float, rng: Any
    ) -> list[Any] | None:
        return self.engine.choose_genes(generations, population, exploration, rng)


def _gene_key(gene: Any) -> bytes:
    # pickle is exact for the genes' numbers (repr would summarise long arrays).
    return pickle.dumps(gene, protocol=pickle.HIGHEST_PROTOCOL)
