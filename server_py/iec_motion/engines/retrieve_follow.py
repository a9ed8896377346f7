"""Who is near whom among Retrieve's entries, for following what a person rated.

Pure numpy over the session's search vectors. One radius, learnt from the entries (no
labels): the median distance of an entry to its k-th nearest other entry. Within it
two entries are alike enough that a person would say the same of both, so

- an entry that near one rated below good is as good as seen (`near_seen`), and
- the entries nearest the good ones, and not near a bad one, follow them (`near_good`).

docs/retrieve.md, "Following what was rated good".
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

__all__ = ["Neighbourhood", "distances", "explore_picks", "latest_levels"]


def latest_levels(rated: Iterable[tuple[np.ndarray, np.ndarray]]) -> dict[int, float]:
    """Each entry shown and rated: its latest rating as a number (good 1, normal 0,
    bad -1), from (entries shown, their ratings) of each rated generation in order; a
    later generation's word on an entry replaces an earlier one."""
    out: dict[int, float] = {}
    for entries, utility in rated:
        for e, u in zip(entries, utility, strict=True):
            out[int(e)] = float(u)
    return out


class Neighbourhood:
    """The radius of `vectors` (rows: entries) and their kernel columns, cached."""

    def __init__(self, vectors: np.ndarray, k: int) -> None:
        self.x = np.asarray(vectors, dtype=np.float64)
        self.sqnorms = (self.x**2).sum(axis=1)
        self.radius = _radius(self.x, k)
        self._cols: dict[int, np.ndarray] = {}
        self._radii = {k: self.radius}

    def radius_at(self, k: int) -> float:
        """The median distance of an entry to its k-th nearest other entry (cached)."""
        if k not in self._radii:
            self._radii[k] = _radius(self.x, k)
        return self._radii[k]

    def kernel(self, rows: np.ndarray) -> np.ndarray:
        """(E, R) exp(-d^2 / 2 r^2) of every entry to the given entries, a column cached
        per entry: a generation adds the columns of what it showed."""
        new = [e for e in dict.fromkeys(int(e) for e in rows) if e not in self._cols]
        if new:
            d2 = squared_distances(self.x, self.sqnorms, np.array(new, dtype=np.int64))
            r = max(self.radius, 1e-12)
            k = np.exp(-0.5 * d2 / r**2)
            for j, e in enumerate(new):
                self._cols[e] = k[:, j]
        if not len(rows):
            return np.zeros((len(self.x), 0))
        return np.stack([self._cols[int(e)] for e in rows], axis=1)

    def near(self, entry: int, rows: np.ndarray) -> bool:
        """Whether `entry` lies within the radius of one of the given entries."""
        rows = np.asarray(rows, dtype=np.int64)
        d2 = ((self.x[rows] - self.x[int(entry)]) ** 2).sum(axis=1)
        return bool(len(rows)) and bool((d2 < self.radius**2).any())

    def near_seen(self, level: Mapping[int, float]) -> np.ndarray | None:
        """(E,) whether each entry lies within the radius of an entry rated below good
        (level: entry -> its latest rating, good 1, normal 0, bad -1); None: none is."""
        rows = np.array([e for e, u in level.items() if u < 1.0], dtype=np.int64)
        if not len(rows):
            return None
        return np.asarray(self.kernel(rows).max(axis=1) > np.exp(-0.5), dtype=bool)

    def near_good(
        self, level: Mapping[int, float], count: int, keys: np.ndarray, normal_weight: float
    ) -> list[int]:
        """`count` entries with finite `keys` (not shown yet, not taken) nearest a good
        one and far from the bad ones: the largest max over good g of k(e, g), minus
        the max over bad b of k(e, b) (and normal_weight times that over normal ones)."""
        rows = np.array(list(level), dtype=np.int64)
        u = np.array([level[int(e)] for e in rows])
        if not (u >= 1.0).any():
            return []
        k = self.kernel(rows)
        score = k[:, u >= 1.0].max(axis=1)
        for mask, weight in ((u <= -1.0, 1.0), ((u > -1.0) & (u < 1.0), -normal_weight)):
            if mask.any() and weight:
                score -= weight * k[:, mask].max(axis=1)
        score[~np.isfinite(keys)] = -np.inf
        top = np.argsort(-score, kind="stable")[:count]
        return [int(e) for e in top[np.isfinite(score[top])]]


def _radius(x: np.ndarray, k: int) -> float:
    """The median distance of an entry to its k-th nearest other entry (a fixed, evenly
    spaced subset of at most 400 queries: deterministic and cheap)."""
    k = min(k, len(x) - 1)
    if k <= 0:
        return 0.0
    q = x[np.linspace(0, len(x) - 1, min(len(x), 400)).astype(int)]
    d2 = (q**2).sum(axis=1)[:, None] + (x**2).sum(axis=1)[None, :] - 2.0 * q @ x.T
    d = np.sqrt(np.sort(np.maximum(d2, 0.0), axis=1))
    return float(np.median(d[:, k]))


def squared_distances(x: np.ndarray, sqnorms: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(E, R) squared Euclidean distances of every row of x to the rows given (sqnorms:
    each row's squared norm), never below 0 where rounding would make them so."""
    d2 = sqnorms[:, None] + sqnorms[rows][None, :] - 2.0 * x @ x[rows].T
    return np.maximum(d2, 0.0)


def distances(x: np.ndarray, sqnorms: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(E, R) Euclidean distances of every row of x to the rows given."""
    return np.sqrt(squared_distances(x, sqnorms, rows))


def explore_picks(
    near: Neighbourhood,
    level: Mapping[int, float],
    shown: np.ndarray,
    count: int,
    keys: np.ndarray,
    prior: np.ndarray,
    radius: float,
) -> list[int]:
    """Before anything is good: `count` entries with finite `keys`, half related to what
    was rated normal, half far from everything shown (which finds a kind of motion not
    seen yet), none within `radius` of an entry rated or picked.

    A "normal" says the wanted motion shares something with it, not that it is it. The
    related half goes round the normal ones (one of each group of near twins, the
    likeliest by `prior` first), each time the eligible entry nearest that normal one;
    each pick makes its own near twins ineligible, so the picks around one normal are
    of different kinds (a batch of one kind's takes would ask the person the same
    question nine times). The far half is farthest-point sampling: each pick the entry
    whose nearest shown or picked entry is farthest."""
    rows = np.array(list(level), dtype=np.int64)
    u = np.array([level[int(e)] for e in rows])
    ok = np.isfinite(keys)
    r = max(radius, 1e-12)
    d_rated = distances(near.x, near.sqnorms, rows)
    twin = (d_rated < r).any(axis=1)
    if (ok & ~twin).sum() >= count:
        ok &= ~twin
    normal = np.flatnonzero(u > -1.0)
    normal = normal[np.argsort(-prior[rows[normal]], kind="stable")]
    groups: list[int] = []
    for j in normal:  # one normal of each group of near twins
        if all(d_rated[rows[j], g] >= r for g in groups):
            groups.append(int(j))
    n_related = (count + 1) // 2 if groups else 0
    picks: list[int] = []

    def take(e: int) -> None:
        picks.append(e)
        d_e = distances(near.x, near.sqnorms, np.array([e]))[:, 0]
        ok[d_e < r] = False
        ok[e] = False

    for k in range(n_related):
        score = np.where(ok, -d_rated[:, groups[k % len(groups)]], -np.inf)
        e = int(np.argmax(score))
        if not np.isfinite(score[e]):
            break
        take(e)
    seen = np.concatenate([np.asarray(shown, dtype=np.int64), np.array(picks, dtype=np.int64)])
    nearest = distances(near.x, near.sqnorms, seen).min(axis=1)
    while len(picks) < count:
        if not ok.any():  # every entry left is a near twin: take them after all
            ok = np.isfinite(keys)
            ok[picks] = False
        far = np.where(ok, nearest, -np.inf)
        e = int(np.argmax(far))
        if not np.isfinite(far[e]):
            break
        picks.append(e)
        ok[e] = False
        nearest = np.minimum(nearest, distances(near.x, near.sqnorms, np.array([e]))[:, 0])
    return picks
