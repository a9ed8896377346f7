"""The user's way in: `pip install .` into a fresh virtual environment, no root, no protoc.

Slow (it builds the viewer): marked `slow`, left out of the default run (pyproject's
addopts) and run once by .ci/test. It reuses CARGO_TARGET_DIR when the caller sets one, so
CI rebuilds only the viewer crate itself.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from service_harness import REPO, Client, pb

pytestmark = pytest.mark.slow

BUNDLED = REPO / "server_py" / "iec_motion" / "data"


def clone(dest: Path) -> Path:
    """The repository's files as a clone has them (tracked and new, not ignored), so the
    install cannot lean on anything a build left in the working tree."""
    git = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
    )
    if git.returncode != 0:  # not a git checkout (.ci/test's copy): it is clean already
        skip = shutil.ignore_patterns(".git", "target", ".venv", "__pycache__", "*.pyc")
        shutil.copytree(REPO, dest, symlinks=True, ignore=skip)
        return dest
    listed = git.stdout.split(b"\0")
    for name in filter(None, (n.decode() for n in listed)):
        src = REPO / name
        if not src.exists() and not src.is_symlink():
            continue  # deleted in the working tree, not yet committed
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            os.symlink(os.readlink(src), dest / name)
        else:
            shutil.copy2(src, dest / name)
    return dest


def no_protoc_env(tmp: Path) -> dict[str, str]:
    """PATH with a `protoc` first that fails loudly: the build must use the vendored one."""
    trap = tmp / "trap"
    trap.mkdir()
    (trap / "protoc").write_text("#!/bin/sh\necho 'system protoc was called' >&2\nexit 99\n")
    (trap / "protoc").chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k not in ("PROTOC", "PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = str(trap) + os.pathsep + env.get("PATH", "")
    return env


def test_pip_install_into_a_fresh_venv_without_protoc(tmp_path: Path) -> None:
    src = clone(tmp_path / "iec-motion")
    env = no_protoc_env(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, env=env)
    bin_dir = venv / "bin"
    build = subprocess.run(
        [str(bin_dir / "pip"), "install", "-q", str(src)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-6000:]
    assert "system protoc was called" not in build.stderr

    # Both commands are in the venv's bin, the viewer next to the CLI that starts it.
    viewer = bin_dir / "iec-motion-viewer"
    assert viewer.is_file() and os.access(viewer, os.X_OK)
    out = subprocess.run([str(viewer), "--help"], capture_output=True, text=True, env=env)
    assert out.returncode == 0 and "--server" in out.stdout
    cli = subprocess.run(
        [str(bin_dir / "iec-motion"), "--help"], capture_output=True, text=True, env=env
    )
    assert cli.returncode == 0 and "run" in cli.stdout

    # The installed server (not the repository's code: no PYTHONPATH, another cwd) serves
    # the bundled library that the wheel carries.
    log = tmp_path / "server.log"  # a file, not a pipe nobody reads (it could fill)
    proc = subprocess.Popen(
        [str(bin_dir / "iec-motion"), "serve", "--port", "0", "--data-dir", str(tmp_path / "d")],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=log.open("w"),
        text=True,
    )
    try:
        assert proc.stdout is not None
        start = time.monotonic()
        line = proc.stdout.readline()
        assert line.startswith("listening on "), (line, log.read_text()[-3000:])
        assert time.monotonic() - start < 120
        client = Client(f"127.0.0.1:{int(line.strip().rsplit(':', 1)[1])}")
        try:
            # Timeouts: a server whose workers cannot start hangs rather than fails (the
            # console script once ran the CLI again in each spawned worker).
            listed = client.library.ListMotions(pb.ListMotionsRequest(), timeout=120)
            created = client.sessions.CreateSession(
                pb.CreateSessionRequest(
                    engine=pb.ENGINE_EDIT, seed=1, edit=pb.EditOptions(motion_id="cmu/mb/02_01")
                ),
                timeout=300,
            )
        finally:
            client.close()
    finally:
        proc.terminate()
        proc.wait(15)
    bundled = {p.relative_to(BUNDLED).with_suffix("").as_posix() for p in BUNDLED.rglob("*.bvh")}
    assert {m.id for m in listed.motions} == bundled
    assert created.session.generations[-1].candidate_count == 4
    site = next((venv / "lib").glob("python3*/site-packages/iec_motion"))
    assert not (site / "__init__.py").resolve().is_relative_to(REPO)
