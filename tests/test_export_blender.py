"""Blender (the `bpy` wheel from PyPI, run headless) opens our exports with our joint
positions, and shows why the export rule is what it is: its importer fails on joints with
one or two rotation channels, and puts 0 where a joint lacks a position channel (we and
bvhio take the OFFSET's component).

Slow (a 375 MB wheel into a fresh venv): marked `slow`, run once by .ci/test. Set
IEC_MOTION_BPY_PYTHON to a Python that has `bpy` to skip the install, or IEC_MOTION_BPY_VENV
to a folder where the venv is made once and kept (tests/bpy_venv.py: .ci/test keeps it in
its build cache, so a second run does not download the wheel again, and fills it in the
background while the other stages run).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import bpy_venv
import numpy as np
import pytest
from mocap import MOCAP
from test_export import odd_layout

from iec_motion import bvh, ops
from iec_motion.motion import Motion

pytestmark = pytest.mark.slow

# The bound; Blender 5.0.1 measured within 6e-7 m on these files (float32 inside).
TOLERANCE_M = 1e-5

SCRIPT = r"""
import json, sys
import bpy

jobs = json.load(open(sys.argv[1]))
for job in jobs:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        # Y forward, Z up is Blender's own frame: no axis conversion.
        bpy.ops.import_anim.bvh(filepath=job["path"], axis_forward="Y", axis_up="Z")
    except Exception as e:  # the operator wraps the importer's exception
        job["error"] = str(e)
        continue
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    out = []
    for f in job["frames"]:
        bpy.context.scene.frame_set(1 + f)  # BVH frame 0 is Blender frame 1
        out.append({b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones})
    job["positions"] = out
json.dump(jobs, open(sys.argv[1], "w"))
"""


@pytest.fixture(scope="module")
def bpy_python(tmp_path_factory: pytest.TempPathFactory) -> str:
    given = os.environ.get("IEC_MOTION_BPY_PYTHON")
    if given:
        return given
    kept = os.environ.get("IEC_MOTION_BPY_VENV")
    # Quick when a kept venv has the pinned version already (.ci/test fills it while
    # the other stages run).
    return bpy_venv.ensure(Path(kept) if kept else tmp_path_factory.mktemp("bpy") / "venv")


def blender(bpy_python: str, tmp_path: Path, files: dict[str, tuple[str, list[int]]]) -> dict:
    """Import each BVH text in Blender; per name, its pose-bone heads per frame (F, J, 3)
    keyed by bone name, or the import's error text."""
    jobs = []
    for name, (text, frames) in files.items():
        path = tmp_path / f"{name}.bvh"
        path.write_text(text, encoding="utf-8")
        jobs.append({"name": name, "path": str(path), "frames": frames})
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    (tmp_path / "probe.py").write_text(SCRIPT)
    run = subprocess.run(
        [bpy_python, str(tmp_path / "probe.py"), str(tmp_path / "jobs.json")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return {j["name"]: j for j in json.loads((tmp_path / "jobs.json").read_text())}


def positions_of(job: dict, motion: Motion) -> np.ndarray:
    joints = [j for j in range(motion.num_joints) if not motion.is_end_site[j]]
    return np.array(
        [[frame[motion.joint_names[j]] for j in joints] for frame in job["positions"]],
        dtype=np.float64,
    )


def ours(motion: Motion, frames: list[int]) -> np.ndarray:
    return motion.positions()[frames][:, ~motion.is_end_site]


def spread(m: Motion, n: int = 6) -> list[int]:
    return sorted({int(f) for f in np.linspace(0, m.num_frames - 1, n)})


CLIPS = ["cmu/mb/02_01", "cmu/max/131_03", "cmu/daz/85_02", "fair/dab", "quirks/lying/85_02"]


def lone_y_position() -> Motion:
    """Full rotations everywhere, but the left arm has only a Yposition channel."""
    m = odd_layout()
    p = bvh.portable(m)
    j = m.joint_index("LeftArm")
    keep = [
        c
        for c in range(p.num_channels)
        if c not in (p.position_columns(j)[0][0], p.position_columns(j)[2][0])
    ]
    channels = list(p.channels)
    channels[j] = tuple(c for c in p.channels[j] if c not in ("Xposition", "Zposition"))
    return Motion(
        name="lone_y",
        joint_names=p.joint_names,
        parents=p.parents,
        offsets=p.offsets,
        is_end_site=p.is_end_site,
        channels=channels,
        frame_time=p.frame_time,
        values=p.values[:, keep],
    )


def test_blender_opens_our_exports_with_our_positions(bpy_python: str, tmp_path: Path) -> None:
    motions = {c.replace("/", "_"): bvh.load(MOCAP / f"{c}.bvh") for c in CLIPS}
    motions["odd"] = odd_layout()
    motions["lone_y"] = lone_y_position()
    # Exports of these, plus the raw layouts Blender cannot or does not read as we do.
    files = {name: (bvh.export_text(m), spread(m)) for name, m in motions.items()}
    files["odd_raw"] = (bvh.dumps(motions["odd"]), spread(motions["odd"]))
    files["lone_y_raw"] = (bvh.dumps(motions["lone_y"]), spread(motions["lone_y"]))
    got = blender(bpy_python, tmp_path, files)

    worst = {}
    for name, m in motions.items():
        frames = files[name][1]
        theirs, mine = positions_of(got[name], m), ours(m, frames)
        worst[name] = float(np.abs(theirs - mine).max() * ops.metres_per_unit(m))
        assert worst[name] < TOLERANCE_M, (name, worst[name])
    print("Blender vs ours, worst joint error (m):", json.dumps(worst))

    # One or two rotation channels: Blender's importer fails (its Euler-order lookup has
    # only full orders), which is why every rotating joint is exported with three.
    assert "KeyError" in got["odd_raw"].get("error", ""), got["odd_raw"].get("error")

    # A lone Yposition: Blender sets the missing X and Z to 0, not the OFFSET's values...
    lone = motions["lone_y"]
    frames = files["lone_y_raw"][1]
    theirs = positions_of(got["lone_y_raw"], lone)
    j = lone.joint_index("LeftArm")
    zeroed = bvh.portable(lone)
    for c, axis in zeroed.position_columns(j):
        if axis != 1:
            zeroed.values[:, c] = 0.0
    np.testing.assert_allclose(
        theirs, ours(zeroed, frames), rtol=0, atol=TOLERANCE_M / ops.metres_per_unit(lone)
    )
    assert np.abs(theirs - ours(lone, frames)).max() > 1.0  # ...so it differs from ours,
    # while the export (X and Z written out from the OFFSET) matched above.
