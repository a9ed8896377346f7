"""Edit engine speed: 4 candidates of a 1,000-frame, 96-channel motion (target <= 30 ms).

The decomposition is computed once per session (timed separately); a candidate then
costs the weighted band sum (eq. 5.4, 5.5) plus the conversion back to Euler channels.
Run: python benchmarks/edit.py [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "server_py"))

from iec_motion import bvh  # noqa: E402
from iec_motion.engines import wavelets as wv  # noqa: E402
from iec_motion.engines.edit import EditSession  # noqa: E402
from iec_motion.library import Library  # noqa: E402

SOURCE = ROOT / "tests" / "data" / "mocap" / "cmu" / "mb" / "01_01.bvh"
TARGET_MS = 30.0


def make_library(folder: Path) -> tuple[Library, str]:
    """A library holding the first 1,000 frames (after the T-pose) of CMU 01_01."""
    motion = bvh.load(SOURCE)
    clip = motion.slice_frames(0, 1001)  # the library drops the T-pose frame 0
    (folder / "lib").mkdir(parents=True)
    (folder / "lib" / "walk1000.bvh").write_text(bvh.dumps(clip))
    return Library(folder / "lib", cache_dir=folder / "cache"), "walk1000"


def time_ms(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1e3)
    return out


def cpu_ms(fn, repeats: int) -> float:
    """Median CPU time of this process: on a shared, loaded machine the wall clock also
    counts the time other processes held the cores."""
    out = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        out.append((time.process_time() - start) * 1e3)
    return statistics.median(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        library, motion_id = make_library(Path(tmp))
        motion = library.get(motion_id).motion
        print(
            f"motion: {motion.num_frames} frames, {motion.num_channels} channels, "
            f"{motion.num_joints} joints (CMU 01_01, first 1,000 frames)"
        )
        rows = []
        variants = [
            ("default (rotvec, swt sym4 antireflect)", {}),
            ("paper: Euler channels, dwt", {"representation": "euler", "transform": "dwt"}),
            ("unwrapped_euler, swt", {"representation": "unwrapped_euler"}),
            ("rotvec + root translation", {"edit_root_translation": True}),
        ]
        for name, extra in variants:
            options = {"motion_id": motion_id, **extra}
            start = time.perf_counter()
            session = EditSession(library, options, None, seed=1)
            prepare_ms = (time.perf_counter() - start) * 1e3
            genes = session.evolution.get(0).genes
            assert len(genes) == 4
            session.build_candidates(genes)  # warm-up
            times = time_ms(lambda s=session, g=genes: s.build_candidates(g), args.repeats)
            cpu = cpu_ms(lambda s=session, g=genes: s.build_candidates(g), args.repeats)
            rows.append((name, session.band_count, prepare_ms, times, cpu))
        print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        print(f"{'variant':42s} {'fb':>3s} {'session start':>14s} {'4 candidates (wall)':>28s}")
        for name, fb, prepare_ms, times, cpu in rows:
            med, best = statistics.median(times), min(times)
            print(
                f"{name:42s} {fb:3d} {prepare_ms:11.0f} ms   median {med:6.1f} ms "
                f"(best {best:5.1f}; cpu {cpu:5.1f})"
            )
        default_med = statistics.median(rows[0][3])
        default_cpu = rows[0][4]
        for what, value in (("cpu time", default_cpu), ("wall median", default_med)):
            verdict = "meets" if value <= TARGET_MS else "MISSES"
            print(
                f"default, {what}: {value:.1f} ms for 4 candidates, "
                f"{verdict} the {TARGET_MS:.0f} ms target"
            )
        # The band sum alone, for scale.
        session = EditSession(library, {"motion_id": motion_id}, None, seed=1)
        d = session.decomposition
        w = np.full(d.levels, 0.5)
        band = statistics.median(time_ms(lambda: wv.reconstruct(d, w), args.repeats))
        print(
            f"weighted band sum alone ({d.levels} bands x {d.frames} frames x "
            f"{d.coarse.shape[1]} signal channels): {band:.2f} ms per candidate"
        )


if __name__ == "__main__":
    main()
