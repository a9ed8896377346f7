"""A per-motion cache of what skeleton analysis derives from a motion's arrays."""

from __future__ import annotations

import threading
import weakref
from typing import Any

from ..motion import Motion

_CACHE: weakref.WeakKeyDictionary[Motion, dict[str, Any]] = weakref.WeakKeyDictionary()
_CACHE_LOCK = threading.Lock()


def _signature(motion: Motion) -> tuple[Any, ...]:
    # Motions are mutable (ops rebinds offsets on a copy): the cache holds only while
    # the arrays it was computed from are the same objects with the same shape.
    return (id(motion.values), motion.values.shape, id(motion.offsets), motion.offsets.tobytes())


def recall(motion: Motion, key: str) -> Any:
    """What was remembered for the motion under `key` (None: nothing, or its arrays changed)."""
    with _CACHE_LOCK:
        entry = _CACHE.get(motion)
    if entry is None or entry.get("_sig") != _signature(motion):
        return None
    return entry.get(key)


def remember(motion: Motion, key: str, value: Any) -> None:
    """Keep `value` for the motion under `key` while its arrays stay the same."""
    sig = _signature(motion)
    with _CACHE_LOCK:
        entry = _CACHE.get(motion)
        if entry is None or entry.get("_sig") != sig:
            entry = {"_sig": sig}
            _CACHE[motion] = entry
        entry[key] = value
