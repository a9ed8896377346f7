"""The viewer's speed: frames per second of the whole window offscreen, and Evolve to the
first frame of the next generation on screen, against a real server on loopback.

Targets (issues 7 and 15): at least 60 fps at 1280x720 with 8 candidates of a 31-joint
skeleton under lavapipe on the 2-core machine, with motion trails off and on (runs
alternate, so both see the same load), and Evolve-to-first-frame at most 150 ms.

    python benchmarks/viewer.py [--frames 600] [--evolves 10] [--size 1280x720]
                                [--library-entries 1000,10000]

With the library panel open the frame must hold 60 fps at 10,000 entries (issue 21): the
panel lays out only the rows in view and filters once per change of the filter; the frame
right after each change of the filter (typing a name, then clearing it) is timed too, and
must fit one frame's budget (16.7 ms).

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
# This checkout's code, not an installed copy: the server runs what is imported here.
if str(REPO / "server_py") not in sys.path:
    sys.path.insert(0, str(REPO / "server_py"))
DEFAULT_BINARY = Path("/var/cache/iec-motion/target/release/iec-motion-viewer")


def start_server(data_dir: Path) -> tuple[subprocess.Popen[str], str]:
    from iec_motion.client.server import ServeProcess

    try:
        server = ServeProcess(data_dir).start()
    except RuntimeError as exc:
        raise SystemExit(str(exc)) from None
    assert server.proc is not None
    return server.proc, server.address


def warm_up(binary: Path, address: str, env: dict[str, str], tries: int = 10) -> None:
    """Waits until the fresh server makes a session (it builds Generate's table first; each
    viewer try waits a minute for it), so no timed run includes that wait or fails on it."""
    last = ""
    for _ in range(tries):
        cmd = [str(binary), "--server", f"http://{address}", "--bench-frames", "1"]
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        if out.returncode == 0:
            return
        last = out.stderr
    raise SystemExit(f"the server made no session after {tries} tries:\n{last}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--evolves", type=int, default=10)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--runs", type=int, default=3, help="frame runs; the best is reported")
    ap.add_argument(
        "--library-entries",
        default="1000,10000",
        help="library panel open with these many entries (comma-separated; empty: none)",
    )
    args = ap.parse_args()
    binary = Path(os.environ.get("IEC_MOTION_VIEWER", str(DEFAULT_BINARY)))
    if not binary.is_file():
        raise SystemExit(f"no viewer at {binary}: cargo build --release -p iec-motion-viewer")
    # Each configuration's flags. The library ones list the server's entries repeated
    # under distinct names (--bench-library): the panel's cost at archive scale, without
    # a server that must first prepare 10,000 files.
    configs: dict[str, list[str]] = {"trails off": [], "trails on": ["--trails"]}
    for n in [int(x) for x in args.library_entries.split(",") if x.strip()]:
        configs[f"library panel {n:,}"] = ["--panel", "library", "--bench-library", str(n)]
    with tempfile.TemporaryDirectory() as tmp:
        server, address = start_server(Path(tmp) / "data")
        try:
            env = dict(os.environ, IEC_MOTION_VIEWER_DATA=str(Path(tmp) / "viewer"))
            warm_up(binary, address, env)
            fps: dict[str, list[float]] = {k: [] for k in configs}
            cpu: dict[str, list[float]] = {k: [] for k in configs}
            filters: dict[str, str] = {}
            uis: dict[str, str] = {}
            headers: dict[str, str] = {}
            evolve = ""
            renderer = ""
            # The configurations take turns, so all see the same machine load.
            for run in range(len(configs) * args.runs):
                name = list(configs)[run % len(configs)]
                cmd = [str(binary), "--server", f"http://{address}", "--size", args.size]
                cmd += ["--bench-frames", str(args.frames), *configs[name]]
                if run == 0:
                    cmd += ["--bench-evolve", str(args.evolves)]
                t0 = time.perf_counter()
                out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
                if out.returncode != 0:
                    raise SystemExit(f"viewer failed:\n{out.stderr}")
                m = re.search(r"^fps: ([0-9.]+)", out.stdout, re.M)
                assert m, out.stdout
                fps[name].append(float(m.group(1)))
                c = re.search(r"^cpu_ms_per_frame: ([0-9.]+)", out.stdout, re.M)
                if c:
                    cpu[name].append(float(c.group(1)))
                # The frame after each change of the filter, and the filter's own time.
                f = re.findall(r"^filter(?:_frame)?_ms: .*$", out.stdout, re.M)
                if f:
                    filters[name] = "; ".join(f)
                u = re.search(r"^ui_ms_per_frame: .*$", out.stdout, re.M)
                if u:
                    # egui's layout and tessellation on the UI thread, and its triangles.
                    uis[name] = u.group(0)
                headers[name] = next(
                    ln for ln in out.stdout.splitlines() if ln.startswith("frames:")
                )
                e = re.search(r"^evolve_to_first_frame_ms: .*$", out.stdout, re.M)
                if e:
                    evolve = e.group(0)
                renderer = next(
                    (ln for ln in out.stderr.splitlines() if ln.startswith("renderer:")), ""
                )
                print(
                    f"run {run + 1} ({name}): {fps[name][-1]:.1f} fps"
                    f" ({time.perf_counter() - t0:.1f} s wall)",
                    file=sys.stderr,
                )
        finally:
            server.terminate()
            server.wait(15)
    print(renderer)
    for name in configs:
        best = max(fps[name])
        runs = ", ".join(f"{f:.1f}" for f in fps[name])
        print(headers[name] + "  (joints include End Sites)")
        line = f"fps {name}: {best:.1f}  (best of {len(fps[name])}: {runs}); vs target 60:"
        print(f"{line} {best / 60:.2f}x; frame time {1e3 / best:.1f} ms (budget 16.7)")
        if cpu[name]:
            # CPU time per frame (lavapipe's threads included): less disturbed by load.
            print(f"cpu ms per frame {name}: {min(cpu[name]):.2f}")
        if name in uis:
            print(f"{name}: {uis[name]}")
        if name in filters:
            # A frame right after each change of the name filter (the filter's answer).
            print(f"{name}: {filters[name]}")
    print(f"trails on / off: {max(fps['trails on']) / max(fps['trails off']):.2f}")
    print(evolve)
    m = re.search(r"median ([0-9.]+)", evolve)
    if m:
        print(f"evolve median vs target 150 ms: {float(m.group(1)) / 150:.2f} of the budget")


if __name__ == "__main__":
    main()
