"""What one request may ask for, checked at the door before any work starts.

A motion or option this server does not take is INVALID_ARGUMENT and names the limit
(and its flag): more frames, joints, nesting or frames x channels than configured, a
value no motion or option can sensibly have (NaN, 1e308, a frame time of 5e-324 s,
blend_frames of 4294967295). A request that is simply too big to look at (more bytes than
--max-upload-mb, lists longer than MAX_LIST) is RESOURCE_EXHAUSTED, like gRPC's own
message-size limit. Messages quote at most a short
excerpt of what the client sent (`excerpt`), so a megabyte of garbage never comes back.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import engines
from ..engines.ga import GaOptions
from ..errors import InvalidArgument, ResourceExhausted
from ..motion import Motion
from ..proto import iec_motion_pb2 as pb

MiB = 1 << 20

#: Longest string field (ids, names, presets) the server reads; ids it issues are 22.
MAX_TEXT_CHARS = 256
#: Longest repeated field (motion_ids, entries, scores, levels, session refs).
MAX_LIST = 4096
#: Longest status message sent back: engines' messages can name what they were given.
MAX_MESSAGE_CHARS = 600


class CostError(ResourceExhausted):
    """A request too big to look at (RESOURCE_EXHAUSTED)."""


class MotionLimitError(InvalidArgument):
    """A motion over this server's cost limits (INVALID_ARGUMENT, like a bad file)."""


def excerpt(value: object, limit: int = 40) -> str:
    """repr(value), cut to about `limit` characters with its full length said."""
    text = repr(value)
    if len(text) <= limit:
        return text
    size = len(value) if isinstance(value, (str, bytes, list, tuple)) else len(text)
    return f"{text[:limit]}... ({size} characters)"


def clip_message(message: str) -> str:
    if len(message) <= MAX_MESSAGE_CHARS:
        return message
    return message[:MAX_MESSAGE_CHARS] + f"... ({len(message)} characters, cut)"


# ------------------------------------------------------------------ motions


@dataclass(frozen=True)
class MotionLimits:
    """The cost and value bounds of an uploaded motion (see docs/service.md)."""

    max_bytes: int = 16 * MiB
    max_frames: int = 200_000  # 28 min at 120 fps; CMU's longest clip has ~23,000
    max_values: int = 30_000_000  # frames x channels: 240 MB of float64
    max_joint_frames: int = 20_000_000  # frames x joints: what FK and streaming cost
    max_joints: int = 1024  # hands and face included, real rigs stay in the hundreds
    max_depth: int = 256
    max_abs_value: float = 1e6  # 10 km in centimetres, or 2,800 turns in degrees
    min_frame_time: float = 1e-4  # 10 kHz
    max_frame_time: float = 60.0


@dataclass(frozen=True)
class HeaderFacts:
    joints: int
    depth: int
    channels: int
    frames: int | None
    frame_time: float | None


_ROOT_OR_JOINT = re.compile(rb"(?m)^[ \t]*(?:ROOT|JOINT)\b")
_CHANNELS = re.compile(rb"\bCHANNELS[ \t]+([0-9]{1,9})")
_FRAMES = re.compile(rb"Frames\s*:\s*(\S{1,64})")
_FRAME_TIME = re.compile(rb"Frame\s+Time\s*:\s*(\S{1,64})")
_MOTION = re.compile(rb"(?m)^[ \t]*MOTION\b")


def scan_header(data: bytes) -> HeaderFacts:
    """Joints, nesting depth, channels and the declared frame count and time, read with
    C-speed regexes over the HIERARCHY only (a few ms for 16 MB): enough to refuse an
    upload by cost before it is parsed. The parser still judges the file itself."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        try:
            data = data.decode("utf-16").encode("utf-8")
        except UnicodeDecodeError:
            pass  # the parser says what is wrong
    found = _MOTION.search(data)
    head = data if found is None else data[: found.start()]
    tail = b"" if found is None else data[found.end() : found.end() + 4096]
    braces = np.frombuffer(re.sub(rb"[^{}]", b"", head), dtype=np.uint8)
    depth = int(np.cumsum(np.where(braces == ord("{"), 1, -1)).max()) if braces.size else 0
    channels = sum(int(n) for n in _CHANNELS.findall(head))
    frames: int | None = None
    frame_time: float | None = None
    if m := _FRAMES.search(tail):
        try:
            frames = int(m.group(1))
        except ValueError:
            frames = None
    if m := _FRAME_TIME.search(tail):
        try:
            frame_time = float(m.group(1))
        except ValueError:
            frame_time = None
    return HeaderFacts(len(_ROOT_OR_JOINT.findall(head)), depth, channels, frames, frame_time)


def check_header(facts: HeaderFacts, limits: MotionLimits) -> None:
    """Refuse by what the header declares (CostError, ValueError)."""
    if facts.joints > limits.max_joints:
        raise MotionLimitError(
            f"the upload has {facts.joints} joints; this server takes at most "
            f"{limits.max_joints} (--max-upload-joints)"
        )
    if facts.depth > limits.max_depth:
        raise MotionLimitError(
            f"the upload's joints nest {facts.depth} deep; this server takes at most "
            f"{limits.max_depth}"
        )
    if facts.frame_time is not None:
        check_frame_time(facts.frame_time, limits)
    if facts.frames is not None:
        check_frames(facts.frames, facts.channels, facts.joints, limits)


def check_frame_time(frame_time: float, limits: MotionLimits) -> None:
    if not (
        math.isfinite(frame_time) and limits.min_frame_time <= frame_time <= limits.max_frame_time
    ):
        raise InvalidArgument(
            f"Frame Time is {excerpt(frame_time, 24)} s; it must lie in "
            f"{limits.min_frame_time:g}..{limits.max_frame_time:g} s "
            f"({1 / limits.max_frame_time:g} to {1 / limits.min_frame_time:g} frames a second)"
        )


def check_frames(frames: int, channels: int, joints: int, limits: MotionLimits) -> None:
    if frames < 1:
        raise InvalidArgument("the upload has no frames (Frames: 0): a motion needs at least one")
    if frames > limits.max_frames:
        raise MotionLimitError(
            f"the upload has {frames} frames; this server takes at most {limits.max_frames} "
            "(--max-upload-frames)"
        )
    if frames * channels > limits.max_values:
        raise MotionLimitError(
            f"the upload has {frames} frames x {channels} channels = {frames * channels} "
            f"values; this server takes at most {limits.max_values}"
        )
    if frames * joints > limits.max_joint_frames:
        raise MotionLimitError(
            f"the upload has {frames} frames x {joints} joints = {frames * joints} joint "
            f"poses; this server takes at most {limits.max_joint_frames}"
        )


def check_motion(motion: Motion, limits: MotionLimits) -> None:
    """Refuse a parsed motion by its real size and values (the header may lie)."""
    check_frame_time(float(motion.frame_time), limits)
    check_frames(motion.num_frames, motion.num_channels, motion.num_joints, limits)
    if motion.num_joints > limits.max_joints:
        raise MotionLimitError(
            f"the upload has {motion.num_joints} joints; at most {limits.max_joints}"
        )
    bound = limits.max_abs_value
    for what, array in (("an OFFSET", motion.offsets), ("a channel value", motion.values)):
        a = np.asarray(array, dtype=np.float64)
        if a.size == 0:
            continue
        worst = float(np.max(np.abs(a)))
        if not worst <= bound:  # catches NaN too
            raise InvalidArgument(
                f"{what} is {excerpt(worst, 24)}; values must be finite and within "
                f"+-{bound:g} (positions in file units, angles in degrees)"
            )


# ------------------------------------------------------------------ options


@functools.cache
def option_ranges() -> dict[tuple[str, str], tuple[float, float]]:
    """(proto message, option) -> (low, high) of every bounded numeric option the API
    names, from the options' one declaration (engines/options.py: the GA's and each
    engine's): checked here at the door, before the library or an engine is asked, and
    by the engine again with the finer rules (elitism < population, weight_min <
    weight_max). Computed when first asked for: it imports every engine."""
    request = pb.CreateSessionRequest()
    # Keyed by message name as CreateSession checks them (session_service.py).
    declarations: dict[str, type] = {pb.GaOptions.__name__: GaOptions}
    for kind in engines.KINDS:
        declarations[type(getattr(request, kind)).__name__] = engines.options_class(kind)
    out: dict[tuple[str, str], tuple[float, float]] = {}
    for message, declaration in declarations.items():
        for name, (spec, _) in engines.specs(declaration).items():
            if spec.low is not None or spec.high is not None:
                low = -math.inf if spec.low is None else spec.low
                high = math.inf if spec.high is None else spec.high
                out[(message, name)] = (low, high)
    return out


def check_options(message_name: str, values: Mapping[str, Any]) -> None:
    """ValueError for an option out of its outer range, a non-finite number, an
    over-long string or list (those are CostError)."""
    for key, value in values.items():
        if isinstance(value, (list, tuple)):
            if len(value) > MAX_LIST:
                raise CostError(f"{key} has {len(value)} entries; at most {MAX_LIST}")
            for item in value:
                check_text(key, item)
            continue
        if isinstance(value, str):
            check_text(key, value)
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            raise InvalidArgument(f"{key} is {value}; give a finite number")
        bounds = option_ranges().get((message_name, key))
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            raise InvalidArgument(
                f"{key} is {excerpt(value, 24)}; this server takes {bounds[0]:g}..{bounds[1]:g}"
            )


def check_text(field: str, value: object) -> None:
    if isinstance(value, str) and len(value) > MAX_TEXT_CHARS:
        raise InvalidArgument(
            f"{field} is {len(value)} characters long; at most {MAX_TEXT_CHARS}: {excerpt(value)}"
        )


#: The slowest stream rate asked for: one frame every ten seconds. Below it a step
#: between sent frames is no longer a count any motion has.
MIN_FRAME_RATE = 0.1


def check_frame_rate(value: float) -> float:
    if not (math.isfinite(value) and (value == 0 or MIN_FRAME_RATE <= value <= 10_000)):
        raise InvalidArgument(
            f"max_frame_rate is {excerpt(value, 24)}; give frames per second "
            f"({MIN_FRAME_RATE:g} <= rate <= 10000), or 0 for every frame"
        )
    return float(value)


def check_encoding(value: int) -> int:
    # An enum the client's proto is newer than ours may send: a clear refusal, not a guess.
    from .convert import POINT_BYTES  # the encodings convert.encoded writes

    if value not in POINT_BYTES:
        raise InvalidArgument(
            f"position_encoding is {excerpt(value, 24)}; this server writes "
            + ", ".join(f"{v} ({pb.PositionEncoding.Name(v)})" for v in POINT_BYTES)
        )
    return int(value)
