"""The BVH reader and writer on the real files and on the quirks they show."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from mocap import FILES, MANIFEST, MOCAP, rel

from iec_motion import bvh
from iec_motion.bvh import BvhError, BvhWarning, header, reader, rows

# ------------------------------------------------------------- an independent reference


def _axis_matrix(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices about one axis, written out by hand (not from rotations.py)."""
    r = np.deg2rad(degrees)
    c, s = np.cos(r), np.sin(r)
    one, zero = np.ones_like(r), np.zeros_like(r)
    if axis == "X":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "Y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def reference_positions(text: str) -> np.ndarray:
    """World positions by the book: a tiny reader of its own (whitespace tokens, a joint
    stack), then per joint M = M_parent @ T(offset or position channels) @ R1 @ R2 @ R3."""
    tokens = text.split()
    i = tokens.index("MOTION")
    head, rest = tokens[:i], tokens[i:]
    parents, offsets, chans, stack = [], [], [], []
    k = 0
    while k < len(head):
        t = head[k]
        if t in ("ROOT", "JOINT") or (t == "End" and head[k + 1] == "Site"):
            parents.append(stack[-1] if stack else -1)
            chans.append([])
            offsets.append(None)
            k += 2
            continue
        if t == "{":
            stack.append(len(parents) - 1)
        elif t == "}":
            stack.pop()
        elif t == "OFFSET":
            offsets[-1 if not stack else stack[-1]] = [float(v) for v in head[k + 1 : k + 4]]
            k += 3
        elif t == "CHANNELS":
            n = int(head[k + 1])
            chans[stack[-1]] = head[k + 2 : k + 2 + n]
            k += 1 + n
        k += 1
    frames = int(rest[2])
    data = np.array(rest[6:], dtype=float).reshape(frames, -1)
    world = []
    col = 0
    for j, p in enumerate(parents):
        t = np.broadcast_to(np.array(offsets[j], dtype=float), (frames, 3)).copy()
        r = np.broadcast_to(np.eye(3), (frames, 3, 3)).copy()
        for c in chans[j]:
            if c.endswith("position"):
                t[:, "XYZ".index(c[0])] = data[:, col]
            else:
                r = r @ _axis_matrix(c[0], data[:, col])
            col += 1
        m = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
        m[:, :3, :3] = r
        m[:, :3, 3] = t
        world.append(m if p < 0 else world[p] @ m)
    return np.stack([w[:, :3, 3] for w in world], axis=1)


# ------------------------------------------------------------------- the real files


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_every_shared_file_loads_as_the_manifest_says(path: Path) -> None:
    m = bvh.load(path)
    info = MANIFEST[rel(path)]
    assert m.num_frames == info["frames"]
    assert m.num_joints == info["joints"] + info["end_sites"]
    assert int(m.is_end_site.sum()) == info["end_sites"]
    assert m.num_channels == info["channels"]
    # The frame time as written, not rounded to an fps.
    assert m.frame_time == float(info["frame_time"])
    orders: dict[str, int] = {}
    for j in range(m.num_joints):
        if not m.is_end_site[j]:
            orders[m.rotation_order(j)] = orders.get(m.rotation_order(j), 0) + 1
    assert orders == info["rot_orders"]
    assert m.name == path.stem


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_positions_match_an_independent_computation(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    m = bvh.loads(text)
    expected = reference_positions(text.replace("\r", ""))
    np.testing.assert_allclose(
        m.positions(), expected, atol=1e-8 * max(1.0, np.abs(expected).max())
    )


def test_positions_match_bvhio() -> None:
    bvhio = pytest.importorskip("bvhio")
    path = MOCAP / "cmu" / "max" / "jumping_jacks_30fps.bvh"
    m = bvh.load(path)
    root = bvhio.readAsHierarchy(str(path))
    layout = [joint for joint, _, _ in root.layout()]
    ours = [m.joint_index(j.Name) for j in layout]  # bvhio drops End Sites
    positions = m.positions()
    for frame in (0, 17, m.num_frames - 1):
        root.loadPose(frame)
        theirs = np.array([list(j.PositionWorld) for j in layout])
        np.testing.assert_allclose(positions[frame, ours], theirs, atol=1e-3)


def test_per_joint_euler_orders_are_kept() -> None:
    m = bvh.load(MOCAP / "cmu" / "max" / "131_01.bvh")
    assert m.rotation_order(m.joint_index("Hips")) == "ZYX"
    assert m.rotation_order(m.joint_index("LeftShoulder")) == "ZXY"
    f = bvh.load(MOCAP / "fair" / "dab.bvh")
    assert sorted({f.rotation_order(j) for j in range(f.num_joints)} - {""}) == ["XYZ", "YXZ"]


def test_end_sites_are_joints_with_their_offsets() -> None:
    m = bvh.load(MOCAP / "cmu" / "mb" / "01_01.bvh")
    j = m.joint_names.index("LeftToeBase_End")
    assert m.is_end_site[j] and m.channels[j] == ()
    assert m.joint_names[m.parents[j]] == "LeftToeBase"
    np.testing.assert_allclose(m.offsets[j], [0.0, -0.0, 1.18966])


# --------------------------------------------------------------------- synthetic texts


def clip(
    frames_line: str = "Frames: 2",
    time_line: str = "Frame Time: 0.0333333",
    rows: str = "1 2 3 10 20 30 5 6 7\n4 5 6 11 21 31 8 9 10\n",
    root: str = "Hips",
) -> str:
    return (
        "HIERARCHY\n"
        f"ROOT {root}\n"
        "{\n"
        "\tOFFSET 0 0 0\n"
        "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        "\tJOINT Spine\n"
        "\t{\n"
        "\t\tOFFSET 0 1.5 0\n"
        "\t\tCHANNELS 3 Yrotation Xrotation Zrotation\n"
        "\t\tEnd Site\n"
        "\t\t{\n"
        "\t\t\tOFFSET 0 2 0\n"
        "\t\t}\n"
        "\t}\n"
        "}\n"
        "MOTION\n"
        f"{frames_line}\n"
        f"{time_line}\n"
        f"{rows}"
    )


def test_a_small_clip_reads_exactly() -> None:
    m = bvh.loads(clip())
    assert m.joint_names == ["Hips", "Spine", "Spine_End"]
    assert m.parents.tolist() == [-1, 0, 1]
    assert m.channels[0] == (
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Xrotation",
        "Yrotation",
    )
    assert m.rotation_order(1) == "YXZ"
    assert m.values.shape == (2, 9)
    assert m.values[1, 8] == 10.0
    assert m.frame_time == 0.0333333


@pytest.mark.parametrize(
    "time_line, expected",
    [
        ("Frame Time: .0083333", 0.0083333),
        ("Frame Time: 8.333333e-003", 8.333333e-3),
        ("Frame Time:\t0.00833333", 0.00833333),
        ("Frame Time:0.041667", 0.041667),
        ("Frame Time : 0.5", 0.5),
        ("frame time: 0.25", 0.25),
    ],
)
def test_frame_time_spellings(time_line: str, expected: float) -> None:
    assert bvh.loads(clip(time_line=time_line)).frame_time == expected


@pytest.mark.parametrize("frames_line", ["Frames: 2", "Frames:\t2", "Frames:2", "Frames :  2"])
def test_frames_spellings(frames_line: str) -> None:
    assert bvh.loads(clip(frames_line=frames_line)).num_frames == 2


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_line_endings_and_mixtures(newline: str) -> None:
    base = bvh.loads(clip())
    text = clip().replace("\n", newline)
    assert np.array_equal(bvh.loads(text).values, base.values)
    # Mixed: alternate endings line by line, with no newline at the very end.
    lines = clip().split("\n")
    mixed = "".join(
        line + ("\r\n" if i % 3 == 0 else "\n" if i % 3 == 1 else "\r")
        for i, line in enumerate(lines[:-1])
    ).rstrip("\r\n")
    m = bvh.loads(mixed)
    assert np.array_equal(m.values, base.values)


def test_whitespace_tabs_trailing_spaces_blank_lines_and_exponents() -> None:
    rows = "\t1 2   3 1.0e1 2E+1 30 5 6\t7 \t\n\n  4e0 5 6 11 21 31 8 9 1.0e+01   \n\n"
    text = clip(rows=rows).replace(
        "Zrotation Xrotation Yrotation", "Zrotation Xrotation Yrotation  "
    )
    m = bvh.loads(text)
    assert m.values.shape == (2, 9)
    assert m.values[0, 3] == 10.0 and m.values[1, 8] == 10.0


@pytest.mark.parametrize("name", ["mixamorig:Hips", "Bip01.Pelvis", "left-hip", "Root Node"])
def test_joint_names_with_punctuation(name: str) -> None:
    assert bvh.loads(clip(root=name)).joint_names[0] == name


def test_brace_on_the_joint_line() -> None:
    text = clip().replace("ROOT Hips\n{", "ROOT Hips {").replace("JOINT Spine\n\t{", "JOINT Spine{")
    m = bvh.loads(text)
    assert m.joint_names[:2] == ["Hips", "Spine"]


def test_several_roots() -> None:
    text = clip()
    hierarchy, motion = text.split("MOTION\n")
    second = hierarchy.split("HIERARCHY\n")[1].replace("Hips", "Other").replace("Spine", "Arm")
    rows = "1 2 3 10 20 30 5 6 7 0 0 0 0 0 0 1 1 1\n" * 2
    m = bvh.loads(hierarchy + second + "MOTION\nFrames: 2\nFrame Time: 0.1\n" + rows)
    assert m.parents.tolist() == [-1, 0, 1, -1, 3, 4]
    assert m.joint_names[3] == "Other"
    assert m.positions().shape == (2, 6, 3)


def test_all_joints_with_six_channels_replace_offset() -> None:
    text = clip().replace(
        "CHANNELS 3 Yrotation Xrotation Zrotation",
        "CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation",
    )
    rows = "0 0 0 0 0 0 7 8 9 0 0 0\n"
    m = bvh.loads(
        text.replace("Frames: 2", "Frames: 1").split("Frame Time: 0.0333333\n")[0]
        + "Frame Time: 0.0333333\n"
        + rows
    )
    # The Spine's position channels (7, 8, 9), not its OFFSET (0, 1.5, 0).
    np.testing.assert_allclose(m.positions()[0, 1], [7.0, 8.0, 9.0])


def test_partial_channel_sets() -> None:
    text = clip().replace("CHANNELS 3 Yrotation Xrotation Zrotation", "CHANNELS 1 Zrotation")
    m = bvh.loads(text.split("MOTION")[0] + "MOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0 0 0 0 90\n")
    assert m.channels[1] == ("Zrotation",)
    # Spine turned 90 degrees about Z: its End Site (0, 2, 0) lands at (-2, 0, 0) from it.
    np.testing.assert_allclose(
        m.positions()[0, 2] - m.positions()[0, 1], [-2.0, 0.0, 0.0], atol=1e-12
    )


def test_zero_frames() -> None:
    m = bvh.loads(clip(frames_line="Frames: 0", rows=""))
    assert m.num_frames == 0 and m.values.shape == (0, 9)


def test_bytes_bom_and_latin1() -> None:
    text = "\ufeff" + clip(root="Hüfte")
    assert bvh.loads(text.encode("utf-8")).joint_names[0] == "Hüfte"
    assert bvh.loads(text[1:].encode("latin-1")).joint_names[0] == "Hüfte"


# ------------------------------------------------------------- strict and non-strict


def test_more_rows_than_frames() -> None:
    text = clip(frames_line="Frames: 1")
    with pytest.raises(BvhError) as err:
        bvh.loads(text)
    assert err.value.line == 20 and err.value.column == 1
    assert "Frames:" in str(err.value)
    with pytest.warns(BvhWarning):
        m = bvh.loads(text, strict=False)
    assert m.num_frames == 2  # the complete rows are kept


def test_fewer_rows_than_frames() -> None:
    text = clip(frames_line="Frames: 3")
    with pytest.raises(BvhError) as err:
        bvh.loads(text)
    assert (err.value.line, err.value.column) == (20, 22)
    assert "ends after 2 rows" in str(err.value)
    with pytest.warns(BvhWarning):
        assert bvh.loads(text, strict=False).num_frames == 2


def test_truncated_last_row() -> None:
    text = clip(rows="1 2 3 10 20 30 5 6 7\n4 5 6 11 2")
    with pytest.raises(BvhError) as err:
        bvh.loads(text)
    assert (err.value.line, err.value.column) == (20, 11)
    assert "expected 9 values in this row, found 5" in str(err.value)
    with pytest.warns(BvhWarning):
        m = bvh.loads(text, strict=False)
    assert m.num_frames == 1 and m.values[0, 8] == 7.0


def test_too_many_values_in_a_row() -> None:
    text = clip(rows="1 2 3 10 20 30 5 6 7 99\n4 5 6 11 21 31 8 9 10\n")
    with pytest.raises(BvhError) as err:
        bvh.loads(text)
    assert (err.value.line, err.value.column) == (19, 22)
    assert "extra values" in str(err.value)


@pytest.mark.parametrize("bad", ["nan", "inf", "-Infinity", "1e999", "NaN"])
def test_non_finite_values_are_rejected(bad: str) -> None:
    text = clip(rows=f"1 2 3 10 20 30 5 6 7\n4 5 {bad} 11 21 31 8 9 10\n")
    with pytest.raises(BvhError) as err:
        bvh.loads(text)
    assert (err.value.line, err.value.column) == (20, 5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BvhWarning)
        assert bvh.loads(text, strict=False).num_frames == 1


# ------------------------------------------------------------------ malformed headers


@pytest.mark.parametrize(
    "old, new, line, column, words",
    [
        ("HIERARCHY", "HIERARCHIE", 1, 1, "expected HIERARCHY"),
        ("ROOT Hips", "ROOT", 2, 5, "expected a joint name"),
        (
            "\tOFFSET 0 0 0\n\tCHANNELS 6",
            "\tOFFSET 0 zero 0\n\tCHANNELS 6",
            4,
            11,
            "OFFSET's Y value",
        ),
        ("CHANNELS 6", "CHANNELS 7", 5, 11, "channel count from 0 to 6"),
        ("CHANNELS 3 Yrotation", "CHANNELS 3 Wrotation", 9, 14, "channel name"),
        ("Xrotation Zrotation", "Xrotation Xrotation", 9, 34, "listed twice"),
        ("\t\tEnd Site\n\t\t{", "\t\tEnd Site\n\t\t(", 11, 3, "'{'"),
        ("\t\tEnd Site", "\t\tEnd Sight", 10, 7, "End Site"),
        ("\t\t\tOFFSET 0 2 0", "\t\t\tCHANNELS 0", 12, 4, "OFFSET or '}'"),
        ("MOTION", "MOTOIN", 16, 1, "ROOT or MOTION"),
        ("Frames: 2", "Frames: two", 17, 9, "whole number"),
        ("Frames: 2", "Frame: 2", 17, 1, "'Frames:'"),
        ("Frame Time: 0.0333333", "Frame Time: -1", 18, 13, "positive"),
        ("Frame Time: 0.0333333", "Frame Rate: 30", 18, 7, "Frame Time:"),
        ("\t\tOFFSET 0 1.5 0\n", "", 6, 2, "no OFFSET"),
        ("1 2 3 10", "1 2 3 1O", 19, 7, "expected a number"),
    ],
)
def test_malformed_input_names_the_line_and_column(
    old: str, new: str, line: int, column: int, words: str
) -> None:
    text = clip()
    assert old in text
    with pytest.raises(BvhError) as err:
        bvh.loads(text.replace(old, new, 1), path="x.bvh")
    e = err.value
    assert isinstance(e, ValueError)
    assert (e.line, e.column) == (line, column), str(e)
    assert words in str(e)
    assert str(e).startswith(f"x.bvh, line {line}, column {column}: ")
    assert e.path == "x.bvh"


@pytest.mark.parametrize("cut", [0, 5, 30, 120, 200, 250, 262, 275, 282, 290, 303])
def test_truncated_files_raise_at_the_end(cut: int) -> None:
    text = clip(frames_line="Frames: 2")[:cut]
    with pytest.raises(BvhError) as err:
        bvh.loads(text)
    assert err.value.line is not None


def test_missing_file() -> None:
    with pytest.raises(BvhError) as err:
        bvh.load("/nonexistent/walk.bvh")
    assert err.value.path == "/nonexistent/walk.bvh"


# ------------------------------------------------------------------------- writing


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_round_trip(path: Path) -> None:
    m = bvh.load(path)
    again = bvh.loads(bvh.dumps(m))
    assert again.joint_names == m.joint_names
    assert again.channels == m.channels
    assert again.frame_time == m.frame_time
    np.testing.assert_array_equal(again.parents, m.parents)
    np.testing.assert_allclose(again.offsets, m.offsets, rtol=1e-8, atol=0)
    np.testing.assert_allclose(again.values, m.values, rtol=1e-8, atol=1e-300)
    assert np.array_equal(again.is_end_site, m.is_end_site)


def test_six_significant_digits_at_least() -> None:
    m = bvh.loads(clip())
    m2 = m.with_values(m.values + 1.0 / 3.0)
    back = bvh.loads(bvh.dumps(m2, precision=3))  # clamped to 6
    np.testing.assert_allclose(back.values, m2.values, rtol=5e-6)
    assert not np.allclose(back.values, m2.values, rtol=1e-9)  # it did round


def test_dump_writes_a_file(tmp_path: Path) -> None:
    m = bvh.load(MOCAP / "fair" / "dab.bvh")
    out = tmp_path / "dab_copy.bvh"
    bvh.dump(m, out)
    back = bvh.load(out)
    assert back.name == "dab_copy"
    np.testing.assert_allclose(back.positions(), m.positions(), atol=1e-6)


def test_bvhio_reads_what_we_write(tmp_path: Path) -> None:
    bvhio = pytest.importorskip("bvhio")
    m = bvh.load(MOCAP / "cmu" / "max" / "jumping_jacks_30fps.bvh")
    out = tmp_path / "out.bvh"
    bvh.dump(m, out)
    container = bvhio.readAsBvh(str(out))
    assert container.FrameCount == m.num_frames
    assert abs(container.FrameTime - m.frame_time) < 1e-12
    root = bvhio.readAsHierarchy(str(out))
    layout = [joint for joint, _, _ in root.layout()]
    assert [j.Name for j in layout] == [
        n for n, e in zip(m.joint_names, m.is_end_site, strict=True) if not e
    ]
    root.loadPose(40)
    theirs = np.array([list(j.PositionWorld) for j in layout])
    np.testing.assert_allclose(m.positions()[40, ~m.is_end_site], theirs, atol=1e-3)


def test_writer_reorders_columns_to_the_tree_order() -> None:
    # A Motion whose joints are not in depth-first order still writes a valid file.
    m = bvh.loads(clip())
    from iec_motion.motion import Motion

    odd = Motion(
        name="odd",
        joint_names=["Hips", "Spine", "Other", "Spine_End"],
        parents=np.array([-1, 0, 0, 1]),
        offsets=np.array([[0, 0, 0], [0, 1.5, 0], [1, 0, 0], [0, 2, 0]], dtype=float),
        is_end_site=np.array([False, False, False, True]),
        channels=[m.channels[0], m.channels[1], ("Zrotation",), ()],
        frame_time=0.1,
        values=np.concatenate([m.values, np.full((2, 1), 45.0)], axis=1),
    )
    back = bvh.loads(bvh.dumps(odd))
    assert back.joint_names == ["Hips", "Spine", "Spine_End", "Other"]
    order = [odd.joint_names.index(n) for n in back.joint_names]
    np.testing.assert_allclose(back.positions(), odd.positions()[:, order], atol=1e-9)


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_both_bulk_readers_give_identical_values(path: Path) -> None:
    raw = path.read_bytes().replace(b"\r\n", b"\n")
    block = raw[raw.index(b"\n", raw.index(b"Frame Time")) + 1 :]
    fast = rows.read_pandas(block)
    assert fast is not None, "pandas is a dependency: the fast path must read real files"
    assert np.array_equal(fast, rows.read_loadtxt(block))


@pytest.mark.parametrize(
    "block",
    [b"1 2 3\n4 5\n", b"1 2 3\n4 5 6 7\n", b"1 nan 3\n", b"1 x 3\n", b"1_0 2 3\n", b"0x1 2 3\n"],
)
def test_the_fast_reader_leaves_anything_odd_to_the_checks(block: bytes) -> None:
    assert rows.read_pandas(block) is None


# ------------------------------------------------- the one-statement-a-line fast path


def _same(a: bvh.Motion, b: bvh.Motion) -> None:
    assert a.joint_names == b.joint_names and a.channels == b.channels
    assert np.array_equal(a.parents, b.parents) and np.array_equal(a.is_end_site, b.is_end_site)
    assert np.array_equal(a.offsets, b.offsets) and a.frame_time == b.frame_time
    assert np.array_equal(a.values, b.values)


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_fast_header_reads_every_file_as_the_token_reader(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = path.read_bytes()
    assert header.fast_header(reader.decode(data)) is not None  # exporters' layout
    fast = bvh.loads(data)
    monkeypatch.setattr(reader, "fast_header", lambda text: None)
    _same(fast, bvh.loads(data))


# (old, new, whether the fast path reads it too)
_ODD = {
    "brace on the name's line": ("JOINT Leg\n  {", "JOINT Leg {", True),
    "lower-case keywords": ("End Site", "end site", True),
    "OFFSET over two lines": ("OFFSET 10.0 0.0 -90.0", "OFFSET 10.0\n 0.0 -90.0", False),
    "Frames:3 in one token": ("Frames: 3", "Frames:3", False),
    "two statements a line": ("  }\n}\nMOTION", "  } }\nMOTION", False),
}


@pytest.mark.parametrize("case", sorted(_ODD))
def test_other_layouts_go_to_the_token_reader(case: str) -> None:
    base = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Leg
  {
    OFFSET 10.0 0.0 -90.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 8.0 -80.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333
1 2 3 10 20 30 7 5 6
2 3 4 11 21 31 8 6 7
3 4 5 12 22 32 9 7 8
"""
    old, new, fast = _ODD[case]
    assert old in base
    odd = base.replace(old, new)
    assert header.fast_header(base) is not None
    assert (header.fast_header(odd) is not None) == fast
    _same(bvh.loads(odd), bvh.loads(base))
