"""Durable session records in SQLite (WAL, synchronous=FULL).

A session is what `EngineSession.state()` returns: its options, seed and the Evolution's
generations (origin, parent, depth, ratings, genes), in the state format of
engines/legacy.py. The generations are stored one row each, so rating a generation writes
two small rows (the rated one, the new child) in one transaction, committed before Rate
returns. Everything else (candidates, positions, engine caches) is derived from the
stored genes (`engines.restore`); nothing is bred again.

Schema 5 holds current-format states; a schema 2, 3 or 4 store (states of format 1, 2
or 3) has every state migrated once when it opens (`legacy.migrate`).

The secret is never stored, only its SHA-256 (a random 256-bit secret needs no salt or
slow hash: there is nothing to brute-force).

Each session also records its owner (the client identity that created it: quotas, and
finding one's own sessions), when it was last used (idle expiry), and the request ids of
its Rates with the generation each produced (a retried Rate answers the same).

Faults: opening checks the file (`PRAGMA quick_check`) and refuses a damaged one
(`StoreError`, one line saying what to do). A full disk is `DiskFullError` (the write is
rolled back; nothing half-stored); reads keep working. A small reserve file is kept
beside the database and given up when the disk fills, so DeleteSession can still run
(and free space) on a full disk; it is taken back once space returns.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from .. import engines
from ..errors import ResourceExhausted

T = TypeVar("T")

SCHEMA_VERSION = 5
RESERVE_BYTES = 1 << 20

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    secret_sha256 BLOB NOT NULL,
    created_at REAL NOT NULL,
    seed TEXT NOT NULL,         -- uint64 does not fit SQLite INTEGER
    head TEXT NOT NULL,         -- state() without its generations, as JSON
    owner TEXT NOT NULL DEFAULT '',
    last_used REAL NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS generations (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    id INTEGER NOT NULL,
    record TEXT NOT NULL,       -- one entry of state()["generations"], as JSON
    PRIMARY KEY (session_id, id)
);
CREATE TABLE IF NOT EXISTS rate_requests (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    request_id TEXT NOT NULL,
    rated INTEGER NOT NULL,     -- the generation rated
    produced INTEGER NOT NULL,  -- the generation the Rate answered with
    PRIMARY KEY (session_id, request_id)
);
"""

_INDEXES = """
CREATE INDEX IF NOT EXISTS sessions_owner ON sessions(owner);
CREATE INDEX IF NOT EXISTS sessions_last_used ON sessions(last_used);
"""

# Version 1 had no owner, last use or request ids: added, every old session owned by no
# one (only its secret reaches it) and last used when it was created.
_MIGRATE_1_TO_2 = """
ALTER TABLE sessions ADD COLUMN owner TEXT NOT NULL DEFAULT '';
ALTER TABLE sessions ADD COLUMN last_used REAL NOT NULL DEFAULT 0;
UPDATE sessions SET last_used = created_at;
"""


class StoreError(Exception):
    """The store cannot be opened as it is; the message says what to do."""


class DiskFullError(ResourceExhausted):
    """A write failed because the disk is full; nothing of it was stored."""


def _full(exc: BaseException) -> bool:
    text = str(exc).lower()
    return (
        isinstance(exc, sqlite3.OperationalError)
        and ("full" in text or "no space" in text)
        or (isinstance(exc, OSError) and exc.errno == 28)
    )


def disk_full_message(path: Path) -> str:
    return (
        f"the disk holding {path.parent} is full, so nothing was stored: free space there "
        "(delete old sessions with DeleteSession, or files beside it), then retry; "
        "reading sessions still works"
    )


@dataclass(frozen=True)
class SessionRow:
    id: str
    kind: str
    secret_sha256: bytes
    created_at: float
    seed: int
    owner: str = ""
    last_used: float = 0.0


class Store:
    """One SQLite file; every method is safe to call from any thread."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.reserve = self.path.with_name(self.path.name + ".reserve")
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(
                self.path, check_same_thread=False, isolation_level=None, timeout=30.0
            )
        except (OSError, sqlite3.Error) as exc:
            raise StoreError(f"cannot open the session store {self.path}: {exc}") from None
        try:
            self._open()
        except sqlite3.DatabaseError as exc:
            self._db.close()
            if _full(exc):
                raise StoreError(
                    f"cannot open the session store {self.path}: the disk is full; free "
                    "space there and start again"
                ) from None
            if "readonly" in str(exc).lower() or "read-only" in str(exc).lower():
                raise StoreError(
                    f"cannot write the session store {self.path} (read-only): give the "
                    "server a writable --data-dir"
                ) from None
            raise StoreError(
                f"the session store {self.path} is damaged or not a session store "
                f"({exc}); restore it from a backup, or move it away to start with no "
                "sessions"
            ) from None
        self._take_reserve()

    def _open(self) -> None:
        self._db.execute("PRAGMA journal_mode=WAL")
        # FULL: a commit is on disk (WAL fsynced) before Rate answers, so a SIGKILL or
        # power cut loses nothing the client was told had been stored.
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        # Damage found now is one clear line at start; found later it would be INTERNAL
        # "malformed" for some sessions while new ones kept writing into the damaged file.
        problems = [r[0] for r in self._db.execute("PRAGMA quick_check(3)").fetchall()]
        if problems != ["ok"]:
            raise sqlite3.DatabaseError("; ".join(str(p) for p in problems)[:300])
        with self._lock:
            tables = {
                r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")
            }
            found = None
            if "meta" in tables:
                found = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            version = None if found is None else int(found[0])
            if version == 1:
                self._db.executescript("BEGIN;" + _MIGRATE_1_TO_2 + "COMMIT;")
                version = 2
            if version in (2, 3, 4):
                self._migrate_states()
            elif version is not None and version != SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path} has session schema {version}, this server reads "
                    f"{SCHEMA_VERSION}; use another --data-dir"
                )
            self._db.executescript(_SCHEMA + _INDEXES)
            if found is None:
                self._db.execute(
                    "INSERT OR REPLACE INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),)
                )

    def _migrate_states(self) -> None:
        """Schema 2 held states of format 1 (restored by breeding them again), schema 3
        of format 2 (Generate genes without what their indices name), schema 4 of format
        3 (Generate tables cut before transitions_per_cut): every one brought
        to the current format (engines/legacy.py), in one transaction. A state that
        cannot be read is left as it was: restoring it says why."""
        with _Transaction(self._db):
            ids = [r[0] for r in self._db.execute("SELECT id FROM sessions").fetchall()]
            for session_id in ids:
                head = self._db.execute(
                    "SELECT head FROM sessions WHERE id=?", (session_id,)
                ).fetchone()[0]
                rows = self._db.execute(
                    "SELECT record FROM generations WHERE session_id=? ORDER BY id",
                    (session_id,),
                ).fetchall()
                try:
                    state = json.loads(head)
                    state["generations"] = [json.loads(r[0]) for r in rows]
                    state = engines.migrate(state)
                except (ValueError, KeyError, TypeError):
                    continue
                new_head, gens = _split(state)
                self._db.execute("UPDATE sessions SET head=? WHERE id=?", (new_head, session_id))
                self._put_generations(session_id, gens)
            self._db.execute("UPDATE meta SET value=? WHERE key='schema'", (str(SCHEMA_VERSION),))

    # ----------------------------------------------------------- disk space

    def _take_reserve(self) -> None:
        """Hold RESERVE_BYTES on the disk for a rainy day (see `_release_reserve`)."""
        if self.reserve.exists():
            return
        try:
            with open(self.reserve, "wb") as f:
                f.write(b"\0" * RESERVE_BYTES)
                f.flush()
                os.fsync(f.fileno())
        except OSError:
            self.reserve.unlink(missing_ok=True)

    def _release_reserve(self) -> bool:
        try:
            self.reserve.unlink()
        except OSError:
            return False
        return True

    def _write(self, fn: Callable[[], T]) -> T:
        """Run a write transaction; a full disk is DiskFullError, rolled back."""
        with self._lock:
            try:
                result = fn()
            except (sqlite3.OperationalError, OSError) as exc:
                if _full(exc):
                    raise DiskFullError(disk_full_message(self.path)) from None
                raise
        if not self.reserve.exists():
            self._take_reserve()  # space came back
        return result

    def _freeing(self, fn: Callable[[], T]) -> T:
        """A write that frees space (delete): on a full disk, give up the reserve and
        checkpoint the WAL so it has room, then try once more."""
        try:
            return self._write(fn)
        except DiskFullError:
            self._release_reserve()
            with self._lock:
                try:
                    self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                except sqlite3.Error:
                    pass
            return self._write(fn)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ----------------------------------------------------------- writing

    def create(
        self,
        session_id: str,
        kind: str,
        secret_sha256: bytes,
        state: Mapping[str, Any],
        owner: str = "",
    ) -> float:
        created = time.time()
        head, gens = _split(state)

        def write() -> None:
            with self._transaction():
                self._db.execute(
                    "INSERT INTO sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        session_id,
                        kind,
                        secret_sha256,
                        created,
                        str(int(state["seed"])),
                        head,
                        owner,
                        created,
                    ),
                )
                self._put_generations(session_id, gens)

        self._write(write)
        return created

    def update(
        self,
        session_id: str,
        state: Mapping[str, Any],
        generation_ids: Iterable[int],
        request: tuple[str, int, int] | None = None,
    ) -> None:
        """Write the head and the named generations of `state` in one transaction, and
        the Rate's (request id, rated, produced) if given."""
        head, gens = _split(state)
        wanted = set(generation_ids)

        def write() -> None:
            with self._transaction():
                cur = self._db.execute(
                    "UPDATE sessions SET head=?, last_used=? WHERE id=?",
                    (head, time.time(), session_id),
                )
                if cur.rowcount != 1:
                    raise KeyError(f"session {session_id!r} is not in the store")
                self._put_generations(session_id, [g for g in gens if int(g["id"]) in wanted])
                if request is not None:
                    self._db.execute(
                        "INSERT OR REPLACE INTO rate_requests VALUES (?, ?, ?, ?)",
                        (session_id, *request),
                    )

        self._write(write)

    def touch(self, session_id: str, when: float) -> None:
        """Record a use (idle expiry); a full disk only skips the record."""
        try:
            self._write(
                lambda: self._db.execute(
                    "UPDATE sessions SET last_used=? WHERE id=?", (when, session_id)
                )
            )
        except DiskFullError:
            pass

    def delete(self, session_id: str) -> bool:
        def write() -> bool:
            with self._transaction():
                self._db.execute("DELETE FROM rate_requests WHERE session_id=?", (session_id,))
                self._db.execute("DELETE FROM generations WHERE session_id=?", (session_id,))
                cur = self._db.execute("DELETE FROM sessions WHERE id=?", (session_id,))
                return cur.rowcount == 1

        return self._freeing(write)

    def expire(self, idle_before: float) -> list[str]:
        """Delete the sessions last used before `idle_before` (unix seconds)."""
        with self._lock:
            ids = [
                r[0]
                for r in self._db.execute(
                    "SELECT id FROM sessions WHERE last_used < ?", (idle_before,)
                )
            ]
        for session_id in ids:
            self.delete(session_id)
        return ids

    def _put_generations(self, session_id: str, gens: list[dict[str, Any]]) -> None:
        self._db.executemany(
            "INSERT OR REPLACE INTO generations VALUES (?, ?, ?)",
            [(session_id, int(g["id"]), json.dumps(g, separators=(",", ":"))) for g in gens],
        )

    def _transaction(self) -> _Transaction:
        return _Transaction(self._db)

    # ----------------------------------------------------------- reading

    def row(self, session_id: str) -> SessionRow | None:
        with self._lock:
            r = self._db.execute(
                "SELECT id, kind, secret_sha256, created_at, seed, owner, last_used "
                "FROM sessions WHERE id=?",
                (session_id,),
            ).fetchone()
        if r is None:
            return None
        return SessionRow(r[0], r[1], bytes(r[2]), float(r[3]), int(r[4]), r[5], float(r[6]))

    def rate_request(self, session_id: str, request_id: str) -> tuple[int, int] | None:
        """(rated, produced) of an earlier Rate with this request id."""
        with self._lock:
            r = self._db.execute(
                "SELECT rated, produced FROM rate_requests WHERE session_id=? AND request_id=?",
                (session_id, request_id),
            ).fetchone()
        return None if r is None else (int(r[0]), int(r[1]))

    def owned(
        self, owner: str, limit: int, after: tuple[float, str] | None = None
    ) -> list[SessionRow]:
        """`owner`'s sessions, oldest first (ties by id), from just after `after`
        (created_at, id): a page that later creations and deletions do not shift."""
        since, last = after if after is not None else (float("-inf"), "")
        with self._lock:
            rows = self._db.execute(
                "SELECT id, kind, secret_sha256, created_at, seed, owner, last_used "
                "FROM sessions WHERE owner=? AND (created_at > ? OR (created_at = ? AND "
                "id > ?)) ORDER BY created_at, id LIMIT ?",
                (owner, since, since, last, limit),
            ).fetchall()
        return [
            SessionRow(r[0], r[1], bytes(r[2]), float(r[3]), int(r[4]), r[5], float(r[6]))
            for r in rows
        ]

    def count_owned(self, owner: str) -> int:
        with self._lock:
            return int(
                self._db.execute(
                    "SELECT COUNT(*) FROM sessions WHERE owner=?", (owner,)
                ).fetchone()[0]
            )

    def heads(self) -> Iterator[dict[str, Any]]:
        """Every session's head (options, seed): what uploads sessions still refer to."""
        with self._lock:
            rows = self._db.execute("SELECT head FROM sessions").fetchall()
        for (head,) in rows:
            try:
                yield json.loads(head)
            except ValueError:
                continue

    def state(self, session_id: str) -> dict[str, Any]:
        with self._lock:
            r = self._db.execute("SELECT head FROM sessions WHERE id=?", (session_id,)).fetchone()
            if r is None:
                raise KeyError(f"session {session_id!r} is not in the store")
            rows = self._db.execute(
                "SELECT record FROM generations WHERE session_id=? ORDER BY id", (session_id,)
            ).fetchall()
        state: dict[str, Any] = json.loads(r[0])
        state["generations"] = [json.loads(x[0]) for x in rows]
        return state

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM sessions").fetchone()[0])


class _Transaction:
    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def __enter__(self) -> None:
        self.db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            try:
                self.db.execute("COMMIT")
                return
            except sqlite3.Error:
                self._rollback()  # e.g. a full disk at commit: leave no open transaction
                raise
        self._rollback()

    def _rollback(self) -> None:
        if self.db.in_transaction:
            try:
                self.db.execute("ROLLBACK")
            except sqlite3.Error:
                pass


def _split(state: Mapping[str, Any]) -> tuple[str, list[dict[str, Any]]]:
    head = {k: v for k, v in state.items() if k != "generations"}
    return json.dumps(head, separators=(",", ":")), list(state.get("generations", []))
