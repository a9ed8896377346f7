"""Cutting clips at accepted transitions, and the table of which sub-motion may follow
which (the paper's section 4: a transition enters no clip's first sub-motion and leaves
no clip's last, so a clip's head can only stand first in a gene and its tail only last).
"""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import islice
from typing import Any

import numpy as np

from .minima import Candidates

__all__ = ["Accept", "Measure", "TransitionTable", "cut_clips"]

#: ... and only towards each clip's this many nearest other clips (large libraries).
PAIR_NEIGHBOURS = 8
#: accept(clip_a, frame_a, clip_b, frame_b): whether a transition's blend is good enough.
#: It may also have known(...) and prefetch(rows): then transitions likely to be judged
#: soon are handed to it together (judging many at once is cheaper: seams.SeamScreen);
#: the table is the same either way, accept being a pure function of the transition.
Accept = Callable[[int, int, int, int], bool]
#: How many transitions are handed to prefetch at once, and how far ahead it looks.
LOOKAHEAD = 64
SCAN = 4 * LOOKAHEAD
#: measure(clip_a, frame_a, clip_b, frame_b): the distance of the windows there.
Measure = Callable[[int, int, int, int], float]


@dataclass
class TransitionTable:
    """Sub-motions (clip frames start..stop) and which may follow which."""

    clip_ids: list[str]
    clip_frames: np.ndarray  # (C,) frames of each clip at full rate
    seg_clip: np.ndarray  # (N,) the clip of each sub-motion
    seg_start: np.ndarray  # (N,) first frame
    seg_stop: np.ndarray  # (N,) one past the last frame
    follows: np.ndarray  # (N, N) bool: follows[a, b] = b may come right after a
    edge_distance: dict[tuple[int, int], float]  # transitions (not continuations)
    threshold: float
    metric: str
    window: int  # coarse frames
    stride: int  # full-rate frames per coarse frame
    blend_frames: int
    frame_time: float
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.seg_clip)

    @property
    def is_head(self) -> np.ndarray:
        return self.seg_start == 0

    @property
    def is_tail(self) -> np.ndarray:
        return self.seg_stop == self.clip_frames[self.seg_clip]

    def successors(self, a: int) -> np.ndarray:
        return np.flatnonzero(self.follows[a])

    def is_continuation(self, a: int, b: int) -> bool:
        return bool(self.seg_clip[a] == self.seg_clip[b] and self.seg_stop[a] == self.seg_start[b])

    def walk_lengths(self, length: int) -> np.ndarray:
        """(length + 1, N) bool: can[l, s] = some walk of l sub-motions starts at s."""
        n = len(self)
        can = np.zeros((length + 1, n), dtype=bool)
        if length >= 1:
            can[1] = True
        adj = self.follows.astype(np.int32)
        for step in range(2, length + 1):
            can[step] = (adj @ can[step - 1].astype(np.int32)) > 0
        return can

    def check_gene(self, gene: Sequence[int]) -> str | None:
        """None if the gene keeps the table and the head/tail rule, else what it breaks."""
        n = len(self)
        for p, s in enumerate(gene):
            if not 0 <= int(s) < n:
                return f"position {p}: sub-motion {s} does not exist (0..{n - 1})"
        last = len(gene) - 1
        for p, s in enumerate(gene):
            if self.is_head[s] and p != 0:
                return f"position {p}: sub-motion {s} begins its clip and may only stand first"
            if self.is_tail[s] and p != last:
                return f"position {p}: sub-motion {s} ends its clip and may only stand last"
        for p in range(last):
            if not self.follows[gene[p], gene[p + 1]]:
                return f"position {p + 1}: sub-motion {gene[p + 1]} may not follow {gene[p]}"
        return None

    def label(self, s: int, names: Mapping[str, str] | None = None) -> str:
        """ "01_01 0.0-2.3s": the clip's name (from `names`, clip id -> the name a user
        reads, names.entry_names; else the id's last part) and the sub-motion's times."""
        clip = self.clip_ids[int(self.seg_clip[s])]
        name = names[clip] if names and clip in names else clip.rsplit("/", 1)[-1]
        t0 = self.seg_start[s] * self.frame_time
        t1 = self.seg_stop[s] * self.frame_time
        return f"{name} {t0:.1f}-{t1:.1f}s"


def cut_clips(
    clip_frames: Sequence[int] | np.ndarray,
    candidates: Candidates,
    *,
    threshold: float,
    stride: int,
    min_segment: int,
    accept: Accept | None = None,
    pair_transitions: int = 0,
    pair_limit: float = 0.0,
    measure: Measure | None = None,
    snap: int = 0,
    per_cut: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[tuple[int, int], float]]:
    """Accept transitions so that every sub-motion keeps at least `min_segment` frames
    (and, if given, `accept(clip_a, frame_a, clip_b, frame_b)` approves the blend):
    first up to `pair_transitions` per ordered pair of different clips among that pair's
    minima within `pair_limit`, best first, the pairs taking turns; then every minimum
    within `threshold`, best first. With `measure(clip_a, frame_a, clip_b, frame_b)` (the
    distance of two windows, full-rate frames), a transition point that does not fit
    may move onto an existing cut up to `snap` frames away, if the distance there stays
    within the limit. With `per_cut` > 0, the global threshold adds no transition that
    leaves a cut already left by `per_cut` transitions or enters one already entered by
    as many (the candidates come best first, so each cut keeps its nearest): the table
    then grows with the cuts, which grow with the frames, not with the square of the
    similar clips (0: every minimum below the threshold, the paper's rule).
    Returns (seg_clip, seg_start, seg_stop, transitions),
    the last mapping (sub-motion a, sub-motion b) to the transition's distance."""
    frames = np.asarray(clip_frames, dtype=np.int64)
    order = np.lexsort(
        (
            candidates.frame_b,
            candidates.clip_b,
            candidates.frame_a,
            candidates.clip_a,
            candidates.distance,
        )
    )
    ca = candidates.clip_a[order]
    fa = candidates.frame_a[order] * stride
    cb = candidates.clip_b[order]
    fb = candidates.frame_b[order] * stride
    dist = candidates.distance[order]
    cuts: list[list[int]] = [[0, int(n)] for n in frames]

    def fits(c: int, f: int) -> bool:
        cs = cuts[c]
        pos = bisect_left(cs, f)
        if pos < len(cs) and cs[pos] == f:
            return True
        return f - cs[pos - 1] >= min_segment and cs[pos] - f >= min_segment

    def place(c: int, f: int) -> int | None:
        """Where a transition at frame f of clip c can be: f itself, or (with `measure`)
        the nearest existing inner cut within `snap` frames (a short clip has room for
        few cuts, and a minimum rarely falls exactly on one)."""
        if fits(c, f):
            return f
        if measure is None or snap <= 0:
            return None
        cs = cuts[c]
        pos = bisect_left(cs, f)
        near = [x for x in (cs[pos - 1], cs[min(pos, len(cs) - 1)]) if 0 < x < frames[c]]
        near = [x for x in near if abs(x - f) <= snap]
        return min(near, key=lambda x: (abs(x - f), x)) if near else None

    accepted: list[tuple[int, int, int, int, float]] = []
    # Transitions leaving and entering each cut (clip, frame), and the cap that applies
    # now (the pairs' guarantee comes first and is not capped).
    leaving: dict[tuple[int, int], int] = {}
    entering: dict[tuple[int, int], int] = {}
    cap = 0  # rebound below, which `full` sees

    def full(a: int, i: int, b: int, j: int) -> bool:
        return cap > 0 and (leaving.get((a, i), 0) >= cap or entering.get((b, j), 0) >= cap)

    tried: set[int] = set()
    # Where candidates snap onto the same cuts, the blend there is judged once.
    judged: set[tuple[int, int, int, int]] = set()
    prefetch = getattr(accept, "prefetch", None)
    known = getattr(accept, "known", None)

    def likely(ahead: Iterable[int]) -> list[tuple[int, int, int, int]]:
        """Of the candidates coming next, where they would be judged if no cut came
        first: the transitions likely to be judged soon (a guess: a cut taken meanwhile
        may move or refuse some, and a moved one may be too far)."""
        out: list[tuple[int, int, int, int]] = []
        for m in islice(ahead, SCAN):
            if m in tried:
                continue
            a, b = int(ca[m]), int(cb[m])
            i, j = place(a, int(fa[m])), place(b, int(fb[m]))
            if i is None or j is None or (a == b and abs(i - j) < min_segment):
                continue
            if (a, i, b, j) not in judged and not full(a, i, b, j):
                out.append((a, i, b, j))
                if len(out) >= LOOKAHEAD:
                    break
        return out

    def take(n: int, limit: float, ahead: Iterator[int] | None = None) -> bool:
        """Accept sorted candidate n if it fits and its blend passes (each judged once);
        ahead: the candidates the caller tries next, lazily (for prefetch)."""
        if n in tried:
            return False
        tried.add(n)
        a, b = int(ca[n]), int(cb[n])
        i, j = place(a, int(fa[n])), place(b, int(fb[n]))
        if i is None or j is None:
            return False
        if a == b and (i == j or abs(i - j) < min_segment):
            return False
        if (a, i, b, j) in judged or full(a, i, b, j):
            return False
        judged.add((a, i, b, j))
        d = float(dist[n])
        if (i, j) != (int(fa[n]), int(fb[n])):
            assert measure is not None
            d = measure(a, i, b, j)
            if d > limit:
                return False
        if accept is not None:
            if prefetch is not None and known is not None and not known(a, i, b, j):
                prefetch([(a, i, b, j), *(likely(ahead) if ahead is not None else [])])
            if not accept(a, i, b, j):
                return False
        for c, f in ((a, i), (b, j)):
            cs = cuts[c]
            pos = bisect_left(cs, f)
            if cs[pos] != f:
                cs.insert(pos, f)
        accepted.append((a, i, b, j, d))
        leaving[(a, i)] = leaving.get((a, i), 0) + 1
        entering[(b, j)] = entering.get((b, j), 0) + 1
        return True

    if pair_transitions > 0:
        # Per ordered pair of different clips: its candidates within the limit, best
        # first (the sort above), and how many are taken. The pairs take turns, best
        # pair first in each round, so that a pair with many good matches cannot use up
        # the room to cut a short clip before the others had a chance.
        pairs: dict[tuple[int, int], list[int]] = {}
        for n in np.flatnonzero((ca != cb) & (dist <= pair_limit)).tolist():
            pairs.setdefault((int(ca[n]), int(cb[n])), []).append(n)
        # Only each clip's PAIR_NEIGHBOURS nearest other clips (by their best match): the
        # guarantee then grows with the number of clips, not with its square.
        nearest: dict[int, list[tuple[int, int]]] = {}
        for key in sorted(pairs, key=lambda key: (dist[pairs[key][0]], key)):
            nearest.setdefault(key[0], []).append(key)
        pairs = {key: pairs[key] for keys in nearest.values() for key in keys[:PAIR_NEIGHBOURS]}
        cursor = dict.fromkeys(pairs, 0)  # the next candidate of each pair
        taken = dict.fromkeys(pairs, 0)
        turn = sorted(pairs, key=lambda key: (dist[pairs[key][0]], key))

        def next_of_pairs(keys: list[tuple[int, int]], start: int) -> Iterator[int]:
            # What this round tries next: each pair's next two candidates, in turn.
            for q in range(start, len(keys)):
                key = keys[q]
                yield from pairs[key][cursor[key] : cursor[key] + 2]

        while turn:
            still: list[tuple[int, int]] = []
            for t, key in enumerate(turn):
                # One pass over the pair's candidates at most, over all rounds.
                ns = pairs[key]
                while cursor[key] < len(ns):
                    n = ns[cursor[key]]
                    cursor[key] += 1
                    if take(n, pair_limit, next_of_pairs(turn, t)):
                        taken[key] += 1
                        if taken[key] < pair_transitions:
                            still.append(key)
                        break
            turn = still
    # One pass over the candidate transitions (not over frames).
    cap = max(int(per_cut), 0)
    below: list[int] = np.flatnonzero(dist <= threshold).tolist()
    for p, n in enumerate(below):
        take(n, threshold, (below[q] for q in range(p + 1, len(below))))
    seg_clip: list[int] = []
    seg_start: list[int] = []
    seg_stop: list[int] = []
    first: dict[tuple[int, int], int] = {}
    last: dict[tuple[int, int], int] = {}
    for c, cs in enumerate(cuts):
        for s0, s1 in zip(cs[:-1], cs[1:], strict=True):
            idx = len(seg_clip)
            seg_clip.append(c)
            seg_start.append(s0)
            seg_stop.append(s1)
            first[(c, s0)] = idx
            last[(c, s1)] = idx
    edges: dict[tuple[int, int], float] = {}
    for a, i, b, j, d in accepted:
        key = (last[(a, i)], first[(b, j)])
        edges[key] = min(d, edges.get(key, np.inf))
    return (
        np.asarray(seg_clip, dtype=np.int64),
        np.asarray(seg_start, dtype=np.int64),
        np.asarray(seg_stop, dtype=np.int64),
        edges,
    )
