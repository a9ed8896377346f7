"""The tables and joiners kept in memory, shared by the sessions that use the same clips
and options (an engine host runs many sessions); bounded by the bytes their joiners hold.
table.py builds or loads each table; this module keeps it."""

from __future__ import annotations

import hashlib
import json
import weakref
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np

from . import transitions as tr
from .blend import Joiner
from .table import TABLE_OPTIONS, generate_table

__all__ = ["PREPARED_BYTES", "held", "held_bytes", "prepared"]

# Sessions over the same clips and options share one table and joiner (read-only once
# built): a service starting many sessions prepares each combination once. What is kept
# for sessions yet to come is bounded by its bytes, not by a count: one joiner of the
# default library holds ~50 MB (its clips on the reference, their rotations, every
# transition's blend) and grows as candidates read its clips' positions, so eight kept
# by count took a host from 97 MB to 782 MB over sixty thresholds. Tables that cut the
# clips alike (thresholds that keep the same transitions) share one joiner: only the
# cut changes what it holds.
PREPARED_BYTES = 256 << 20
_PREPARED: OrderedDict[tuple[Any, ...], tuple[tr.TransitionTable, Joiner]] = OrderedDict()
_JOINERS: weakref.WeakValueDictionary[str, Joiner] = weakref.WeakValueDictionary()


def held(library: Any, o: Mapping[str, Any]) -> tr.TransitionTable | None:
    """The table of these options if it is in memory (nothing built or loaded)."""
    found = _PREPARED.get(_key(library, o))
    return None if found is None else found[0]


def _key(library: Any, o: Mapping[str, Any]) -> tuple[Any, ...]:
    clips_key = (
        library.content_key_for(o["motion_ids"])
        if hasattr(library, "content_key_for")
        else library.content_key
    )
    return (
        str(getattr(library, "cache_dir", "")),
        # The clips used, not the whole library: an upload elsewhere rebuilds nothing.
        clips_key,
        tuple(o["motion_ids"]),
        # What cuts the table (its cache key's options: one list for both), then what
        # joins it and how it was searched.
        *(o[k] for k in TABLE_OPTIONS),
        o["blend"],
        o["search"],
    )


def prepared(library: Any, o: Mapping[str, Any]) -> tuple[tr.TransitionTable, Joiner]:
    key = _key(library, o)
    found = _PREPARED.get(key)
    if found is not None:
        _PREPARED.move_to_end(key)
        return found
    # A server builds the table in a worker process before sessions need it
    # (service/preparation.py): here it is then only loaded.
    built = generate_table(library, o)
    assert built is not None
    table, clips = built
    cut = _cut_key(str(key[1]), table, o)
    joiner = _JOINERS.get(cut)
    if joiner is None:
        # The blends are made as genes first use them (Joiner.block), not all here:
        # warming every transition's blend took 7.5 s of CPU for the 1,973 transitions
        # of a 300-file archive, in the CreateSession that first loads the table.
        joiner = Joiner(table, clips, blend=o["blend"], alignment=o["alignment"])
        _JOINERS[cut] = joiner
    _PREPARED[key] = (table, joiner)
    _trim_prepared()
    return table, joiner


def _cut_key(clips_key: str, table: tr.TransitionTable, o: Mapping[str, Any]) -> str:
    """What a joiner's contents depend on: the clips, how the table cut them (its
    sub-motions and transitions, not their distances) and how it blends."""
    h = hashlib.sha256(json.dumps([clips_key, list(table.clip_ids)]).encode())
    h.update(json.dumps([table.blend_frames, o["blend"], o["alignment"]]).encode())
    for a in (table.seg_clip, table.seg_start, table.seg_stop):
        h.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
    h.update(np.array(sorted(table.edge_distance), dtype=np.int64).tobytes())
    return h.hexdigest()


def _trim_prepared() -> None:
    """Forget the least recently used prepared tables while their joiners hold more than
    PREPARED_BYTES (the newest always stays; sessions still open keep theirs)."""
    sizes = {id(j): held_bytes(j) for _, j in _PREPARED.values()}
    while sum(sizes.values()) > PREPARED_BYTES and len(_PREPARED) > 1:
        _, (_, joiner) = _PREPARED.popitem(last=False)
        if all(j is not joiner for _, j in _PREPARED.values()):
            sizes.pop(id(joiner), None)


def held_bytes(obj: Any) -> int:
    """The bytes of the numpy arrays reachable from `obj` through attributes, dicts,
    lists and tuples, each array counted once (what a cache entry keeps alive)."""
    seen: set[int] = set()
    total = 0
    todo = [obj]
    while todo:
        x = todo.pop()
        if id(x) in seen or isinstance(x, (str, bytes, int, float, bool)) or x is None:
            continue
        seen.add(id(x))
        if isinstance(x, np.ndarray):
            base = x if x.base is None else x.base
            if isinstance(base, np.ndarray) and base is not x:
                if id(base) not in seen:
                    todo.append(base)
                continue
            total += x.nbytes
        elif isinstance(x, dict):
            todo.extend(x.values())
        elif isinstance(x, (list, tuple, set, frozenset)):
            todo.extend(x)
        elif hasattr(x, "__dict__"):
            todo.extend(vars(x).values())
        elif hasattr(x, "__slots__"):
            todo.extend(getattr(x, n) for n in x.__slots__ if hasattr(x, n))
    return total
