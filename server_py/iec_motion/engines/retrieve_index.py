"""Retrieve's index of a library: every clip's (or window's) raw Laban features and
motion descriptor, cached on disk per library content, their normalisation, and the
cosine search over them (docs/retrieve.md).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import cache
from ..errors import FailedPrecondition, InvalidArgument
from ..progress import Progress
from .descriptors import (
    DESCRIPTOR_VERSION,
    motion_terms,
    range_descriptors,
)
from .laban import (
    DEFAULT_SMOOTHING,
    FEATURE_NAMES,
    FEATURE_VERSION,
    EndNodeError,
    motion_quantities,
    range_features,
    window_ranges,
)

if TYPE_CHECKING:
    from ..library import Library

__all__ = [
    "MIN_FRAMES",
    "NORMALISATIONS",
    "CosineIndex",
    "FeatureIndex",
    "Normaliser",
    "build_index",
    "index_ready",
]

NUM_FEATURES = len(FEATURE_NAMES)

MIN_FRAMES = 4
#: The progress task of building an index (GetLibraryStatus shows the default one's).
INDEX_TASK = "retrieve index"
NORMALISATIONS = ("log-zscore", "zscore", "raw")


# ----------------------------------------------------------------- feature index


@dataclass
class FeatureIndex:
    """Raw features of every indexed part of a library: whole clips or windows."""

    clip_ids: list[str]  # library ids, in index order
    clip_of: np.ndarray  # (E,) clip number of each entry
    ranges: np.ndarray  # (E, 2) frame range [start, stop) within the clip
    times: np.ndarray  # (E, 2) the same in seconds
    raw: np.ndarray  # (E, 18) float64
    clip_raw: np.ndarray  # (C, 18) whole-clip features, windows or not
    skipped: dict[str, str]  # library id -> why it is not indexed
    desc: np.ndarray  # (E, NUM_DIMS) raw motion descriptors
    clip_desc: np.ndarray  # (C, NUM_DIMS) whole clips

    def __len__(self) -> int:
        return len(self.clip_of)

    def subset(self, ids: Sequence[str]) -> FeatureIndex:
        """The index restricted to some clips, in the order given."""
        pos = {c: i for i, c in enumerate(self.clip_ids)}
        missing = [c for c in ids if c not in pos]
        if missing:
            reasons = [f"{c} ({self.skipped.get(c, 'not in the library')})" for c in missing]
            raise InvalidArgument(f"cannot search entries {reasons}")
        rows, clips = [], []
        for new, c in enumerate(ids):
            sel = np.flatnonzero(self.clip_of == pos[c])
            rows.append(sel)
            clips.append(np.full(len(sel), new))
        r = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        return FeatureIndex(
            clip_ids=list(ids),
            clip_of=np.concatenate(clips) if clips else np.zeros(0, dtype=np.int64),
            ranges=self.ranges[r],
            times=self.times[r],
            raw=self.raw[r],
            clip_raw=self.clip_raw[[pos[c] for c in ids]],
            skipped={},
            desc=self.desc[r],
            clip_desc=self.clip_desc[[pos[c] for c in ids]],
        )


_MEMO: dict[str, FeatureIndex] = {}


def _params_key(smoothing: float, window_seconds: float, shape_frame: str) -> str:
    text = json.dumps(
        [
            FEATURE_VERSION,
            DESCRIPTOR_VERSION,
            round(smoothing, 9),
            round(window_seconds, 9),
            shape_frame,
        ]
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def build_index(
    library: Library,
    *,
    smoothing: float = DEFAULT_SMOOTHING,
    window_seconds: float = 0.0,
    shape_frame: str = "body",
    use_cache: bool = True,
    progress: Progress | None = None,
) -> FeatureIndex:
    """Features of every library entry (or of its windows), computed once per library
    content and options: kept in memory and in library.cache_dir/laban/. `progress`:
    INDEX_TASK, entries done."""
    key = _index_key(library, smoothing, window_seconds, shape_frame)
    if use_cache and key in _MEMO:
        return _MEMO[key]
    path = _index_path(library, key)
    index = _read_index(path) if use_cache else None
    if index is None:
        index = _compute_index(library, smoothing, window_seconds, shape_frame, progress)
        if use_cache:
            _write_index(path, index)
    if use_cache:
        _MEMO[key] = index
    return index


def _index_key(library: Library, smoothing: float, window_seconds: float, shape_frame: str) -> str:
    return f"{library.content_key[:32]}-{_params_key(smoothing, window_seconds, shape_frame)}"


def _index_path(library: Library, key: str) -> Path:
    return Path(library.cache_dir) / "laban" / f"{key}.npz"


def index_ready(
    library: Library, *, smoothing: float, window_seconds: float, shape_frame: str
) -> bool:
    """The index of these options is built (in memory or on disk: a file check)."""
    key = _index_key(library, smoothing, window_seconds, shape_frame)
    return key in _MEMO or _index_path(library, key).is_file()


def _compute_index(
    library: Library,
    smoothing: float,
    window_seconds: float,
    shape_frame: str,
    progress: Progress | None = None,
) -> FeatureIndex:
    clip_ids: list[str] = []
    clip_of, ranges, times, raw, clip_raw, desc, clip_desc = [], [], [], [], [], [], []
    skipped: dict[str, str] = {}
    # Removed uploads still in use count: a stored session searches what it was made with.
    entries = library.all_entries
    progress = progress or Progress()
    progress.start(INDEX_TASK, len(entries), "clips measured")
    for entry in entries:
        progress.advance(INDEX_TASK)
        motion = entry.motion
        if motion.num_frames < MIN_FRAMES:
            skipped[entry.id] = f"{motion.num_frames} frames; at least {MIN_FRAMES} needed"
            continue
        try:
            q = motion_quantities(motion, smoothing=smoothing, shape_frame=shape_frame)
            terms = motion_terms(motion, smoothing=smoothing)
        except EndNodeError as exc:
            skipped[entry.id] = str(exc)
            continue
        r = window_ranges(motion.num_frames, motion.frame_time, window_seconds)
        whole = np.array([[0, motion.num_frames]])
        clip_of.append(np.full(len(r), len(clip_ids)))
        ranges.append(r)
        times.append(r * motion.frame_time)
        raw.append(range_features(q, r))
        clip_raw.append(range_features(q, whole)[0])
        d_whole = range_descriptors(terms, whole)
        desc.append(d_whole if len(r) == 1 else range_descriptors(terms, r))
        clip_desc.append(d_whole[0])
        clip_ids.append(entry.id)
    if not clip_ids:
        # A fact of the library, not of the request: FAILED_PRECONDITION.
        raise FailedPrecondition(
            "the library has no motion the Retrieve engine can index (it needs humanoid "
            "clips; ListMotions says for each motion why not)"
        )
    return FeatureIndex(
        clip_ids=clip_ids,
        clip_of=np.concatenate(clip_of),
        ranges=np.concatenate(ranges),
        times=np.concatenate(times),
        raw=np.concatenate(raw),
        clip_raw=np.array(clip_raw),
        skipped=skipped,
        desc=np.concatenate(desc),
        clip_desc=np.array(clip_desc),
    )


def _read_index(path: Path) -> FeatureIndex | None:
    cached = cache.load_npz(path)
    if cached is None:
        return None
    head, z = cached
    try:
        return FeatureIndex(
            clip_ids=list(head["clip_ids"]),
            clip_of=z["clip_of"],
            ranges=z["ranges"],
            times=z["times"],
            raw=z["raw"],
            clip_raw=z["clip_raw"],
            skipped=dict(head["skipped"]),
            desc=z["desc"],
            clip_desc=z["clip_desc"],
        )
    except (KeyError, TypeError, ValueError):  # an old or damaged file: a miss
        return None


def _write_index(path: Path, index: FeatureIndex) -> None:
    cache.save_npz(
        path,
        {"clip_ids": index.clip_ids, "skipped": index.skipped},
        clip_of=index.clip_of,
        ranges=index.ranges,
        times=index.times,
        raw=index.raw,
        clip_raw=index.clip_raw,
        desc=index.desc,
        clip_desc=index.clip_desc,
    )


# ----------------------------------------------------------------- normalisation


class Normaliser:
    """Maps raw feature vectors to the unit vectors whose dot products are the
    similarities, with statistics taken over the index.

    "raw" (the paper): the raw vector. "zscore": each feature standardised over the
    index. "log-zscore" (default): log of each feature (all are positive magnitudes whose
    spread is multiplicative: jerk spans 1..1000), standardised, then the vector's own
    mean removed, so the cosine is the correlation of the two feature profiles.
    """

    def __init__(self, raw: np.ndarray, method: str) -> None:
        if method not in NORMALISATIONS:
            raise InvalidArgument(f"normalisation must be one of {NORMALISATIONS}, got {method!r}")
        self.method = method
        raw = np.asarray(raw, dtype=np.float64)
        # log(0) of a motionless feature: offset each feature by 1 % of its median
        median = np.median(raw, axis=0) if len(raw) else np.ones(NUM_FEATURES)
        self.offset = np.maximum(0.01 * median, 1e-12)
        base = self._pre(raw)
        self.mean = base.mean(axis=0)
        std = base.std(axis=0)
        self.std = np.where(std > 1e-12, std, 1.0)

    def _pre(self, raw: np.ndarray) -> np.ndarray:
        if self.method == "log-zscore":
            return np.log(np.maximum(raw, 0.0) + self.offset)
        return raw

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """(N, 18) raw -> (N, 18) float32 unit vectors (a zero vector stays zero)."""
        x = self._pre(np.atleast_2d(np.asarray(raw, dtype=np.float64)))
        if self.method != "raw":
            x = (x - self.mean) / self.std
        if self.method == "log-zscore":
            x = x - x.mean(axis=1, keepdims=True)
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        return (x / np.where(norm > 0, norm, 1.0)).astype(np.float32)


class CosineIndex:
    """Top-k cosine search over unit row vectors (float32, brute force).

    The rows are stored transposed (18, N), so a query is one contiguous matrix product.
    The top k of the N similarities come from a two-stage selection: the maxima of blocks
    of about sqrt(N / k) entries, the k best blocks, then the best k of their entries. The
    k best entries always lie in the k blocks with the largest maxima (a block outside
    them has k blocks above it, each holding an entry at least as large), so this is exact,
    and it reads the N similarities once instead of partitioning them (0.3 ms against
    10 ms at 10^6). benchmarks/retrieve.py times it.
    """

    def __init__(self, unit_rows: np.ndarray) -> None:
        rows = np.asarray(unit_rows, dtype=np.float32)
        rows = rows.reshape(-1, rows.shape[-1] if rows.ndim > 1 else NUM_FEATURES)
        self.columns = np.ascontiguousarray(rows.T)

    def __len__(self) -> int:
        return int(self.columns.shape[1])

    def similarities(self, queries: np.ndarray) -> np.ndarray:
        """(Q, N) cosine similarities of unit query vectors to every row."""
        q = np.atleast_2d(np.asarray(queries, dtype=np.float32))
        return q @ self.columns

    def nearest(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, similarities), each (Q, k), most similar first."""
        n = len(self)
        if not 1 <= k <= n:
            raise InvalidArgument(f"k must be 1..{n} (the index size), got {k}")
        sims = self.similarities(queries)
        part = _top_k(sims, k)
        top = np.take_along_axis(sims, part, axis=1)
        order = np.argsort(-top, axis=1, kind="stable")
        return np.take_along_axis(part, order, axis=1), np.take_along_axis(top, order, axis=1)


def _top_k(sims: np.ndarray, k: int) -> np.ndarray:
    """(Q, k) column indices of the k largest values of each row, unordered."""
    q, n = sims.shape
    if k == n:
        return np.broadcast_to(np.arange(n), (q, n)).copy()
    block = int(np.clip(np.sqrt(n / k), 32, 4096))
    blocks = n // block
    if blocks <= 4 * k:  # small: partition directly
        return np.argpartition(sims, n - k, axis=1)[:, n - k :]
    full = blocks * block
    maxima = sims[:, :full].reshape(q, blocks, block).max(axis=2)
    if full < n:  # the short last block
        maxima = np.concatenate([maxima, sims[:, full:].max(axis=1, keepdims=True)], axis=1)
    best = np.argpartition(maxima, maxima.shape[1] - k, axis=1)[:, -k:]
    cand = (best[:, :, None] * block + np.arange(block)).reshape(q, -1)
    valid = cand < n
    cand = np.minimum(cand, n - 1)
    values = np.where(valid, np.take_along_axis(sims, cand, axis=1), -np.inf)
    pick = np.argpartition(values, values.shape[1] - k, axis=1)[:, -k:]
    return np.take_along_axis(cand, pick, axis=1)
