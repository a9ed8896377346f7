"""BVH reading and writing that survives real files.

Reading is in two parts. The HIERARCHY is small: a tokenizer walks it keeping each
token's offset, and the line and column are worked out only when an error needs them.
The MOTION block is most of the file: it is checked and converted in bulk with numpy, and
only when the bulk check finds something wrong does a row-by-row scan look for the first
bad line to name it. See docs/motion-core.md for the reading rules.
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import InvalidArgument
from .motion import POSITION_CHANNELS, ROTATION_CHANNELS, Motion

__all__ = ["BvhError", "BvhWarning", "dump", "dumps", "export_text", "load", "loads", "portable"]

_CANONICAL_CHANNELS = {
    c.lower(): c
    for c in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
}
_TOKEN = re.compile(r"\S+")
# What float() would accept, minus its extras (nan, inf, underscores, surrounding space).
# Possessive quantifiers (++, *+, ?+): a token is read once, left to right, with no
# backtracking, so refusing 30,000 digits and a stray letter costs microseconds (the
# ambiguous `[0-9]+\.?[0-9]*` tried every split of the digits: quadratic, 21 s).
_NUMBER = re.compile(r"[+-]?+(?:[0-9]++(?:\.[0-9]*+)?+|\.[0-9]++)(?:[eE][+-]?+[0-9]++)?+\Z")
#: A count (frames, channels): at most 12 digits, so int() never meets a number long
#: enough to be slow (CPython's int() of n digits is quadratic) or over its digit limit.
_INT = re.compile(r"\+?+[0-9]{1,12}+\Z")


class BvhError(InvalidArgument):
    """A BVH file that cannot be read; names the file, the line and what was expected."""

    def __init__(
        self,
        message: str,
        *,
        path: str | os.PathLike[str] | None = None,
        line: int | None = None,
        column: int | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        self.reason = message
        where = self.path or "<string>"
        if line is not None:
            where += f", line {line}"
            if column is not None:
                where += f", column {column}"
        super().__init__(f"{where}: {message}")


class BvhWarning(UserWarning):
    """Something a non-strict read repaired (row count, trailing partial row...)."""


# ---------------------------------------------------------------------------- reading


def load(path: str | os.PathLike[str], *, strict: bool = True) -> Motion:
    """Read a BVH file. Raises BvhError (a ValueError) for anything it cannot read."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise BvhError(f"cannot read the file: {exc.strerror or exc}", path=path) from None
    return loads(data, strict=strict, path=path)


def loads(
    text: str | bytes,
    *,
    strict: bool = True,
    path: str | os.PathLike[str] | None = None,
    name: str | None = None,
) -> Motion:
    """Read BVH text (str or bytes).

    strict=True: the number of rows must equal `Frames:`, every row must have exactly the
    channel count and every value must be a finite number. strict=False keeps the complete
    rows before the first bad one (or before the end of the data) and warns.
    """
    if name is None:
        name = Path(path).stem if path is not None else "motion"
    try:
        return _Reader(_decode(text), strict, path, name).read()
    except BvhError:
        raise
    except MemoryError:
        raise BvhError("the file is too large to read into memory", path=path) from None
    except Exception as exc:  # noqa: BLE001 - the contract is BvhError or a Motion
        # Not reached on any input the fuzz tests have found; if it ever is, the caller
        # still gets a BvhError, and the words "internal error" make the fuzz test fail.
        raise BvhError(
            f"internal error while reading ({type(exc).__name__}: {exc})", path=path
        ) from exc


def _decode(text: str | bytes) -> str:
    if isinstance(text, (bytes, bytearray, memoryview)):
        raw = bytes(text)
        if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
            try:
                return _decode(raw.decode("utf-16"))
            except UnicodeDecodeError:
                pass
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            # Old exporters write Latin-1 joint names; every byte decodes in Latin-1.
            text = raw.decode("latin-1")
    if text.startswith("\ufeff"):
        text = text[1:]
    # CR, LF, CRLF and mixtures of them all end a line.
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


@dataclass
class _Header:
    names: list[str]
    parents: list[int]
    offsets: list[tuple[float, float, float]]
    end_sites: list[bool]
    channels: list[tuple[str, ...]]
    frames: int
    frames_pos: int
    frame_time: float
    body: int  # where the motion rows start


def _fast_header(text: str) -> _Header | None:
    """The hierarchy and MOTION header of a file laid out one statement a line (what
    every exporter writes), in one pass over its lines, with the same checks and results
    as _Reader; None as soon as anything is laid out otherwise or wrong, and _Reader,
    which tracks every token's position, reads it again and says where. Reading the
    header token by token was most of the fixed cost of a small file."""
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
            if not (_NUMBER.match(x) and _NUMBER.match(y) and _NUMBER.match(z)):
                return None
            xyz = (float(x), float(y), float(z))
            if not math.isfinite(xyz[0] + xyz[1] + xyz[2]):
                return None
            offsets[stack[-1][0]] = xyz
            stack[-1][1] = 1
        elif key == "CHANNELS":
            if not stack or stack[-1][2] or len(words) < 2 or not _INT.match(words[1]):
                return None
            n = int(words[1])
            if n > 6 or len(words) != 2 + n:
                return None
            chans = tuple([_CANONICAL_CHANNELS.get(w.lower(), "") for w in words[2:]])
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
    if not _INT.match(frames_line[1]) or not _NUMBER.match(time_line[2]):
        return None
    frame_time = float(time_line[2])
    if not (math.isfinite(frame_time) and frame_time > 0):
        return None
    frames_pos = motion + 1 + len(lines[0]) + 1 + lines[1].index(frames_line[1])
    time_start = motion + 1 + len(lines[0]) + 1 + len(lines[1]) + 1
    # the body starts right after the frame time, as _Reader leaves it
    body = time_start + lines[2].index(time_line[2], lines[2].upper().index("TIME:") + 5)
    body += len(time_line[2])
    return _Header(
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


class _Reader:
    def __init__(
        self, text: str, strict: bool, path: str | os.PathLike[str] | None, name: str
    ) -> None:
        self.text = text
        self.strict = strict
        self.path = path
        self.name = name
        self.tokens = _TOKEN.finditer(text)
        self.last_end = 0

    # -- errors and positions

    def where(self, pos: int) -> tuple[int, int]:
        line = self.text.count("\n", 0, pos) + 1
        column = pos - (self.text.rfind("\n", 0, pos) + 1) + 1
        return line, column

    def error(self, message: str, pos: int | None) -> BvhError:
        if pos is None:
            return BvhError(message, path=self.path)
        line, column = self.where(pos)
        return BvhError(message, path=self.path, line=line, column=column)

    def warn(self, message: str, pos: int) -> None:
        line, column = self.where(pos)
        where = f"{self.path or '<string>'}, line {line}"
        warnings.warn(f"{where}: {message}", BvhWarning, stacklevel=4)

    # -- tokens

    def next(self, expected: str) -> tuple[str, int]:
        m = next(self.tokens, None)
        if m is None:
            raise self.error(f"the file ends early: expected {expected}", len(self.text))
        self.last_end = m.end()
        return m.group(), m.start()

    def rest_of_line(self) -> tuple[list[str], int]:
        """The tokens left on the current line (after the last one read)."""
        stop = self.text.find("\n", self.last_end)
        if stop < 0:
            stop = len(self.text)
        segment = self.text[self.last_end : stop]
        start = self.last_end
        self.tokens = _TOKEN.finditer(self.text, stop)
        self.last_end = stop
        return segment.split(), start

    def number(self, what: str) -> float:
        tok, pos = self.next(what)
        if not _NUMBER.match(tok):
            raise self.error(f"expected {what}, found {tok!r}", pos)
        value = float(tok)
        if not np.isfinite(value):
            raise self.error(f"{what} is out of range: {tok!r}", pos)
        return value

    def keyword(self, expected: str, what: str) -> int:
        tok, pos = self.next(what)
        if tok.upper() != expected.upper():
            raise self.error(f"expected {what}, found {tok!r}", pos)
        return pos

    # -- HIERARCHY

    def read(self) -> Motion:
        fast = _fast_header(self.text)
        if fast is not None:
            self.last_end = fast.body
            values = self.motion_block(
                sum(len(c) for c in fast.channels), fast.frames, fast.frames_pos
            )
            return Motion(
                name=self.name,
                joint_names=fast.names,
                parents=np.array(fast.parents, dtype=np.int64),
                offsets=np.array(fast.offsets, dtype=np.float64).reshape(-1, 3),
                is_end_site=np.array(fast.end_sites, dtype=bool),
                channels=fast.channels,
                frame_time=fast.frame_time,
                values=values,
            )
        tok, pos = self.next("HIERARCHY")
        if tok.upper() != "HIERARCHY":
            raise self.error(f"expected HIERARCHY at the start of a BVH file, found {tok!r}", pos)
        names: list[str] = []
        parents: list[int] = []
        offsets: list[tuple[float, float, float]] = []
        end_sites: list[bool] = []
        channels: list[tuple[str, ...]] = []

        tok, pos = self.next("ROOT")
        if tok.upper() != "ROOT":
            raise self.error(f"expected ROOT after HIERARCHY, found {tok!r}", pos)
        while True:
            self.joint_block(pos, names, parents, offsets, end_sites, channels)
            tok, pos = self.next("ROOT or MOTION")
            key = tok.upper()
            if key == "MOTION":
                break
            if key != "ROOT":
                raise self.error(f"expected ROOT or MOTION after a skeleton, found {tok!r}", pos)

        frames, frames_pos = self.frames_header()
        frame_time = self.frame_time_header()
        values = self.motion_block(sum(len(c) for c in channels), frames, frames_pos)
        return Motion(
            name=self.name,
            joint_names=names,
            parents=np.array(parents, dtype=np.int64),
            offsets=np.array(offsets, dtype=np.float64).reshape(-1, 3),
            is_end_site=np.array(end_sites, dtype=bool),
            channels=channels,
            frame_time=frame_time,
            values=values,
        )

    def joint_name(self, keyword: str, pos: int) -> str:
        words, start = self.rest_of_line()
        brace = False
        if words and words[-1].endswith("{"):
            # `JOINT Name {` on one line: keep the brace for the block.
            words[-1] = words[-1][:-1]
            if not words[-1]:
                words.pop()
            brace = True
        if not words:
            raise self.error(f"expected a joint name after {keyword}", start)
        self.pending_brace = brace
        return " ".join(words)

    def open_brace(self, what: str) -> None:
        if getattr(self, "pending_brace", False):
            self.pending_brace = False
            return
        tok, pos = self.next(f"'{{' to open {what}")
        if tok != "{":
            raise self.error(f"expected '{{' to open {what}, found {tok!r}", pos)

    def joint_block(
        self,
        root_pos: int,
        names: list[str],
        parents: list[int],
        offsets: list[tuple[float, float, float]],
        end_sites: list[bool],
        channels: list[tuple[str, ...]],
    ) -> None:
        """One ROOT and everything under it, with an explicit stack (no recursion)."""

        def new_joint(name: str, parent: int, end_site: bool) -> int:
            names.append(name)
            parents.append(parent)
            offsets.append((0.0, 0.0, 0.0))
            end_sites.append(end_site)
            channels.append(())
            return len(names) - 1

        name = self.joint_name("ROOT", root_pos)
        self.open_brace(f"ROOT {name}")
        # Per open block: joint index, has OFFSET, has CHANNELS, opening position.
        stack: list[list[int]] = [[new_joint(name, -1, False), 0, 0, root_pos]]
        while stack:
            top = stack[-1]
            j = top[0]
            end_site = end_sites[j]
            what = f"End Site of {names[parents[j]]}" if end_site else f"joint {names[j]}"
            tok, pos = self.next(f"OFFSET, CHANNELS, JOINT, End Site or '}}' in {what}")
            key = tok.upper()
            if key == "OFFSET":
                if top[1]:
                    raise self.error(f"a second OFFSET in {what}", pos)
                offsets[j] = (
                    self.number("the OFFSET's X value"),
                    self.number("the OFFSET's Y value"),
                    self.number("the OFFSET's Z value"),
                )
                top[1] = 1
            elif key == "CHANNELS" and not end_site:
                if top[2]:
                    raise self.error(f"a second CHANNELS line in {what}", pos)
                channels[j] = self.channel_list(what)
                top[2] = 1
            elif key == "JOINT" and not end_site:
                self.check_complete(top, what, pos)
                child = self.joint_name("JOINT", pos)
                self.open_brace(f"JOINT {child}")
                stack.append([new_joint(child, j, False), 0, 0, pos])
            elif key == "END" and not end_site:
                self.check_complete(top, what, pos)
                site, site_pos = self.next("'Site' after 'End'")
                if site.upper() != "SITE":
                    raise self.error(f"expected 'End Site', found 'End {site}'", site_pos)
                self.pending_brace = False
                self.open_brace(f"the End Site of {names[j]}")
                stack.append([new_joint(f"{names[j]}_End", j, True), 0, 1, pos])
            elif key == "}":
                self.check_complete(top, what, pos)
                stack.pop()
            else:
                allowed = (
                    "OFFSET or '}'" if end_site else "OFFSET, CHANNELS, JOINT, End Site or '}'"
                )
                raise self.error(f"expected {allowed} in {what}, found {tok!r}", pos)

    def check_complete(self, top: list[int], what: str, pos: int) -> None:
        # Point at the joint itself: that is where the missing line belongs.
        if not top[1]:
            raise self.error(f"{what} has no OFFSET (expected OFFSET x y z in its block)", top[3])
        if not top[2]:
            raise self.error(
                f"{what} has no CHANNELS line (expected CHANNELS n ... in its block)", top[3]
            )

    def channel_list(self, what: str) -> tuple[str, ...]:
        tok, pos = self.next("the channel count after CHANNELS")
        if not _INT.match(tok) or int(tok) > 6:
            raise self.error(
                f"expected a channel count from 0 to 6 after CHANNELS, found {tok!r}", pos
            )
        out: list[str] = []
        for _ in range(int(tok)):
            name, cpos = self.next(f"{tok} channel names in {what}")
            canonical = _CANONICAL_CHANNELS.get(name.lower())
            if canonical is None:
                raise self.error(
                    f"expected a channel name (Xposition, Yposition, Zposition, Xrotation, "
                    f"Yrotation or Zrotation), found {name!r}",
                    cpos,
                )
            if canonical in out:
                raise self.error(f"channel {name} is listed twice in {what}", cpos)
            out.append(canonical)
        return tuple(out)

    # -- MOTION header

    def frames_header(self) -> tuple[int, int]:
        tok, pos = self.next("'Frames:'")
        key = tok.upper()
        if key == "FRAMES:":
            tok, vpos = self.next("the frame count after 'Frames:'")
        elif key.startswith("FRAMES:"):
            tok, vpos = tok[7:], pos + 7
        elif key == "FRAMES":
            colon, cpos = self.next("':' after 'Frames'")
            if colon == ":":
                tok, vpos = self.next("the frame count after 'Frames:'")
            elif colon.startswith(":"):
                tok, vpos = colon[1:], cpos + 1
            else:
                raise self.error(f"expected 'Frames:', found 'Frames {colon}'", cpos)
        else:
            raise self.error(f"expected 'Frames:' after MOTION, found {tok!r}", pos)
        if not _INT.match(tok):
            raise self.error(
                f"expected a whole number of frames (at most 12 digits), found {tok!r}", vpos
            )
        return int(tok), vpos

    def frame_time_header(self) -> float:
        tok, pos = self.next("'Frame Time:'")
        if tok.upper() != "FRAME":
            raise self.error(f"expected 'Frame Time:' after the frame count, found {tok!r}", pos)
        tok, pos = self.next("'Time:' after 'Frame'")
        key = tok.upper()
        if key == "TIME:":
            tok, vpos = self.next("the frame time in seconds")
        elif key.startswith("TIME:"):
            tok, vpos = tok[5:], pos + 5
        elif key == "TIME":
            colon, cpos = self.next("':' after 'Frame Time'")
            if colon == ":":
                tok, vpos = self.next("the frame time in seconds")
            elif colon.startswith(":"):
                tok, vpos = colon[1:], cpos + 1
            else:
                raise self.error(f"expected 'Frame Time:', found 'Time {colon}'", cpos)
        else:
            raise self.error(f"expected 'Frame Time:', found 'Frame {tok}'", pos)
        if not _NUMBER.match(tok):
            raise self.error(f"expected the frame time in seconds, found {tok!r}", vpos)
        value = float(tok)
        if not (np.isfinite(value) and value > 0):
            if self.strict:
                raise self.error(f"the frame time must be a positive number, found {tok!r}", vpos)
            self.warn(f"frame time {tok!r} is not positive; using 1/30 s", vpos)
            value = 1.0 / 30.0
        return value

    # -- MOTION data

    def motion_block(self, num_channels: int, frames: int, frames_pos: int) -> np.ndarray:
        start = self.last_end
        body = self.text[start:]
        first_line = self.text.count("\n", 0, start) + 1
        if num_channels == 0:
            if body.strip():
                m = _TOKEN.search(body)
                assert m is not None
                raise self.error(
                    "the skeleton has no channels, so no motion data was expected",
                    start + m.start(),
                )
            return np.zeros((frames, 0))
        values = _bulk(body, num_channels, frames)
        if values is not None and (len(values) == frames):
            return values
        return self.scan_rows(body, start, first_line, num_channels, frames, frames_pos)

    def scan_rows(
        self,
        body: str,
        start: int,
        first_line: int,
        num_channels: int,
        frames: int,
        frames_pos: int,
    ) -> np.ndarray:
        """Find the first bad row; raise (strict) or keep the rows before it (non-strict)."""
        lines = body.split("\n")
        good = 0  # complete, valid rows
        problem: tuple[str, int] | None = None  # message, offset in text
        offset = start
        tail_pos = start
        for line in lines:
            line_start = offset
            offset += len(line) + 1
            matches = list(_TOKEN.finditer(line))
            if not matches:
                continue
            tail_pos = line_start + matches[-1].end()
            if len(matches) != num_channels:
                if len(matches) < num_channels:
                    msg = f"expected {num_channels} values in this row, found {len(matches)}"
                    pos = line_start + matches[-1].end()
                else:
                    msg = (
                        f"expected {num_channels} values in this row, found "
                        f"{len(matches)}: the extra values start here"
                    )
                    pos = line_start + matches[num_channels].start()
                problem = (msg, pos)
                break
            bad = None
            for m in matches:
                tok = m.group()
                if not _NUMBER.match(tok):
                    bad = (f"expected a number, found {tok!r}", line_start + m.start())
                    break
                if not np.isfinite(float(tok)):
                    bad = (
                        f"the value {tok!r} is out of range (not a finite number)",
                        line_start + m.start(),
                    )
                    break
            if bad is not None:
                problem = bad
                break
            good += 1
        if problem is None and good == frames:
            # The bulk path refused something the scan accepts: cannot happen, but the
            # scan is the reference, so trust it.
            return _convert_rows(body, good, num_channels)
        if problem is not None and good < frames:
            if self.strict:
                raise self.error(problem[0], problem[1])
            self.warn(
                f"{problem[0]}; keeping the {good} complete rows before it (Frames: says {frames})",
                problem[1],
            )
        elif good != frames or problem is not None:
            if self.strict:
                if good < frames:
                    raise self.error(
                        f"the data ends after {good} rows but 'Frames:' says {frames}",
                        tail_pos,
                    )
                # More rows than Frames: point at the first extra one.
                pos = self._row_start(body, start, frames)
                raise self.error(
                    f"'Frames:' says {frames} but there are more rows; the first extra row "
                    f"starts here",
                    pos,
                )
            self.warn(
                f"'Frames:' says {frames} but {good} complete rows were read; keeping {good}",
                frames_pos,
            )
        return _convert_rows(body, good, num_channels)

    def _row_start(self, body: str, start: int, index: int) -> int:
        offset = start
        seen = 0
        for line in body.split("\n"):
            if line.strip():
                if seen == index:
                    return offset + (len(line) - len(line.lstrip()))
                seen += 1
            offset += len(line) + 1
        return start + len(body)


#: pandas builds one block per column before it hands back one array, a cost that grows
#: with the columns and not the rows: below this many rows per column loadtxt, whose
#: cost is per value, is the faster reader (benchmarks/bvh.py, small files).
PANDAS_MIN_ROWS_PER_COLUMN = 20.0


def _bulk(body: str, num_channels: int, frames: int = 0) -> np.ndarray | None:
    """All rows at once, or None when anything looks off (the row scan then explains).

    pandas' C tokenizer reads the numbers of a long file about twice as fast as numpy's
    loadtxt, with the same values (tested on every shared file); a short wide file (a
    few hundred frames with 6 channels on every joint) goes to loadtxt first, for which
    pandas' fixed per-column cost was 2-10x the whole parse. Whatever one reader does
    not take cleanly goes to the other; loadtxt checks that every non-blank row has the
    same number of values and accepts exactly the numbers _NUMBER does, plus nan/inf,
    which the finite check below catches.
    """
    try:
        raw = body.encode("ascii")
    except UnicodeEncodeError:
        return None
    if not raw.strip():
        return np.zeros((0, num_channels))
    if len(raw.lstrip().split(b"\n", 1)[0].split()) != num_channels:
        # A first row of the wrong width: the row scan says where. (pandas would build
        # a column per value first: minutes for a row of 60,000 values.)
        return None
    readers = (_read_pandas, _read_loadtxt)
    if frames < PANDAS_MIN_ROWS_PER_COLUMN * num_channels:
        readers = (_read_loadtxt, _read_pandas)
    for read in readers:
        values = read(raw)
        if values is not None and values.ndim == 2 and values.shape[1] == num_channels:
            if np.isfinite(values).all():
                return values
    return None


def _read_pandas(raw: bytes) -> np.ndarray | None:
    try:
        import pandas as pd
    except ImportError:  # optional: loadtxt does the same, slower
        return None
    try:
        frame = pd.read_csv(
            io.BytesIO(raw),
            sep=r"\s+",
            header=None,
            dtype=np.float64,
            engine="c",
            na_filter=False,  # "nan", "NA", "" are errors here, not missing values
            comment=None,
            skip_blank_lines=True,
        )
    except Exception:  # noqa: BLE001 - anything odd is loadtxt's (and the row scan's) to judge
        return None
    return np.ascontiguousarray(frame.to_numpy(dtype=np.float64))


def _read_loadtxt(raw: bytes) -> np.ndarray | None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.loadtxt(
                io.BytesIO(raw), dtype=np.float64, comments=None, ndmin=2, encoding=None
            )
    except (ValueError, OverflowError):
        return None


def _convert_rows(body: str, rows: int, num_channels: int) -> np.ndarray:
    tokens = body.split()[: rows * num_channels]
    return np.array(tokens, dtype=np.float64).reshape(rows, num_channels)


# ---------------------------------------------------------------------------- writing


def portable(motion: Motion) -> Motion:
    """The same motion in the channel layout every common reader opens (docs/motion-core.md,
    "Exporting").

    A joint with one or two rotation channels gets three: the missing axes follow in XYZ
    order at 0 degrees, so R = R1 R2 R3 is unchanged (Blender's importer raises KeyError on
    fewer than three). A joint with one or two position channels gets all three, the missing
    ones at the OFFSET component this reader (and bvhio) uses, where Blender would use 0.
    Such a joint's channels are written positions first. Joints with full triples (or none)
    keep their channels and columns as they are, so such files write back exactly.
    """
    channels: list[tuple[str, ...]] = []
    columns: list[np.ndarray] = []
    changed = False
    for j, chans in enumerate(motion.channels):
        start = int(motion.channel_start[j])
        rot = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
        npos = sum(c in POSITION_CHANNELS for c in chans)
        if len(rot) in (0, 3) and npos in (0, 3):
            channels.append(tuple(chans))
            columns.extend(motion.values[:, start + k] for k in range(len(chans)))
            continue
        changed = True
        new = list(POSITION_CHANNELS) if npos else []
        if rot:
            new += [a + "rotation" for a in rot + "".join(a for a in "XYZ" if a not in rot)]
        for c in new:
            if c in chans:
                columns.append(motion.values[:, start + chans.index(c)])
            elif c in POSITION_CHANNELS:
                columns.append(np.full(motion.num_frames, motion.offsets[j, "XYZ".index(c[0])]))
            else:
                columns.append(np.zeros(motion.num_frames))
        channels.append(tuple(new))
    if not changed:
        return motion
    values = np.column_stack(columns) if columns else np.zeros((motion.num_frames, 0))
    return replace(motion, channels=channels, values=values)


def export_text(motion: Motion, *, precision: int = 9) -> str:
    """BVH text for sharing (ExportCandidate, ExportMotion): `dumps` of `portable`."""
    return dumps(portable(motion), precision=precision)


def dumps(motion: Motion, *, precision: int = 9) -> str:
    """BVH text for a Motion: channel orders, End Site offsets and the frame time kept;
    values written with `precision` significant digits (at least 6)."""
    precision = max(int(precision), 6)
    children: list[list[int]] = [[] for _ in range(motion.num_joints)]
    roots: list[int] = []
    for j, p in enumerate(motion.parents.tolist()):
        (roots if p < 0 else children[p]).append(j)
    out = ["HIERARCHY"]
    order: list[int] = []  # joints in the order their channels are written
    # Explicit stack: (joint, depth, closing?)
    stack: list[tuple[int, int, bool]] = [(r, 0, False) for r in reversed(roots)]
    while stack:
        j, depth, closing = stack.pop()
        pad = "\t" * depth
        if closing:
            out.append(f"{pad}}}")
            continue
        end_site = bool(motion.is_end_site[j]) and not children[j] and not motion.channels[j]
        if end_site:
            out.append(f"{pad}End Site")
        else:
            keyword = "ROOT" if motion.parents[j] < 0 else "JOINT"
            out.append(f"{pad}{keyword} {_clean_name(motion.joint_names[j], j)}")
        out.append(f"{pad}{{")
        x, y, z = (_fmt(v, precision) for v in motion.offsets[j])
        out.append(f"{pad}\tOFFSET {x} {y} {z}")
        if not end_site:
            chans = motion.channels[j]
            out.append(f"{pad}\tCHANNELS {len(chans)}" + "".join(f" {c}" for c in chans))
            order.append(j)
        stack.append((j, depth, True))
        for c in reversed(children[j]):
            stack.append((c, depth + 1, False))
    out.append("MOTION")
    out.append(f"Frames: {motion.num_frames}")
    out.append(f"Frame Time: {_fmt(motion.frame_time, 17)}")
    columns = np.concatenate(
        [np.arange(len(motion.channels[j])) + motion.channel_start[j] for j in order]
        + [np.zeros(0, dtype=np.int64)]
    ).astype(np.int64)
    values = motion.values[:, columns] if len(columns) else motion.values[:, :0]
    row = " ".join([f"%.{precision}g"] * values.shape[1])
    out.extend(row % tuple(r) for r in values.tolist())
    return "\n".join(out) + "\n"


def dump(motion: Motion, path: str | os.PathLike[str], *, precision: int = 9) -> None:
    Path(path).write_text(dumps(motion, precision=precision), encoding="utf-8", newline="\n")


def _fmt(value: float, precision: int) -> str:
    text = repr(float(value)) if precision >= 17 else f"{float(value):.{precision}g}"
    return text


def _clean_name(name: str, index: int) -> str:
    words = str(name).split()
    cleaned = " ".join(words).rstrip("{}").strip()
    return cleaned or f"joint{index}"
