"""The native viewer against the real server, as a user runs it: offscreen renders through
real wgpu (lavapipe where there is no GPU) checked pixel by pixel (skeletons, trails), TLS,
the errors of a missing server or token, and the real window under Xvfb with real X input.

Rating, the library panel, uploads, best so far and reconnecting are tested in Rust with
egui_kittest against a real server (viewer_rs/tests/ui.rs).

The viewer binary comes from IEC_MOTION_VIEWER, else the one installed beside this Python
(`pip install .` puts it in the environment's bin), else PATH, else the CI's shared release
build; these tests are skipped (with the reason) only when none is there. They run
serially: lavapipe is slow on two cores.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from certs import needs_openssl, openssl, self_signed
from service_harness import Client, Server, pb

DEFAULT_BINARY = Path("/var/cache/iec-motion/target/release/iec-motion-viewer")


def _find_viewer() -> Path:
    if os.environ.get("IEC_MOTION_VIEWER"):
        return Path(os.environ["IEC_MOTION_VIEWER"])
    beside = Path(sys.executable).parent / "iec-motion-viewer"
    if beside.is_file():
        return beside
    on_path = shutil.which("iec-motion-viewer")
    return Path(on_path) if on_path else DEFAULT_BINARY


BINARY = _find_viewer()

pytestmark = pytest.mark.skipif(
    not BINARY.is_file(),
    reason=f"viewer binary not built ({BINARY}); run `cargo build --release -p iec-motion-viewer`"
    " or set IEC_MOTION_VIEWER",
)


# ------------------------------------------------------------------ helpers


def read_png(path: Path) -> np.ndarray:
    """Decodes the viewer's PNGs (8-bit RGBA, unfiltered rows) into an HxWx4 array."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    pos, idat, width, height = 8, b"", 0, 0
    while pos < len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            width, height = int.from_bytes(body[:4], "big"), int.from_bytes(body[4:8], "big")
            assert body[8] == 8 and body[9] == 6, "expected 8-bit RGBA"
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + width * 4)
    assert (rows[:, 0] == 0).all(), "the viewer writes unfiltered rows"
    return rows[:, 1:].reshape(height, width, 4)


def read_ppm(path: Path) -> np.ndarray:
    """Decodes a binary PPM (P6, as ImageMagick's `import` writes it) into HxWx3."""
    data = path.read_bytes()
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos)
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    assert fields[0] == b"P6", f"{path} is not a binary PPM"
    w, h, maxval = (int(f) for f in fields[1:])
    if maxval < 256:
        return np.frombuffer(data[pos + 1 : pos + 1 + w * h * 3], np.uint8).reshape(h, w, 3)
    wide = np.frombuffer(data[pos + 1 : pos + 1 + w * h * 6], ">u2").reshape(h, w, 3)
    return (wide.astype(np.uint32) * 255 // maxval).astype(np.uint8)


def bone_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the bones' orange (shaded), which nothing else in the interface uses."""
    r, g, b = (img[..., k].astype(np.int32) for k in range(3))
    return (r > 110) & (r - b > 70) & (g > 0.3 * r) & (g < 0.85 * r)


def trail_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the trails' hues (root green, hand cyan, foot magenta), which nothing else
    in a cell's view uses."""
    r, g, b = (img[..., k].astype(np.int32) for k in range(3))
    cyan = (b > 100) & (g > 0.6 * b) & (r < 0.45 * g)
    magenta = (r > 100) & (b > 100) & (np.abs(r - b) < 40) & (g < 0.5 * r)
    green = (g > 100) & (r < 0.75 * g) & (b < 0.5 * g)
    return cyan | magenta | green


def run_viewer(
    server: Server, *args: str, env: dict[str, str] | None = None, timeout: float = 240
) -> subprocess.CompletedProcess[str]:
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run(
        [str(BINARY), "--server", f"http://{server.address}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )


def session_json(proc: subprocess.CompletedProcess[str]) -> dict[str, object]:
    assert proc.returncode == 0, f"viewer failed ({proc.returncode}):\n{proc.stderr}"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no session JSON on stdout:\n{proc.stdout}\n{proc.stderr}"
    return json.loads(lines[-1])  # type: ignore[no-any-return]


def state(server: Server, info: dict[str, object]) -> pb.SessionState:
    client = Client(server.address)
    try:
        return client.sessions.GetSession(
            pb.SessionRef(session_id=str(info["session_id"]), secret=str(info["secret"]))
        )
    finally:
        client.close()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("viewer-cache")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path):  # type: ignore[no-untyped-def]
    with Server(tmp_path_factory.mktemp("viewer-data"), cache_dir=cache_dir) as s:
        yield s


@pytest.fixture()
def viewer_env(tmp_path: Path) -> dict[str, str]:
    # Never touch the user's saved sessions.
    return {"IEC_MOTION_VIEWER_DATA": str(tmp_path / "viewer-data")}


# ------------------------------------------------------------------ tests


def test_version_and_bad_flags() -> None:
    out = subprocess.run([str(BINARY), "--version"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0
    assert out.stdout.startswith("iec-motion-viewer 0.")
    bad = subprocess.run([str(BINARY), "--at", "soon"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2
    assert "--at" in bad.stderr and "not a valid number" in bad.stderr


def test_screenshot_has_one_skeleton_in_each_of_eight_cells(
    server: Server, tmp_path: Path, viewer_env: dict[str, str]
) -> None:
    png = tmp_path / "shot.png"
    proc = run_viewer(
        server, "--screenshot", str(png), "--at", "1.0", "--print-session", env=viewer_env
    )
    info = session_json(proc)
    # The secret is the session's only key: not printed unless asked for (issue 24).
    assert "secret" not in info and "session_id" in info
    img = read_png(png)
    assert img.shape == (720, 1280, 4)
    cells = info["cells"]
    assert isinstance(cells, list) and len(cells) == 8
    mask = bone_mask(img)
    boxes = [[round(v) for v in c] for c in cells]
    # 4 columns x 2 rows.
    assert len({b[0] for b in boxes}) == 4 and len({b[1] for b in boxes}) == 2
    covered = np.zeros(mask.shape, bool)
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        cell = mask[y0:y1, x0:x1]
        covered[y0:y1, x0:x1] = True
        n = int(cell.sum())
        assert n > 300, f"cell {i} has only {n} bone pixels"
        # Framed: the skeleton is in the middle of its cell, not cut by its edge.
        ys, xs = np.nonzero(cell)
        w, h = x1 - x0, y1 - y0
        assert abs(xs.mean() - w / 2) < 0.25 * w, f"cell {i}: skeleton off centre"
        assert abs(ys.mean() - h / 2) < 0.3 * h, f"cell {i}: skeleton off centre"
        assert xs.min() > 2 and xs.max() < w - 3, f"cell {i}: skeleton touches the edge"
        # The cell's top corners are background.
        assert not cell[:20, :20].any() and not cell[:20, -20:].any()
    # Outside the cells (panels, gaps between cells) there is no bone colour.
    assert int(mask[~covered].sum()) == 0
    # Every cell differs from the others' pixels (8 candidates, not one drawn 8 times)
    # at least somewhere in the generation: compare masks of the first row.
    crops = [mask[y0:y1, x0:x1] for (x0, y0, x1, y1) in boxes[:4]]
    hh = min(c.shape[0] for c in crops)
    ww = min(c.shape[1] for c in crops)
    distinct = {c[:hh, :ww].tobytes() for c in crops}
    assert len(distinct) > 1


def test_screenshot_changes_with_playback_time(
    server: Server, tmp_path: Path, viewer_env: dict[str, str]
) -> None:
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    for path, t in ((a, "0.2"), (b, "1.4")):
        proc = run_viewer(server, "--screenshot", str(path), "--at", t, env=viewer_env)
        assert proc.returncode == 0, proc.stderr
    ma, mb = bone_mask(read_png(a)), bone_mask(read_png(b))
    assert (ma != mb).sum() > 500, "the skeletons did not move between 0.2 s and 1.4 s"


def test_trails_are_drawn_in_every_cell_only_when_on(
    server: Server, tmp_path: Path, viewer_env: dict[str, str]
) -> None:
    masks = {}
    for trails in (False, True):
        png = tmp_path / f"trails-{trails}.png"
        flags = ["--trails"] if trails else []
        proc = run_viewer(
            server,
            "--screenshot",
            str(png),
            "--at",
            "1.0",
            "--print-session",
            "--print-secret",
            *flags,
            env=viewer_env,
        )
        info = session_json(proc)
        # Asked for, the secret is the session's: the server answers with it.
        assert state(server, info).session_id == info["session_id"]
        masks[trails] = (trail_mask(read_png(png)), info)
    off, info_off = masks[False]
    on, info = masks[True]
    assert info["cells"] == info_off["cells"]
    assert int(info["trail_vertices"]) > 0 and int(info_off["trail_vertices"]) == 0
    boxes = [[round(v) for v in c] for c in info["cells"]]  # type: ignore[union-attr]
    assert len(boxes) == 8
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        n_on = int(on[y0:y1, x0:x1].sum())
        n_off = int(off[y0:y1, x0:x1].sum())
        assert n_on > 40, f"cell {i}: only {n_on} trail pixels with trails on"
        assert n_off == 0, f"cell {i}: {n_off} trail-coloured pixels with trails off"


def _ca_and_server_cert(tmp: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate it signed for 127.0.0.1 (rustls, like browsers,
    refuses a CA certificate as the server's own)."""

    ca, ca_key = tmp / "ca.pem", tmp / "ca.key"
    cert, key, csr, ext = tmp / "srv.pem", tmp / "srv.key", tmp / "srv.csr", tmp / "ext.cnf"
    self_signed(ca, ca_key, "/CN=test-ca")
    openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=localhost",
        "-keyout",
        str(key),
        "-out",
        str(csr),
    )
    ext.write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth\n"
    )
    openssl(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca),
        "-CAkey",
        str(ca_key),
        "-CAcreateserial",
        "-days",
        "2",
        "-out",
        str(cert),
        "-extfile",
        str(ext),
    )
    return ca, cert, key


@needs_openssl
def test_tls_with_the_servers_ca(
    tmp_path: Path, cache_dir: Path, viewer_env: dict[str, str]
) -> None:
    ca, cert, key = _ca_and_server_cert(tmp_path)
    with Server(
        tmp_path / "data", "--tls-cert", str(cert), "--tls-key", str(key), cache_dir=cache_dir
    ) as srv:
        png = tmp_path / "tls.png"
        env = dict(os.environ, **viewer_env)
        base = [str(BINARY), "--server", srv.address, "--screenshot", str(png)]
        good = subprocess.run(
            base + ["--tls-ca", str(ca)], capture_output=True, text=True, timeout=240, env=env
        )
        assert good.returncode == 0, good.stderr
        assert bone_mask(read_png(png)).sum() > 8 * 300
        png.unlink()
        # Plaintext to a TLS server fails in plain words, and writes nothing.
        plain = subprocess.run(
            base + ["--give-up", "2"], capture_output=True, text=True, timeout=120, env=env
        )
        assert plain.returncode == 1
        assert "Cannot reach the server" in plain.stderr or "failed" in plain.stderr, plain.stderr
        assert not png.exists()


def test_unreachable_server_is_reported_in_plain_words(
    tmp_path: Path, viewer_env: dict[str, str]
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    env = dict(os.environ, **viewer_env)
    proc = subprocess.run(
        [str(BINARY), "--server", f"127.0.0.1:{port}", "--screenshot", str(tmp_path / "n.png")]
        + ["--give-up", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 1
    assert f"Cannot reach the server at http://127.0.0.1:{port}" in proc.stderr
    assert "iec-motion serve" in proc.stderr
    assert not (tmp_path / "n.png").exists()


def test_token_is_sent_and_a_missing_one_is_explained(
    tmp_path: Path, cache_dir: Path, viewer_env: dict[str, str]
) -> None:
    with Server(tmp_path / "data", "--token", "s3cret-t0ken-0123456", cache_dir=cache_dir) as srv:
        bad = run_viewer(srv, "--screenshot", str(tmp_path / "t.png"), env=viewer_env)
        assert bad.returncode == 1
        assert "--token" in bad.stderr, bad.stderr
        good = run_viewer(
            srv,
            "--screenshot",
            str(tmp_path / "t.png"),
            "--token",
            "s3cret-t0ken-0123456",
            env=viewer_env,
        )
        assert good.returncode == 0, good.stderr
        assert bone_mask(read_png(tmp_path / "t.png")).sum() > 8 * 300


def free_display() -> int:
    for n in range(90, 140):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    raise RuntimeError("no free X display number")


@pytest.mark.skipif(
    shutil.which("Xvfb") is None or shutil.which("import") is None,
    reason="needs Xvfb (xvfb) and ImageMagick's import (imagemagick)",
)
def test_real_window_under_xvfb_shows_the_resumed_session(
    server: Server, tmp_path: Path, viewer_env: dict[str, str]
) -> None:
    # A session made by another client, saved where the viewer keeps its sessions.
    client = Client(server.address)
    try:
        created = client.create(pb.ENGINE_GENERATE, seed=5, ga=pb.GaOptions(population=8))
    finally:
        client.close()
    data_dir = Path(viewer_env["IEC_MOTION_VIEWER_DATA"])
    data_dir.mkdir(parents=True)
    (data_dir / "sessions.json").write_text(
        json.dumps(
            {
                "sessions": [
                    {
                        "server": f"http://{server.address}",
                        "session_id": created.session.session_id,
                        "secret": created.secret,
                        "engine": "generate",
                        "created_at": created.session.created_at,
                    }
                ]
            }
        )
    )
    display = free_display()
    xvfb = subprocess.Popen(
        ["Xvfb", f":{display}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    viewer = None
    try:
        for _ in range(100):
            if Path(f"/tmp/.X11-unix/X{display}").exists():
                break
            time.sleep(0.1)
        env = dict(os.environ)
        env.update(viewer_env)
        env["DISPLAY"] = f":{display}"
        env.pop("WAYLAND_DISPLAY", None)
        viewer = subprocess.Popen(
            [
                str(BINARY),
                "--server",
                f"http://{server.address}",
                "--resume",
                created.session.session_id,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        shot = tmp_path / "window.ppm"
        mask = None
        deadline = time.monotonic() + 60
        # The window needs a few seconds (lavapipe, then the stream): poll screenshots.
        while time.monotonic() < deadline:
            time.sleep(3)
            assert viewer.poll() is None, f"the viewer exited:\n{viewer.communicate()[1]}"
            subprocess.run(
                ["import", "-display", f":{display}", "-window", "root", "-depth", "8", str(shot)],
                check=True,
                timeout=30,
                capture_output=True,
            )
            img = read_ppm(shot)
            mask = bone_mask(img)
            if mask.sum() > 8 * 300:
                break
        assert mask is not None and mask.sum() > 8 * 300, "no skeletons in the window"
        # Skeletons side by side: at least 4 separate runs of columns with bone pixels.
        cols = np.nonzero(mask.sum(axis=0) > 2)[0]
        runs = 1 + int((np.diff(cols) > 15).sum())
        assert runs >= 4, f"only {runs} groups of skeleton columns"
        subprocess.run(["convert", str(shot), str(tmp_path / "window.png")], check=False)
        if shutil.which("xdotool") is None:
            return  # the picture is checked; real input needs xdotool
        # Real X input: keys on the hovered cell, then Enter, must reach the server.
        top = mask[40:340]
        cols = np.nonzero(top.sum(axis=0) > 1)[0]
        groups = np.split(cols, np.nonzero(np.diff(cols) > 15)[0] + 1)
        assert len(groups) >= 4, f"expected 4 skeletons in the top row, saw {len(groups)}"
        xdo = ["xdotool"]
        xenv = dict(os.environ, DISPLAY=f":{display}")
        # No window manager on Xvfb: give the window the keyboard focus as one would.
        wid = subprocess.run(
            xdo + ["search", "--name", "iec-motion"],
            capture_output=True,
            text=True,
            env=xenv,
            check=True,
        ).stdout.split()[0]
        subprocess.run(xdo + ["windowfocus", wid], check=True, env=xenv)
        for group, key in ((groups[0], "4"), (groups[-1], "2")):
            x = int(group.mean())
            y = 40 + int(np.nonzero(top[:, group].any(axis=1))[0].mean())
            subprocess.run(xdo + ["mousemove", str(x), str(y)], check=True, env=xenv)
            time.sleep(0.5)
            subprocess.run(xdo + ["key", key], check=True, env=xenv)
            time.sleep(0.5)
        subprocess.run(xdo + ["key", "Return"], check=True, env=xenv)
        info = {"session_id": created.session.session_id, "secret": created.secret}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            st = state(server, info)
            if st.generations[0].rated:
                break
            time.sleep(0.5)
        assert st.generations[0].rated, "Enter in the window did not evolve"
        assert list(st.generations[0].scores) == [4, 3, 3, 2, 3, 3, 3, 3]
    finally:
        if viewer is not None and viewer.poll() is None:
            viewer.send_signal(signal.SIGTERM)
            try:
                viewer.wait(10)
            except subprocess.TimeoutExpired:
                viewer.kill()
        xvfb.terminate()
        xvfb.wait(10)
