"""BVH parse and forward-kinematics throughput: iec_motion vs bvhio vs PyPI `bvh`.

    python benchmarks/bvh.py [--repeat N] [--fk-frames N] [files...]

Parse: MB of BVH text (structure included) per second, reading every file from disk
(page cache) into the library's own representation: iec_motion.bvh.load (a Motion with
float64 values), bvhio.readAsBvh (its BvhContainer), bvh.Bvh(text) (tokens; it keeps the
numbers as strings, so it does less work than the other two). Best of --repeat runs per
file, summed over the files.

Forward kinematics: joint-frames per second of world positions. iec_motion:
Motion.positions() (Euler channels -> quaternion/matrix FK, all frames at once) and
kinematics.positions_from_channels (the structure-of-arrays path), and that path with its
rotation matrices built in float32 (what the service streams: float32 on the wire
anyway; error ~1e-7 of a bone length); all count End Sites, which they compute.
bvhio: readAsHierarchy, then per frame loadPose(f) and every joint's PositionWorld (bvhio
has no End Site joints), over the first --fk-frames frames of each file. PyPI `bvh` has no FK.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# This script is itself called bvh.py: keep its folder off the path so that `import bvh`
# finds the PyPI package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(ROOT / "server_py"))

from iec_motion import bvh as ours  # noqa: E402
from iec_motion.kinematics import positions_from_channels  # noqa: E402

MOCAP = ROOT / "tests" / "data" / "mocap"  # the real files in the repository


def best(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--fk-frames", type=int, default=120)
    args = ap.parse_args()
    files = args.files or sorted(p for p in MOCAP.rglob("*.bvh") if p.is_file())
    if not files:
        print("no BVH files (expected tests/data/mocap)", file=sys.stderr)
        return 1
    total_mb = sum(p.stat().st_size for p in files) / 1e6
    print(f"{len(files)} files, {total_mb:.1f} MB")

    try:
        import bvhio
    except ImportError:  # pragma: no cover
        bvhio = None
    try:
        import bvh as pypi_bvh
    except ImportError:  # pragma: no cover
        pypi_bvh = None

    # ------------------------------------------------------------------ parsing
    parse: dict[str, float] = {}
    parse["iec_motion"] = sum(best(lambda p=p: ours.load(p), args.repeat) for p in files)
    if bvhio is not None:
        parse["bvhio"] = sum(best(lambda p=p: bvhio.readAsBvh(str(p)), args.repeat) for p in files)
    if pypi_bvh is not None:
        parse["bvh (PyPI)"] = sum(
            best(lambda p=p: pypi_bvh.Bvh(p.read_text(encoding="utf-8")), args.repeat)
            for p in files
        )
    print("\nparse throughput (MB/s)")
    for name, seconds in parse.items():
        print(f"  {name:<12} {total_mb / seconds:8.1f} MB/s   ({seconds:.2f} s)")

    # ------------------------------------------------------- forward kinematics
    motions = [ours.load(p) for p in files]
    joint_frames = sum(m.num_frames * m.num_joints for m in motions)
    fk: dict[str, float] = {}
    t = sum(best(m.positions, args.repeat) for m in motions)
    fk["iec_motion Motion.positions"] = joint_frames / t
    t = sum(
        best(
            lambda m=m: positions_from_channels(m.parents, m.offsets, m.channels, m.values),
            args.repeat,
        )
        for m in motions
    )
    fk["iec_motion positions_from_channels"] = joint_frames / t
    t = sum(
        best(
            lambda m=m: positions_from_channels(
                m.parents, m.offsets, m.channels, m.values, rotation_dtype=np.float32
            ),
            args.repeat,
        )
        for m in motions
    )
    fk["iec_motion wire (float32 rotations)"] = joint_frames / t
    if bvhio is not None:
        done = 0
        seconds = 0.0
        for p in files:
            root = bvhio.readAsHierarchy(str(p))
            layout = [j for j, _, _ in root.layout()]
            frames = min(args.fk_frames, len(root.Keyframes) or args.fk_frames)
            start = time.perf_counter()
            for f in range(frames):
                root.loadPose(f)
                for joint in layout:
                    joint.PositionWorld  # noqa: B018 - computing it is the point
            seconds += time.perf_counter() - start
            done += frames * len(layout)
        fk["bvhio"] = done / seconds
    print("\nforward kinematics (joint-frames/s)")
    for name, rate in fk.items():
        print(f"  {name:<36} {rate:14,.0f}")

    # ----------------------------------------------------------------- ratios
    print("\nratios (targets: parse >= 10x bvhio, FK >= 50x bvhio)")
    if "bvhio" in parse:
        print(f"  parse  iec_motion / bvhio      {parse['bvhio'] / parse['iec_motion']:6.1f}x")
    if "bvh (PyPI)" in parse:
        ratio = parse["bvh (PyPI)"] / parse["iec_motion"]
        print(f"  parse  iec_motion / bvh (PyPI) {ratio:6.1f}x")
    if "bvhio" in fk:
        for name in list(fk)[:-1]:
            label = name.removeprefix("iec_motion ")
            print(f"  FK     {label:<35} / bvhio {fk[name] / fk['bvhio']:6.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
