"""The retrieve engine: evolve Laban feature vectors, show the library motions nearest them.

A gene is 18 chromosomes, each an index into the library's feature index: chromosome i
takes feature i from that entry (the paper, section 6). Each gene becomes a feature vector,
the vector is normalised the way the index is, and the most cosine-similar entry not yet
shown in the generation is the candidate. Decisions against the paper: docs/retrieve.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidArgument, NotFound
from ..motion import Motion
from ..progress import Progress
from .base import Candidate, EngineSession
from .descriptors import (
    DIM_BLOCK,
    DIM_GROUP,
    DIM_POSITIVE,
    Scaler,
)
from .ga import FitnessMap, GaOptions, GeneOps, RatingsCheck, check_levels
from .laban import (
    FEATURE_NAMES,
    EndNodeError,
    end_nodes,
)
from .options import resolve
from .preference import IdealPoint, utility_from_levels
from .preparation import PerLibrary
from .retrieve_follow import Neighbourhood, explore_picks, latest_levels
from .retrieve_genes import RetrieveGenes
from .retrieve_index import (
    INDEX_TASK,
    MIN_FRAMES,
    NUM_FEATURES,
    CosineIndex,
    Normaliser,
    build_index,
    index_ready,
)
from .retrieve_options import DEFAULTS, RetrieveOptions

if TYPE_CHECKING:
    from ..library import Library

__all__ = [
    "DEFAULTS",
    "INDEX_TASK",
    "RetrieveSession",
    "build_default_index",
    "default_index_ready",
    "level_fitness",
]

#: How many of the likeliest entries the model's discriminating picks tell apart
#: (IdealPoint.discrimination; docs/retrieve.md).
CONTENDERS = 10


# ----------------------------------------------------------------- the session


def level_fitness(bad: float, normal: float, good: float) -> FitnessMap:
    """bad / normal / good -> the given non-negative fitness values."""
    table = {"bad": float(bad), "normal": float(normal), "good": float(good)}

    def fitness(ratings: Sequence[Any], options: GaOptions) -> np.ndarray:
        return np.array([table[str(r)] for r in ratings], dtype=np.float64)

    return fitness


def default_index_ready(library: Library) -> bool:
    """The default sessions' index is built (a file check)."""
    return index_ready(
        library,
        smoothing=DEFAULTS["smoothing"],
        window_seconds=DEFAULTS["window_seconds"],
        shape_frame=DEFAULTS["shape_frame"],
    )


def build_default_index(recipe: dict[str, Any], progress: Progress) -> str:
    """In a worker process: the default sessions' index of the library as stored now,
    written to the disk cache; the content key it was built for."""
    from ..library import Library

    return IndexPreparation().build(Library(**recipe), progress)


class IndexPreparation(PerLibrary):
    """The default sessions' feature index (engines/preparation.py)."""

    task = INDEX_TASK

    def built(self, library: Library) -> bool:
        return default_index_ready(library)

    def build(self, library: Library, progress: Progress) -> str:
        build_index(
            library,
            smoothing=DEFAULTS["smoothing"],
            window_seconds=DEFAULTS["window_seconds"],
            shape_frame=DEFAULTS["shape_frame"],
            progress=progress,
        )
        return library.content_key


class RetrieveSession(EngineSession):
    kind = "retrieve"
    options_class = RetrieveOptions
    rating_kind = "levels"
    per_gene = False
    default_population = DEFAULTS["results"]

    def __init__(
        self,
        library: Library,
        options: Mapping[str, Any],
        ga: Mapping[str, Any] | None,
        seed: int,
        state: Mapping[str, Any] | None = None,
    ) -> None:
        if state is None:
            # The number of results is the population: fill one from the other.
            resolved = self._resolve(options, library)
            ga = dict(ga or {})
            if ga.get("population") is None:
                ga["population"] = resolved["results"]
            elif "results" in options and int(ga["population"]) != resolved["results"]:
                raise InvalidArgument(
                    f"results ({resolved['results']}) and the GA population "
                    f"({ga['population']}) differ; give one of them"
                )
            else:
                resolved["results"] = int(ga["population"])
            options = resolved
        super().__init__(library, options, ga, seed, state)

    # ------------------------------------------------------------ options

    @staticmethod
    def _resolve(options: Mapping[str, Any], library: Library) -> dict[str, Any]:
        out = asdict(resolve(RetrieveOptions, options, label="retrieve"))
        if 0 < out["window_seconds"] < 0.25:
            raise InvalidArgument("window_seconds must be 0 (whole clips) or at least 0.25")
        levels = [out[f"{lv}_fitness"] for lv in ("bad", "normal", "good")]
        if min(levels) < 0 or not levels[0] <= levels[1] <= levels[2] or levels[2] <= 0:
            raise InvalidArgument(
                "fitness values must be non-negative with bad <= normal <= good and good > 0, "
                f"got bad={levels[0]}, normal={levels[1]}, good={levels[2]}"
            )
        if out["entries"] is None:
            out["entries"] = list(library.ids)
        return out

    # Its feature index, built in a worker after the library changes.
    preparation = "retrieve_index"

    @classmethod
    def preparation_work(cls) -> IndexPreparation:
        return IndexPreparation()

    @classmethod
    def named_motions(cls, options: Mapping[str, Any]) -> list[str]:
        return [str(x) for x in options.get("entries", [])]

    @classmethod
    def unusable(cls, motion: Motion) -> str:
        try:
            end_nodes(motion)
        except EndNodeError as exc:
            return f"Retrieve needs a humanoid's head, hands and feet: {exc}"
        if motion.num_frames >= MIN_FRAMES:
            return ""
        return f"{motion.num_frames} frames: Retrieve measures motion over at least {MIN_FRAMES}"

    def resolve(self, options: Mapping[str, Any]) -> dict[str, Any]:
        return self._resolve(options, self.library)

    work_advice = "fewer results or a shorter window_seconds"

    def work(self, population: int) -> int:
        """What a generation makes in the host: windows of clips (window_seconds > 0),
        each posed and sent; at most the `population` largest windows of the entries
        searched. Whole clips are shown unchanged: their wire forms are made once per
        clip and shared by every session (library_wires), each bounded by the upload
        limits, so they cost a generation nothing here (and one client's long upload
        never refuses everyone's default Retrieve)."""
        window = float(self.options["window_seconds"])
        if window <= 0:
            return 0
        sizes = []
        for e in self.options["entries"]:
            if e in self.library:
                m = self.library.get(e).motion
                frames = min(m.num_frames, math.ceil(window / float(m.frame_time)) + 1)
                sizes.append(frames * m.num_joints)
        return sum(sorted(sizes, reverse=True)[:population])

    def prepare(self) -> None:
        o = self.options
        full = build_index(
            self.library,
            smoothing=o["smoothing"],
            window_seconds=o["window_seconds"],
            shape_frame=o["shape_frame"],
        )
        # Entries the index had to skip (too short, not a humanoid) drop out of a default
        # entry list; named explicitly, they are an error.
        ids = o["entries"]
        if ids == list(self.library.ids):
            held = set(full.clip_ids)
            ids = [c for c in ids if c in held]
            o["entries"] = ids
        self.index = full.subset(ids)
        if o["results"] == DEFAULTS["results"] and 0 < len(self.index) < o["results"]:
            # A small library (seven files) still gets a session: the default shows all.
            o["results"] = len(self.index)
        if len(self.index) < o["results"]:
            raise InvalidArgument(
                f"results ({o['results']}) must not exceed the {len(self.index)} searchable "
                "library entries (results are distinct within a generation)"
            )
        self.normaliser: Normaliser | Scaler
        if o["descriptor"] == "motion":
            self.normaliser = Scaler(self.index.desc, DIM_POSITIVE, blocks=DIM_BLOCK)
            self.entry_raw, self.clip_raw = self.index.desc, self.index.clip_desc
            self._dim_group = DIM_GROUP
        else:
            self.normaliser = Normaliser(self.index.raw, o["normalisation"])
            self.entry_raw, self.clip_raw = self.index.raw, self.index.clip_raw
            self._dim_group = np.arange(NUM_FEATURES)
        self.vectors = self.normaliser(self.entry_raw)
        self.search = CosineIndex(self.vectors)
        self._clip_vectors = self.normaliser(self.clip_raw)

    def gene_ops(self) -> GeneOps[Any]:
        return RetrieveGenes(len(self.index))

    @property
    def check_ratings(self) -> RatingsCheck:
        return check_levels

    @property
    def fitness(self) -> FitnessMap:
        o = self.options
        return level_fitness(o["bad_fitness"], o["normal_fitness"], o["good_fitness"])

    def info(self) -> dict[str, Any]:
        return {
            "entries": len(self.index),
            "clips": len(self.index.clip_ids),
            "feature_names": list(FEATURE_NAMES),
            "windowed": self.options["window_seconds"] > 0,
        }

    # ------------------------------------------------------------ search

    def gene_vectors(self, genes: Sequence[Sequence[int]]) -> np.ndarray:
        """(N, D) raw vectors: the statistics of LMA feature i's group (for the "lma"
        descriptor: feature i itself) of gene g from entry g[i]."""
        g = np.asarray(genes, dtype=np.int64).reshape(-1, NUM_FEATURES)
        return self.entry_raw[g[:, self._dim_group], np.arange(len(self._dim_group))]

    def pick(self, genes: Sequence[Sequence[int]]) -> list[tuple[int, float]]:
        """(entry, similarity) for each gene in order: the most similar entry that is not
        shown already in this generation (for windows: no overlapping part of one clip)."""
        if not len(genes):
            return []
        queries = self.normaliser(self.gene_vectors(genes))
        # Enough candidates that the generation's earlier picks (and, with windows, the
        # parts of their clips they overlap) cannot use them all up; else a full ranking.
        depth = min(len(self.search), 8 * len(genes) + 8)
        top, top_sims = self.search.nearest(queries, depth)
        chosen: list[tuple[int, float]] = []
        for row in range(len(queries)):
            pick = self._first_free(top[row], top_sims[row], chosen)
            if pick is None and depth < len(self.search):
                ranking, sims = self.search.nearest(queries[row], len(self.search))
                pick = self._first_free(ranking[0], sims[0], chosen)
            if pick is None:  # every entry overlaps one shown: a repeat rather than none
                pick = (int(top[row, 0]), float(top_sims[row, 0]))
            chosen.append(pick)
        return chosen

    def _first_free(
        self, ranking: np.ndarray, sims: np.ndarray, chosen: list[tuple[int, float]]
    ) -> tuple[int, float] | None:
        for e, s in zip(ranking, sims, strict=True):
            if not any(self._overlaps(int(e), c) for c, _ in chosen):
                return int(e), float(s)
        return None

    def _overlaps(self, a: int, b: int) -> bool:
        if a == b:
            return True
        idx = self.index
        if idx.clip_of[a] != idx.clip_of[b]:
            return False
        (s1, e1), (s2, e2) = idx.ranges[a], idx.ranges[b]
        return bool(s1 < e2 and s2 < e1)

    def describe_genes(self, genes: Sequence[Any], shown: bool) -> np.ndarray:
        """The search vectors of the entries the genes show: as the generation showed
        them (shown=True), or each gene's nearest entry alone."""
        return np.asarray(self.vectors[self._entries(genes, shown)], dtype=np.float64)

    def _entries(self, genes: Sequence[Any], shown: bool) -> np.ndarray:
        if shown:
            return np.array([e for e, _ in self.pick(genes)], dtype=np.int64)
        queries = self.normaliser(self.gene_vectors(genes))
        return self.search.nearest(queries, 1)[0][:, 0]

    def utility(self, ratings: Sequence[Any]) -> np.ndarray:
        return utility_from_levels(ratings)

    def keep_gene(self, genes: Sequence[Any], index: int) -> Any:
        # All 18 chromosomes from the entry shown: its own vector, so it finds itself.
        return (int(self._entries(genes, True)[index]),) * NUM_FEATURES

    # ------------------------------------------------------------ the model

    #: Kept places: entries shown again unchanged, the last generation's "good" ones
    #: first (every one tied at the top, at most KEEP_SHARE of the results), then the
    #: entries rated good at some time, by the model (a noisy rating can demote the
    #: best for a generation; two places keep it shown). What a person marked good is
    #: what they came for: showing it again is no lost place (a third stays for new).
    KEEP = 2
    KEEP_SHARE = 2 / 3
    DISCRIMINATE = True
    #: The share of the places left after the kept ones that follow the ratings: near
    #: the good ones (retrieve_follow.Neighbourhood.near_good);
    #: the rest discriminate and explore (each switch below: benchmarks/follow.py --set).
    FOLLOW = 0.75
    #: The fewest results with which places follow the ratings.
    FOLLOW_FROM = 6
    #: The first place goes to the likeliest entry rated good, unless the model's
    #: likeliest of all is more than FIRST_MARGIN (log posterior, 10x) likelier.
    FIRST_GOOD = True
    FIRST_MARGIN = 2.3
    #: Kept places hold only what was rated good, not a generation's best "normal".
    KEEP_GOOD_ONLY = True
    #: Entries within the radius (the median distance to the SEEN_K-th nearest entry)
    #: of one rated below good are as good as seen (SEEN_FILTER: not shown while
    #: others are left); the same radius is the kernel's that follows the good ones.
    SEEN_K = 20
    SEEN_FILTER = True
    #: The following places' weight of a "normal" neighbour (good +1, bad -1).
    NORMAL_WEIGHT = 0.0
    #: Before anything is good (6 or more results), every place explores
    #: (retrieve_follow.explore_picks): half round the normal ones, half far from all
    #: shown; the near twins there are within the median distance to the EXPLORE_K-th
    #: nearest entry.
    EXPLORE = True
    EXPLORE_K = 20
    #: The model's likeliest not shown yet needs FIRST_UNSEEN_MARGIN (1000x).
    FIRST_UNSEEN_MARGIN = 6.9
    #: With something rated good, the model's likeliest takes the first place only if
    #: it was once rated good itself (FIRST_MARGIN), or lies within the radius of a
    #: good one (FIRST_UNSEEN_MARGIN); else the best good one keeps it (issue 23;
    #: False: the margins alone, docs/retrieve.md "The first place stays ...").
    FIRST_EVER_GOOD = True
    SPACES = ("search", "lma")

    def ideal_point(self) -> IdealPoint:
        """The model over every entry, built on first use: the session's search space
        and the 18 LMA features z-scored over the entries (the paper's features, each
        standardised), two hypotheses of what "similar" means to the person."""
        if getattr(self, "_ideal", None) is None:
            raw = np.asarray(self.index.raw, dtype=np.float64)
            z = (raw - raw.mean(axis=0)) / np.maximum(raw.std(axis=0), 1e-12)
            spaces = {"search": self.vectors, "lma": z}
            self._ideal = IdealPoint([spaces[k] for k in self.SPACES])
            self._shown: dict[int, np.ndarray] = {}
        return self._ideal

    def choose_genes(
        self, generations: Sequence[Any], population: int, exploration: float, rng: Any
    ) -> list[Any] | None:
        """The next generation. Nothing rated good yet (6+ results): every place
        explores (_explore). Else first the best guess (what was rated good and the
        ideal-point model finds likeliest), then the good ones kept (KEEP at least),
        then entries not shown yet: most of them near what was rated good (FOLLOW), the
        rest telling the model's likeliest apart and drawn by their posterior sharpened
        by 1 / exploration (Gumbel top-k), none a near twin of one rated below good."""
        model = self.ideal_point()
        terms, seen = [], []
        for g in generations:
            if not g.rated:
                continue
            if g.id not in self._shown:
                self._shown[g.id] = self._entries(g.genes, True)
            shown = self._shown[g.id]
            seen.append(shown)
            terms.append(model.term(g.id, shown, self.utility(g.ratings)))
        logp = model.log_posterior(terms)
        shown_any = np.unique(np.concatenate(seen))
        level = latest_levels(
            (self._shown[g.id], self.utility(g.ratings)) for g in generations if g.rated
        )
        good = np.array([e for e, u in level.items() if u >= 1.0], dtype=np.int64)
        good = good[np.argsort(-logp[good], kind="stable")]
        if not len(good) and self.EXPLORE and population >= self.FOLLOW_FROM:
            picks = self._explore(level, shown_any, population, logp)
            if len(picks) == population:
                return [(e,) * NUM_FEATURES for e in picks]
        # The first place is the best guess: what the person has marked good and the
        # model finds likeliest, else the model's likeliest of all; the model's
        # likeliest keeps it only when it is much likelier (a noisy "normal" of the
        # target), far likelier if not shown yet (a label rater's class lost rank 1 to
        # unseen entries the model, whose notion is one ideal point, put between its
        # good ones, 5 in log posterior above them).
        first = int(np.argmax(logp))
        if self.FIRST_EVER_GOOD:
            # A rated entry takes the first place with FIRST_MARGIN only if it was once
            # rated good (the target a noisy click demoted). Any other entry needs
            # FIRST_UNSEEN_MARGIN and to lie within the radius of a good one: away from
            # them, it is the model's guess against the person's own word (the label
            # rater's first place went to such a "centre" of its good ones, of another
            # content, for three generations).
            rated_good = {
                int(e)
                for g in generations
                if g.rated
                for e, u in zip(self._shown[g.id], self.utility(g.ratings), strict=True)
                if u >= 1.0
            }
            if first in rated_good:
                margin = self.FIRST_MARGIN
            elif len(good) and self._neighbours().near(first, good):
                margin = self.FIRST_UNSEEN_MARGIN
            else:
                margin = np.inf
        else:
            margin = self.FIRST_MARGIN if first in level else self.FIRST_UNSEEN_MARGIN
        if len(good) and self.FIRST_GOOD and logp[first] - logp[good[0]] < margin:
            first = int(good[0])
        order: list[int] = [first]
        keep = self.KEEP if population >= 3 * self.KEEP else 1
        kept = self._rated_best(generations, logp, max(1, int(population * self.KEEP_SHARE)))
        # Only what was rated good is worth its place again: re-showing an entry rated
        # normal tells a person who wants a kind of motion nothing new.
        kept += [int(e) for e in good if int(e) not in kept][: max(0, keep - len(kept))]
        order += [e for e in kept if e not in order]
        keys = logp + float(exploration) * rng.gumbel(size=len(logp))
        keys[shown_any] = -np.inf
        keys[order] = -np.inf
        # An entry next to one shown and not rated good is as good as seen: the person
        # would say the same of it (the near twins of a "normal" fill no more places).
        need = population - len(order)
        fresh: list[int] = []
        # What was rated good brings what is near it: a share of the places goes to the
        # entries not shown yet closest to the good ones and far from the others. With
        # few places (4 results) they go to telling the likeliest apart.
        near = int(round(self.FOLLOW * need)) if population >= self.FOLLOW_FROM else 0
        if near and len(good):
            fresh += self._neighbours().near_good(level, near, keys, self.NORMAL_WEIGHT)
            keys[fresh] = -np.inf
        near_seen = self._neighbours().near_seen(level) if self.SEEN_FILTER else None
        if near_seen is not None:
            # The model's likeliest stay eligible: a relative rater marks "normal" what
            # lies next to the one it wants when better ones share the generation.
            near_seen[np.argsort(-logp, kind="stable")[:CONTENDERS]] = False
        if near_seen is not None and np.isfinite(keys[~near_seen]).sum() >= need - len(fresh):
            keys[near_seen] = -np.inf
        keys[fresh] = -np.inf
        split = (need - len(fresh)) // 2 if self.DISCRIMINATE else 0
        if split:
            # Entries that tell the likeliest targets apart: near one of them and far
            # from another, so the ratings order them differently under each.
            disc = model.discrimination(terms, logp, CONTENDERS)
            disc[~np.isfinite(keys)] = -np.inf
            fresh += [int(e) for e in np.argsort(-disc, kind="stable")[:split]]
            keys[fresh] = -np.inf
        if need - len(fresh) > 0:
            more = np.argsort(-keys, kind="stable")[: need - len(fresh)]
            fresh += [int(e) for e in more[np.isfinite(keys[more])]]
        if fresh:
            f = np.array(fresh)
            order += [int(e) for e in f[np.argsort(-logp[f], kind="stable")]]
        by_logp = [int(e) for e in np.argsort(-logp, kind="stable")]
        while len(order) < population:  # everything shown already: the most likely again
            rest = [e for e in by_logp if e not in order]
            # More results than entries (a tiny library): repeats, as the GA would show.
            order.append(rest[0] if rest else by_logp[len(order) % len(by_logp)])
        return [(e,) * NUM_FEATURES for e in order[:population]]

    def _explore(
        self, level: Mapping[int, float], shown: np.ndarray, population: int, logp: np.ndarray
    ) -> list[int]:
        """Nothing good yet: no best guess to show first, every place explores
        (retrieve_follow.explore_picks) among the entries not shown yet, the model's
        likeliest first."""
        keys = np.zeros(len(logp))
        keys[shown] = -np.inf
        near = self._neighbours()
        picks = explore_picks(
            near, level, shown, population, keys, logp, near.radius_at(self.EXPLORE_K)
        )
        return sorted(picks, key=lambda e: -logp[e])

    def _neighbours(self) -> Neighbourhood:
        """Who is near whom in the search space (retrieve_follow.py), built on first use."""
        if getattr(self, "_near", None) is None:
            self._near = Neighbourhood(self.vectors, self.SEEN_K)
        return self._near

    def _rated_best(self, generations: Sequence[Any], logp: np.ndarray, cap: int) -> list[int]:
        """The entries rated highest in the last rated generation (every one tied at the
        top, none if it rated all alike), the model's likeliest first, at most `cap`."""
        last = [g for g in generations if g.rated]
        if not last:
            return []
        u = np.asarray(self.utility(last[-1].ratings), dtype=np.float64)
        # A generation rated all alike says nothing of which is best, unless all are
        # good: "good" is the person's own word, whatever else is shown.
        if u.max() < 1.0 and (u.max() <= u.min() or self.KEEP_GOOD_ONLY):
            return []
        top = np.unique(self._shown[last[-1].id][u == u.max()])
        return [int(e) for e in top[np.argsort(-logp[top], kind="stable")][:cap]]

    def build_candidates(self, genes: list[Any]) -> list[Candidate]:
        out = []
        windowed = self.options["window_seconds"] > 0
        for e, sim in self.pick(genes):
            clip = self.index.clip_ids[int(self.index.clip_of[e])]
            motion = self.library.get(clip).motion
            start, stop = (int(x) for x in self.index.ranges[e])
            t0, t1 = (float(x) for x in self.index.times[e])
            if windowed and (start, stop) != (0, motion.num_frames):
                motion = motion.slice_frames(start, stop)
                label = f"{clip} {t0:.1f}-{t1:.1f}s ({sim:.2f})"
            else:
                label = f"{clip} ({sim:.2f})"
            out.append(Candidate(motion, label, clip, t0, t1))
        return out

    def similarity(self, a: str, b: str) -> float:
        """Cosine similarity of two library entries' whole-clip features, normalised the
        way this session searches (for simulated raters and diagnostics)."""
        ids = self.index.clip_ids
        for x in (a, b):
            if x not in ids:
                raise NotFound(f"{x!r} is not searched by this session")
        va, vb = self._clip_vectors[ids.index(a)], self._clip_vectors[ids.index(b)]
        return float(va @ vb)
