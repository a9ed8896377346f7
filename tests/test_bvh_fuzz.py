"""Fuzzing the reader: on any input it returns a Motion or raises BvhError.

Two kinds of input: structured mutations of real headers (tokens deleted, duplicated,
swapped or replaced by nasty ones, truncation, line endings changed) and raw random bytes.
Every input that ever made the reader fail is kept under tests/regressions/ and replayed
by test_bvh_regressions.py. CI runs a fixed (derandomised) set of examples; set
IEC_FUZZ_EXAMPLES=5000 and IEC_FUZZ_RANDOM=1 for a longer, exploring campaign.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mocap import MOCAP

from iec_motion import bvh
from iec_motion.bvh import BvhError

REGRESSIONS = Path(__file__).resolve().parent / "regressions"
EXAMPLES = int(os.environ.get("IEC_FUZZ_EXAMPLES", "250"))

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    derandomize=not os.environ.get("IEC_FUZZ_RANDOM"),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _seed_texts() -> list[str]:
    """Real headers with their first few rows: one per skeleton family."""
    out = []
    for rel in ("cmu/mb/02_01.bvh", "cmu/max/131_01.bvh", "cmu/daz/85_02.bvh", "fair/dab.bvh"):
        path = MOCAP / rel
        if not path.exists():
            continue
        text = path.read_bytes().decode("latin-1")
        head, _, rest = text.partition("MOTION")
        lines = rest.splitlines(keepends=True)
        rows = lines[3:6]
        out.append(head + "MOTION\nFrames: 3\n" + lines[2] + "".join(rows))
    if not out:
        out.append(
            "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
            "End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3\n"
        )
    return out


SEEDS = _seed_texts()
NASTY = [
    "{",
    "}",
    "ROOT",
    "JOINT",
    "End",
    "Site",
    "End Site",
    "OFFSET",
    "CHANNELS",
    "MOTION",
    "HIERARCHY",
    "Frames:",
    "Frame",
    "Time:",
    "Frame Time:",
    "0",
    "-1",
    "7",
    "6",
    "3",
    "99999999999999999999999",
    "1e999",
    "-1e-999",
    "nan",
    "inf",
    "-",
    ".",
    "e5",
    "1e",
    "Xrotation",
    "Yposition",
    "zrotation",
    "Wrotation",
    ":",
    "\x00",
    "\ufeff",
    "\u2003",
    "\x1c",
    "\r",
    "\n",
    "\t",
    "",
    "1_0",
    "0x1f",
    "٣",
    "{}",
    "}{",
    "End Site {",
]


def check(data: str | bytes, strict: bool) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            m = bvh.loads(data, strict=strict)
        except BvhError as exc:
            assert "internal error" not in str(exc), str(exc)
            assert exc.line is None or exc.line >= 1
            assert exc.column is None or exc.column >= 1
            return
    # Whatever was read must write and read back to the same numbers.
    assert np.isfinite(m.values).all()
    back = bvh.loads(bvh.dumps(m))
    assert back.num_frames == m.num_frames
    assert back.channels == m.channels
    np.testing.assert_array_equal(back.parents, m.parents)
    np.testing.assert_allclose(back.values, m.values, rtol=1e-8, atol=1e-300)


@st.composite
def mutated(draw: st.DrawFn) -> str:
    text = draw(st.sampled_from(SEEDS))
    sep = draw(st.sampled_from([" ", "\n", "\t"]))
    tokens = text.split(sep)
    for _ in range(draw(st.integers(1, 4))):
        if not tokens:
            break
        i = draw(st.integers(0, len(tokens) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "swap", "replace", "insert", "cut"]))
        if op == "delete":
            del tokens[i]
        elif op == "duplicate":
            tokens.insert(i, tokens[i])
        elif op == "swap":
            k = draw(st.integers(0, len(tokens) - 1))
            tokens[i], tokens[k] = tokens[k], tokens[i]
        elif op == "replace":
            tokens[i] = draw(st.sampled_from(NASTY))
        elif op == "insert":
            tokens.insert(i, draw(st.sampled_from(NASTY) | st.text(max_size=6)))
        else:
            tokens = tokens[: i + 1]
    out = sep.join(tokens)
    ending = draw(st.sampled_from(["keep", "crlf", "cr", "strip"]))
    if ending == "crlf":
        out = out.replace("\n", "\r\n")
    elif ending == "cr":
        out = out.replace("\n", "\r")
    elif ending == "strip":
        out = out.rstrip()
    return out


@FUZZ
@given(text=mutated(), strict=st.booleans())
def test_mutated_real_headers(text: str, strict: bool) -> None:
    check(text, strict)


@FUZZ
@given(data=st.binary(max_size=400), strict=st.booleans())
def test_random_bytes(data: bytes, strict: bool) -> None:
    check(data, strict)


@FUZZ
@given(
    prefix=st.sampled_from(SEEDS).map(lambda t: t[: t.index("MOTION")]),
    body=st.text(alphabet="0123456789 .-+eE\t\n\rnaif", max_size=300),
    strict=st.booleans(),
)
def test_random_motion_blocks(prefix: str, body: str, strict: bool) -> None:
    check(prefix + "MOTION\nFrames: 2\nFrame Time: 0.1\n" + body, strict)


@pytest.mark.parametrize(
    "path",
    sorted(REGRESSIONS.glob("*.bvh")) if REGRESSIONS.is_dir() else [],
    ids=lambda p: p.name,
)
def test_regressions(path: Path) -> None:
    """Inputs that once broke the reader (see tests/regressions/README.md)."""
    data = path.read_bytes()
    check(data, strict=True)
    check(data, strict=False)
