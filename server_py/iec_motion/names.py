"""The names a person reads for library entries, told apart where two would look alike.

Two entries may share a name: the bundled library holds a CMU clip "01_01" twice, in two
skeletons (cmu/daz/01_01, 57 joints, and cmu/mb/01_01, 38 joints). Wherever a user reads
a name (the library list, a candidate's label), an entry whose name another entry also
has is shown by the shortest tail of its id that no other entry ends with
("daz/01_01", "mb/01_01"); an entry whose name is its own keeps it.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from typing import Protocol


class Named(Protocol):
    """A library entry, as far as its name goes (library.Entry)."""

    @property
    def id(self) -> str: ...

    @property
    def name(self) -> str: ...


def distinct_names(entries: Iterable[tuple[str, str]]) -> dict[str, str]:
    """(id, name) pairs, ids unique -> {id: the name to show}, all different."""
    pairs = list(entries)
    taken = Counter(name for _, name in pairs)
    ids = [entry_id for entry_id, _ in pairs]
    out = {}
    for entry_id, name in pairs:
        out[entry_id] = name if taken[name] == 1 else _telling_tail(entry_id, ids, taken)
    # The whole id can still be another entry's own name ("walk" beside an entry whose id
    # is "walk"): those few also show their id in brackets, which no other shown name has.
    shown = Counter(out.values())
    for entry_id, name in pairs:
        if shown[out[entry_id]] > 1 and out[entry_id] != name:
            out[entry_id] = f"{out[entry_id]} [{entry_id}]"
    return out


def _telling_tail(entry_id: str, ids: list[str], names: Counter[str]) -> str:
    """The fewest trailing '/'-parts of `entry_id` that are neither another id nor the
    end of one, nor any entry's name (so it cannot be mistaken for that entry); else the
    whole id."""
    parts = entry_id.split("/")
    for k in range(1, len(parts)):
        tail = "/".join(parts[-k:])
        if tail in names:
            continue
        suffix = "/" + tail
        if not any(
            other != entry_id and (other == tail or other.endswith(suffix)) for other in ids
        ):
            return tail
    return entry_id


def entry_names(entries: Iterable[Named]) -> dict[str, str]:
    """distinct_names of library entries. Pass Library.all_entries: removed uploads that
    sessions still use included, so an entry keeps its name while a session shows it."""
    return distinct_names((e.id, e.name) for e in entries)
