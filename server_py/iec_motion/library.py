"""The motion library: a folder of BVH files, indexed, preprocessed and cached.

Every `.bvh` under the folder (recursively) becomes an entry whose id is its path relative
to the folder without the suffix, with "/" separators ("cmu/mb/02_01"). A file that fails
to load is reported in `Library.errors` and skipped.

Uploads are owned and immutable. Their bytes are stored by content
(`uploads/blobs/<sha256>.bvh`) and their id names the content ("uploads/<name>-<12 hex of
the SHA-256>"), so an id always means the same motion: uploading other bytes under the
same name makes another id, never changes a session made from the first. `uploads/index.json`
records each upload's name, owner (an opaque client identity) and whether it was removed.
Removing hides an upload from listings (`entries`, `ids`) but `get` still finds it, so
sessions made from it keep working, after a restart too; `collect` deletes removed uploads
that no session refers to (blob and parsed cache).

Each entry's motion is preprocessed the way the engines want it: the synthetic T-pose
frame 0 of the CMU MotionBuilder conversions dropped, and turned Y-up. Its skeleton facts
(up axis, standing height, unit: skeleton.analyse, from the animation) are read first;
a folder may state its unit and up axis in a small TOML file (`iec-motion.toml` or
`library.toml`, the nearest one above a file within the library wins):

    unit = "cm"        # m, cm, mm, inch, cmu; or metres_per_unit = 0.01
    up_axis = "+Z"     # +X -X +Y -Y +Z -Z

Lengths stay in file units (ops.metres_per_unit / ops.wire_positions convert). Motions
of one skeleton form a group (skeleton.compatible); every entry says which engines can
use it and, where one cannot, why (Entry.engines), as the `support` function the library
is given decides (engines.support: each engine says itself; the library imports none).

Parsed, preprocessed motions are cached on disk as .npz keyed by the SHA-256 of the file
bytes (plus the preprocessing version), so a restart reads no BVH text at all.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from . import bvh, cache, ops, skeleton
from .motion import Motion

__all__ = [
    "DEFAULT_DATA_DIR",
    "Support",
    "SETTINGS_NAMES",
    "Entry",
    "Library",
    "LoadError",
    "default_cache_dir",
    "read_settings",
    "preprocess",
]

DEFAULT_DATA_DIR = Path(__file__).resolve().parent / "data"
MANIFEST_NAME = "manifest.json"
INDEX_NAME = "index.json"
UPLOAD_PREFIX = "uploads/"
#: Bump when preprocessing changes, so old cache files are not reused.
PREPROCESS_VERSION = 3
#: A folder's statement of its unit and up axis (the first name found wins).
SETTINGS_NAMES = ("iec-motion.toml", "library.toml")
#: support(motion): per engine kind, "" if it can use the motion, else why not.
Support = Callable[[Motion], dict[str, str]]


def default_cache_dir() -> Path:
    """$IEC_MOTION_CACHE, else $XDG_CACHE_HOME/iec-motion, else ~/.cache/iec-motion."""
    env = os.environ.get("IEC_MOTION_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "iec-motion"


@dataclass(frozen=True)
class LoadError:
    """A file the library skipped."""

    path: str
    line: int | None
    column: int | None
    reason: str

    def __str__(self) -> str:
        where = self.path
        if self.line is not None:
            where += f", line {self.line}"
            if self.column is not None:
                where += f", column {self.column}"
        return f"{where}: {self.reason}"


@dataclass(eq=False)
class Entry:
    id: str
    path: Path
    motion: Motion  # preprocessed: T-pose dropped, Y-up, file units
    content_hash: str  # SHA-256 of the file bytes
    source: str  # "library" or "upload"
    description: str = ""
    licence: str = ""
    provenance: str = ""
    tpose_dropped: bool = False
    original_up_axis: str = "+Y"
    facts: skeleton.Facts | None = None  # as read from the file (its own up axis)
    skeleton_group: str = ""  # the id of the group's first entry
    engines: dict[str, str] = field(default_factory=dict)  # engine -> "" or why not
    owner: str = ""  # uploads: the identity of the client that uploaded it
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.motion.name

    @property
    def frames(self) -> int:
        return self.motion.num_frames

    @property
    def frame_time(self) -> float:
        return self.motion.frame_time

    @property
    def duration(self) -> float:
        return self.motion.duration

    @property
    def joints(self) -> int:
        return self.motion.num_joints

    def metadata(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "frames": self.frames,
            "frame_time": self.frame_time,
            "duration": self.duration,
            "joints": self.joints,
            "source": self.source,
            "licence": self.licence,
            "description": self.description,
            "provenance": self.provenance,
            "tpose_dropped": self.tpose_dropped,
            "original_up_axis": self.original_up_axis,
            "standing_height": self.facts.standing_height_m if self.facts else 0.0,
            "unit": self.facts.unit if self.facts else "",
            "units_reason": self.facts.reason if self.facts else "",
            "skeleton_group": self.skeleton_group,
            "engines": dict(self.engines),
        }


#: One change to a library: ("add", upload id, its index record), ("hide", id) for a
#: removed upload sessions may still use, ("drop", id) for an entry gone for good.
Change = tuple[str, str, dict[str, Any]]


class Library:
    """An ordered, indexed set of motions loaded from a folder (and an uploads folder)."""

    def __init__(
        self,
        folder: str | os.PathLike[str] | None = None,
        *,
        uploads_dir: str | os.PathLike[str] | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        use_cache: bool = True,
        support: Support | None = None,
    ) -> None:
        self.folder = Path(folder) if folder is not None else DEFAULT_DATA_DIR
        self.uploads_dir = Path(uploads_dir) if uploads_dir is not None else None
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.use_cache = use_cache
        # None: the entries list no engine (a copy that serves no listing).
        self.support = support
        self.errors: list[LoadError] = []
        self._entries: dict[str, Entry] = {}
        self._hidden: set[str] = set()  # removed uploads sessions may still use
        self._uploads: dict[str, dict[str, Any]] = {}
        # Every change since loading, in order: a copy of this library in another
        # process (an engine host, service/engine_host.py) replays it (`apply`).
        self._journal: list[Change] = []
        if not self.folder.is_dir():
            raise ValueError(f"motion library folder {str(self.folder)!r} does not exist")
        manifest = _read_manifest(self.folder)
        self._settings: dict[Path, skeleton.Stated] = {}
        for path in _bvh_files(self.folder):
            entry_id = _relative_id(path, self.folder)
            self._load(entry_id, path, "library", manifest.get(entry_id, {}))
        self._uploads = self._read_index()
        if self.uploads_dir is not None and self.uploads_dir.is_dir():
            self._load_uploads()
        self._group()

    @classmethod
    def default(
        cls,
        *,
        uploads_dir: str | os.PathLike[str] | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        support: Support | None = None,
    ) -> Library:
        """The library shipped in the package (CMU and FAIR clips, see data/LICENCES.md)."""
        return cls(DEFAULT_DATA_DIR, uploads_dir=uploads_dir, cache_dir=cache_dir, support=support)

    # ---------------------------------------------------------------- access

    @property
    def entries(self) -> list[Entry]:
        """The entries listed and offered to new sessions (removed uploads left out)."""
        return [e for e in self._entries.values() if e.id not in self._hidden]

    @property
    def ids(self) -> list[str]:
        return [i for i in self._entries if i not in self._hidden]

    def get(self, entry_id: str) -> Entry:
        try:
            return self._entries[entry_id]
        except KeyError:
            raise KeyError(f"no motion {entry_id!r} in the library") from None

    def __len__(self) -> int:
        return len(self._entries) - len(self._hidden)

    def __iter__(self) -> Iterator[Entry]:
        return iter(self.entries)

    def __contains__(self, entry_id: object) -> bool:
        return entry_id in self._entries

    @property
    def content_key(self) -> str:
        """A hash over every entry's id and content (and the preprocessing version),
        removed uploads still in use included: engines key their own caches (transition
        tables, features) on it."""
        h = hashlib.sha256(f"v{PREPROCESS_VERSION}".encode())
        for entry in self._entries.values():
            h.update(b"\0" + entry.id.encode() + b"\0" + entry.content_hash.encode())
        return h.hexdigest()

    # ---------------------------------------------------------------- uploads

    def add(self, name: str, text: str | bytes, owner: str = "") -> Entry:
        """Validate and store an uploaded BVH; returns its entry (in this process: the
        server parses in a worker process and calls `add_parsed`).

        Raises BvhError (a ValueError) if the text is not a readable BVH, ValueError if
        there is no uploads folder.
        """
        data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
        slug = _slug(name)
        raw = bvh.loads(data, path=f"{slug}.bvh", name=slug)
        motion, flags = preprocess(raw, None)
        return self.add_parsed(name, data, motion, flags, owner)

    def add_parsed(
        self, name: str, data: bytes, motion: Motion, flags: dict[str, Any], owner: str = ""
    ) -> Entry:
        """Store an upload already parsed and preprocessed (by `preprocess`)."""
        if self.uploads_dir is None:
            raise ValueError("this library has no uploads folder; pass uploads_dir=")
        digest = hashlib.sha256(data).hexdigest()
        slug = _slug(name)
        entry_id = f"{UPLOAD_PREFIX}{slug}-{digest[:12]}"
        blob = self._blob_path(digest)
        if not blob.is_file():
            cache.atomic_write(blob, data)
        record = self._uploads.get(entry_id)
        if record is None or record.get("removed"):
            # New, or uploaded again after its removal: the new uploader owns it.
            record = {"hash": digest, "name": slug, "owner": owner, "removed": False}
            self._uploads[entry_id] = record
            self._write_index()
        key = _cache_key(digest, None, skeleton.Stated())
        self._write_cache(key, motion.with_values(motion.values, name=slug), flags)
        entry = self._make_entry(entry_id, blob, motion, digest, "upload", {}, flags, slug)
        entry.owner = str(record.get("owner", ""))
        self._entries[entry_id] = entry
        self._hidden.discard(entry_id)
        self._group_one(entry)
        self._journal.append(("add", entry_id, dict(record)))
        return entry

    def remove(self, entry_id: str) -> None:
        """Hide an upload (a library file is only dropped from this process). Sessions
        made from it still find it by `get`; `collect` deletes it once none does."""
        entry = self.get(entry_id)
        if entry_id in self._hidden:
            raise KeyError(f"no motion {entry_id!r} in the library (already removed)")
        if entry.source != "upload":
            del self._entries[entry_id]
            self._group()
            self._journal.append(("drop", entry_id, {}))
            return
        record = self._uploads.get(entry_id)
        if record is None:  # an upload stored by an older server: its own file
            record = self._uploads[entry_id] = {"legacy": str(entry.path)}
        record["removed"] = True
        self._write_index()
        self._hidden.add(entry_id)
        self._journal.append(("hide", entry_id, {}))

    def is_removed(self, entry_id: str) -> bool:
        return entry_id in self._hidden

    @property
    def removed(self) -> list[str]:
        """Removed uploads not yet collected (sessions may still use them)."""
        return sorted(self._hidden)

    def owner_of(self, entry_id: str) -> str:
        return str(self._uploads.get(entry_id, {}).get("owner", ""))

    def collect(self, referenced: set[str]) -> list[str]:
        """Delete removed uploads no session refers to: their entry, their bytes (unless
        another upload has the same bytes) and their parsed cache. Returns their ids."""
        gone = [i for i in self._hidden if i not in referenced]
        for entry_id in gone:
            entry = self._entries.pop(entry_id)
            self._hidden.discard(entry_id)
            self._uploads.pop(entry_id, None)
            still = any(e.path == entry.path for e in self._entries.values())
            if not still:
                entry.path.unlink(missing_ok=True)
                shared = any(e.content_hash == entry.content_hash for e in self._entries.values())
                for path in (self.cache_dir / "motions").glob(f"{entry.content_hash}-*.npz"):
                    if not shared:  # a library file with the same bytes uses it
                        path.unlink(missing_ok=True)
        if gone:
            self._write_index()
            self._group()
        self._journal.extend(("drop", entry_id, {}) for entry_id in gone)
        return gone

    # ---------------------------------------------------------------- copies

    @property
    def version(self) -> int:
        """How many changes this library has seen since it was loaded."""
        return len(self._journal)

    def changes_since(self, version: int) -> list[tuple[int, Change]]:
        """The changes after `version`, numbered from 1."""
        return list(enumerate(self._journal[version:], start=version + 1))

    def recipe(self) -> dict[str, Any]:
        """What loads this library again in another process: Library(**recipe)."""
        return {
            "folder": str(self.folder),
            "uploads_dir": None if self.uploads_dir is None else str(self.uploads_dir),
            "cache_dir": str(self.cache_dir),
            "use_cache": self.use_cache,
        }

    def apply(self, change: Change) -> None:
        """Replay one change made to the original, in a copy loaded from the same folders
        (it reads an added upload from the disk cache the original wrote). Idempotent: a
        copy loaded after a change replays it harmlessly; a copy never writes files."""
        op, entry_id, record = change
        if op == "add":
            digest = str(record.get("hash", ""))
            entry = self._entries.get(entry_id)
            if entry is None or entry.content_hash != digest:
                path = self._blob_path(digest)
                entry = self._load(entry_id, path, "upload", {}, name=str(record.get("name", "")))
            if entry is None:
                return  # collected since: a later "drop" follows
            self._uploads[entry_id] = dict(record)
            entry.owner = str(record.get("owner", ""))
            self._hidden.discard(entry_id)
            self._group_one(entry)
        elif op == "hide":
            if entry_id in self._entries:
                self._hidden.add(entry_id)
                self._uploads.setdefault(entry_id, {})["removed"] = True
        elif op == "drop":
            if self._entries.pop(entry_id, None) is not None:
                self._hidden.discard(entry_id)
                self._uploads.pop(entry_id, None)
                self._group()
        else:
            raise ValueError(f"unknown library change {op!r}")

    @property
    def all_entries(self) -> list[Entry]:
        """Every entry sessions may refer to, removed uploads still in use included."""
        return list(self._entries.values())

    def content_key_for(self, ids: list[str] | tuple[str, ...]) -> str:
        """content_key over the named entries only: what a cache of work on exactly
        those clips is keyed on, so an unrelated upload does not invalidate it."""
        h = hashlib.sha256(f"v{PREPROCESS_VERSION}".encode())
        for entry_id in ids:
            h.update(b"\0" + entry_id.encode() + b"\0" + self.get(entry_id).content_hash.encode())
        return h.hexdigest()

    def _blob_path(self, digest: str) -> Path:
        assert self.uploads_dir is not None
        return self.uploads_dir / "blobs" / f"{digest}.bvh"

    def _index_path(self) -> Path:
        assert self.uploads_dir is not None
        return self.uploads_dir / INDEX_NAME

    def _read_index(self) -> dict[str, dict[str, Any]]:
        if self.uploads_dir is None:
            return {}
        path = self._index_path()
        if not path.is_file():
            return {}
        try:
            found = json.loads(path.read_text(encoding="utf-8")).get("uploads", {})
        except (OSError, ValueError, AttributeError) as exc:
            raise ValueError(
                f"{path} is damaged ({exc}); restore it from a backup or move it away "
                "(the uploads it lists then become unknown)"
            ) from None
        return {str(k): dict(v) for k, v in found.items() if isinstance(v, dict)}

    def _write_index(self) -> None:
        text = json.dumps({"version": 1, "uploads": self._uploads}, indent=1, sort_keys=True)
        cache.atomic_write(self._index_path(), text.encode("utf-8"))

    def _load_uploads(self) -> None:
        assert self.uploads_dir is not None
        for entry_id, record in sorted(self._uploads.items()):
            if "legacy" in record:
                continue
            path = self._blob_path(str(record.get("hash", "")))
            entry = self._load(entry_id, path, "upload", {}, name=str(record.get("name") or ""))
            if entry is None:
                continue
            entry.owner = str(record.get("owner", ""))
            if record.get("removed"):
                self._hidden.add(entry_id)
        # Uploads an older server stored as uploads/<name>.bvh: same ids as before.
        for path in sorted(p for p in self.uploads_dir.glob("*") if p.suffix.lower() == ".bvh"):
            entry_id = UPLOAD_PREFIX + path.stem
            if self._uploads.get(entry_id, {}).get("removed"):
                self._hidden.add(entry_id)
            self._load(entry_id, path, "upload", {})

    # ---------------------------------------------------------------- skeletons

    def skeleton_groups(self) -> list[list[str]]:
        """Entry ids by skeleton (skeleton.compatible), each group in library order,
        groups in the order of their first entry."""
        out: dict[str, list[str]] = {}
        for entry in self.entries:
            out.setdefault(entry.skeleton_group, []).append(entry.id)
        return list(out.values())

    def _group(self) -> None:
        """Every entry's skeleton group and engine support (removed uploads in use too)."""
        entries = list(self._entries.values())
        for members in skeleton.groups([e.motion for e in entries]):
            head = entries[members[0]].id
            for i in members:
                entries[i].skeleton_group = head
        for entry in entries:
            entry.engines = self._support(entry)

    def _group_one(self, entry: Entry) -> None:
        """A new entry's group: the first group whose head it fits, else its own."""
        heads: dict[str, Entry] = {}
        for other in self._entries.values():
            if other is not entry and other.skeleton_group:
                heads.setdefault(
                    other.skeleton_group, self._entries.get(other.skeleton_group, other)
                )
        entry.skeleton_group = next(
            (
                g
                for g, head in heads.items()
                if skeleton.compatible(head.motion, entry.motion) is None
            ),
            entry.id,
        )
        entry.engines = self._support(entry)

    def _support(self, entry: Entry) -> dict[str, str]:
        return {} if self.support is None else self.support(entry.motion)

    # ---------------------------------------------------------------- loading

    def _load(
        self,
        entry_id: str,
        path: Path,
        source: str,
        info: dict[str, Any],
        *,
        raise_errors: bool = False,
        name: str = "",
    ) -> Entry | None:
        try:
            data = path.read_bytes()
        except OSError as exc:
            self.errors.append(LoadError(str(path), None, None, f"cannot read: {exc}"))
            return None
        digest = hashlib.sha256(data).hexdigest()
        force_tpose = info.get("tpose_frame0")
        try:
            stated = self._stated(path)
        except ValueError as exc:
            if raise_errors:
                raise
            self.errors.append(LoadError(str(path), None, None, str(exc)))
            return None
        key = _cache_key(digest, force_tpose, stated)
        cached = self._read_cache(key)
        if cached is not None:
            motion, flags = cached
        else:
            try:
                raw = bvh.loads(data, path=path, name=name or path.stem)
            except bvh.BvhError as exc:
                if raise_errors:
                    raise
                self.errors.append(LoadError(str(path), exc.line, exc.column, exc.reason))
                return None
            motion, flags = preprocess(raw, force_tpose, stated)
            self._write_cache(key, motion, flags)
        entry = self._make_entry(entry_id, path, motion, digest, source, info, flags, name)
        self._entries[entry_id] = entry
        return entry

    @staticmethod
    def _make_entry(
        entry_id: str,
        path: Path,
        motion: Motion,
        digest: str,
        source: str,
        info: dict[str, Any],
        flags: dict[str, Any],
        name: str = "",
    ) -> Entry:
        if name and motion.name != name:
            motion = motion.with_values(motion.values, name=name)
        facts = skeleton.Facts.from_json(flags["facts"])
        # The motion is Y-up now; the entry keeps the file's own up axis.
        skeleton.stamp(motion, replace(facts, up_axis="+Y"))
        return Entry(
            id=entry_id,
            path=path,
            motion=motion,
            content_hash=digest,
            source=source,
            description=str(info.get("description", "")),
            licence=str(info.get("licence", "")),
            provenance=str(info.get("source", "")),
            tpose_dropped=bool(flags["tpose_dropped"]),
            original_up_axis=facts.up_axis,
            facts=facts,
        )

    def _stated(self, path: Path) -> skeleton.Stated:
        """What the nearest settings file above `path` (within the library) states."""
        top = (
            self.uploads_dir
            if self.uploads_dir and _within(path, self.uploads_dir)
            else self.folder
        )
        folder = path.parent
        while True:
            if folder not in self._settings:
                self._settings[folder] = read_settings(folder)
            found = self._settings[folder]
            if found.source or folder == top or folder == folder.parent or not _within(folder, top):
                return found
            folder = folder.parent

    def _cache_path(self, key: str) -> Path:
        return self.cache_dir / "motions" / f"{key}.npz"

    def _read_cache(self, key: str) -> tuple[Motion, dict[str, Any]] | None:
        if not self.use_cache:
            return None
        cached = cache.load_npz(self._cache_path(key))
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

    def _write_cache(self, key: str, motion: Motion, flags: dict[str, Any]) -> None:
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
            self._cache_path(key),
            header,
            parents=motion.parents,
            offsets=motion.offsets,
            is_end_site=motion.is_end_site,
            values=motion.values,
        )


def preprocess(
    raw: Motion, force_tpose: object = None, stated: skeleton.Stated | None = None
) -> tuple[Motion, dict[str, Any]]:
    """T-pose dropped (as the manifest says, else as detected), skeleton facts read
    (skeleton.analyse; a folder's stated unit / up axis wins), then Y-up."""
    if force_tpose is None:
        drop = ops.has_tpose(raw)
    else:
        drop = bool(force_tpose) and raw.num_frames >= 2
    motion = raw.slice_frames(1) if drop else raw
    facts = skeleton.analyse(motion, stated)
    skeleton.stamp(motion, facts)
    motion = ops.to_y_up(motion)
    return motion, {"tpose_dropped": drop, "facts": facts.to_json()}


def read_settings(folder: Path) -> skeleton.Stated:
    """The unit and up axis a folder's settings file states (SETTINGS_NAMES); nothing
    stated if there is none. A file that says something unreadable is an error (a
    ValueError naming the file), never silently ignored."""
    for name in SETTINGS_NAMES:
        path = folder / name
        if not path.is_file():
            continue
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{path}: not a readable TOML file ({exc})") from None
        unit = data.get("unit")
        mpu = data.get("metres_per_unit")
        up = data.get("up_axis")
        if unit is not None and unit not in skeleton.UNITS:
            raise ValueError(f"{path}: unit must be one of {list(skeleton.UNITS)}, got {unit!r}")
        if mpu is not None and not (isinstance(mpu, (int, float)) and 0 < float(mpu) < 1e6):
            raise ValueError(f"{path}: metres_per_unit must be a positive number, got {mpu!r}")
        if up is not None:
            try:
                k, sign = skeleton.parse_axis(str(up))
            except ValueError as exc:
                raise ValueError(f"{path}: {exc}") from None
            up = ("+" if sign > 0 else "-") + "XYZ"[k]
        return skeleton.Stated(
            unit=unit,
            metres_per_unit=float(mpu) if mpu is not None else None,
            up_axis=up,
            source=str(path),
        )
    return skeleton.Stated()


def _within(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def _cache_key(digest: str, force_tpose: object, stated: skeleton.Stated) -> str:
    said = hashlib.sha256(repr(stated).encode()).hexdigest()[:12]
    return f"{digest}-p{PREPROCESS_VERSION}-t{force_tpose}-s{said}"


def _bvh_files(folder: Path) -> list[Path]:
    files = [p for p in folder.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file()]
    return sorted(files, key=lambda p: _relative_id(p, folder))


def _relative_id(path: Path, folder: Path) -> str:
    rel = path.relative_to(folder).as_posix()
    return rel[: -len(path.suffix)]


def _read_manifest(folder: Path) -> dict[str, dict[str, Any]]:
    path = folder / MANIFEST_NAME
    if not path.is_file():
        return {}
    try:
        clips = json.loads(path.read_text(encoding="utf-8")).get("clips", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return {str(k): v for k, v in clips.items() if isinstance(v, dict)}


def _slug(name: str) -> str:
    stem = Path(str(name)).name
    if stem.lower().endswith(".bvh"):
        stem = stem[:-4]
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("._-")
    return slug[:80] or "upload"
