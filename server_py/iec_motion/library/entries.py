"""What the library holds: an entry per motion, the files it skipped, and its changes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import skeleton
from ..motion import Motion

__all__ = ["Change", "Entry", "LoadError", "Support"]

#: support(motion): per engine kind, "" if it can use the motion, else why not.
Support = Callable[[Motion], dict[str, str]]

#: One change to a library: ("add", upload id, its index record), ("hide", id) for a
#: removed upload sessions may still use, ("drop", id) for an entry gone for good.
Change = tuple[str, str, dict[str, Any]]


@dataclass(frozen=True)
class LoadError:
    """A file the library skipped."""

    path: str
    line: int | None
    column: int | None
    reason: str

    def __str__(self) -> str:
        where = self.path
        if self.line is not None:
            where += f", line {self.line}"
            if self.column is not None:
                where += f", column {self.column}"
        return f"{where}: {self.reason}"


@dataclass(eq=False)
class Entry:
    id: str
    path: Path
    motion: Motion  # preprocessed: T-pose dropped, Y-up, file units
    content_hash: str  # SHA-256 of the file bytes
    source: str  # "library" or "upload"
    description: str = ""
    licence: str = ""
    provenance: str = ""
    tpose_dropped: bool = False
    original_up_axis: str = "+Y"
    facts: skeleton.Facts | None = None  # as read from the file (its own up axis)
    skeleton_group: str = ""  # the id of the group's first entry
    engines: dict[str, str] = field(default_factory=dict)  # engine -> "" or why not
    owner: str = ""  # uploads: the identity of the client that uploaded it
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.motion.name

    @property
    def frames(self) -> int:
        return self.motion.num_frames

    @property
    def frame_time(self) -> float:
        return self.motion.frame_time

    @property
    def duration(self) -> float:
        return self.motion.duration

    @property
    def joints(self) -> int:
        return self.motion.num_joints

    def metadata(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "frames": self.frames,
            "frame_time": self.frame_time,
            "duration": self.duration,
            "joints": self.joints,
            "source": self.source,
            "licence": self.licence,
            "description": self.description,
            "provenance": self.provenance,
            "tpose_dropped": self.tpose_dropped,
            "original_up_axis": self.original_up_axis,
            "standing_height": self.facts.standing_height_m if self.facts else 0.0,
            "unit": self.facts.unit if self.facts else "",
            "units_reason": self.facts.reason if self.facts else "",
            "skeleton_group": self.skeleton_group,
            "engines": dict(self.engines),
        }
