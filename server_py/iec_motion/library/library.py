"""The Library: the entries of a folder of BVH files and of an uploads folder, in order.

Every `.bvh` under the folder (recursively) becomes an entry whose id is its path relative
to the folder without the suffix, with "/" separators ("cmu/mb/02_01"). A file that fails
to load is reported in `Library.errors` and skipped.

Removing an upload hides it from listings (`entries`, `ids`) but `get` still finds it,
so sessions made from it keep working, after a restart too; `collect` deletes removed
uploads that no session refers to (blob and parsed cache).

Lengths stay in file units (ops.metres_per_unit / ops.wire_positions convert). Motions
of one skeleton form a group (skeleton.compatible); every entry says which engines can
use it and, where one cannot, why (Entry.engines), as the `support` function the library
is given decides (engines.support: each engine says itself; the library imports none).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from .. import bvh, cache, skeleton
from ..errors import NotFound
from ..motion import Motion
from ..progress import Progress
from .entries import Change, Entry, LoadError, Support
from .loading import (
    DEFAULT_DATA_DIR,
    Settings,
    bvh_files,
    default_cache_dir,
    preprocess,
    read_manifest,
    relative_id,
    slug,
    within,
)
from .motion_cache import PREPROCESS_VERSION, MotionCache, cache_key
from .snapshot import SnapshotEntry, listing_key, read_snapshot, write_snapshot
from .uploads import UPLOAD_PREFIX, UploadIndex, upload_id

__all__ = ["GROUP_TASK", "LOAD_TASK", "Library"]

#: The progress tasks of loading (GetLibraryStatus shows them): reading and analysing
#: each file, then grouping the motions by skeleton.
LOAD_TASK = "library"
GROUP_TASK = "skeletons"
#: An "add" change's key for the new entry's engine support (Library.apply).
SUPPORT_KEY = "engines"


class Library:
    """An ordered, indexed set of motions loaded from a folder (and an uploads folder).

    load=False makes an empty library that `load()` fills later (the server answers
    while the library loads in the background)."""

    def __init__(
        self,
        folder: str | os.PathLike[str] | None = None,
        *,
        uploads_dir: str | os.PathLike[str] | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        use_cache: bool = True,
        support: Support | None = None,
        load: bool = True,
    ) -> None:
        self.folder = Path(folder) if folder is not None else DEFAULT_DATA_DIR
        self.uploads_dir = Path(uploads_dir) if uploads_dir is not None else None
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.use_cache = use_cache
        # None: the entries list no engine (a copy that serves no listing).
        self.support = support
        self.errors: list[LoadError] = []
        self.loaded = False
        self._entries: dict[str, Entry] = {}
        self._hidden: set[str] = set()  # removed uploads sessions may still use
        self._uploads = UploadIndex(self.uploads_dir)
        self._motions = MotionCache(self.cache_dir, use_cache)
        self._settings = Settings()
        # Every change since loading, in order: a copy of this library in another
        # process (an engine host, service/engine_host.py) replays it (`apply`).
        self._journal: list[Change] = []
        if not self.folder.is_dir():
            raise ValueError(f"motion library folder {str(self.folder)!r} does not exist")
        if load:
            self.load()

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

    def load(self, progress: Progress | None = None) -> None:
        """Read every file of the folder (from its snapshot if the folder is unchanged,
        else file by file, each from the motion cache where it can) and the uploads
        folder, then group the skeletons. `progress`: LOAD_TASK (files done) and
        GROUP_TASK."""
        progress = progress or Progress()
        files = bvh_files(self.folder)
        key = listing_key(self.folder, files) if self.use_cache else ""
        snap = read_snapshot(self.cache_dir, self.folder, key) if self.use_cache else None
        if snap is not None:
            for e in snap.entries:
                entry = _make_entry(e.id, e.path, e.motion, e.digest, "library", e.info, e.flags)
                entry.skeleton_group = e.group
                recorded = e.engines is not None and self.support is not None
                entry.engines = dict(e.engines or {}) if recorded else self._support(entry)
                self._entries[e.id] = entry
            self.errors.extend(snap.errors)
            progress.finish(LOAD_TASK, f"{len(self._entries)} files read")
        else:
            self.read_files(files, progress)
            progress.finish(LOAD_TASK, f"{len(self._entries)} files read")
            progress.start(GROUP_TASK, len(self._entries), "motions grouped by skeleton")
            self._group()
            if self.use_cache:
                self._write_snapshot(key)
        # Uploads after the folder's files: each joins the first group it fits, as
        # grouping them all together would.
        self._uploads.read()
        self._load_uploads()
        for entry in self._entries.values():
            if entry.source == "upload":
                self._group_one(entry)
        self.loaded = True
        progress.finish(GROUP_TASK, f"{len(self.skeleton_groups())} skeleton groups")

    def read_files(self, files: list[Path], progress: Progress | None = None) -> None:
        """Read these files of the folder into entries, parsing (and caching) those the
        motion cache does not hold. `progress`: LOAD_TASK, one a file."""
        progress = progress or Progress()
        manifest = read_manifest(self.folder)
        progress.start(LOAD_TASK, len(files), "files read")
        for path in files:
            entry_id = relative_id(path, self.folder)
            self._load(entry_id, path, "library", manifest.get(entry_id, {}))
            progress.advance(LOAD_TASK)

    def _write_snapshot(self, key: str) -> None:
        rows = [
            SnapshotEntry(
                e.id,
                e.path,
                e.content_hash,
                e.motion,
                {"tpose_dropped": e.tpose_dropped, "facts": _facts_json(e)},
                {"description": e.description, "licence": e.licence, "source": e.provenance},
                e.skeleton_group,
                dict(e.engines) if self.support is not None else None,
            )
            for e in self._entries.values()
            if e.source == "library"
        ]
        errors = [x for x in self.errors if within(Path(x.path), self.folder)]
        try:
            write_snapshot(self.cache_dir, self.folder, key, rows, errors)
        except OSError:  # only a shortcut for the next start: the files stay the truth
            pass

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
            raise NotFound(f"no motion {entry_id!r} in the library") from None

    def __len__(self) -> int:
        return len(self._entries) - len(self._hidden)

    def __iter__(self) -> Iterator[Entry]:
        return iter(self.entries)

    def __contains__(self, entry_id: object) -> bool:
        return entry_id in self._entries

    @property
    def all_entries(self) -> list[Entry]:
        """Every entry sessions may refer to, removed uploads still in use included."""
        return list(self._entries.values())

    @property
    def content_key(self) -> str:
        """A hash over every entry's id and content (and the preprocessing version),
        removed uploads still in use included: engines key their own caches (transition
        tables, features) on it."""
        return self.content_key_for(list(self._entries))

    def content_key_for(self, ids: list[str] | tuple[str, ...]) -> str:
        """content_key over the named entries only: what a cache of work on exactly
        those clips is keyed on, so an unrelated upload does not invalidate it."""
        h = hashlib.sha256(f"v{PREPROCESS_VERSION}".encode())
        for entry_id in ids:
            h.update(b"\0" + entry_id.encode() + b"\0" + self.get(entry_id).content_hash.encode())
        return h.hexdigest()

    # ---------------------------------------------------------------- uploads

    def add(self, name: str, text: str | bytes, owner: str = "") -> Entry:
        """Validate and store an uploaded BVH; returns its entry (in this process: the
        server parses in a worker process and calls `add_parsed`).

        Raises BvhError (a ValueError) if the text is not a readable BVH, ValueError if
        there is no uploads folder.
        """
        data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
        stem = slug(name)
        raw = bvh.loads(data, path=f"{stem}.bvh", name=stem)
        motion, flags = preprocess(raw, None)
        return self.add_parsed(name, data, motion, flags, owner)

    def add_parsed(
        self,
        name: str,
        data: bytes,
        motion: Motion,
        flags: dict[str, Any],
        owner: str = "",
        support: dict[str, str] | None = None,
    ) -> Entry:
        """Store an upload already parsed and preprocessed (by `preprocess`). `support`:
        what this library's support function says of `motion`, if the caller (the
        upload's worker process) asked it already; else it is asked here."""
        if self.uploads_dir is None:
            raise ValueError("this library has no uploads folder; pass uploads_dir=")
        digest = hashlib.sha256(data).hexdigest()
        stem = slug(name)
        entry_id = upload_id(stem, digest)
        blob = self._uploads.blob_path(digest)
        if not blob.is_file():
            cache.atomic_write(blob, data)
        record = self._uploads.records.get(entry_id)
        if record is None or record.get("removed"):
            # New, or uploaded again after its removal: the new uploader owns it.
            record = {"hash": digest, "name": stem, "owner": owner, "removed": False}
            self._uploads.records[entry_id] = record
            self._uploads.write()
        key = cache_key(digest, None, skeleton.Stated())
        self._motions.write(key, motion.with_values(motion.values, name=stem), flags)
        entry = _make_entry(entry_id, blob, motion, digest, "upload", {}, flags, stem)
        entry.owner = str(record.get("owner", ""))
        self._entries[entry_id] = entry
        self._hidden.discard(entry_id)
        self._group_one(entry, support)
        # The support goes with the change: each copy takes it instead of asking every
        # engine again (forward kinematics of the whole upload, in each engine host).
        self._journal.append(("add", entry_id, {**record, SUPPORT_KEY: dict(entry.engines)}))
        return entry

    def remove(self, entry_id: str) -> None:
        """Hide an upload (a library file is only dropped from this process). Sessions
        made from it still find it by `get`; `collect` deletes it once none does."""
        entry = self.get(entry_id)
        if entry_id in self._hidden:
            raise NotFound(f"no motion {entry_id!r} in the library (already removed)")
        if entry.source != "upload":
            del self._entries[entry_id]
            self._group(support=False)
            self._journal.append(("drop", entry_id, {}))
            return
        record = self._uploads.records.get(entry_id)
        if record is None:  # an upload stored by an older server: its own file
            record = self._uploads.records[entry_id] = {"legacy": str(entry.path)}
        record["removed"] = True
        self._uploads.write()
        self._hidden.add(entry_id)
        self._journal.append(("hide", entry_id, {}))

    def is_removed(self, entry_id: str) -> bool:
        return entry_id in self._hidden

    @property
    def removed(self) -> list[str]:
        """Removed uploads not yet collected (sessions may still use them)."""
        return sorted(self._hidden)

    def owner_of(self, entry_id: str) -> str:
        return str(self._uploads.records.get(entry_id, {}).get("owner", ""))

    def collect(self, referenced: set[str]) -> list[str]:
        """Delete removed uploads no session refers to: their entry, their bytes (unless
        another upload has the same bytes) and their parsed cache. Returns their ids."""
        gone = [i for i in self._hidden if i not in referenced]
        for entry_id in gone:
            entry = self._entries.pop(entry_id)
            self._hidden.discard(entry_id)
            self._uploads.records.pop(entry_id, None)
            still = any(e.path == entry.path for e in self._entries.values())
            if not still:
                entry.path.unlink(missing_ok=True)
                shared = any(e.content_hash == entry.content_hash for e in self._entries.values())
                if not shared:  # a library file with the same bytes uses it
                    self._motions.drop(entry.content_hash)
        if gone:
            self._uploads.write()
            self._group(support=False)
        self._journal.extend(("drop", entry_id, {}) for entry_id in gone)
        return gone

    def _load_uploads(self) -> None:
        for entry_id, record in sorted(self._uploads.records.items()):
            if "legacy" in record:
                continue
            path = self._uploads.blob_path(str(record.get("hash", "")))
            entry = self._load(entry_id, path, "upload", {}, name=str(record.get("name") or ""))
            if entry is None:
                continue
            entry.owner = str(record.get("owner", ""))
            if record.get("removed"):
                self._hidden.add(entry_id)
        for path in self._uploads.legacy_files():
            entry_id = UPLOAD_PREFIX + path.stem
            if self._uploads.records.get(entry_id, {}).get("removed"):
                self._hidden.add(entry_id)
            self._load(entry_id, path, "upload", {})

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
                path = self._uploads.blob_path(digest)
                entry = self._load(entry_id, path, "upload", {}, name=str(record.get("name", "")))
            if entry is None:
                return  # collected since: a later "drop" follows
            stated = record.get(SUPPORT_KEY)
            self._uploads.records[entry_id] = {k: v for k, v in record.items() if k != SUPPORT_KEY}
            entry.owner = str(record.get("owner", ""))
            self._hidden.discard(entry_id)
            self._group_one(entry, stated if isinstance(stated, dict) else None)
        elif op == "hide":
            if entry_id in self._entries:
                self._hidden.add(entry_id)
                self._uploads.records.setdefault(entry_id, {})["removed"] = True
        elif op == "drop":
            if self._entries.pop(entry_id, None) is not None:
                self._hidden.discard(entry_id)
                self._uploads.records.pop(entry_id, None)
                self._group(support=False)
        else:
            raise ValueError(f"unknown library change {op!r}")

    # ---------------------------------------------------------------- skeletons

    def skeleton_groups(self) -> list[list[str]]:
        """Entry ids by skeleton (skeleton.compatible), each group in library order,
        groups in the order of their first entry."""
        out: dict[str, list[str]] = {}
        for entry in self.entries:
            out.setdefault(entry.skeleton_group, []).append(entry.id)
        return list(out.values())

    def _group(self, support: bool = True) -> None:
        """Every entry's skeleton group and (`support`) engine support, removed uploads
        in use too. An entry's support depends on its own motion alone, so a removal
        regroups without it: asking every engine about every clip again (forward
        kinematics of each) held the server's GIL, and each engine host's, for a second
        or more after each removal, while their Rates waited."""
        entries = list(self._entries.values())
        for members in skeleton.groups([e.motion for e in entries]):
            head = entries[members[0]].id
            for i in members:
                entries[i].skeleton_group = head
        if support:
            for entry in entries:
                entry.engines = self._support(entry)

    def _group_one(self, entry: Entry, support: dict[str, str] | None = None) -> None:
        """A new entry's group: the first group whose head it fits, else its own; its
        support as given (already asked elsewhere), else asked now."""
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
        known = support is not None and self.support is not None
        entry.engines = dict(support or {}) if known else self._support(entry)

    def _support(self, entry: Entry) -> dict[str, str]:
        return {} if self.support is None else self.support(entry.motion)

    # ---------------------------------------------------------------- one file

    def _load(
        self,
        entry_id: str,
        path: Path,
        source: str,
        info: dict[str, Any],
        *,
        name: str = "",
    ) -> Entry | None:
        """Read one file into an entry (from the motion cache if it holds it); None and
        a LoadError if it cannot be read."""
        try:
            data = path.read_bytes()
        except OSError as exc:
            self.errors.append(LoadError(str(path), None, None, f"cannot read: {exc}"))
            return None
        digest = hashlib.sha256(data).hexdigest()
        force_tpose = info.get("tpose_frame0")
        top = (
            self.uploads_dir if self.uploads_dir and within(path, self.uploads_dir) else self.folder
        )
        try:
            stated = self._settings.stated(path, top)
        except ValueError as exc:
            self.errors.append(LoadError(str(path), None, None, str(exc)))
            return None
        key = cache_key(digest, force_tpose, stated)
        cached = self._motions.read(key)
        if cached is not None:
            motion, flags = cached
        else:
            try:
                raw = bvh.loads(data, path=path, name=name or path.stem)
            except bvh.BvhError as exc:
                self.errors.append(LoadError(str(path), exc.line, exc.column, exc.reason))
                return None
            motion, flags = preprocess(raw, force_tpose, stated)
            self._motions.write(key, motion, flags)
        entry = _make_entry(entry_id, path, motion, digest, source, info, flags, name)
        self._entries[entry_id] = entry
        return entry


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


def _facts_json(entry: Entry) -> str:
    assert entry.facts is not None  # every entry made here has them
    return entry.facts.to_json()
