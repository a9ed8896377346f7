"""Generate's per-clip work units and their caches (docs/generate.md, "Preparation"):
each clip on the group's reference skeleton (its channel values), and its coarse joint
track and window features for the index, kept on disk per (clip content, reference
content, sampling), so that an upload adds only its own and a session that loads a
cached table does not retarget every clip again. table.py builds tables from them.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ... import cache
from ...motion import Motion
from . import transitions as tr

if TYPE_CHECKING:
    from ...library.interface import Clips

__all__ = ["FEATURES_VERSION", "clip_unit", "reference_clips"]

#: Bump when the per-clip features or the cached table's layout change.
FEATURES_VERSION = 1


def _cached(library: Clips, folder: str, tag: str, cid: str, ref_id: str) -> Path:
    """Where a file about clip `cid` on reference `ref_id` is cached: keyed by `tag` and
    both clips' contents, so an edited file or another reference is another file."""
    h = hashlib.sha256(
        tag.encode()
        + library.get(cid).content_hash.encode()
        + b"\0"
        + library.get(ref_id).content_hash.encode()
    )
    return library.cache_dir / folder / f"{h.hexdigest()[:32]}.npz"


def _clip_path(library: Clips, cid: str, ref_id: str, params: tr.Params) -> Path:
    tag = f"features-v{FEATURES_VERSION}-{tr.TABLE_VERSION}-{params}"
    return _cached(library, "features", tag, cid, ref_id)


def _onto_path(library: Clips, cid: str, ref_id: str) -> Path:
    return _cached(library, "onto", f"onto-v{FEATURES_VERSION}-{tr.TABLE_VERSION}", cid, ref_id)


def reference_clips(library: Clips, ids: Sequence[str]) -> list[Motion]:
    """tr.reference_clips with each clip's channel values on the reference kept on disk
    per (clip content, reference content): a session that loads a cached table then
    reads them instead of retargeting every clip again (about 30 ms of CPU a clip)."""
    if not library.use_cache:
        return tr.reference_clips(library, ids)

    def onto(cid: str, motion: Motion, reference: Motion) -> Motion:
        path = _onto_path(library, cid, ids[0])
        got = cache.load_npz(path)
        width = sum(len(c) for c in reference.channels)
        if got is not None and "values" in got[1] and got[1]["values"].shape[1:] == (width,):
            return tr.on_reference(got[1]["values"], motion, reference, cid)
        out = tr.onto_reference(motion, reference, name=cid)
        cache.save_npz(path, values=out.values)
        return out

    return tr.reference_clips(library, ids, onto)


def clip_unit(
    library: Clips,
    cid: str,
    ref_id: str,
    motion: Motion,
    params: tr.Params,
    joints: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(coarse track, window features) of one clip on the reference, cached. joints:
    the reference skeleton's point-cloud joints (tr.cloud_joints; default: the clip's)."""
    path = _clip_path(library, cid, ref_id, params)
    use = library.use_cache
    got = cache.load_npz(path) if use else None
    if got is not None and "track" in got[1] and "features" in got[1]:
        return got[1]["track"], got[1]["features"]
    reference = library.get(ref_id).motion
    track = tr.tracks_for([motion], "point_cloud", params.stride, joints)[0]
    track = np.ascontiguousarray(track)
    feats = tr.clip_features(motion, track, reference, params)
    if use:
        cache.save_npz(path, track=track, features=feats)
    return track, feats
