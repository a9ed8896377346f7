"""Generate's engine options: their defaults and their validation (docs/generate.md).

What a session, the server's table builder and `iec-motion index` resolve alike, so that
one set of options keys one table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .blend import ALIGNMENTS, BLENDS
from .transitions import (
    METRICS,
    PAIR_TRANSITIONS,
    SEARCHES,
    default_blend_frames,
    default_motion_ids,
)

__all__ = ["DEFAULT_OPTIONS", "LEGACY_OPTIONS", "resolve_generate_options"]

DEFAULT_OPTIONS: dict[str, Any] = {
    "gene_length": 6,
    "blend_frames": None,
    "metric": "point_cloud",
    "blend": "slerp",
    "alignment": "point_cloud",
    "motion_ids": None,
    "threshold": None,
    "seam_limit": 1.0,
    "pair_transitions": PAIR_TRANSITIONS,
    "pair_threshold": None,
    "mutation": "segment",
    "search": "auto",
}
MUTATIONS = ("segment", "point")
#: Options a session saved before they existed replays with (how it was bred).
LEGACY_OPTIONS: dict[str, Any] = {
    "pair_transitions": 0,
    "pair_threshold": None,
    "mutation": "point",
}
MAX_GENE_LENGTH = 64


def resolve_generate_options(library: Any, options: Mapping[str, Any]) -> dict[str, Any]:
    """Validated options with every default filled in (plain JSON data)."""
    given = {k: v for k, v in dict(options or {}).items() if v is not None}
    unknown = sorted(set(given) - set(DEFAULT_OPTIONS))
    if unknown:
        raise ValueError(f"unknown generate options {unknown}; known: {sorted(DEFAULT_OPTIONS)}")
    out = dict(DEFAULT_OPTIONS)
    out.update(given)
    length = out["gene_length"]
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)):
        raise ValueError(f"gene_length must be an integer, got {length!r}")
    if not 1 <= int(length) <= MAX_GENE_LENGTH:
        raise ValueError(f"gene_length must be 1..{MAX_GENE_LENGTH}, got {length}")
    out["gene_length"] = int(length)
    for name, allowed in (
        ("metric", METRICS),
        ("blend", BLENDS),
        ("alignment", ALIGNMENTS),
        ("mutation", MUTATIONS),
        ("search", SEARCHES),
    ):
        if out[name] not in allowed:
            raise ValueError(f"{name} must be one of {list(allowed)}, got {out[name]!r}")
    ids = out["motion_ids"]
    if ids is None:
        ids = default_motion_ids(library)
    if isinstance(ids, str) or not isinstance(ids, Sequence) or not ids:
        raise ValueError(f"motion_ids must be a non-empty list of library ids, got {ids!r}")
    ids = [str(i) for i in ids]
    missing = [i for i in ids if i not in library]
    if missing:
        raise ValueError(f"motion_ids names clips the library lacks: {missing}")
    if len(set(ids)) != len(ids):
        raise ValueError(f"motion_ids lists a clip twice: {ids}")
    out["motion_ids"] = ids
    bf = out["blend_frames"]
    if bf is None:
        bf = default_blend_frames(library.get(ids[0]).frame_time)
    if isinstance(bf, bool) or not isinstance(bf, (int, np.integer)) or int(bf) < 2:
        raise ValueError(f"blend_frames must be an integer of at least 2, got {bf!r}")
    out["blend_frames"] = int(bf)
    for name in ("threshold", "pair_threshold"):
        thr = out[name]
        if thr is None:
            continue
        if isinstance(thr, bool) or not isinstance(thr, (int, float, np.floating, np.integer)):
            raise ValueError(f"{name} must be a number, got {thr!r}")
        if not (math.isfinite(float(thr)) and float(thr) > 0):
            raise ValueError(f"{name} must be a positive number, got {thr!r}")
        out[name] = float(thr)
    pt = out["pair_transitions"]
    if isinstance(pt, bool) or not isinstance(pt, (int, np.integer)) or not 0 <= int(pt) <= 64:
        raise ValueError(f"pair_transitions must be an integer 0..64 (0 = off), got {pt!r}")
    out["pair_transitions"] = int(pt)
    lim = out["seam_limit"]
    if isinstance(lim, bool) or not isinstance(lim, (int, float, np.floating, np.integer)):
        raise ValueError(f"seam_limit must be a number (0 = off), got {lim!r}")
    if not (math.isfinite(float(lim)) and float(lim) >= 0):
        raise ValueError(f"seam_limit must be 0 (off) or positive, got {lim!r}")
    out["seam_limit"] = float(lim)
    return out
