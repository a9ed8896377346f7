"""Durable session records in SQLite (WAL, synchronous=FULL).

A session is what `EngineSession.state()` returns: its options, seed and the Evolution's
generations (origin, parent, ratings, genes). The generations are stored one row each, so
rating a generation writes two small rows (the rated one, the new child) in one
transaction, committed before Rate returns. Everything else (candidates, positions,
engine caches) is recomputed by replaying this record (`base.restore`).

The secret is never stored, only its SHA-256 (a random 256-bit secret needs no salt or
slow hash: there is nothing to brute-force).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    secret_sha256 BLOB NOT NULL,
    created_at REAL NOT NULL,
    seed TEXT NOT NULL,         -- uint64 does not fit SQLite INTEGER
    head TEXT NOT NULL          -- state() without its generations, as JSON
);
CREATE TABLE IF NOT EXISTS generations (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    id INTEGER NOT NULL,
    record TEXT NOT NULL,       -- one entry of state()["generations"], as JSON
    PRIMARY KEY (session_id, id)
);
"""


@dataclass(frozen=True)
class SessionRow:
    id: str
    kind: str
    secret_sha256: bytes
    created_at: float
    seed: int


class Store:
    """One SQLite file; every method is safe to call from any thread."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(
            self.path, check_same_thread=False, isolation_level=None, timeout=30.0
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        # FULL: a commit is on disk (WAL fsynced) before Rate answers, so a SIGKILL or
        # power cut loses nothing the client was told had been stored.
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        with self._lock:
            self._db.executescript(_SCHEMA)
            found = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if found is None:
                self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
            elif int(found[0]) != SCHEMA_VERSION:
                raise ValueError(
                    f"{self.path} has session schema {found[0]}, this server reads "
                    f"{SCHEMA_VERSION}; use another --data-dir"
                )

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ----------------------------------------------------------- writing

    def create(
        self, session_id: str, kind: str, secret_sha256: bytes, state: Mapping[str, Any]
    ) -> float:
        created = time.time()
        head, gens = _split(state)
        with self._lock, self._transaction():
            self._db.execute(
                "INSERT INTO sessions VALUES (?, ?, ?, ?, ?, ?)",
                (session_id, kind, secret_sha256, created, str(int(state["seed"])), head),
            )
            self._put_generations(session_id, gens)
        return created

    def update(
        self, session_id: str, state: Mapping[str, Any], generation_ids: Iterable[int]
    ) -> None:
        """Write the head and the named generations of `state` in one transaction."""
        head, gens = _split(state)
        wanted = set(generation_ids)
        with self._lock, self._transaction():
            cur = self._db.execute("UPDATE sessions SET head=? WHERE id=?", (head, session_id))
            if cur.rowcount != 1:
                raise KeyError(f"session {session_id!r} is not in the store")
            self._put_generations(session_id, [g for g in gens if int(g["id"]) in wanted])

    def delete(self, session_id: str) -> bool:
        with self._lock, self._transaction():
            self._db.execute("DELETE FROM generations WHERE session_id=?", (session_id,))
            cur = self._db.execute("DELETE FROM sessions WHERE id=?", (session_id,))
            return cur.rowcount == 1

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
                "SELECT id, kind, secret_sha256, created_at, seed FROM sessions WHERE id=?",
                (session_id,),
            ).fetchone()
        return None if r is None else SessionRow(r[0], r[1], bytes(r[2]), float(r[3]), int(r[4]))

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
        self.db.execute("COMMIT" if exc_type is None else "ROLLBACK")


def _split(state: Mapping[str, Any]) -> tuple[str, list[dict[str, Any]]]:
    head = {k: v for k, v in state.items() if k != "generations"}
    return json.dumps(head, separators=(",", ":")), list(state.get("generations", []))
