"""BVH parse and forward-kinematics throughput: iec_motion vs bvhio vs PyPI `bvh`.

    python benchmarks/bvh.py [--repeat N] [--fk-frames N] [files...]

Parse: MB of BVH text (structure included) per second, reading every file from disk
(page cache) into the library's own representation: iec_motion.bvh.load (a Motion with
float64 values), bvhio.readAsBvh (its BvhContainer), bvh.Bvh(text) (tokens; it keeps the
numbers as strings, so it does less work than the other two). Best of --repeat runs per
file, summed over the files.

Small files: the same parse on files like a studio archive's (100-300 KB, 6 channels on
every joint, 30 fps), built here from the shared clips: each clip resampled to 30 fps,
given position channels on every joint (their OFFSETs), cut into consecutive pieces of
about 200 KB and written by our writer into a temporary folder. A one-frame file of each
skeleton measures the fixed per-file cost (the header, the Motion, the reader's setup).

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
import tempfile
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
from iec_motion import ops  # noqa: E402
from iec_motion.kinematics import positions_from_channels  # noqa: E402
from iec_motion.motion import POSITION_CHANNELS, Motion  # noqa: E402

SMALL_BYTES = 200_000

MOCAP = ROOT / "tests" / "data" / "mocap"  # the real files in the repository


def best(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def six_channels(m: Motion) -> Motion:
    """The motion with Xposition Yposition Zposition on every joint (End Sites aside),
    holding the joint's translation, before its rotation channels."""
    translations = m.local_translations()
    channels: list[tuple[str, ...]] = []
    columns: list[np.ndarray] = []
    for j, chans in enumerate(m.channels):
        if m.is_end_site[j]:
            channels.append(())
            continue
        channels.append(POSITION_CHANNELS + tuple(c for c in chans if c.endswith("rotation")))
        columns.append(translations[:, j])
        columns.append(m.values[:, m.rotation_columns(j)])
    return Motion(
        name=m.name,
        joint_names=list(m.joint_names),
        parents=m.parents,
        offsets=m.offsets,
        is_end_site=m.is_end_site,
        channels=channels,
        frame_time=m.frame_time,
        values=np.concatenate(columns, axis=1),
    )


def small_files(sources: list[Path], folder: Path) -> tuple[list[Path], list[Path]]:
    """(the ~200 KB pieces, one one-frame file per source) written into `folder`."""
    pieces: list[Path] = []
    singles: list[Path] = []
    for n, src in enumerate(sources):
        m = six_channels(ops.resample(ours.load(src), 1 / 30))
        per_frame = len(ours.dumps(m.slice_frames(0, 10))) / 10
        size = max(10, int(SMALL_BYTES / per_frame))
        for k, start in enumerate(range(0, m.num_frames - size // 2, size)):
            path = folder / f"{n:02d}_{src.stem}_{k:02d}.bvh"
            ours.dump(m.slice_frames(start, start + size), path)
            pieces.append(path)
        path = folder / f"{n:02d}_{src.stem}_single.bvh"
        ours.dump(m.slice_frames(0, 1), path)
        singles.append(path)
    return pieces, singles


def parse_times(
    files: list[Path], repeat: int, bvhio: object, pypi_bvh: object
) -> dict[str, float]:
    parse: dict[str, float] = {}
    parse["iec_motion"] = sum(best(lambda p=p: ours.load(p), repeat) for p in files)
    if bvhio is not None:
        parse["bvhio"] = sum(best(lambda p=p: bvhio.readAsBvh(str(p)), repeat) for p in files)  # type: ignore[attr-defined]
    if pypi_bvh is not None:
        parse["bvh (PyPI)"] = sum(
            best(lambda p=p: pypi_bvh.Bvh(p.read_text(encoding="utf-8")), repeat)  # type: ignore[attr-defined]
            for p in files
        )
    return parse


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
    parse = parse_times(files, args.repeat, bvhio, pypi_bvh)
    print("\nparse throughput (MB/s), the shared files")
    for name, seconds in parse.items():
        print(f"  {name:<12} {total_mb / seconds:8.1f} MB/s   ({seconds:.2f} s)")

    with tempfile.TemporaryDirectory(prefix="iec-motion-small-") as tmp:
        pieces, singles = small_files(files, Path(tmp))
        small_mb = sum(p.stat().st_size for p in pieces) / 1e6
        small = parse_times(pieces, args.repeat, bvhio, pypi_bvh)
        fixed = parse_times(singles, args.repeat, bvhio, None)
    print(
        f"\nparse throughput (MB/s), {len(pieces)} small files "
        f"({small_mb / len(pieces) * 1e3:.0f} KB each on average, 6 channels on every joint)"
    )
    for name, seconds in small.items():
        print(
            f"  {name:<12} {small_mb / seconds:8.1f} MB/s   "
            f"({seconds / len(pieces) * 1e3:.2f} ms a file)"
        )
    print("fixed cost a file (one-frame files of the same skeletons)")
    for name, seconds in fixed.items():
        print(f"  {name:<12} {seconds / len(singles) * 1e3:8.2f} ms")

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
        ratio = small["bvhio"] / small["iec_motion"]
        print(f"  parse  small files / bvhio     {ratio:6.1f}x")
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
