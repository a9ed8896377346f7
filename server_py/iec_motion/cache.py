"""On-disk caches of derived data (parsed motions, features, transition tables).

A cache is only ever a shortcut: a file that cannot be written or read back is a miss,
never an error. Files are written to a temporary name and renamed, so a reader (another
server process, or this one after a crash) never sees half a file.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write(path: Path, data: bytes) -> None:
    """Write bytes to `path` by renaming a finished temporary file over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_npz(path: Path, header: Mapping[str, Any] | None = None, **arrays: Any) -> None:
    """Store arrays (and a JSON header) in `path`; a read-only or full disk is ignored."""
    if header is not None:
        arrays["header"] = np.array(json.dumps(header))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass  # only costs recomputing next time


def load_npz(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """(header, arrays) from a file save_npz wrote, or None if missing or damaged."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        header = json.loads(str(arrays.pop("header"))) if "header" in arrays else {}
        return header, arrays
    except Exception:  # noqa: BLE001 - a damaged cache file is only a cache miss
        return None
