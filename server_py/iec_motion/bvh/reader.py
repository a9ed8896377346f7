"""BVH reading: load / loads, and the reader that tracks every token's position.

The HIERARCHY is small: a tokenizer walks it keeping each token's offset, and the line
and column are worked out only when an error needs them. The MOTION block is most of the
file: it is checked and converted in bulk (rows.py), and only when the bulk check finds
something wrong does a row-by-row scan look for the first bad line to name it.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from ..motion import Motion
from .errors import BvhError, BvhWarning
from .header import fast_header
from .rows import bulk, convert_rows
from .tokens import CANONICAL_CHANNELS, INT, NUMBER, TOKEN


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
        return Reader(decode(text), strict, path, name).read()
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


def decode(text: str | bytes) -> str:
    if isinstance(text, (bytes, bytearray, memoryview)):
        raw = bytes(text)
        if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
            try:
                return decode(raw.decode("utf-16"))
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


class Reader:
    def __init__(
        self, text: str, strict: bool, path: str | os.PathLike[str] | None, name: str
    ) -> None:
        self.text = text
        self.strict = strict
        self.path = path
        self.name = name
        self.tokens = TOKEN.finditer(text)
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
        self.tokens = TOKEN.finditer(self.text, stop)
        self.last_end = stop
        return segment.split(), start

    def number(self, what: str) -> float:
        tok, pos = self.next(what)
        if not NUMBER.match(tok):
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
        fast = fast_header(self.text)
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
        if not INT.match(tok) or int(tok) > 6:
            raise self.error(
                f"expected a channel count from 0 to 6 after CHANNELS, found {tok!r}", pos
            )
        out: list[str] = []
        for _ in range(int(tok)):
            name, cpos = self.next(f"{tok} channel names in {what}")
            canonical = CANONICAL_CHANNELS.get(name.lower())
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
        if not INT.match(tok):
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
        if not NUMBER.match(tok):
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
                m = TOKEN.search(body)
                assert m is not None
                raise self.error(
                    "the skeleton has no channels, so no motion data was expected",
                    start + m.start(),
                )
            return np.zeros((frames, 0))
        values = bulk(body, num_channels, frames)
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
            matches = list(TOKEN.finditer(line))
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
                if not NUMBER.match(tok):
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
            return convert_rows(body, good, num_channels)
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
        return convert_rows(body, good, num_channels)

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
