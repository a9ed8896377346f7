"""Giving freed memory back to the system.

glibc keeps what a process frees in its arenas (one per thread that allocated), so after
a burst (128 unread streams of 1 MB messages, a host's dropped sessions) the resident
size stays at the burst's high-water mark: 128 cancelled streams left a server 400 MB
larger, for good. `give_back_freed` asks glibc to return the free pages now.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
from typing import Any


@functools.cache
def _libc() -> Any:
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:  # pragma: no cover - no C library to ask
        return None


def give_back_freed(collect: bool = False) -> None:
    """malloc_trim(0) where the C library has it (glibc: every arena); elsewhere
    nothing. A foreign call: it lets go of the GIL while it runs. `collect`: first free
    the garbage in reference cycles (a cancelled call's exception, its traceback's frames
    and the messages they hold), which otherwise waits for the next full collection."""
    if collect:
        gc.collect()
    libc = _libc()
    trim = getattr(libc, "malloc_trim", None) if libc is not None else None
    if trim is not None:
        trim(0)
