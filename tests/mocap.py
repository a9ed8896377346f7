"""The real motion-capture files the tests read: tests/data/mocap in the repository.

The layout is cmu/{mb,max,daz}/..., fair/..., quirks/...; the CMU and FAIR clips are symlinks
to the bundled library's files (each file stored once), tests/data/mocap/README.md says what
is there and why. Nothing here skips: a checkout that lacks the files fails loudly.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

MOCAP = Path(__file__).resolve().parent / "data" / "mocap"
FILES = sorted(p for p in MOCAP.rglob("*.bvh") if p.is_file())
MANIFEST: dict[str, dict] = {
    e["file"]: e for e in json.loads((MOCAP / "manifest.json").read_text(encoding="utf-8"))
}


def rel(path: Path) -> str:
    """A file's name within the test set, e.g. 'cmu/mb/02_01.bvh'."""
    return path.relative_to(MOCAP).as_posix()


def _check() -> None:
    # A clone without symlink support gets small text stubs instead of the library's
    # files: say so rather than fail later with a confusing parse error.
    bad = [
        name
        for name, e in MANIFEST.items()
        if not (MOCAP / name).is_file() or (MOCAP / name).stat().st_size != e["bytes"]
    ]
    if bad or len(FILES) != len(MANIFEST):
        raise RuntimeError(
            f"tests/data/mocap is incomplete ({len(FILES)} files, manifest {len(MANIFEST)}; "
            f"missing or wrong size: {bad[:3]}): clone with symlinks (git config core.symlinks)"
        )


_check()

# Kept for tests that still mark themselves with it: a no-op, the data is always there.
needs_mocap = pytest.mark.skipif(False, reason="tests/data/mocap is in the repository")
