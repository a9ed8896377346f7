"""What a stored Generate generation shows, by what it is, and its genes on today's table.

A Generate gene is indices into the session's transition table. A release that cuts the
table otherwise, another cut option, or an edited library file gives the same indices
other sub-motions. So each stored generation also records what its indices are (state
format 3, engines/legacy.py), the clip by library id and content hash and the frames:

    "sub_motions": [[index, motion id, start, stop], ...]   every index its genes use
    "clips": {motion id: content hash}                       the clips they come from
    "shown": {"sub_motions": [[motion id, start, stop], ...],
              "genes": [[position in that list, ...], ...],
              "clips": {...}}                                 only when it differs

When a session is restored on a table whose index names another sub-motion, each stored
gene is mapped onto today's table (`map_gene`): every element to today's sub-motion of
the same clip and frames, else the one of that clip that overlaps it most, the gene kept
valid (transitions, heads first, tails last); only a clip gone from the library refuses
the session. What was shown then is kept beside the mapped genes ("shown"), so the
generation is shown again from the library's frames, as it was; breeding goes on from the
mapped genes on today's table.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import FailedPrecondition
from .transitions import TransitionTable

__all__ = [
    "Shown",
    "SubMotion",
    "check_clips",
    "describe",
    "map_gene",
    "read_record",
    "sub_motions",
    "sub_motions_at",
]

#: A sub-motion by what it is: (library id, first frame, one past the last frame).
SubMotion = tuple[str, int, int]

# Costs of an element of a mapped gene (lower is nearer): today's sub-motion of the same
# clip and frames costs nothing; one of the same clip 1 - overlap / union (0..1), or 1 and
# the gap over the clip's length when they do not overlap; one of another clip, only
# where no gene of the stored clips fits today's table, more than any of them.
_OTHER_CLIP = 4.0


@dataclass(frozen=True)
class Shown:
    """What a generation showed: its genes as sub-motions, and the clips' contents."""

    genes: tuple[tuple[SubMotion, ...], ...]
    clips: Mapping[str, str]

    def to_json(self) -> dict[str, Any]:
        subs: list[SubMotion] = []
        where: dict[SubMotion, int] = {}
        for gene in self.genes:
            for s in gene:
                if s not in where:
                    where[s] = len(subs)
                    subs.append(s)
        return {
            "sub_motions": [list(s) for s in subs],
            "genes": [[where[s] for s in gene] for gene in self.genes],
            "clips": {c: self.clips[c] for c in sorted({s[0] for s in subs})},
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Shown:
        subs = [_sub(x) for x in data["sub_motions"]]
        genes = tuple(tuple(subs[int(i)] for i in gene) for gene in data["genes"])
        return cls(genes, dict(data["clips"]))


def _sub(x: Sequence[Any]) -> SubMotion:
    if len(x) != 3 or not isinstance(x[0], str):
        raise ValueError(f"a sub-motion is [motion id, start, stop], got {x!r}")
    return (x[0], int(x[1]), int(x[2]))


def sub_motions(table: TransitionTable) -> list[SubMotion]:
    """Every sub-motion of a table by what it is, in the table's order."""
    return [
        (table.clip_ids[int(c)], int(a), int(b))
        for c, a, b in zip(table.seg_clip, table.seg_start, table.seg_stop, strict=True)
    ]


def describe(
    table: TransitionTable, genes: Sequence[Sequence[int]], hashes: Mapping[str, str]
) -> dict[str, Any]:
    """The record of what a generation's table genes are ("sub_motions", "clips")."""
    used = sorted({int(s) for gene in genes for s in gene})
    subs = sub_motions_at(table, used)
    return {
        "sub_motions": [[i, *subs[i]] for i in used],
        "clips": {c: hashes[c] for c in sorted({subs[i][0] for i in used})},
    }


def sub_motions_at(table: TransitionTable, indices: Sequence[int]) -> dict[int, SubMotion]:
    return {
        i: (
            table.clip_ids[int(table.seg_clip[i])],
            int(table.seg_start[i]),
            int(table.seg_stop[i]),
        )
        for i in indices
    }


def read_record(record: Mapping[str, Any]) -> Shown:
    """What a format-3 record's genes were when it was stored (by what they are)."""
    named = {int(x[0]): _sub(x[1:]) for x in record["sub_motions"]}
    try:
        genes = tuple(tuple(named[int(s)] for s in gene) for gene in record["genes"])
    except KeyError as exc:
        raise ValueError(f"a gene uses sub-motion {exc.args[0]}, which the record lacks") from None
    return Shown(genes, dict(record["clips"]))


def check_clips(clips: Sequence[str], library: Any) -> None:
    """FAILED_PRECONDITION naming a clip of the session the library no longer has."""
    gone = [c for c in clips if c not in library]
    if gone:
        raise FailedPrecondition(
            f"the session's clip {gone[0]!r} is gone from the library"
            + (f" (and {len(gone) - 1} more)" if len(gone) > 1 else "")
            + ": upload it again to go on with this session"
        )


def map_gene(table: TransitionTable, gene: Sequence[SubMotion]) -> tuple[int, ...]:
    """The valid gene of `table` nearest to a gene of sub-motions (costs above): the
    cheapest path through the table (a Viterbi pass over the follow matrix), heads only
    first and tails only last, of the stored clips where such a gene exists."""
    n, length = len(table), len(gene)
    frames = table.clip_frames[table.seg_clip].astype(np.float64)
    clip_of = {c: i for i, c in enumerate(table.clip_ids)}
    cost = np.empty((length, n))
    for p, (clip, start, stop) in enumerate(gene):
        same = table.seg_clip == clip_of.get(clip, -1)
        a, b = table.seg_start.astype(np.float64), table.seg_stop.astype(np.float64)
        overlap = np.minimum(b, stop) - np.maximum(a, start)
        union = np.maximum(b, stop) - np.minimum(a, start)
        near = np.where(
            overlap > 0, 1.0 - overlap / union, 1.0 + -overlap / np.maximum(frames, 1.0)
        )
        cost[p] = np.where(same, near, _OTHER_CLIP)
    allowed = np.ones((length, n), dtype=bool)
    if length > 1:
        allowed[1:] &= ~table.is_head
        allowed[:-1] &= ~table.is_tail
    best = _cheapest(table.follows, np.where(cost < _OTHER_CLIP, cost, np.inf), allowed)
    if best is None:
        best = _cheapest(table.follows, cost, allowed)
    if best is None:
        raise FailedPrecondition(
            f"today's transition table has no gene of {length} sub-motions: the session "
            "cannot go on with it"
        )
    return best


def _cheapest(follows: np.ndarray, cost: np.ndarray, allowed: np.ndarray) -> tuple[int, ...] | None:
    total = np.where(allowed[0], cost[0], np.inf)
    back = []
    for p in range(1, len(cost)):
        live = np.flatnonzero(np.isfinite(total))
        if len(live) == 0:
            return None
        # Per sub-motion j: the cheapest live predecessor i it may follow (first on ties).
        via = np.where(follows[live], total[live, None], np.inf)
        pick = np.argmin(via, axis=0)
        total = via[pick, np.arange(len(total))] + np.where(allowed[p], cost[p], np.inf)
        back.append(live[pick])
    if not np.isfinite(total).any():
        return None
    out = [int(np.argmin(total))]
    for step in reversed(back):
        out.append(int(step[out[-1]]))
    return tuple(reversed(out))
