"""The Generate engine: breed sequences of library sub-motions (the paper's section 4).

A gene is a tuple of L sub-motion indices (L fixed when the session starts). Every gene
any operator returns keeps the transition table (each element may follow the one before)
and the head/tail rule (a clip's first sub-motion only first, its last only last):

- random: a random walk through the table, only through sub-motions from which the walk
  can still reach length L (so a gene of length L always comes out);
- crossover: one point, only where parent A's element may be followed by parent B's next;
- mutation, "segment" (default): a run of 1..ceil(L/2) elements walked afresh so that it
  still joins both of its neighbours (a table is mostly continuations, so a single
  element rarely has any alternative, and one-element changes stall the search);
  "point": one element replaced by another that fits both neighbours. Either falls back
  to walking the gene's tail afresh from a random position.

Options (all optional; docs/generate.md explains the defaults):
  gene_length   6          sub-motions per gene
  blend_frames  ~1/3 s     frames blended at a transition (and the distance window)
  metric        "point_cloud" | "paper"
  blend         "slerp" | "euler_lerp"
  alignment     "point_cloud" | "root"
  motion_ids    the largest group of skeleton-compatible library clips
  threshold     automatic; metres of RMS joint distance ("point_cloud") or degrees
                ("paper")
  seam_limit    1.0        a transition is kept only if its (slerp) blend keeps joint
                           accelerations within this multiple of the sources' 99th
                           percentile; 0 turns the screen off
  pair_transitions  6      per ordered pair of different clips, up to this many of its
                           best transitions are kept even above `threshold` (0: the
                           global threshold only, as the paper)
  pair_threshold    automatic (15 % of the rest height RMS); the limit for those, in
                           the units of `threshold`
  mutation      "segment" | "point"   what a mutation changes (above)
  search        "auto" | "index" | "exhaustive"   how transition candidates are found
                (auto: exhaustive up to about 4 minutes of motion, the index above)
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import FailedPrecondition, InvalidArgument
from ...motion import Motion
from ...names import entry_names
from ..base import Candidate, ScoredSession
from . import records
from .blend import Joiner, Piece, pieces_or
from .options import MUTATIONS, GenerateOptions, resolve_generate_options
from .preparation import TablePreparation
from .segment_rows import cached_rows, rows_path, save_rows, segment_rows
from .shared_tables import held, prepared
from .table import load_table, saved_table_key, table_key, table_path
from .transitions import (
    TABLE_VERSION,
    Params,
    TooFewTransitions,
    TransitionTable,
    default_motion_ids,
)

if TYPE_CHECKING:
    from ...library import Library

__all__ = ["GenerateOps", "GenerateSession", "Gene"]

Gene = tuple[int, ...]
#: What `GenerateSession.warm` makes ahead per table at most (positions and blends; the
#: bundled library's 172 transitions and 4 clips hold 8 MB): a large archive's are
#: warmed in part, the rest made as genes first use them.
WARM_BYTES = 64 << 20


class GenerateOps:
    """Gene operators over one transition table; genes of a fixed length."""

    def __init__(self, table: TransitionTable, length: int, mutation: str = "segment") -> None:
        if length < 1:
            raise InvalidArgument(f"gene_length must be at least 1, got {length}")
        if mutation not in MUTATIONS:
            raise InvalidArgument(f"mutation must be one of {list(MUTATIONS)}, got {mutation!r}")
        self.table = table
        self.length = length
        self.mutation = mutation
        self.follows = table.follows
        # can[l, s]: a walk of l sub-motions starts at s.
        self.can = table.walk_lengths(length)
        self.starts = np.flatnonzero(self.can[length])
        self._walk_options: dict[tuple[int, int], np.ndarray] = {}
        self._reach: dict[tuple[int, int], list[np.ndarray]] = {}
        self._sparse: Any = None
        if len(self.starts) == 0:
            raise TooFewTransitions(
                f"the transition table ({len(table)} sub-motions) has no sequence of "
                f"{length} sub-motions: lower gene_length, add clips or raise threshold"
            )

    # --------------------------------------------------------------- walks

    def _walk(self, prev: int, count: int, rng: np.random.Generator) -> list[int]:
        """`count` more elements after `prev`, each able to finish the gene."""
        out: list[int] = []
        for left in range(count, 0, -1):
            options = self._options(prev, left)
            prev = int(options[rng.integers(len(options))])
            out.append(prev)
        return out

    def _options(self, prev: int, left: int) -> np.ndarray:
        """The sub-motions that may follow `prev` and still finish a walk of `left`,
        remembered: a row scan of the table per step was most of the time of breeding
        the preference model's offspring (80 random walks a generation)."""
        key = (prev, left)
        found = self._walk_options.get(key)
        if found is None:
            found = np.flatnonzero(self.follows[prev] & self.can[left])
            self._walk_options[key] = found
        return found

    def random(self, rng: np.random.Generator) -> Gene:
        first = int(self.starts[rng.integers(len(self.starts))])
        return (first, *self._walk(first, self.length - 1, rng))

    # ----------------------------------------------------------- operators

    def crossover(self, a: Gene, b: Gene, rng: np.random.Generator) -> tuple[Gene, Gene]:
        """One-point crossover at a point where the spliced pair is in the table; a
        child whose splice has no valid point stays its parent."""
        if self.length < 2:
            return a, b
        ga, gb = np.asarray(a), np.asarray(b)
        ab = self.follows[ga[:-1], gb[1:]]  # cut before p = index + 1: a[p-1] -> b[p]
        ba = self.follows[gb[:-1], ga[1:]]
        both = np.flatnonzero(ab & ba) + 1
        if len(both):
            p = int(both[rng.integers(len(both))])
            return a[:p] + b[p:], b[:p] + a[p:]
        pa, pb = np.flatnonzero(ab) + 1, np.flatnonzero(ba) + 1
        c1 = a if len(pa) == 0 else _splice(a, b, int(pa[rng.integers(len(pa))]))
        c2 = b if len(pb) == 0 else _splice(b, a, int(pb[rng.integers(len(pb))]))
        return c1, c2

    def alternatives(self, gene: Gene) -> np.ndarray:
        """(L, N) bool: which sub-motion could replace each element, keeping both of its
        neighbours (the element itself excluded)."""
        g = np.asarray(gene)
        mask = np.ones((len(g), len(self.table)), dtype=bool)
        if len(g) > 1:
            mask[1:] &= self.follows[g[:-1]]
            mask[:-1] &= self.follows[:, g[1:]].T
        mask[np.arange(len(g)), g] = False
        return mask

    def mutate(self, gene: Gene, rng: np.random.Generator) -> Gene:
        if self.mutation == "segment":
            return self.mutate_segment(gene, rng)
        return self.mutate_point(gene, rng)

    def _bridge(self, gene: Gene, p: int, count: int, rng: np.random.Generator) -> Gene | None:
        """gene with elements p..p+count-1 walked afresh, still joining gene[p-1] before
        and gene[p+count] after (None if no such walk differs from the gene)."""
        q = p + count  # the element after the segment, if any
        if q < self.length:
            reach = self._reach_to(gene[q], count)
        else:
            reach = [self.can[left] for left in range(1, count + 1)]
        first = self.follows[gene[p - 1]] if p > 0 else np.ones(len(self.table), dtype=bool)
        if not (first & reach[count - 1]).any():
            return None
        out = list(gene[:p])
        allowed = first
        for left in range(count, 0, -1):
            options = np.flatnonzero(allowed & reach[left - 1])
            x = int(options[rng.integers(len(options))])
            out.append(x)
            allowed = self.follows[x]
        new = tuple(out) + gene[q:]
        return None if new == gene else new

    def _reach_to(self, target: int, count: int) -> list[np.ndarray]:
        """reach[l][s]: a walk of l + 1 elements from s ends just before `target`;
        remembered, with the table as a sparse matrix (a dense int copy of a 2,000-clip
        table per mutation was most of a generation: 40 ms)."""
        key = (target, count)
        found = self._reach.get(key)
        if found is None:
            if self._sparse is None:
                from scipy.sparse import csr_matrix

                self._sparse = csr_matrix(self.follows, dtype=np.int32)
            found = [self.follows[:, target]]
            for _ in range(count - 1):
                found.append((self._sparse @ found[-1].astype(np.int32)) > 0)
            if len(self._reach) >= 4096:  # bounded memory on a big table
                self._reach.clear()
            self._reach[key] = found
        return found

    def mutate_segment(self, gene: Gene, rng: np.random.Generator) -> Gene:
        """A run of 1..ceil(L/2) elements walked afresh between its neighbours."""
        longest = -(-self.length // 2)
        for _ in range(4):
            count = int(rng.integers(1, longest + 1))
            p = int(rng.integers(self.length - count + 1))
            new = self._bridge(gene, p, count, rng)
            if new is not None:
                return new
        return self.mutate_point(gene, rng)

    def mutate_point(self, gene: Gene, rng: np.random.Generator) -> Gene:
        """One element replaced by another that fits both neighbours."""
        mask = self.alternatives(gene)
        positions = np.flatnonzero(mask.any(axis=1))
        if len(positions):
            p = int(positions[rng.integers(len(positions))])
            options = np.flatnonzero(mask[p])
            x = int(options[rng.integers(len(options))])
            return gene[:p] + (x,) + gene[p + 1 :]
        p = int(rng.integers(self.length))
        if p == 0:
            return self.random(rng)
        return gene[:p] + tuple(self._walk(gene[p - 1], self.length - p, rng))

    # ------------------------------------------------------------ encoding

    def encode(self, gene: Gene) -> list[int]:
        return [int(s) for s in gene]

    def decode(self, data: Any) -> Gene:
        if not isinstance(data, Sequence) or isinstance(data, (str, bytes)):
            raise InvalidArgument(f"a generate gene is a list of sub-motion indices, got {data!r}")
        if len(data) != self.length:
            raise InvalidArgument(f"a gene has {self.length} sub-motions, got {len(data)}")
        if any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) for s in data):
            raise InvalidArgument(f"sub-motion indices must be integers, got {list(data)!r}")
        gene = tuple(int(s) for s in data)
        why = self.check(gene)
        if why is not None:
            raise InvalidArgument(f"invalid gene {list(gene)}: {why}")
        return gene

    def check(self, gene: Gene) -> str | None:
        if len(gene) != self.length:
            return f"length {len(gene)}, the session's genes have {self.length}"
        return self.table.check_gene(gene)


def _splice(a: Gene, b: Gene, p: int) -> Gene:
    return a[:p] + b[p:]


# ----------------------------------------------------------------- session


# Per table (by its id, for as long as the table lives: its entry goes with it, so an id
# a later table reuses never finds another table's features, and a table no session or
# cache keeps leaves nothing behind).
_SEGMENT_FEATURES: dict[int, tuple[np.ndarray, Any]] = {}


def segment_features(
    table: TransitionTable, clips: Sequence[Any], kept: Path | None = None
) -> tuple[np.ndarray, Any]:
    """(raw (N, D) features of every sub-motion, a raw -> scaled function), once per
    table (segment_rows.py): read from `kept` (beside the cached table, written by the
    background builder) where it holds them, else computed (and kept there)."""
    key = id(table)
    if key in _SEGMENT_FEATURES:
        return _SEGMENT_FEATURES[key]
    rows = cached_rows(kept, table) if kept is not None else None
    if rows is None:
        rows = segment_rows(table, clips)
        if kept is not None:
            save_rows(kept, rows)
    offset = np.maximum(0.01 * np.median(rows, axis=0), 1e-9)
    logs = np.log(np.maximum(rows, 0.0) + offset)
    mu, sd = logs.mean(axis=0), np.maximum(logs.std(axis=0), 1e-9)

    def scaled(raw: np.ndarray) -> np.ndarray:
        return (np.log(np.maximum(raw, 0.0) + offset) - mu) / sd

    _SEGMENT_FEATURES[key] = (rows, scaled)
    weakref.finalize(table, _SEGMENT_FEATURES.pop, key, None)
    return rows, scaled


def _built(joiner: Joiner, gene: tuple[Any, ...], name: str) -> Motion:
    return joiner.build(gene, name=name).motion


def _differ(a: records.Shown, b: records.Shown) -> bool:
    """Whether two records name other sub-motions or other contents of their clips."""
    if a.genes != b.genes:
        return True
    used = {s[0] for g in a.genes for s in g}
    return any(a.clips.get(c) != b.clips.get(c) for c in used)


class GenerateSession(ScoredSession):
    """Sequences of sub-motions of library clips, rated 1..5."""

    kind = "generate"
    options_class = GenerateOptions
    default_population = 8
    # Immigrants (ga.PRESETS) help edit and retrieve, but cost Generate ratings: with the
    # segment mutation its search is exploring enough, and a random gene of six
    # sub-motions is seldom better than a bred one (docs/iec-core.md has the figures).
    engine_presets = {"default": {"immigrants": 0}}

    # Its transition table, built in a worker process, never in a request.
    preparation = "transition_table"

    @classmethod
    def preparation_work(cls) -> TablePreparation:
        return TablePreparation()

    def __init__(
        self,
        library: Library,
        options: Mapping[str, Any],
        ga: Mapping[str, Any] | None,
        seed: int,
        state: Mapping[str, Any] | None = None,
    ) -> None:
        # Generations restored with what they showed where today's table names it
        # otherwise (records.py): generation id -> what it showed.
        self._shown: dict[int, records.Shown] = {}
        self._saved_tables: list[int] | None = None
        if state is not None:
            records.check_clips([str(c) for c in options.get("motion_ids") or []], library)
        super().__init__(library, options, ga, seed, state)

    @classmethod
    def named_motions(cls, options: Mapping[str, Any]) -> list[str]:
        return [str(x) for x in options.get("motion_ids", [])]

    @classmethod
    def with_own_defaults(cls, options: Mapping[str, Any], own: Any) -> dict[str, Any]:
        out = dict(options)
        if not out.get("motion_ids") and own.entries:
            out["motion_ids"] = default_motion_ids(own)
        return out

    @classmethod
    def unusable(cls, motion: Motion) -> str:
        need = Params.of(motion.frame_time).min_segment
        if motion.num_frames >= need:
            return ""
        return f"{motion.num_frames} frames: Generate cuts and joins pieces of at least {need}"

    def resolve(self, options: Mapping[str, Any]) -> dict[str, Any]:
        return resolve_generate_options(self.library, options)

    work_advice = "a smaller population or gene_length, or clips cut into shorter sub-motions"

    def work(self, population: int) -> int:
        """A candidate joins gene_length sub-motions (one may come again) and their
        blends: at most that many of the table's longest, every joint of every frame
        posed and sent. Read from the table in memory, else on disk (a server prepares
        it before the session is made: a 3,000-file archive's table takes a good part
        of a second to load); 0 while it is not there (prepare then builds it)."""
        o = self.options
        table = held(self.library, o)
        if table is None:
            table = load_table(table_path(self.library, table_key(self.library, o)))
        if table is None or len(table.seg_start) == 0:
            return 0
        longest = int((table.seg_stop - table.seg_start).max()) + int(table.blend_frames)
        joints = self.library.get(o["motion_ids"][0]).motion.num_joints
        return population * int(o["gene_length"]) * longest * joints

    def prepare(self) -> None:
        o = self.options
        self.table, self.joiner = prepared(self.library, o)
        self.ops = GenerateOps(self.table, o["gene_length"], o["mutation"])
        # Labels name clips as the library list does: "mb/01_01" where "01_01" is twice.
        self.names = entry_names(self.library.all_entries)
        # The preference model's descriptors, once per table (shared by its sessions):
        # here rather than in a person's first Evolve; read from beside the cached table
        # (computed by the background builder: 8.6 s of CPU for a 300-file archive).
        kept = None
        if self.library.use_cache:
            kept = rows_path(table_path(self.library, table_key(self.library, o)))
        segment_features(self.table, self.joiner.clips, kept)

    def gene_ops(self) -> GenerateOps:
        return self.ops

    def warm(self, deadline: float) -> bool:
        """Every clip's and transition's positions (the joiner is shared by the
        sessions of this table), up to WARM_BYTES: a new gene's candidate then only
        places them."""
        return self.joiner.warm_until(deadline, WARM_BYTES)

    def label(self, gene: Sequence[int] | Sequence[Piece]) -> str:
        t = self.table
        out = []
        for c, start, stop in pieces_or(self.joiner, gene):
            clip = t.clip_ids[int(c)]
            name = self.names.get(clip, clip.rsplit("/", 1)[-1])
            out.append(f"{name} {start * t.frame_time:.1f}-{stop * t.frame_time:.1f}s")
        return " > ".join(out)

    def build_candidates(self, genes: list[Any]) -> list[Candidate]:
        """Candidates of table genes, or of what a restored generation showed (tuples of
        blend.Piece, `shown_genes`). Built on demand (an export): the stream takes the
        positions straight from the clips' (blend.Joiner.positions), a fraction of
        building and posing the motion."""
        joiner = self.joiner
        return [
            Candidate(
                functools.partial(_built, joiner, tuple(gene), f"generated_{i}"),
                self.label(gene),
                positions=functools.partial(joiner.positions, tuple(gene)),
                layout=joiner.layout,
            )
            for i, gene in enumerate(genes)
        ]

    # ------------------------------------------------ what the genes are (records.py)

    def _hashes(self) -> dict[str, str]:
        return {c: self.library.get(c).content_hash for c in self.options["motion_ids"]}

    def loaded_state(self, state: Mapping[str, Any]) -> Mapping[str, Any]:
        """Each stored generation's genes on today's table: the stored indices where
        they still name what the record says, else each gene mapped (records.map_gene);
        what it showed kept where that differs from what its genes are now."""
        hashes = self._hashes()
        self._saved_tables = state.get("saved_tables")
        subs = records.sub_motions(self.table)
        index = {s: i for i, s in enumerate(subs)}
        saved: TransitionTable | None = None
        out = []
        for record in state["generations"]:
            if "sub_motions" in record:
                was = records.read_record(record)
            else:  # format 2 and older: indices into the table it was saved against
                if saved is None:
                    saved = self._saved_table(state, hashes)
                then = records.sub_motions(saved)
                was = records.Shown(
                    tuple(tuple(then[int(i)] for i in g) for g in record["genes"]), hashes
                )
            shown = records.Shown.from_json(record["shown"]) if "shown" in record else was
            genes = []
            for gene in was.genes:
                found = tuple(index.get(s, -1) for s in gene)
                if -1 in found or self.ops.check(found) is not None:
                    found = records.map_gene(self.table, gene)
                genes.append(found)
            now = records.Shown(tuple(tuple(subs[i] for i in g) for g in genes), hashes)
            if _differ(shown, now):
                self._shown[int(record["id"])] = shown
            out.append({**record, "genes": [list(g) for g in genes]})
        return {**state, "generations": out}

    def _saved_table(self, state: Mapping[str, Any], hashes: Mapping[str, str]) -> TransitionTable:
        """The table a state of format 2 or older was saved against: the one a release
        of its time cut, if the library's cache still holds it (table.saved_table_key),
        or today's where it is cut with the same TABLE_VERSION; failing those, today's
        if every stored gene fits it (a cut otherwise leaves genes that break it)."""
        o = state["engine_options"]
        ids = list(o["motion_ids"])
        genes = [tuple(int(s) for s in g) for r in state["generations"] for g in r["genes"]]

        def fits(table: TransitionTable) -> bool:
            return table.clip_ids == ids and all(
                len(g) == self.ops.length and table.check_gene(g) is None for g in genes
            )

        for version in state.get("saved_tables") or [TABLE_VERSION]:
            table: TransitionTable | None = self.table
            if version != TABLE_VERSION:
                key = saved_table_key(o, [hashes[c] for c in ids], int(version))
                table = load_table(table_path(self.library, key))
            if table is not None and fits(table):
                return table
        if fits(self.table):
            return self.table
        raise FailedPrecondition(
            "this session was saved by an earlier release, before sessions recorded what "
            "their sub-motions are, against a transition table this release cuts "
            "otherwise, and the library's cache no longer holds that table: what it "
            "showed is not known; start a new session"
        )

    def stored_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Each generation with what its genes' indices are and, where it differs, what
        it showed (records.py)."""
        hashes = self._hashes()
        gens = []
        for record in state["generations"]:
            out = {**record, **records.describe(self.table, record["genes"], hashes)}
            shown = self._shown.get(int(record["id"]))
            if shown is not None:
                out["shown"] = shown.to_json()
            gens.append(out)
        state = {**state, "generations": gens}
        if self._saved_tables is not None:  # older generations may still be stored so
            state["saved_tables"] = list(self._saved_tables)
        return state

    def shown_genes(self, generation_id: int) -> list[Any]:
        """A restored generation's genes as what it showed (blend.Piece tuples) where its
        genes now name other sub-motions and the clips still hold those frames."""
        genes = super().shown_genes(generation_id)
        shown = self._shown.get(generation_id)
        if shown is None:
            return genes
        out: list[Any] = []
        clip_of = {c: i for i, c in enumerate(self.table.clip_ids)}
        for gene, was in zip(genes, shown.genes, strict=True):
            pieces = [(clip_of.get(c, -1), a, b) for c, a, b in was]
            out.append(tuple(pieces) if self._joinable(pieces) else gene)
        return out

    def _joinable(self, pieces: Sequence[Piece]) -> bool:
        """Whether the clips as they are now hold every frame the pieces join."""
        frames = self.table.clip_frames
        f = self.joiner.blend_frames
        for p, (c, a, b) in enumerate(pieces):
            if c < 0 or not 0 <= a < b <= frames[c]:
                return False
            if p + 1 < len(pieces):
                cn, an, bn = pieces[p + 1]
                joined = cn == c and an == b
                if not joined and (b + f > frames[c] or cn < 0 or an + f >= bn):
                    return False
        return True

    def describe_genes(self, genes: Sequence[Any], shown: bool) -> np.ndarray:
        """The LMA features of a gene's sub-motions, averaged by their durations (the
        joined motion's features without joining it), log-z-scored over the sub-motions."""
        seg, scaled = segment_features(self.table, self.joiner.clips)
        g = np.asarray(genes, dtype=np.int64).reshape(len(genes), -1)
        frames = (self.table.seg_stop - self.table.seg_start).astype(np.float64)[g]
        mean = np.einsum("nl,nld->nd", frames, seg[g]) / frames.sum(axis=1, keepdims=True)
        return scaled(mean)

    def info(self) -> dict[str, Any]:
        t = self.table
        return {
            "reference": self.options["motion_ids"][0],
            "motion_ids": list(self.options["motion_ids"]),
            "sub_motions": len(t),
            "transitions": len(t.edge_distance),
            "threshold": t.meta["threshold_option"],
            "pair_threshold": t.meta["pair_threshold_option"],
            "cross_clip_transitions": sum(
                1 for a, b in t.edge_distance if t.seg_clip[a] != t.seg_clip[b]
            ),
            "blend_frames": t.blend_frames,
            "gene_length": self.options["gene_length"],
        }
