"""The shared real motion-capture files: ../shared/mocap beside the repository (CI lays
a copy there too)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

MOCAP = Path(__file__).resolve().parents[1].parent / "shared" / "mocap"
FILES = sorted(MOCAP.rglob("*.bvh"))
MANIFEST = (
    {e["file"]: e for e in json.loads((MOCAP / "manifest.json").read_text())}
    if (MOCAP / "manifest.json").is_file()
    else {}
)
needs_mocap = pytest.mark.skipif(not FILES, reason="../shared/mocap is not there")


def rel(path: Path) -> str:
    """A file's name within the shared set, e.g. 'cmu/mb/02_01.bvh'."""
    return path.relative_to(MOCAP).as_posix()
