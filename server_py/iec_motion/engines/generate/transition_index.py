"""Transition candidates by indexed search: near-linear in the frames of a library.

The exhaustive search (transitions.find_minima) computes the distance of every pair of
windows, O(windows^2). Here (docs/generate.md gives the figures):

1. Each window of k coarse frames gets a pose feature that does not change when the
   window is turned about the vertical axis or moved over the floor: its joint positions
   at FEATURE_FRAMES of its frames, relative to the window's floor centroid and turned
   to the window's heading (the root's left-right axis, averaged over the window). The
   squared feature distance is then about the mean squared point distance of the
   windows after that alignment, an upper bound of the point-cloud metric, which picks
   the best alignment.
2. Every window asks an index (scipy's cKDTree over the features projected onto their
   first FEATURE_DIMS principal axes) for its nearest windows: these pairs are the seeds.
3. Each seed is re-scored exactly with the point-cloud metric, with its 3x3
   neighbourhood of window pairs, and kept if it is a local minimum there: the test the
   exhaustive search applies to every cell of the distance matrix, so every candidate
   found is one the exhaustive search finds too; what the index can miss is a minimum
   that is no window's near neighbour (the recall, measured against the exhaustive
   search in tests and benchmarks).

Pure numpy/scipy, no I/O: work is split into query blocks (`query_block`) that run
anywhere the features are (worker processes, Dask), and the result does not depend on
the split.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .search_space import SearchSpace, concat_features, exact_pairs

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = [
    "SEARCH_VERSION",
    "FEATURE_DIMS",
    "NEIGHBOURS",
    "Index",
    "build_index",
    "descend",
    "follow_valleys",
    "query_block",
    "load_shared",
    "sample_quantiles",
    "share_prepared",
]

#: Bump when the minima a query block finds can change (table.py keys its cached
#: block results and candidate layers with it). 2: seeds walk as (min, max). 3: seeds
#: and valley walks bounded per window (SEEDS, VALLEY_ROUNDS).
SEARCH_VERSION = 3
#: Principal axes kept for the index (kd-trees stay fast up to a few tens of dimensions).
FEATURE_DIMS = 24
#: A seeding window's seeds, at most: what the table can use of one window's
#: transitions, transitions.TRANSITIONS_PER_CUT (12) out of its cut and as many into it
#: (cutting.cut_clips keeps each cut's nearest). Every seed is a walk, so this bounds
#: the work per window: 64 made the search's cost per window grow with the similar
#: clips of an archive (x2.8 per window from 300 to 3,000 files; docs/generate.md).
NEIGHBOURS = 24
#: Nearest windows the index returns per seeding window (before keeping the nearest
#: of each clip).
ASK = 192
#: A seeding window's seeds in any one clip, at most.
PER_CLIP = 8
#: Every this many windows of a clip seed the search.
ROW_STEP = 2
#: How far along a valley (windows of both clips) the walks from a minimum start.
VALLEY_STEPS = (3, 6)
#: Rounds of valley walks: 1 starts them from the seeds' minima only, not from the
#: minima they find in turn. Unbounded rounds walk every valley below the follow level
#: to its end, and similar takes share valleys as they share minima: the walks then
#: grow with the square of the similar clips, for minima the per-cut cap throws away.
VALLEY_ROUNDS = 1
#: Windows sampled to fit the principal axes (every n-th window, in library order).
PCA_SAMPLE = 20_000
#: Random window pairs whose exact distances give the automatic threshold's quantiles.
QUANTILE_SAMPLE = 50_000


CHUNK = 512
#: The nine window pairs around (i, j), in row-major order (di, dj in -1..1).
_DI = np.repeat(np.arange(-1, 2), 3)
_DJ = np.tile(np.arange(-1, 2), 3)


def _cell_index(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(9, k) flat indices of each of the nine windows' frame products (the k diagonal
    entries from (1 + di, 1 + dj)) in the (S, 2 (k + 2), k + 2) products of the
    horizontal parts (rows c, s interleaved per frame) and the (S, k + 2, k + 2) of y."""
    n = k + 2
    t = np.arange(k)
    r = 1 + _DI[:, None] + t
    c = 1 + _DJ[:, None] + t
    return (2 * r) * n + c, (2 * r + 1) * n + c, r * n + c


def neighbourhoods(
    space: SearchSpace, i: np.ndarray, j: np.ndarray, exact: bool = True
) -> np.ndarray:
    """(S, 3, 3) distances of the window pairs (i + di, j + dj), di, dj in -1..1, around
    each pair (i, j); inf where a pair is not allowed. One product of the k + 2 frames
    around each side gives all nine windows' sums. exact=False: from float32 frames
    (errors near 1e-4 cm² where distances are ~10 cm²: good enough to choose a step,
    never to decide a minimum)."""
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    out = np.empty((len(i), 3, 3))
    cells = _cell_index(space.k)
    for c0 in range(0, len(i), CHUNK):
        out[c0 : c0 + CHUNK] = _neighbourhoods(
            space, i[c0 : c0 + CHUNK], j[c0 : c0 + CHUNK], exact, cells
        )
    return out


def _neighbourhoods(
    space: SearchSpace,
    i: np.ndarray,
    j: np.ndarray,
    exact: bool,
    cells: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    k, p = space.k, space.points
    n_fr = k + 2
    frames = space.xzy if exact else space.xzy32
    last = len(frames) - 1
    fr = np.arange(-1, k + 1)
    # np.take of whole rows of one contiguous array: gathering the frames is most of
    # the cost (fancy indexing with a column slice copies at a third of the speed).
    fa = np.take(frames, np.clip(i[:, None] + fr, 0, last), axis=0)  # (S, k + 2, 3P)
    fb = np.take(frames, np.clip(j[:, None] + fr, 0, last), axis=0)
    s_n = len(i)
    # Per frame of a two rows, (x, z) and (-z, x): against b's (x, z) they give
    # c = x.x' + z.z' and s = x.z' - z.x' in one product (two products cost twice one
    # of twice the rows: these matrices are small).
    a2 = np.empty((s_n, n_fr, 2, 2 * p), dtype=frames.dtype)
    a2[:, :, 0] = fa[..., : 2 * p]
    np.negative(fa[..., p : 2 * p], out=a2[:, :, 1, :p])
    a2[:, :, 1, p:] = fa[..., :p]
    bt = fb.transpose(0, 2, 1)
    g = (a2.reshape(s_n, 2 * n_fr, 2 * p) @ bt[:, : 2 * p]).reshape(s_n, -1)
    gy = (fa[..., 2 * p :] @ bt[:, 2 * p :]).reshape(s_n, -1)
    ic, is_, iy = cells
    n = space.count
    c = g[:, ic].sum(axis=-1, dtype=np.float64) / n  # (S, 9)
    s = g[:, is_].sum(axis=-1, dtype=np.float64) / n
    yy = gy[:, iy].sum(axis=-1, dtype=np.float64) / n
    m = len(space.clip)
    a = i[:, None] + _DI
    b = j[:, None] + _DJ
    ok = space.allowed(a, b)
    a, b = np.clip(a, 0, m - 1), np.clip(b, 0, m - 1)
    mxa, mza, mxb, mzb = space.mean_x[a], space.mean_z[a], space.mean_x[b], space.mean_z[b]
    c -= mxa * mxb + mza * mzb
    s -= mxa * mzb - mza * mxb
    d = space.energy[a] + space.energy[b] - 2.0 * yy - 2.0 * np.hypot(c, s)
    return np.where(ok, np.maximum(d, 0.0), np.inf).reshape(s_n, 3, 3)


def _walk(
    space: SearchSpace, key: np.ndarray, seen: set[int], exact: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Walks from the pairs `key` (i * M + j) down the distance (exact or float32) until
    each stands on a minimum of its 3x3 neighbourhood; pairs in `seen` (updated) are
    not walked again. Returns the keys where walks stopped and their centre distances."""
    m = len(space.clip)
    done_k, done_d = [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    # The distance falls strictly along every walk, so each ends.
    while len(key):
        fresh = [x for x in key.tolist() if x not in seen]
        if not fresh:
            break
        seen.update(fresh)
        key = np.array(fresh, dtype=np.int64)
        i, j = key // m, key % m
        nb = neighbourhoods(space, i, j, exact).reshape(len(key), 9)
        centre = nb[:, 4]
        low = nb.min(axis=1)
        stay = np.isfinite(centre) & (centre <= low)
        done_k.append(key[stay])
        done_d.append(centre[stay])
        move = ~stay & np.isfinite(low)
        best = nb[move].argmin(axis=1)
        key = np.unique((i[move] + best // 3 - 1) * m + (j[move] + best % 3 - 1))
    return np.concatenate(done_k), np.concatenate(done_d)


def descend(
    space: SearchSpace, i: np.ndarray, j: np.ndarray, seen: set[int] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From each window pair, steps to the lowest of its 8 neighbours in the exact
    distance while that is strictly lower: each walk ends on a local minimum of its 3x3
    neighbourhood (ties count as minima, as in the exhaustive search). Pairs in `seen`
    (walked before; updated) are not walked again. Returns the minima reached
    (i, j, distance), each once.

    The walks step by float32 distances (half the bytes to gather, twice the speed);
    where one stops, the exact distances decide: a float32 minimum that is no exact
    one walks on by the exact distances. So every pair returned is an exact minimum,
    with its exact distance, as the exhaustive search finds it."""
    m = len(space.clip)
    seen = set() if seen is None else seen
    key = np.unique(np.asarray(i, dtype=np.int64) * m + np.asarray(j, dtype=np.int64))
    stops, _ = _walk(space, key, seen, exact=False)
    stops = np.unique(stops)
    # The exact walks keep their own record: a pair a float32 walk passed through can
    # still need an exact step from it.
    found, dist = _walk(space, stops, set(), exact=True)
    found, first = np.unique(found, return_index=True)
    return found // m, found % m, dist[first]


def follow_valleys(
    space: SearchSpace,
    i: np.ndarray,
    j: np.ndarray,
    d: np.ndarray,
    below: float,
    seen: set[int],
    rounds: int | None = VALLEY_ROUNDS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """More minima along the valleys of minima found: from each minimum below `below`,
    walks start VALLEY_STEPS windows further along both clips (a valley of similar
    windows runs about diagonally); for `rounds` rounds (None: until no new minimum
    turns up), each from the minima the round before found. A row's nearest windows
    may all lie in a few valleys of a dense library; this finds the others' minima
    from the ones found. Returns the new minima.

    Bounded rounds keep the result of a set of seeds the union of its seeds' results
    (query_block's split invariance): what a minimum adds depends on it alone, and each
    round's starts on the rounds before."""
    out_i, out_j, out_d = [], [], []
    frontier = d < below
    fi, fj = i[frontier], j[frontier]
    done = 0
    while len(fi) and (rounds is None or done < rounds):
        done += 1
        steps = np.array([s * t for t in VALLEY_STEPS for s in (-1, 1)])
        si = (fi[:, None] + steps).reshape(-1)
        sj = (fj[:, None] + steps).reshape(-1)
        ni, nj, nd = descend(space, si, sj, seen)
        out_i.append(ni)
        out_j.append(nj)
        out_d.append(nd)
        keep = nd < below
        fi, fj = ni[keep], nj[keep]
    if not out_i:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_d)


# ------------------------------------------------------------------ the index


@dataclass
class Index:
    """The principal axes, every window's reduced feature and the kd-tree over the
    allowed windows' ones."""

    mean: np.ndarray  # (D,)
    axes: np.ndarray  # (D, FEATURE_DIMS)
    rows: np.ndarray  # (n,) window index (into the SearchSpace) of each tree point
    # (M, FEATURE_DIMS) every window's reduced feature, what it asks the tree with:
    # reduced once for all windows (not per query block), so that every block, worker
    # and Dask task asks with the same bits, and the full features (10x larger) need
    # not travel to the workers.
    query: np.ndarray
    tree: cKDTree

    @classmethod
    def over(cls, mean: np.ndarray, axes: np.ndarray, rows: np.ndarray, query: np.ndarray) -> Index:
        """The index of reduced features `query` with a tree over `rows` (built the
        same from the same arrays: a worker rebuilds it from shared arrays)."""
        # scipy is imported when first used: about a second of CPU that every process
        # naming the engines (the server, each engine host at its start) would pay.
        from scipy.spatial import cKDTree

        points = np.ascontiguousarray(query[rows], dtype=np.float64)
        if points.shape[1] == 0:
            points = np.zeros((0, 0))
        return cls(
            mean, axes, rows, query, cKDTree(points, balanced_tree=False, compact_nodes=False)
        )


#: Windows reduced at once (bounds the float64 copy of the features).
REDUCE_ROWS = 16_384


def build_index(feats: np.ndarray, valid: np.ndarray, dims: int = FEATURE_DIMS) -> Index:
    """The index over the valid windows of the concatenated features (M, D)."""
    rows = np.flatnonzero(valid)
    if len(rows) == 0:
        d = feats.shape[1]
        return Index.over(np.zeros(d), np.zeros((d, 0)), rows, np.zeros((len(feats), 0)))
    step = max(1, len(rows) // PCA_SAMPLE)
    sample = np.asarray(feats[rows[::step]], dtype=np.float64)
    mean = sample.mean(axis=0)
    # Principal axes of the (deterministic) sample; signs fixed so that the same
    # features always give the same axes.
    centred = sample - mean
    vals, vecs = np.linalg.eigh(centred.T @ centred)
    axes = vecs[:, ::-1][:, : min(dims, vecs.shape[1])].copy()
    axes *= np.where(axes[np.abs(axes).argmax(axis=0), np.arange(axes.shape[1])] < 0, -1, 1)
    query = np.empty((len(feats), axes.shape[1]))
    for r0 in range(0, len(feats), REDUCE_ROWS):
        chunk = np.asarray(feats[r0 : r0 + REDUCE_ROWS], dtype=np.float64)
        query[r0 : r0 + REDUCE_ROWS] = (chunk - mean) @ axes
    return Index.over(mean, axes, rows, query)


def _valleys(nn: np.ndarray, dist: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Of each row's neighbours, those nearer than the row's neighbours one window
    before and after: a run of adjacent windows (one valley of the distance) counts
    once."""
    rows = np.repeat(np.arange(nn.shape[0]), nn.shape[1])
    key = rows * (int(nn.max(initial=0)) + 3) + nn.reshape(-1) + 1
    flat_d = np.where(ok, dist, np.inf).reshape(-1)
    order = np.argsort(key, kind="stable")
    k_sorted, d_sorted = key[order], flat_d[order]
    lower = np.zeros(len(key), dtype=bool)
    adj = k_sorted[1:] == k_sorted[:-1] + 1
    lower[1:] |= adj & (d_sorted[:-1] < d_sorted[1:])
    lower[:-1] |= adj & (d_sorted[1:] <= d_sorted[:-1])
    keep = np.zeros(len(key), dtype=bool)
    keep[order] = ~lower
    return keep.reshape(nn.shape) & ok


def _spread(clip_of: np.ndarray, ok: np.ndarray, per_clip: int) -> np.ndarray:
    """Of each row's neighbours (nearest first), at most `per_clip` in any one clip: in
    a library of many similar clips a row's few seeds then reach many of them."""
    rows = np.repeat(np.arange(clip_of.shape[0]), clip_of.shape[1]).reshape(clip_of.shape)
    key = np.where(ok, rows * (int(clip_of.max(initial=0)) + 1) + clip_of, -1).reshape(-1)
    order = np.argsort(key, kind="stable")  # stable: nearest first within a key
    k_sorted = key[order]
    start = np.ones(len(key), dtype=bool)
    start[1:] = k_sorted[1:] != k_sorted[:-1]
    group_start = np.maximum.accumulate(np.where(start, np.arange(len(key)), 0))
    rank = np.empty(len(key), dtype=np.int64)
    rank[order] = np.arange(len(key)) - group_start
    return (rank.reshape(clip_of.shape) < per_clip) & ok


def _seeds(
    space: SearchSpace,
    index: Index,
    rows: np.ndarray,
    ask: int,
    neighbours: int,
    per_clip: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The seeds (i, j) of some rows from an index (see query_block)."""
    e = np.zeros(0, dtype=np.int64)
    if len(rows) == 0 or index.tree.n == 0:
        return e, e
    ask = min(ask, index.tree.n)
    dist, nn = index.tree.query(index.query[rows], k=ask)
    nn = np.asarray(nn).reshape(len(rows), -1)
    dist = np.asarray(dist).reshape(len(rows), -1)
    j = index.rows[nn]
    i = np.broadcast_to(rows[:, None], j.shape)
    ok = _valleys(j, dist, space.allowed(i, j))
    ok = _spread(space.clip[j], ok, per_clip)
    ok &= np.cumsum(ok, axis=1) <= neighbours
    return i[ok], j[ok]


def query_block(
    space: SearchSpace,
    index: Index,
    r0: int,
    r1: int,
    *,
    neighbours: int = NEIGHBOURS,
    ask: int = ASK,
    keep_below: float = np.inf,
    follow_below: float = 0.0,
    per_clip: int | None = None,
    row_step: int | None = None,
    focus_index: Index | None = None,
    valley_rounds: int | None = VALLEY_ROUNDS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate minima seeded by windows r0..r1-1: each asks the index for its `ask`
    nearest windows, keeps the nearest of each valley (`_valleys`), at most PER_CLIP
    in one clip (`_spread`), up to `neighbours` of them; every seed (i, j) walks down
    the exact distance to a local minimum (`descend`); from minima below follow_below,
    `follow_valleys` finds more, `valley_rounds` rounds of it. So a row's work is
    bounded: at most `neighbours` walks, and 4 valley walks from each minimum they
    reach (per round). Returns
    (i, j, distance) window indices into the space, the minima below keep_below and
    their mirrors (j, i). The result of a set of rows is the union of its rows'
    results, so any split into blocks gives the same union."""
    # Every ROW_STEP-th window seeds: a valley of similar windows spans several rows.
    step = ROW_STEP if row_step is None else row_step
    per_clip = PER_CLIP if per_clip is None else per_clip
    rows = np.arange(r0 + (-r0) % step, r1, step)
    rows = rows[space.valid[rows]]
    e = np.zeros(0, dtype=np.int64)
    if space.focus is not None and focus_index is not None:
        # Rows of the clips in focus ask the whole index; the others only the index of
        # the clips in focus (their pairs among themselves were searched before).
        inside = space.focus[space.clip[rows]]
        parts = [
            _seeds(space, index, rows[inside], ask, neighbours, per_clip),
            _seeds(space, focus_index, rows[~inside], ask, neighbours, per_clip),
        ]
        i = np.concatenate([p[0] for p in parts])
        j = np.concatenate([p[1] for p in parts])
    else:
        i, j = _seeds(space, index, rows, ask, neighbours, per_clip)
    if len(i) == 0:
        return e, e, np.zeros(0)
    m = len(space.clip)
    # The metric and the mask are symmetric, so the walk from (j, i) is the mirror of
    # the walk from (i, j): each seed walks as (min, max) once (a near neighbour is
    # mostly mutual: this halves the walks), and the mirrors are added at the end. A
    # walk never crosses i = j: pairs of one clip closer than min_gap are masked.
    i, j = np.minimum(i, j), np.maximum(i, j)
    seen: set[int] = set()
    i, j, d = descend(space, i, j, seen)
    if follow_below > 0:
        vi, vj, vd = follow_valleys(space, i, j, d, follow_below, seen, valley_rounds)
        i, j, d = np.concatenate([i, vi]), np.concatenate([j, vj]), np.concatenate([d, vd])
    # The metric and the search's mask are symmetric: (j, i) is a minimum as (i, j) is.
    keys, first = np.unique(np.concatenate([i * m + j, j * m + i]), return_index=True)
    d = np.concatenate([d, d])[first]
    keep = d < keep_below
    return keys[keep] // m, keys[keep] % m, d[keep]


def sample_quantiles(space: SearchSpace, levels: np.ndarray, seed: int = 0) -> np.ndarray:
    """Distance quantiles over random allowed window pairs (the automatic threshold)."""
    rows = np.flatnonzero(space.valid)
    if len(rows) == 0:
        return np.zeros(len(levels))
    rng = np.random.default_rng(seed)
    i = rows[rng.integers(0, len(rows), QUANTILE_SAMPLE)]
    j = rows[rng.integers(0, len(rows), QUANTILE_SAMPLE)]
    d = exact_pairs(space, i, j)
    d = d[np.isfinite(d)]
    return np.quantile(d, levels) if len(d) else np.zeros(len(levels))


# ------------------------------------------------------------------ the whole search

#: Windows per query block: the unit of work for worker processes and Dask.
BLOCK_WINDOWS = 4096


@dataclass
class Prepared:
    """What every query block needs: the search space and the index."""

    space: SearchSpace
    index: Index
    quantiles: np.ndarray  # distance quantiles of random window pairs
    follow_below: float  # minima below this seed walks along their valleys
    focus_index: Index | None = None  # over the clips in focus (space.focus)

    def blocks(self, size: int | None = None) -> list[tuple[int, int]]:
        size = BLOCK_WINDOWS if size is None else size
        m = len(self.space.clip)
        return [(r0, min(r0 + size, m)) for r0 in range(0, m, size)]


def prepare(
    tracks: Sequence[np.ndarray],
    features: Sequence[np.ndarray],
    *,
    window: int,
    min_gap: int,
    margin: int,
    levels: np.ndarray,
    follow: Callable[[np.ndarray], float] = lambda q: 0.0,
    focus: Sequence[bool] | None = None,
) -> Prepared:
    """The search space and the index of clips' coarse tracks and window features, the
    distance quantiles at `levels`, and follow(quantiles): where minima are followed
    along their valleys. With `focus` (per clip), only pairs with a clip in focus."""
    space = SearchSpace.of(tracks, window, min_gap=min_gap, margin=margin)
    feats = concat_features(features, [len(t) for t in tracks], window)
    quantiles = sample_quantiles(space, levels)  # over all pairs, before any focus
    index = build_index(feats, space.valid)
    focus_index = None
    if focus is not None:
        space.focus = np.asarray(focus, dtype=bool)
        focus_index = build_index(feats, space.valid & space.focus[space.clip])
    return Prepared(space, index, quantiles, float(follow(quantiles)), focus_index)


def run_block(prep: Prepared, block: tuple[int, int], **bounds: Any) -> tuple[np.ndarray, ...]:
    """One query block (a pure function of its inputs: any worker gives the same).
    `bounds`: query_block's neighbours and valley_rounds, other than the defaults (to
    compare searches: benchmarks/search_bounds.py)."""
    return query_block(
        prep.space,
        prep.index,
        block[0],
        block[1],
        follow_below=prep.follow_below,
        focus_index=prep.focus_index,
        **bounds,
    )


def merge_blocks(prep: Prepared, parts: Sequence[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """The distinct minima of all blocks as (clip_a, frame_a, clip_b, frame_b, distance)
    in a canonical order, and the distance quantiles: the same whatever the split."""
    space = prep.space
    m = len(space.clip)
    keys = np.unique(np.concatenate([p[0] * m + p[1] for p in parts] + [np.zeros(0, np.int64)]))
    i, j = keys // m, keys % m
    # Re-scored once per pair (one formula, one order of sums): the blocks' own values
    # can differ in the last bits with how a block batched its products.
    dist = np.concatenate(
        [exact_pairs(space, i[c : c + CHUNK], j[c : c + CHUNK]) for c in range(0, len(i), CHUNK)]
        + [np.zeros(0)]
    )
    return space.clip[i], space.local[i], space.clip[j], space.local[j], dist, prep.quantiles


# ------------------------------------------------------------------ to worker processes


_ARRAY = "npy"  # marks a field kept in a shared .npy file


def share_prepared(prep: Prepared, folder: Path) -> dict[str, Any]:
    """Writes the prepared search's arrays into `folder` as .npy files; returns what
    else rebuilds it (load_shared). Worker processes map the files instead of each
    unpickling its own copy: on an archive of 165,000 frames that is about 250 MB a
    worker less, and no pipe to push it through."""
    folder.mkdir(parents=True, exist_ok=True)

    def fields(prefix: str, obj: Any, names: Sequence[str]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in names:
            value = getattr(obj, name)
            if isinstance(value, np.ndarray):
                np.save(folder / f"{prefix}.{name}.npy", value, allow_pickle=False)
                out[name] = _ARRAY
            else:
                out[name] = value
        return out

    index_fields = ("mean", "axes", "rows", "query")
    space_fields = [f.name for f in dataclasses.fields(prep.space)]
    return {
        "space": fields("space", prep.space, space_fields),
        "index": fields("index", prep.index, index_fields),
        "focus_index": (
            None
            if prep.focus_index is None
            else fields("focus_index", prep.focus_index, index_fields)
        ),
        "quantiles": prep.quantiles,
        "follow_below": prep.follow_below,
    }


def load_shared(folder: Path, spec: Mapping[str, Any]) -> Prepared:
    """The prepared search share_prepared wrote, its arrays mapped read-only (the
    kd-trees rebuilt from them: the same arrays give the same trees)."""

    def fields(prefix: str, values: Mapping[str, Any]) -> dict[str, Any]:
        return {
            name: (
                np.asarray(np.load(folder / f"{prefix}.{name}.npy", mmap_mode="r"))
                if value == _ARRAY
                else value
            )
            for name, value in values.items()
        }

    space = SearchSpace(**fields("space", spec["space"]))
    index = Index.over(**fields("index", spec["index"]))
    focus = spec["focus_index"]
    focus_index = None if focus is None else Index.over(**fields("focus_index", focus))
    return Prepared(space, index, spec["quantiles"], spec["follow_below"], focus_index)
