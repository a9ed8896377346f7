"""The typed view of a library that engines and preparation read.

A `Library` is one; so are the smaller stand-ins the service and the table build pass
around: the server's own clips without uploads (generate's default clips), and
prepare.LibraryView, the few entries a table build sends to a worker process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from .entries import Entry

__all__ = ["Clips", "Listing", "LibraryLike"]


class Clips(Protocol):
    """Entries by id, and where work on them is cached: what a table build reads."""

    cache_dir: Path
    use_cache: bool

    def get(self, entry_id: str) -> Entry: ...

    def __contains__(self, entry_id: object) -> bool: ...


class Listing(Protocol):
    """Entries in library order, each with its skeleton group (default clips)."""

    @property
    def entries(self) -> list[Entry]: ...

    def get(self, entry_id: str) -> Entry: ...


class LibraryLike(Clips, Listing, Protocol):
    """Everything engines read of a library."""

    @property
    def ids(self) -> list[str]: ...

    @property
    def all_entries(self) -> list[Entry]: ...

    @property
    def content_key(self) -> str: ...

    def content_key_for(self, ids: list[str] | tuple[str, ...]) -> str: ...

    def skeleton_groups(self) -> list[list[str]]: ...
