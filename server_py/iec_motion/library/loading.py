"""Reading a library folder: its files, its manifest, its settings, and each motion
preprocessed the way the engines want it.

A folder may state its unit and up axis in a small TOML file (`iec-motion.toml` or
`library.toml`, the nearest one above a file within the library wins):

    unit = "cm"        # m, cm, mm, inch, cmu; or metres_per_unit = 0.01
    up_axis = "+Z"     # +X -X +Y -Y +Z -Z
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from pathlib import Path
from typing import Any

from .. import ops, skeleton
from ..motion import Motion

__all__ = [
    "DEFAULT_DATA_DIR",
    "SETTINGS_NAMES",
    "Settings",
    "bvh_files",
    "default_cache_dir",
    "preprocess",
    "read_manifest",
    "read_settings",
    "relative_id",
    "slug",
]

DEFAULT_DATA_DIR = Path(__file__).resolve().parent.parent / "data"
MANIFEST_NAME = "manifest.json"
#: A folder's statement of its unit and up axis (the first name found wins).
SETTINGS_NAMES = ("iec-motion.toml", "library.toml")


def default_cache_dir() -> Path:
    """$IEC_MOTION_CACHE, else $XDG_CACHE_HOME/iec-motion, else ~/.cache/iec-motion."""
    env = os.environ.get("IEC_MOTION_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "iec-motion"


def preprocess(
    raw: Motion, force_tpose: object = None, stated: skeleton.Stated | None = None
) -> tuple[Motion, dict[str, Any]]:
    """T-pose dropped (as the manifest says, else as detected), skeleton facts read
    (skeleton.analyse; a folder's stated unit / up axis wins), then Y-up."""
    if force_tpose is None:
        drop = ops.has_tpose(raw)
    else:
        drop = bool(force_tpose) and raw.num_frames >= 2
    motion = raw.slice_frames(1) if drop else raw
    facts = skeleton.analyse(motion, stated)
    skeleton.stamp(motion, facts)
    motion = ops.to_y_up(motion)
    return motion, {"tpose_dropped": drop, "facts": facts.to_json()}


def read_settings(folder: Path) -> skeleton.Stated:
    """The unit and up axis a folder's settings file states (SETTINGS_NAMES); nothing
    stated if there is none. A file that says something unreadable is an error (a
    ValueError naming the file), never silently ignored."""
    for name in SETTINGS_NAMES:
        path = folder / name
        if not path.is_file():
            continue
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{path}: not a readable TOML file ({exc})") from None
        unit = data.get("unit")
        mpu = data.get("metres_per_unit")
        up = data.get("up_axis")
        if unit is not None and unit not in skeleton.UNITS:
            raise ValueError(f"{path}: unit must be one of {list(skeleton.UNITS)}, got {unit!r}")
        if mpu is not None and not (isinstance(mpu, (int, float)) and 0 < float(mpu) < 1e6):
            raise ValueError(f"{path}: metres_per_unit must be a positive number, got {mpu!r}")
        if up is not None:
            try:
                k, sign = skeleton.parse_axis(str(up))
            except ValueError as exc:
                raise ValueError(f"{path}: {exc}") from None
            up = ("+" if sign > 0 else "-") + "XYZ"[k]
        return skeleton.Stated(
            unit=unit,
            metres_per_unit=float(mpu) if mpu is not None else None,
            up_axis=up,
            source=str(path),
        )
    return skeleton.Stated()


class Settings:
    """What the nearest settings file above each file (within its top folder) states,
    each folder read once."""

    def __init__(self) -> None:
        self._found: dict[Path, skeleton.Stated] = {}

    def stated(self, path: Path, top: Path) -> skeleton.Stated:
        folder = path.parent
        while True:
            if folder not in self._found:
                self._found[folder] = read_settings(folder)
            found = self._found[folder]
            if found.source or folder == top or folder == folder.parent or not within(folder, top):
                return found
            folder = folder.parent


def within(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def bvh_files(folder: Path) -> list[Path]:
    """Every .bvh file under `folder`, in the order of their ids."""
    files = [p for p in folder.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file()]
    return sorted(files, key=lambda p: relative_id(p, folder))


def relative_id(path: Path, folder: Path) -> str:
    """A file's entry id: its path below the folder without the suffix, "/"-separated."""
    rel = path.relative_to(folder).as_posix()
    return rel[: -len(path.suffix)]


def read_manifest(folder: Path) -> dict[str, dict[str, Any]]:
    """The folder's manifest.json clips (descriptions, licences, T-pose flags) by id."""
    path = folder / MANIFEST_NAME
    if not path.is_file():
        return {}
    try:
        clips = json.loads(path.read_text(encoding="utf-8")).get("clips", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return {str(k): v for k, v in clips.items() if isinstance(v, dict)}


def slug(name: str) -> str:
    """A file name made safe for an upload id."""
    stem = Path(str(name)).name
    if stem.lower().endswith(".bvh"):
        stem = stem[:-4]
    out = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("._-")
    return out[:80] or "upload"
