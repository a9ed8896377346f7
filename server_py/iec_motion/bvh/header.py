"""The hierarchy and MOTION header of a file laid out one statement a line, read in one
pass over its lines (the common case); reader.py reads anything else token by token."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .tokens import CANONICAL_CHANNELS, INT, NUMBER


@dataclass
class Header:
    names: list[str]
    parents: list[int]
    offsets: list[tuple[float, float, float]]
    end_sites: list[bool]
    channels: list[tuple[str, ...]]
    frames: int
    frames_pos: int
    frame_time: float
    body: int  # where the motion rows start


def fast_header(text: str) -> Header | None:
    """The hierarchy and MOTION header of a file laid out one statement a line (what
    every exporter writes), in one pass over its lines, with the same checks and results
    as reader.py's Reader; None as soon as anything is laid out otherwise or wrong, and
    Reader, which tracks every token's position, reads it again and says where. Reading
    the header token by token was most of the fixed cost of a small file."""
    motion = text.find("\nMOTION")
    if motion < 0:
        return None
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    end_sites: list[bool] = []
    channels: list[tuple[str, ...]] = []
    # per open block: joint, has OFFSET, has CHANNELS
    stack: list[list[int]] = []
    expect_brace = False
    started = False
    for line in text[:motion].split("\n"):
        words = line.split()
        if not words:
            continue
        key = words[0].upper()
        if expect_brace:
            if words != ["{"]:
                return None
            expect_brace = False
            continue
        if not started:
            if key != "HIERARCHY" or len(words) != 1:
                return None
            started = True
            continue
        if key in ("ROOT", "JOINT") or (key == "END" and len(words) >= 2):
            if key == "ROOT":
                if stack:
                    return None
                parent = -1
            else:
                if not stack:
                    return None
                top = stack[-1]
                if end_sites[top[0]] or not (top[1] and top[2]):
                    return None
                parent = top[0]
            rest = words[1:]
            end_site = key == "END"
            if rest and (rest[-1] == "{" or (not end_site and rest[-1].endswith("{"))):
                rest[-1] = rest[-1][:-1]
                if not rest[-1]:
                    rest.pop()
            else:
                expect_brace = True
            if end_site:
                if [w.upper() for w in rest] != ["SITE"]:
                    return None
                name = f"{names[parent]}_End"
            else:
                if not rest:
                    return None
                name = " ".join(rest)
            names.append(name)
            parents.append(parent)
            offsets.append((0.0, 0.0, 0.0))
            end_sites.append(end_site)
            channels.append(())
            stack.append([len(names) - 1, 0, 1 if end_site else 0])
        elif key == "OFFSET":
            if not stack or stack[-1][1] or len(words) != 4:
                return None
            x, y, z = words[1], words[2], words[3]
            if not (NUMBER.match(x) and NUMBER.match(y) and NUMBER.match(z)):
                return None
            xyz = (float(x), float(y), float(z))
            if not math.isfinite(xyz[0] + xyz[1] + xyz[2]):
                return None
            offsets[stack[-1][0]] = xyz
            stack[-1][1] = 1
        elif key == "CHANNELS":
            if not stack or stack[-1][2] or len(words) < 2 or not INT.match(words[1]):
                return None
            n = int(words[1])
            if n > 6 or len(words) != 2 + n:
                return None
            chans = tuple([CANONICAL_CHANNELS.get(w.lower(), "") for w in words[2:]])
            if "" in chans or len(set(chans)) != n:
                return None
            channels[stack[-1][0]] = chans
            stack[-1][2] = 1
        elif key == "}" and len(words) == 1:
            if not stack or not (stack[-1][1] and stack[-1][2]):
                return None
            stack.pop()
        else:
            return None
    if stack or expect_brace or not names:
        return None
    # MOTION / Frames: n / Frame Time: t, one a line
    lines = text[motion + 1 :].split("\n", 3)
    if len(lines) < 3:
        return None
    head, frames_line, time_line = lines[0].split(), lines[1].split(), lines[2].split()
    if head != ["MOTION"] or len(frames_line) != 2 or frames_line[0].upper() != "FRAMES:":
        return None
    if len(time_line) != 3 or [w.upper() for w in time_line[:2]] != ["FRAME", "TIME:"]:
        return None
    if not INT.match(frames_line[1]) or not NUMBER.match(time_line[2]):
        return None
    frame_time = float(time_line[2])
    if not (math.isfinite(frame_time) and frame_time > 0):
        return None
    frames_pos = motion + 1 + len(lines[0]) + 1 + lines[1].index(frames_line[1])
    time_start = motion + 1 + len(lines[0]) + 1 + len(lines[1]) + 1
    # the body starts right after the frame time, as Reader leaves it
    body = time_start + lines[2].index(time_line[2], lines[2].upper().index("TIME:") + 5)
    body += len(time_line[2])
    return Header(
        names,
        parents,
        offsets,
        end_sites,
        channels,
        int(frames_line[1]),
        frames_pos,
        frame_time,
        body,
    )
