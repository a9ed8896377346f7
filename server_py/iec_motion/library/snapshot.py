"""A whole library folder's entries in one cache directory, read in a fraction of a second.

Reading 3,000 motion caches one by one, hashing every file's bytes to find them, costs
seconds in each process that loads the library (the server and every engine host). A
snapshot holds every entry of the folder at once: a JSON list of entries (ids, content
hashes, skeleton facts, channel layouts, where each one's arrays start) and the arrays
of all motions concatenated in .npy files, which every process maps read-only
(copy-on-write): the pages of the channel values are shared between processes.

It also holds each entry's skeleton group and which engines can use it (computing them
costs about as much again as reading the motions). It is keyed by the folder's listing
(every file's path, size and modification time, the manifest and settings files
included), the preprocessing version and the package's code: any change to the folder,
or to the code, makes another key, and the library is then read
file by file (each from its motion cache where the bytes are unchanged) and a new
snapshot written. Only the folder's own files are in it, never uploads.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..motion import Motion
from .entries import LoadError
from .loading import MANIFEST_NAME, SETTINGS_NAMES
from .motion_cache import PREPROCESS_VERSION

__all__ = ["Snapshot", "SnapshotEntry", "exists", "listing_key", "read_snapshot", "write_snapshot"]

#: Bump when the snapshot's layout changes.
SNAPSHOT_VERSION = 1
_ARRAYS = ("values", "parents", "offsets", "is_end_site")


@dataclass
class SnapshotEntry:
    """One entry as a snapshot holds it: enough to make its Entry again."""

    id: str
    path: Path
    digest: str
    motion: Motion
    flags: dict[str, Any]
    info: dict[str, Any]
    group: str  # its skeleton group (the id of the group's first entry)
    engines: dict[str, str] | None  # which engines can use it; None: not recorded


@dataclass
class Snapshot:
    entries: list[SnapshotEntry]
    errors: list[LoadError]


def listing_key(folder: Path, files: list[Path]) -> str:
    """What the folder's snapshot is keyed on: every file's path, size and modification
    time (the .bvh files, the manifest, every settings file) and the versions."""
    h = hashlib.sha256(f"snapshot-v{SNAPSHOT_VERSION}-p{PREPROCESS_VERSION}".encode())
    h.update(_code_version().encode())
    extra = [folder / MANIFEST_NAME]
    extra += [p for name in SETTINGS_NAMES for p in folder.rglob(name)]
    for path in [*files, *sorted(extra)]:
        try:
            st = path.stat()
        except OSError:
            continue
        h.update(
            f"\0{path.relative_to(folder).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}".encode()
        )
    return h.hexdigest()[:32]


@functools.cache
def _code_version() -> str:
    """A hash of the package's source: the skeleton groups and which engines can use
    each entry are kept in the snapshot, so any change to the code that decides them
    (skeleton analysis, an engine's `unusable`) must make another snapshot. A new
    snapshot only re-reads the motion cache, it parses nothing."""
    package = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        h.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


def _home(cache_dir: Path, folder: Path) -> Path:
    """The folder's snapshots live under one directory: a new one replaces the old."""
    name = hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:16]
    return cache_dir / "libraries" / name


def exists(cache_dir: Path, folder: Path, key: str) -> bool:
    """A snapshot of the folder under `key` is on disk."""
    return (_home(cache_dir, folder) / key / "entries.json").is_file()


def read_snapshot(cache_dir: Path, folder: Path, key: str) -> Snapshot | None:
    """The snapshot of the folder under `key`, or None (none, stale, damaged)."""
    where = _home(cache_dir, folder) / key
    try:
        head = json.loads((where / "entries.json").read_text(encoding="utf-8"))
        # Mapped copy-on-write, then seen as plain arrays over the same pages: a slice
        # of a np.memmap is a memmap again, whose bookkeeping cost most of the time
        # of making 3,000 entries.
        arrays = {n: np.load(where / f"{n}.npy", mmap_mode="c").view(np.ndarray) for n in _ARRAYS}
    except (OSError, ValueError):
        return None
    try:
        entries = [_entry(folder, row, arrays) for row in head["entries"]]
        errors = [LoadError(**e) for e in head["errors"]]
    except (KeyError, TypeError, ValueError):
        return None
    return Snapshot(entries, errors)


def _entry(folder: Path, row: dict[str, Any], arrays: dict[str, np.ndarray]) -> SnapshotEntry:
    v0, frames, columns = row["values"]
    j0, joints = row["joints"]
    j = slice(j0, j0 + joints)
    motion = Motion(
        name=row["name"],
        joint_names=list(row["joint_names"]),
        parents=np.asarray(arrays["parents"][j]),
        offsets=np.asarray(arrays["offsets"][j]),
        is_end_site=np.asarray(arrays["is_end_site"][j]),
        channels=[tuple(c) for c in row["channels"]],
        frame_time=float(row["frame_time"]),
        values=arrays["values"][v0 : v0 + frames * columns].reshape(frames, columns),
    )
    return SnapshotEntry(
        row["id"],
        folder / row["file"],
        row["digest"],
        motion,
        row["flags"],
        row["info"],
        row["group"],
        row["engines"],
    )


def write_snapshot(
    cache_dir: Path, folder: Path, key: str, entries: list[SnapshotEntry], errors: list[LoadError]
) -> None:
    """Write the snapshot (into a temporary directory renamed into place, so a reader
    never sees half of one); older snapshots of the folder are deleted."""
    home = _home(cache_dir, folder)
    tmp = home / f".{key}.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    values, parents, offsets, ends = [], [], [], []
    v0 = j0 = 0
    for e in entries:
        m = e.motion
        rows.append(
            {
                "id": e.id,
                "file": e.path.relative_to(folder).as_posix(),
                "digest": e.digest,
                "name": m.name,
                "joint_names": list(m.joint_names),
                "channels": [list(c) for c in m.channels],
                "frame_time": m.frame_time,
                "values": [v0, m.num_frames, m.values.shape[1]],
                "joints": [j0, m.num_joints],
                "flags": e.flags,
                "info": e.info,
                "group": e.group,
                "engines": e.engines,
            }
        )
        values.append(np.ascontiguousarray(m.values, dtype=np.float64).ravel())
        parents.append(np.asarray(m.parents))
        offsets.append(np.asarray(m.offsets, dtype=np.float64).reshape(-1, 3))
        ends.append(np.asarray(m.is_end_site, dtype=bool))
        v0 += m.values.size
        j0 += m.num_joints

    def joined(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
        return np.concatenate(parts) if parts else empty

    np.save(tmp / "values.npy", joined(values, np.zeros(0)))
    np.save(tmp / "parents.npy", joined(parents, np.zeros(0, dtype=np.int64)))
    np.save(tmp / "offsets.npy", joined(offsets, np.zeros((0, 3))))
    np.save(tmp / "is_end_site.npy", joined(ends, np.zeros(0, dtype=bool)))
    head = {
        "version": SNAPSHOT_VERSION,
        "entries": rows,
        "errors": [
            {"path": x.path, "line": x.line, "column": x.column, "reason": x.reason} for x in errors
        ],
    }
    (tmp / "entries.json").write_text(json.dumps(head), encoding="utf-8")
    final = home / key
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    for old in home.iterdir():
        if old.name != key and not old.name.startswith("."):
            shutil.rmtree(old, ignore_errors=True)
