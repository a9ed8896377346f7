"""Generate's preparation: the transition table of a session's clips, built before the
session starts (engines/preparation.py's PerOptions; the service runs `build` in a
background worker, `iec-motion index` builds the same table for a whole library)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ..preparation import PerOptions
from . import table
from .options import resolve_generate_options
from .transitions import EXHAUSTIVE_MAX_WINDOWS, coarse_stride, default_motion_ids

if TYPE_CHECKING:
    from ...library import Library
    from ...progress import Progress


class TablePreparation(PerOptions):
    task = "transitions"
    # A table over at most this many coarse windows takes a second or two to build.
    small_cost = EXHAUSTIVE_MAX_WINDOWS

    def resolve(self, library: Library, options: Mapping[str, Any]) -> dict[str, Any]:
        return resolve_generate_options(library, options)

    def key(self, library: Library, o: Mapping[str, Any]) -> str:
        return table.table_key(library, o)

    def built(self, library: Library, o: Mapping[str, Any]) -> bool:
        return table.table_path(library, table.table_key(library, o)).is_file()

    def cost(self, library: Library, o: Mapping[str, Any]) -> int:
        """About how many coarse windows the table's search goes through."""
        ft = library.get(o["motion_ids"][0]).frame_time
        stride = coarse_stride(ft)
        return sum(int(round(library.get(i).duration / (ft * stride))) for i in o["motion_ids"])

    def family(self, o: Mapping[str, Any]) -> str:
        """The options but the clips (the same search too: a stand-in found another way
        would differ)."""
        rest = {k: o[k] for k in table.TABLE_OPTIONS}
        rest["search"] = o.get("search", "auto")
        return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()

    def default_options(self, library: Library, clips: Any) -> dict[str, Any]:
        return self.resolve(library, {"motion_ids": default_motion_ids(clips)})

    def build(self, library: Library, o: Mapping[str, Any], progress: Progress) -> str:
        """The worker loads the library itself (from its snapshot: a fraction of a
        second) rather than being sent the clips' motions (hundreds of megabytes)."""
        view = table.LibraryView(library, o["motion_ids"])
        table.generate_table(view, o, progress=progress)
        return table.table_key(view, o)
