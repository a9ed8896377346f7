"""Generate's transition tables: their build from work units, and every cache of it.

A generate table is built from three kinds of work (docs/generate.md):

1. per clip: the clip on the group's reference skeleton, its coarse joint track and its
   window features, cached on disk per (clip content, reference content, sampling);
   an upload only adds its own;
2. per query block of windows (transition_index.py): pure functions of the
   prepared search, run here, in worker processes or on a Dask cluster (`blocks_on`
   the maps of iec_motion/parallel.py), with the same result;
3. per table: cutting the clips and judging the seams, then the table itself is cached
   per (clip contents, options), so that a server on a prepared folder only loads it.

`generate_table` is the one entry point: the engine calls it through
shared_tables.prepared (which keeps the tables in use in memory; in the request path
only when the table is cached), `iec-motion index` and the server's background builder
(generate/preparation.py, run by service/preparation.py) call it in worker processes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ... import cache, parallel
from ...motion import Motion
from ...progress import Progress
from . import transition_index as ti
from . import transitions as tr
from .clip_units import FEATURES_VERSION, clip_unit, reference_clips
from .options import resolve_generate_options
from .seams import SeamScreen
from .segment_rows import rows_path, save_rows, segment_rows

if TYPE_CHECKING:
    from ...library.interface import Clips

__all__ = [
    "FEATURES_VERSION",
    "LibraryView",
    "blocks_on",
    "generate_table",
    "load_table",
    "prepare_library",
    "table_for_library",
    "saved_table_key",
    "table_key",
    "table_path",
]

TABLE_FORMAT = 2
#: The options a table's cache key holds, by TABLE_FORMAT (in the key). Other options
#: make a new format, and the older lists stay: a session saved by an earlier release
#: finds the table that release cut by its key (saved_table_key).
_FORMAT_1 = (
    "metric",
    "blend_frames",
    "threshold",
    "seam_limit",
    "alignment",
    "pair_transitions",
    "pair_threshold",
)
KEYED_OPTIONS: dict[int, tuple[str, ...]] = {
    1: _FORMAT_1,
    2: (*_FORMAT_1, "transitions_per_cut"),
}
TABLE_OPTIONS = KEYED_OPTIONS[TABLE_FORMAT]

Map = tr.MapBlocks


# ------------------------------------------------------------------ a picklable library


class LibraryView:
    """What table building reads of a Library (ids, contents, motions, cache folder),
    small enough to send to a worker process: only the clips a table uses."""

    def __init__(self, library: Clips, ids: Sequence[str]) -> None:
        self.cache_dir = library.cache_dir
        self.use_cache = library.use_cache
        self._entries = {cid: library.get(cid) for cid in ids}

    def get(self, cid: str) -> Any:
        try:
            return self._entries[cid]
        except KeyError:
            raise KeyError(f"no motion {cid!r} in the library") from None

    def __contains__(self, cid: object) -> bool:
        return cid in self._entries


# ------------------------------------------------------------------ keys and paths


def table_key(library: Clips, o: Mapping[str, Any], search: str | None = None) -> str:
    """The cache key of a generate table: clip ids and contents, the table options and
    the search (default: the options' own, "auto" if they name none). The search is
    keyed apart from TABLE_OPTIONS, so that "auto" keys the tables cached before the
    option existed."""
    hashes = [library.get(cid).content_hash for cid in o["motion_ids"]]
    return saved_table_key(o, hashes, tr.TABLE_VERSION, TABLE_FORMAT, search)


def saved_table_key(
    o: Mapping[str, Any],
    hashes: Sequence[str],
    version: int,
    table_format: int = 1,
    search: str | None = None,
) -> str:
    """The cache key (tables/<key>.npz under the library's cache) of the table of
    options `o` cut with TABLE_VERSION `version` and keyed in `table_format`, given the
    content hashes of o["motion_ids"]: today's (table_key), or the one a release of
    another TABLE_VERSION stored (a session it saved looks there: engine.py)."""
    search = str(o.get("search", "auto")) if search is None else search
    h = hashlib.sha256(f"table-v{table_format}-{version}-{search}".encode())
    keyed = KEYED_OPTIONS[table_format]
    h.update(json.dumps({k: o[k] for k in keyed}, sort_keys=True).encode())
    for cid, digest in zip(o["motion_ids"], hashes, strict=True):
        h.update(b"\0" + str(cid).encode() + b"\0" + digest.encode())
    return h.hexdigest()[:32]


def table_path(library: Clips, key: str) -> Path:
    return library.cache_dir / "tables" / f"{key}.npz"


def _blocks_dir(
    library: Clips, ids: Sequence[str], params: tr.Params, focus: Sequence[bool]
) -> Path:
    """Where one search's block results are kept (keyed by every clip it searches)."""
    h = hashlib.sha256(
        f"blocks-v{FEATURES_VERSION}-{tr.TABLE_VERSION}-{ti.SEARCH_VERSION}-{params}-"
        f"{ti.NEIGHBOURS}-{ti.ASK}-"
        f"{ti.PER_CLIP}-{ti.ROW_STEP}-{ti.BLOCK_WINDOWS}-{tr.FOLLOW_OF_THRESHOLD}-"
        f"{ti.VALLEY_ROUNDS}-"
        f"{''.join('1' if f else '0' for f in focus)}".encode()
    )
    for cid in ids:
        h.update(b"\0" + cid.encode() + b"\0" + library.get(cid).content_hash.encode())
    return library.cache_dir / "blocks" / h.hexdigest()[:32]


# ------------------------------------------------------------------ the table file


def save_table(path: Path, table: tr.TransitionTable) -> None:
    edges = np.array(list(table.edge_distance), dtype=np.int64).reshape(-1, 2)
    header = {
        "clip_ids": table.clip_ids,
        "threshold": table.threshold,
        "metric": table.metric,
        "window": table.window,
        "stride": table.stride,
        "blend_frames": table.blend_frames,
        "frame_time": table.frame_time,
        "meta": table.meta,
    }
    cache.save_npz(
        path,
        header,
        clip_frames=table.clip_frames,
        seg_clip=table.seg_clip,
        seg_start=table.seg_start,
        seg_stop=table.seg_stop,
        edges=edges,
        edge_distance=np.array(list(table.edge_distance.values()), dtype=np.float64),
    )


def load_table(path: Path) -> tr.TransitionTable | None:
    """A cached table, or None (missing or damaged: a miss)."""
    got = cache.load_npz(path)
    if got is None:
        return None
    head, z = got
    try:
        seg_clip, seg_start, seg_stop = z["seg_clip"], z["seg_start"], z["seg_stop"]
        n = len(seg_clip)
        follows = np.zeros((n, n), dtype=bool)
        cont = (seg_clip[:-1] == seg_clip[1:]) & (seg_stop[:-1] == seg_start[1:])
        idx = np.flatnonzero(cont)
        follows[idx, idx + 1] = True
        edges = {
            (int(a), int(b)): float(d)
            for (a, b), d in zip(z["edges"].tolist(), z["edge_distance"].tolist(), strict=True)
        }
        for a, b in edges:
            follows[a, b] = True
        return tr.TransitionTable(
            clip_ids=list(head["clip_ids"]),
            clip_frames=z["clip_frames"],
            seg_clip=seg_clip,
            seg_start=seg_start,
            seg_stop=seg_stop,
            follows=follows,
            edge_distance=edges,
            threshold=float(head["threshold"]),
            metric=str(head["metric"]),
            window=int(head["window"]),
            stride=int(head["stride"]),
            blend_frames=int(head["blend_frames"]),
            frame_time=float(head["frame_time"]),
            meta=dict(head["meta"]),
        )
    except (KeyError, TypeError, ValueError, IndexError):
        return None


# ------------------------------------------------------------------ the exhaustive search's minima


def _cache_key(
    library: Clips, clip_ids: Sequence[str], metric: str, params: tr.Params, search: str
) -> str:
    h = hashlib.sha256(f"transitions-v{tr.TABLE_VERSION}-{metric}-{params}-{search}".encode())
    for cid in clip_ids:
        h.update(b"\0" + cid.encode() + b"\0" + library.get(cid).content_hash.encode())
    return h.hexdigest()[:32]


def _load_candidates(path: Path) -> tr.Candidates | None:
    cached = cache.load_npz(path)
    if cached is None:
        return None
    z = cached[1]
    try:
        return tr.Candidates(
            z["clip_a"], z["frame_a"], z["clip_b"], z["frame_b"], z["distance"], z["quantiles"]
        )
    except KeyError:  # an old or damaged file: a miss
        return None


def _save_candidates(path: Path, cand: tr.Candidates) -> None:
    cache.save_npz(
        path,
        clip_a=cand.clip_a,
        frame_a=cand.frame_a,
        clip_b=cand.clip_b,
        frame_b=cand.frame_b,
        distance=cand.distance,
        quantiles=cand.quantiles,
    )


def table_for_library(
    library: Clips,
    clip_ids: Sequence[str],
    *,
    metric: str = "point_cloud",
    blend_frames: int | None = None,
    threshold: float | None = None,
    motions: Sequence[Motion] | None = None,
    accept: tr.Accept | None = None,
    pair_transitions: int = tr.PAIR_TRANSITIONS,
    pair_threshold: float | None = None,
    search: str = "auto",
    candidates: tr.Candidates | None = None,
    transitions_per_cut: int = tr.TRANSITIONS_PER_CUT,
) -> tuple[tr.TransitionTable, list[Motion]]:
    """The table for library clips; the distance minima are cached on disk under
    library.cache_dir, keyed by the clips' content, the metric, the window and the
    search (unless given: candidates)."""
    motions = list(motions) if motions is not None else tr.reference_clips(library, clip_ids)
    params = tr.Params.of(motions[0].frame_time, blend_frames)
    key = _cache_key(library, clip_ids, metric, params, search)
    path = library.cache_dir / "transitions" / f"{key}.npz"
    use_cache = library.use_cache
    cand = candidates
    if cand is None and use_cache:
        cand = _load_candidates(path)
    if cand is None:
        cand = tr.compute_candidates(motions, metric, params, search)
        if use_cache:
            _save_candidates(path, cand)
    table = tr.build_table(
        clip_ids,
        motions,
        metric=metric,
        blend_frames=params.blend_frames,
        threshold=threshold,
        candidates=cand,
        accept=accept,
        pair_transitions=pair_transitions,
        pair_threshold=pair_threshold,
        transitions_per_cut=transitions_per_cut,
    )
    return table, motions


# ------------------------------------------------------------------ the build


def seam_screen(clips: Sequence[Motion], o: Mapping[str, Any]) -> SeamScreen | None:
    """The seam screen that options `o` ask for over the clips on the reference (None:
    seam_limit 0, every transition kept)."""
    if o["seam_limit"] <= 0:
        return None
    return SeamScreen(
        clips,
        o["blend_frames"],
        tr.coarse_stride(clips[0].frame_time),
        limit=o["seam_limit"],
        alignment=o["alignment"],
    )


def generate_table(
    library: Clips,
    o: Mapping[str, Any],
    *,
    progress: Progress | None = None,
    map_blocks: Map | None = None,
    search: str | None = None,
    cached_only: bool = False,
) -> tuple[tr.TransitionTable, list[Motion]] | None:
    """The generate table for resolved options `o` (engine.py) and the clips
    on the reference skeleton. Cached per clip contents and options; with
    cached_only=True, None unless the table is on disk. search: default o["search"]."""
    search = str(o.get("search", "auto")) if search is None else search
    key = table_key(library, o, search)
    path = table_path(library, key)
    use = library.use_cache
    table = load_table(path) if use else None
    if table is None and cached_only:
        return None
    ids = list(o["motion_ids"])
    clips = reference_clips(library, ids)
    if table is not None and table.clip_ids == ids:
        return table, clips
    progress = progress or Progress()
    params = tr.Params.of(clips[0].frame_time, o["blend_frames"])
    screen = seam_screen(clips, o)
    windows = sum(-(-c.num_frames // params.stride) for c in clips)
    cand = None
    if tr.resolve_search(search, o["metric"], windows) == "index":
        cand = index_candidates(library, ids, clips, params, progress, map_blocks)
    table, clips = table_for_library(
        library,
        ids,
        metric=o["metric"],
        blend_frames=o["blend_frames"],
        threshold=o["threshold"],
        motions=clips,
        accept=screen,
        pair_transitions=o["pair_transitions"],
        pair_threshold=o["pair_threshold"],
        search=search,
        candidates=cand,
        transitions_per_cut=o["transitions_per_cut"],
    )
    if use:
        save_table(path, table)
        # The preference model's rows too, here in the background rather than in the
        # CreateSession that first loads the table (segment_rows.py).
        save_rows(rows_path(path), segment_rows(table, clips))
    return table, clips


def index_candidates(
    library: Clips,
    ids: Sequence[str],
    clips: Sequence[Motion],
    params: tr.Params,
    progress: Progress,
    map_blocks: Map | None,
) -> tr.Candidates:
    """The index search, incremental: per-clip units cached; the minima kept per clip
    pair in layers (`_Store`), so that only pairs with a clip not searched before are
    searched (an upload: its own pairs; a removal: none); query blocks run through
    map_blocks and are kept on disk as they finish (resumable)."""
    # Every clip is on the reference skeleton: one set of point-cloud joints for all.
    joints = tr.cloud_joints(clips[0])
    with progress.task("features", len(ids)):
        units = []
        for cid, motion in zip(ids, clips, strict=True):
            units.append(clip_unit(library, cid, ids[0], motion, params, joints))
            progress.advance("features")
    tracks = [u[0] for u in units]
    feats = [u[1] for u in units]
    hashes = [library.get(c).content_hash for c in ids]
    use = library.use_cache
    store = _Store(_store_dir(library, ids[0], params)) if use else None
    covered = store.covered(hashes) if store is not None else set()
    if len(set(hashes)) != len(hashes):
        covered = set()  # the same content twice: search everything
    focus = [h not in covered for h in hashes]
    folder = _blocks_dir(library, ids, params, focus)

    def counted(prep: ti.Prepared, blocks: list[tuple[int, int]]) -> Iterable[Any]:
        # Each block's result is kept on disk as it comes: an interrupted build resumes
        # with the blocks it lacks.
        progress.start("transitions", len(blocks), "query blocks")
        done: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}
        for b in blocks:
            got = cache.load_npz(folder / f"{b[0]}-{b[1]}.npz") if use else None
            if got is not None and {"i", "j", "d"} <= set(got[1]):
                done[b] = (got[1]["i"], got[1]["j"], got[1]["d"])
                progress.advance("transitions")
        todo = [b for b in blocks if b not in done]
        for b, r in zip(
            todo, (map_blocks or blocks_on(parallel.local_map))(prep, todo), strict=True
        ):
            if use:
                cache.save_npz(folder / f"{b[0]}-{b[1]}.npz", i=r[0], j=r[1], d=r[2])
            done[b] = r
            progress.advance("transitions")
        for b in blocks:
            yield done[b]

    if covered and not any(focus):
        # Every pair searched before: no search at all (the quantiles are sampled).
        space = ti.SearchSpace.of(
            tracks, params.window, min_gap=params.margin, margin=params.margin
        )
        e = np.zeros(0, dtype=np.int64)
        new = tr.Candidates(e, e, e, e, np.zeros(0), ti.sample_quantiles(space, tr.QUANTILE_LEVELS))
    else:
        new = tr.index_candidates(
            tracks, feats, params, clips[0], counted, focus if covered else None
        )
    if store is None:
        return new
    store.add(hashes, focus, new)
    return store.candidates(hashes, new.quantiles)


class _Store:
    """Minima by clip content, in layers: each layer holds the minima of the pairs with a
    clip it added, among the clips then present. state.json names the clips whose every
    pair among themselves some layer holds."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        try:
            self.state = json.loads((folder / "state.json").read_text())
        except (OSError, ValueError):
            self.state = {"covered": [], "layers": []}

    def covered(self, hashes: Sequence[str]) -> set[str]:
        have = set(self.state["covered"])
        return {h for h in hashes if h in have}

    def add(self, hashes: Sequence[str], focus: Sequence[bool], cand: tr.Candidates) -> None:
        if len(cand) or any(focus):
            name = hashlib.sha256("".join(sorted(hashes)).encode()).hexdigest()[:24]
            h = np.array(hashes)
            cache.save_npz(
                self.folder / f"{name}.npz",
                hash_a=h[cand.clip_a] if len(cand) else np.zeros(0, dtype="<U64"),
                frame_a=cand.frame_a,
                hash_b=h[cand.clip_b] if len(cand) else np.zeros(0, dtype="<U64"),
                frame_b=cand.frame_b,
                distance=cand.distance,
            )
            if name not in self.state["layers"]:
                self.state["layers"].append(name)
        if any(focus):
            # Pairs between the new clips and clips covered before but not in this
            # search were not searched: only this search's clips are covered now.
            self.state["covered"] = sorted(set(hashes))
        try:
            cache.atomic_write(self.folder / "state.json", json.dumps(self.state).encode())
        except OSError:
            pass

    def candidates(self, hashes: Sequence[str], quantiles: np.ndarray) -> tr.Candidates:
        """Every layer's minima between the given clips, as clip indices."""
        where = {h: n for n, h in enumerate(hashes)}
        parts: list[tuple[np.ndarray, ...]] = []
        for name in self.state["layers"]:
            got = cache.load_npz(self.folder / f"{name}.npz")
            if got is None:
                continue
            z = got[1]
            a = np.array([where.get(x, -1) for x in z["hash_a"].tolist()], dtype=np.int64)
            b = np.array([where.get(x, -1) for x in z["hash_b"].tolist()], dtype=np.int64)
            keep = (a >= 0) & (b >= 0)
            parts.append(
                (a[keep], z["frame_a"][keep], b[keep], z["frame_b"][keep], z["distance"][keep])
            )
        if not parts:
            e = np.zeros(0, dtype=np.int64)
            return tr.Candidates(e, e, e, e, np.zeros(0), quantiles)
        cat = [np.concatenate([p[k] for p in parts]) for k in range(5)]
        key = np.stack(cat[:4], axis=1)
        _, first = np.unique(key, axis=0, return_index=True)
        first = np.sort(first)
        return tr.Candidates(
            cat[0][first].astype(np.int64),
            cat[1][first].astype(np.int64),
            cat[2][first].astype(np.int64),
            cat[3][first].astype(np.int64),
            cat[4][first].astype(np.float64),
            quantiles,
        )


def _store_dir(library: Clips, ref_id: str, params: tr.Params) -> Path:
    h = hashlib.sha256(
        f"store-v{FEATURES_VERSION}-{tr.TABLE_VERSION}-{ti.SEARCH_VERSION}-{params}-"
        f"{ti.NEIGHBOURS}-{ti.ASK}-"
        f"{ti.PER_CLIP}-{ti.ROW_STEP}-{tr.FOLLOW_OF_THRESHOLD}-{ti.VALLEY_ROUNDS}".encode()
        + library.get(ref_id).content_hash.encode()
    )
    return library.cache_dir / "candidates" / h.hexdigest()[:32]


# ------------------------------------------------------------------ a whole library


def prepare_library(
    library: Clips,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: Progress | None = None,
) -> tr.TransitionTable:
    """Everything a server needs of a library for Generate with default options (the
    motions are parsed and cached by Library itself): the default table, its per-clip
    units and query blocks cached, so that `serve` on the folder starts at once."""
    progress = progress or Progress()
    o = resolve_generate_options(library, {})
    client = None
    if scheduler is not None:
        from distributed import Client

        client = Client(scheduler)
        map_blocks = blocks_on(parallel.dask_map(client))
    else:
        map_blocks = blocks_on(parallel.process_map(workers))
    try:
        built = generate_table(library, o, progress=progress, map_blocks=map_blocks)
    finally:
        if client is not None:
            client.close()
    assert built is not None
    return built[0]


# ------------------------------------------------------------------ where blocks run


#: How a prepared search reaches worker processes: as memory-mapped files.
PREPARED_FILES = parallel.Files(ti.share_prepared, ti.load_shared)


def blocks_on(where: parallel.Map) -> Map:
    """The query blocks' map on `where` (parallel.local_map, process_map, dask_map)."""

    def run(prep: ti.Prepared, blocks: list[tuple[int, int]]) -> Iterable[Any]:
        return where(ti.run_block, prep, blocks, files=PREPARED_FILES)

    return run
