"""BVH writing: dumps / dump, and `portable`, the channel layout every common reader opens."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..motion import POSITION_CHANNELS, ROTATION_CHANNELS, Motion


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
