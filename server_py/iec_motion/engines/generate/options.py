"""Generate's engine options: one declaration (engines/options.py) and the checks that
need the library (docs/generate.md).

What a session, the server's table builder and `iec-motion index` resolve alike, so that
one set of options keys one table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from ...errors import InvalidArgument
from ..options import option, resolve, specs
from .blend import ALIGNMENTS, BLENDS
from .transitions import (
    METRICS,
    PAIR_TRANSITIONS,
    SEARCHES,
    TRANSITIONS_PER_CUT,
    default_blend_frames,
    default_motion_ids,
)

__all__ = ["DEFAULT_OPTIONS", "GenerateOptions", "MUTATIONS", "resolve_generate_options"]

MUTATIONS = ("segment", "point")
MAX_GENE_LENGTH = 64


@dataclass(frozen=True)
class GenerateOptions:
    """The Generate engine's options (engines/options.py: validation, proto, docs)."""

    gene_length: int = option(6, "sub-motions per gene (L)", low=1, high=MAX_GENE_LENGTH)
    blend_frames: int | None = option(
        None,
        "frames blended at a transition, F of eq. 4.1; automatic: about 1/3 s",
        low=2,
        high=600,
    )
    metric: str = option(
        "point_cloud", 'transition distance (`"paper"`: joint angles)', choices=METRICS
    )
    blend: str = option(
        "slerp", 'how a seam is blended (`"euler_lerp"`: the paper)', choices=BLENDS
    )
    alignment: str = option(
        "point_cloud", "how a joined clip is placed after the one before", choices=ALIGNMENTS
    )
    motion_ids: list[str] | None = option(
        None, "the clips joined; automatic: the largest group of compatible library clips"
    )
    threshold: float | None = option(
        None,
        "transition threshold: metres of RMS joint distance or degrees; automatic",
        low=0.0,
        high=1e4,
    )
    seam_limit: float = option(
        1.0,
        "a transition kept only if its blend keeps joint accelerations within this multiple "
        "of the sources' 99th percentile; 0: off (the paper)",
        low=0.0,
        high=1e3,
    )
    pair_transitions: int = option(
        PAIR_TRANSITIONS,
        "best transitions kept per ordered pair of clips even above the threshold; 0: off",
        low=0,
        high=64,
    )
    pair_threshold: float | None = option(
        None, "their distance limit (units of `threshold`); automatic", low=0.0, high=1e4
    )
    transitions_per_cut: int = option(
        TRANSITIONS_PER_CUT,
        "below the threshold, each cut point keeps its this many nearest transitions out "
        "and in; 0: every one (the paper)",
        low=0,
        high=1024,
    )
    mutation: str = option(
        "segment", 'what a mutation re-walks (`"point"`: one element, the paper)', choices=MUTATIONS
    )
    search: str = option(
        "auto",
        "how transition candidates are found (auto: exhaustive up to ~4 min of motion)",
        choices=SEARCHES,
    )


DEFAULT_OPTIONS: dict[str, Any] = {
    name: spec.default for name, (spec, _) in specs(GenerateOptions).items()
}


def resolve_generate_options(library: Any, options: Mapping[str, Any]) -> dict[str, Any]:
    """Validated options with every default filled in (plain JSON data)."""
    out = asdict(resolve(GenerateOptions, options, label="generate"))
    ids = out["motion_ids"]
    if ids is None:
        ids = default_motion_ids(library)
    if not ids:
        raise InvalidArgument(f"motion_ids must be a non-empty list of library ids, got {ids!r}")
    missing = [i for i in ids if i not in library]
    if missing:
        raise InvalidArgument(f"motion_ids names clips the library lacks: {missing}")
    if len(set(ids)) != len(ids):
        raise InvalidArgument(f"motion_ids lists a clip twice: {ids}")
    out["motion_ids"] = list(ids)
    if out["blend_frames"] is None:
        out["blend_frames"] = int(default_blend_frames(library.get(ids[0]).frame_time))
    for name in ("threshold", "pair_threshold"):
        if out[name] is not None and not out[name] > 0:
            raise InvalidArgument(f"{name} must be a positive number, got {out[name]!r}")
    return out
