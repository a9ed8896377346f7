"""Parsed, preprocessed motions cached on disk, so that a restart reads no BVH text.

One .npz per motion under cache_dir/motions, keyed by the SHA-256 of the file's bytes,
the preprocessing version, and what the manifest and settings said about it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from .. import cache, skeleton
from ..motion import Motion

__all__ = ["PREPROCESS_VERSION", "MotionCache", "cache_key"]

#: Bump when preprocessing changes, so old cache files are not reused.
PREPROCESS_VERSION = 5  # 4: the body measured without static reference joints; 5: limbs
# pruned by bone chains (end_nodes.MINOR_REACH), not by the pose's extent


def cache_key(digest: str, force_tpose: object, stated: skeleton.Stated) -> str:
    said = hashlib.sha256(repr(stated).encode()).hexdigest()[:12]
    return f"{digest}-p{PREPROCESS_VERSION}-t{force_tpose}-s{said}"


class MotionCache:
    def __init__(self, cache_dir: Path, use_cache: bool = True) -> None:
        self.folder = cache_dir / "motions"
        self.use_cache = use_cache

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def read(self, key: str) -> tuple[Motion, dict[str, Any]] | None:
        """The motion and its preprocessing flags, or None (not cached, old, damaged)."""
        if not self.use_cache:
            return None
        cached = cache.load_npz(self.path(key))
        if cached is None:
            return None
        head, z = cached
        try:
            motion = Motion(
                name=head["name"],
                joint_names=list(head["joint_names"]),
                parents=z["parents"],
                offsets=z["offsets"],
                is_end_site=z["is_end_site"],
                channels=[tuple(c) for c in head["channels"]],
                frame_time=float(head["frame_time"]),
                values=z["values"],
            )
        except (KeyError, TypeError, ValueError):  # an old or damaged file: a miss
            return None
        return motion, dict(head["flags"])

    def write(self, key: str, motion: Motion, flags: dict[str, Any]) -> None:
        if not self.use_cache:
            return
        header = {
            "name": motion.name,
            "joint_names": motion.joint_names,
            "channels": [list(c) for c in motion.channels],
            "frame_time": motion.frame_time,
            "flags": flags,
        }
        cache.save_npz(
            self.path(key),
            header,
            parents=motion.parents,
            offsets=motion.offsets,
            is_end_site=motion.is_end_site,
            values=motion.values,
        )

    def drop(self, digest: str) -> None:
        """Every cached form of the bytes with this digest."""
        for path in self.folder.glob(f"{digest}-*.npz"):
            path.unlink(missing_ok=True)
