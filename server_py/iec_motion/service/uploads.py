"""The worker-process side of UploadMotion: refuse by cost, parse, check, preprocess.

`parse_upload` runs in a WorkerPool process (service/workers.py): a 16 MB file of 8
million frames costs seconds and gigabytes there, not on the server's event loop. The
header scan runs first, so an upload that declares more than this server takes is
refused before the parser starts.
"""

from __future__ import annotations

from typing import Any

from .. import bvh, engines
from ..library import preprocess, slug
from ..motion import Motion
from . import limits

#: (motion, flags, each engine's support of it), as Library.add_parsed takes them.
Parsed = tuple[Motion, dict[str, Any], dict[str, str]]


def parse_upload(
    data: bytes, name: str, motion_limits: limits.MotionLimits
) -> Parsed | tuple[str, str, int | None, int | None]:
    """(motion, flags, support), or a BvhError's (reason, path, line, column): BvhError's
    own pickling loses its line and column on the way back from the worker. The support
    (whether each engine can use the motion: forward kinematics of all of it, a second
    for a 16 MB upload) is asked here too, not on the server's GIL."""
    try:
        motion, flags = _parse(data, name, motion_limits)
    except bvh.BvhError as exc:
        return (exc.reason, exc.path or "", exc.line, exc.column)
    return motion, flags, engines.support(motion)


def unpack(result: Parsed | tuple[str, str, int | None, int | None]) -> Parsed:
    """parse_upload's answer in the server process: a BvhError raised again, whole."""
    if len(result) == 4:
        reason, path, line, column = result
        raise bvh.BvhError(str(reason), path=path or None, line=line, column=column)
    motion, flags, support = result
    return motion, flags, support


def _parse(
    data: bytes, name: str, motion_limits: limits.MotionLimits
) -> tuple[Motion, dict[str, Any]]:
    limits.check_header(limits.scan_header(data), motion_limits)
    stem = slug(name)
    try:
        raw = bvh.loads(data, path=f"{stem}.bvh", name=stem)
    except MemoryError:
        raise limits.MotionLimitError(
            "the upload needs more memory to read than this server gives one request"
        ) from None
    limits.check_motion(raw, motion_limits)
    return preprocess(raw, None)
