"""The viewer's speed: frames per second of the whole window offscreen, and Evolve to the
first frame of the next generation on screen, against a real server on loopback.

Targets (issues 7 and 15): at least 60 fps at 1280x720 with 8 candidates of a 31-joint
skeleton under lavapipe on the 2-core machine, with motion trails off and on (runs
alternate, so both see the same load), and Evolve-to-first-frame at most 150 ms.

    python benchmarks/viewer.py [--frames 600] [--evolves 10] [--size 1280x720]

The viewer is IEC_MOTION_VIEWER or the shared release build. Its frame loop keeps one
frame in flight (as a swapchain does) and includes the whole interface: egui layout,
tessellation, upload, the skeleton pass and the GPU's work. The Evolve figure is measured
inside the viewer from the key press to the end of the GPU work of the first frame that
shows the new generation (Rate round trip, the server's breeding, the stream's first
chunk, one frame).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BINARY = Path("/var/cache/iec-motion/target/release/iec-motion-viewer")


def start_server(data_dir: Path) -> tuple[subprocess.Popen[str], str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO / "server_py") + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "iec_motion", "serve", "--host", "127.0.0.1", "--port", "0"]
        + ["--data-dir", str(data_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("listening on "):
        proc.kill()
        raise SystemExit(f"the server did not start: {line!r}")
    return proc, line.split()[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--evolves", type=int, default=10)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--runs", type=int, default=3, help="frame runs; the best is reported")
    args = ap.parse_args()
    binary = Path(os.environ.get("IEC_MOTION_VIEWER", str(DEFAULT_BINARY)))
    if not binary.is_file():
        raise SystemExit(f"no viewer at {binary}: cargo build --release -p iec-motion-viewer")
    with tempfile.TemporaryDirectory() as tmp:
        server, address = start_server(Path(tmp) / "data")
        try:
            env = dict(os.environ, IEC_MOTION_VIEWER_DATA=str(Path(tmp) / "viewer"))
            fps: dict[bool, list[float]] = {False: [], True: []}
            headers: dict[bool, str] = {}
            cpu: dict[bool, list[float]] = {False: [], True: []}
            evolve = ""
            # Trails off and on alternate, so both see the same machine load.
            for run in range(2 * args.runs):
                trails = run % 2 == 1
                cmd = [str(binary), "--server", f"http://{address}", "--size", args.size]
                cmd += ["--bench-frames", str(args.frames)]
                if trails:
                    cmd += ["--trails"]
                if run == 0:
                    cmd += ["--bench-evolve", str(args.evolves)]
                t0 = time.perf_counter()
                out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
                if out.returncode != 0:
                    raise SystemExit(f"viewer failed:\n{out.stderr}")
                m = re.search(r"^fps: ([0-9.]+)", out.stdout, re.M)
                assert m, out.stdout
                fps[trails].append(float(m.group(1)))
                c = re.search(r"^cpu_ms_per_frame: ([0-9.]+)", out.stdout, re.M)
                if c:
                    cpu[trails].append(float(c.group(1)))
                headers[trails] = next(
                    ln for ln in out.stdout.splitlines() if ln.startswith("frames:")
                )
                e = re.search(r"^evolve_to_first_frame_ms: .*$", out.stdout, re.M)
                if e:
                    evolve = e.group(0)
                renderer = next(
                    (ln for ln in out.stderr.splitlines() if ln.startswith("renderer:")), ""
                )
                print(
                    f"run {run + 1} (trails {'on' if trails else 'off'}): {fps[trails][-1]:.1f} fps"
                    f" ({time.perf_counter() - t0:.1f} s wall)",
                    file=sys.stderr,
                )
        finally:
            server.terminate()
            server.wait(15)
    print(renderer)
    for trails in (False, True):
        best = max(fps[trails])
        runs = ", ".join(f"{f:.1f}" for f in fps[trails])
        print(headers[trails] + "  (joints include End Sites)")
        print(
            f"fps trails {'on' if trails else 'off'}: {best:.1f}  (best of {len(fps[trails])}:"
            f" {runs}); vs target 60: {best / 60:.2f}x"
        )
    print(f"trails on / off: {max(fps[True]) / max(fps[False]):.2f}")
    if cpu[False] and cpu[True]:
        # CPU time per frame (lavapipe's threads included): less disturbed by other load.
        off, on = min(cpu[False]), min(cpu[True])
        print(f"cpu ms per frame: trails off {off:.2f}, on {on:.2f} (on / off {on / off:.2f})")
    print(evolve)
    m = re.search(r"median ([0-9.]+)", evolve)
    if m:
        print(f"evolve median vs target 150 ms: {float(m.group(1)) / 150:.2f} of the budget")


if __name__ == "__main__":
    main()
