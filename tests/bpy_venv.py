"""A venv with Blender's `bpy` wheel (375 MB, pinned), for the Blender test.

Imported by tests/test_export_blender.py, and run by .ci/test as a script in the
background while the other stages run (`python tests/bpy_venv.py DIR`): on a fresh
machine the download takes minutes of waiting on the network, not CPU, so it overlaps the
build and the tests instead of adding to them. In a venv that has the pinned version
already it is a quick no-op.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BPY_VERSION = "5.0.1"  # Python 3.11 wheels exist for 4.2-5.0; pinned so results are stable


def ensure(venv: Path) -> str:
    """Makes `venv` (if it is not one) with bpy==BPY_VERSION in it; returns its Python.
    Raises RuntimeError with pip's last words when the install fails."""
    if not (venv / "bin" / "pip").is_file():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run(
        [str(venv / "bin" / "pip"), "install", "-q", f"bpy=={BPY_VERSION}"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    if pip.returncode != 0:
        raise RuntimeError(f"pip install bpy=={BPY_VERSION} failed:\n{pip.stderr[-3000:]}")
    return str(venv / "bin" / "python")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python tests/bpy_venv.py VENV_DIR")
    print(ensure(Path(sys.argv[1])))
