"""Sessions saved by earlier releases, brought to the current state format. Frozen.

A state is data (base.EngineSession.state): its options, seed and every generation's
lineage, genes and ratings, restored from the genes without breeding anything again.
`STATE_FORMAT` numbers that layout; `migrate` takes a state of any earlier format to the
current one. The store runs it once, when it opens (service/store.py), so nothing else
reads an old format. Each step below stays as written when a later format adds its own:
it describes what an old release stored, which does not change.

Format 1 (no "format" key; every release up to 5cf64b4) was restored by breeding every
generation again from the ratings, so it stored only what changed how a generation was
bred, and options a session was saved without meant "the rule before the option". That
replay is gone (a different CPU's floating-point sums bred other genes and refused the
session), and so are the options that only kept old rules alive.

Format 2 (3e09827 up to format 3) stored a Generate gene as indices into the session's
transition table, and nothing of what the indices named: a release that cuts the table
otherwise (or an edited library file) made them name other sub-motions. Format 3 stores
each Generate generation's sub-motions by clip, content and frames
(engines/generate/records.py). What the indices of an older state named needs the
library, so this step only says which tables the saving release may have cut
(`saved_tables`); the engine recovers the sub-motions when it restores the session.

Format 4 added Generate's `transitions_per_cut` (each cut point keeps its nearest
transitions below the threshold); a session of format 3 or older was cut with every one
of them, which the option's 0 still does, so it restores on the table it was saved with.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

#: The layout of the states this version writes.
STATE_FORMAT = 4

# Format 1: a session saved before an engine option existed was made with this value
# (it decides what the genes mean: Generate's transition table, Retrieve's search space).
_V1_ENGINE_DEFAULTS: dict[str, dict[str, Any]] = {
    "generate": {"pair_transitions": 0, "pair_threshold": None, "mutation": "point"},
    "retrieve": {"descriptor": "lma"},
    "edit": {},
}
# Format 1 engine options that only chose between old and new breeding rules: gone.
_V1_ENGINE_DROPPED: dict[str, tuple[str, ...]] = {
    "generate": (),
    "retrieve": ("scaling", "model", "keep", "contenders"),
    "edit": (),
}
# Format 1 GA options: absent ones were what the GA did before them.
_V1_GA_DEFAULTS: dict[str, Any] = {
    "preset": "default",
    "population": 8,
    "selection": "tournament",
    "tournament_size": 3,
    "crossover_rate": 0.9,
    "mutation_rate": 0.2,
    "elitism": 1,
    "unique_children": True,
    "immigrants": 0,
    "mutation_steps": 1,
    "preference": False,
    "offspring": 0,
    "exploration": 1.0,
}
_V1_GA_DROPPED = ("pool_breeding", "model_window", "keep_share")


def format_of(state: Mapping[str, Any]) -> int:
    return int(state.get("format", 1))


def migrate(state: Mapping[str, Any]) -> dict[str, Any]:
    """`state` in the current format (a copy; a current state comes back equal).
    ValueError for a format newer than this version reads, or one not a session state."""
    out = copy.deepcopy(dict(state))
    found = format_of(out)
    if found > STATE_FORMAT:
        raise ValueError(
            f"the state has format {found}, newer than this version's {STATE_FORMAT}: it "
            "was saved by a later release"
        )
    if found == 1:
        out = _from_1(out)
    if out["format"] == 2:
        out = _from_2(out, found)
    if out["format"] == 3:
        out = _from_3(out)
    return out


def _from_1(state: dict[str, Any]) -> dict[str, Any]:
    kind = state.get("kind")
    if kind not in _V1_ENGINE_DEFAULTS:
        raise ValueError(f"the state is of no known engine (kind {kind!r})")
    engine = dict(state.get("engine_options") or {})
    for key, value in _V1_ENGINE_DEFAULTS[kind].items():
        engine.setdefault(key, value)
    for key in _V1_ENGINE_DROPPED[kind]:
        engine.pop(key, None)
    ga = {**_V1_GA_DEFAULTS, **dict(state.get("options") or {})}
    for key in _V1_GA_DROPPED:
        ga.pop(key, None)
    generations = []
    depth: dict[int, int] = {}
    for record in state.get("generations", []):
        record = dict(record)
        parent = record.get("parent")
        # A bred generation is one deeper than its parent; a branch is a copy of it.
        if parent is None:
            d = 0
        else:
            d = depth.get(int(parent), 0) + (record.get("origin") == "bred")
        depth[int(record["id"])] = d
        record["depth"] = d
        generations.append(record)
    return {
        **state,
        "format": 2,
        "engine_options": engine,
        "options": ga,
        "generations": generations,
    }


# Format 2 -> 3: the Generate tables a release of each format may have cut, newest first,
# by their TABLE_VERSION (engines/generate/transitions.py): format 1 was written while it
# was 1 or 2, format 2 while it was 2 or 3.
# (The table they cut may still be in the library's cache: generate/table.saved_table_key.)
_SAVED_TABLES = {1: [2, 1], 2: [3, 2]}


def _from_2(state: dict[str, Any], saved_as: int) -> dict[str, Any]:
    out = {**state, "format": 3}
    if state.get("kind") == "generate":
        out["saved_tables"] = list(_SAVED_TABLES[saved_as])
    return out


def _from_3(state: dict[str, Any]) -> dict[str, Any]:
    out = {**state, "format": 4}
    if state.get("kind") == "generate":
        # Cut before the option existed: with every transition below the threshold.
        out["engine_options"] = {"transitions_per_cut": 0, **(state.get("engine_options") or {})}
    return out
