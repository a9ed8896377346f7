"""Every check of the reader is linear in its input: adversarial files cost time per byte.

A hostile upload is a valid file with one slot blown up: a run of digits ended by a bad
character (what made the old number check quadratic: 30,000 digits took 21 s), digits
with a dot or an exponent, a line of blanks, a line of many values, a long name, deep
nesting, many braces. Each is read by the upload path's header scan and by the reader
(which may refuse it: that is fine, slowly is not), and the CPU time must stay within a
fixed cost plus a per-byte cost far above a linear reader's and far below a quadratic
one's at these sizes.
"""

from __future__ import annotations

import time
import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iec_motion import bvh
from iec_motion.service import limits

#: A linear reader takes well under 1 us a byte here; a quadratic check on 20,000 bytes
#: took seconds. Generous, so a loaded CI machine does not fail it.
FIXED_S = 0.3
PER_BYTE_S = 5e-6

TEMPLATE = (
    "HIERARCHY\nROOT {name}\n{{\nOFFSET {offset} 0 0\nCHANNELS {count} Xposition Yposition "
    "Zposition\n{nest}End Site\n{{\nOFFSET 0 1 0\n}}\n{close}}}\nMOTION\nFrames: {frames}\n"
    "Frame Time: {time}\n{row}\n"
)
DEFAULTS = {
    "name": "hips",
    "offset": "0",
    "count": "3",
    "nest": "",
    "close": "",
    "frames": "1",
    "time": "0.1",
    "row": "1 2 3",
}


def payload(kind: str, n: int, tail: str) -> str:
    digits = "7" * n
    return {
        "digits": digits + tail,
        "dot": digits + "." + digits[: n // 2] + tail,
        "exponent": "1e" + digits + tail,
        "signs": "-" + "." + digits + tail,
        "blanks": "1" + " " * n + tail,
        "values": "1 " * (n // 2) + tail,
        "name": "j" * n + tail,
    }[kind]


SLOTS = ["name", "offset", "count", "frames", "time", "row", "nest"]
KINDS = ["digits", "dot", "exponent", "signs", "blanks", "values", "name"]
TAILS = ["x", "", ".", "e", "+", "{", " 1"]


def hostile(slot: str, kind: str, tail: str, n: int) -> str:
    """The template with one slot blown up to about n bytes ("nest": n/40 open joints,
    closed fully, all but one, or not at all, by `tail`'s index)."""
    fields = dict(DEFAULTS)
    if slot == "nest":
        depth = n // 40
        fields["nest"] = "JOINT j\n{\nOFFSET 0 0 0\nCHANNELS 0\n" * depth
        fields["close"] = "}\n" * [depth, depth - 1, 0][TAILS.index(tail) % 3]
    else:
        fields[slot] = payload(kind, n, tail)
    return TEMPLATE.format(**fields)


def cpu_seconds(text: str) -> float:
    data = text.encode()
    start = time.process_time()
    limits.scan_header(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", bvh.BvhWarning)
        try:
            bvh.loads(data, strict=True)
        except bvh.BvhError as exc:
            assert "internal error" not in str(exc)
    return time.process_time() - start


@settings(
    max_examples=40,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    st.sampled_from(SLOTS),
    st.sampled_from(KINDS),
    st.sampled_from(TAILS),
    st.integers(20_000, 120_000),
)
def test_time_per_byte_is_bounded(slot: str, kind: str, tail: str, n: int) -> None:
    text = hostile(slot, kind, tail, n)
    spent = cpu_seconds(text)
    assert spent < FIXED_S + PER_BYTE_S * len(text), f"{spent:.2f} s for {len(text)} bytes"


def test_the_old_quadratic_case_is_refused_fast() -> None:
    """30,000 digits and a letter in a row: refused with a line number, in milliseconds."""
    pytest.importorskip("pandas")  # imported by the reader on first use: not timed here
    text = TEMPLATE.format(**{**DEFAULTS, "row": "1 2 " + "7" * 30_000 + "x"})
    start = time.process_time()
    try:
        bvh.loads(text)
    except bvh.BvhError as exc:
        assert exc.line == 14 and exc.column == 5
    else:
        raise AssertionError("a row with a bad number was accepted")
    assert time.process_time() - start < FIXED_S
