"""Cutting clips at transitions (cutting.cut_clips): the cap on transitions per cut point
that keeps an archive's table growing with its cuts, not with its similar clips squared."""

from __future__ import annotations

from collections import Counter

import numpy as np

from iec_motion.engines.generate.cutting import cut_clips
from iec_motion.engines.generate.minima import Candidates

FRAMES = 400
AT = (50, 100, 150, 200, 250, 300, 350)


def _similar_clips(n: int, seed: int) -> Candidates:
    """n clips alike at the same frames: a minimum between every ordered pair of them at
    each of AT, at random distances below 1 (an archive's takes of one action)."""
    rng = np.random.default_rng(seed)
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = a != b
    a, b = a[keep], b[keep]
    ca = np.repeat(a, len(AT))
    cb = np.repeat(b, len(AT))
    f = np.tile(np.array(AT), len(a))
    d = rng.uniform(0.0, 1.0, len(ca))
    return Candidates(ca, f, cb, f.copy(), d, np.zeros(3))


def _cut(cand: Candidates, n: int, per_cut: int) -> tuple[np.ndarray, ...]:
    return cut_clips([FRAMES] * n, cand, threshold=1.0, stride=1, min_segment=20, per_cut=per_cut)


def _degrees(cut: tuple[np.ndarray, ...]) -> tuple[Counter[tuple[int, int]], ...]:
    seg_clip, seg_start, seg_stop, edges = cut
    out: Counter[tuple[int, int]] = Counter()
    into: Counter[tuple[int, int]] = Counter()
    for s, t in edges:
        out[(int(seg_clip[s]), int(seg_stop[s]))] += 1
        into[(int(seg_clip[t]), int(seg_start[t]))] += 1
    return out, into


def test_each_cut_keeps_at_most_its_nearest_transitions_out_and_in() -> None:
    n, k = 12, 4
    cand = _similar_clips(n, 0)
    capped = _cut(cand, n, k)
    out, into = _degrees(capped)
    assert max(out.values()) == k and max(into.values()) == k
    # The candidates come best first: a transition left out is one whose cut point
    # out or in already held k nearer ones.
    seg_clip, seg_start, seg_stop, edges = capped
    kept_out: dict[tuple[int, int], list[float]] = {}
    kept_in: dict[tuple[int, int], list[float]] = {}
    taken = set()
    for (s, t), d in edges.items():
        a, i, b, j = int(seg_clip[s]), int(seg_stop[s]), int(seg_clip[t]), int(seg_start[t])
        kept_out.setdefault((a, i), []).append(d)
        kept_in.setdefault((b, j), []).append(d)
        taken.add((a, i, b, j))
    for x in range(len(cand)):
        a, i = int(cand.clip_a[x]), int(cand.frame_a[x])
        b, j = int(cand.clip_b[x]), int(cand.frame_b[x])
        if (a, i, b, j) in taken:
            continue
        d = float(cand.distance[x])
        out_full = len(kept_out.get((a, i), [])) == k and max(kept_out[(a, i)]) <= d
        in_full = len(kept_in.get((b, j), [])) == k and max(kept_in[(b, j)]) <= d
        assert out_full or in_full
    # The same cuts as without the cap: the cap refuses transitions, never a cut.
    free = _cut(cand, n, 0)
    for a, b in zip(capped[:3], free[:3], strict=True):
        assert np.array_equal(a, b)
    assert set(capped[3]) < set(free[3])


def test_no_cap_is_every_minimum_below_the_threshold() -> None:
    n = 8
    cand = _similar_clips(n, 1)
    free = _cut(cand, n, 0)
    assert len(free[3]) == n * (n - 1) * len(AT)
    loose = _cut(cand, n, 10**6)
    assert all(np.array_equal(a, b) for a, b in zip(loose[:3], free[:3], strict=True))
    assert loose[3] == free[3]


def test_with_the_cap_transitions_grow_with_the_clips_not_their_square() -> None:
    k = 6
    small, large = 10, 20
    t_small = len(_cut(_similar_clips(small, 2), small, k)[3])
    t_large = len(_cut(_similar_clips(large, 2), large, k)[3])
    assert t_large <= 2.1 * t_small
    free_small = len(_cut(_similar_clips(small, 2), small, 0)[3])
    free_large = len(_cut(_similar_clips(large, 2), large, 0)[3])
    assert free_large >= 4 * free_small
