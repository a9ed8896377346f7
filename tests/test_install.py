"""The user's way in, as the README writes it: its commands run in a fresh copy of the
repository with a fresh venv and an empty build folder, no root, no system protoc. Before
that, the checks that stop a setup at once when Rust (or Python, or a C compiler) is
missing, naming what to install.

The README test is slow (it builds the viewer from scratch, ~15 min on two cores): marked
`slow`, left out of the default run (pyproject's addopts) and run once by .ci/test. When
.ci/test's own setup has just built the viewer from scratch, or a from-scratch build of
the same dependencies has passed this test before (IEC_MOTION_COLD_BUILD_DONE says which),
it reuses that build (CARGO_TARGET_DIR) rather than pay for another one.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import kill_session, session_members, wait_until_gone, wait_until_up, xvfb_display
from service_harness import REPO, Client, pb

BUNDLED = REPO / "server_py" / "iec_motion" / "data"
SETUP = REPO / ".ci" / "setup"
BACKEND = REPO / "build_backend" / "iec_motion_build.py"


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


def without_rust(env: dict[str, str]) -> dict[str, str]:
    """`env` with no cargo or rustc on PATH (and no rustup home to find one in)."""
    keep = [
        d
        for d in env["PATH"].split(os.pathsep)
        if d and not (Path(d) / "cargo").exists() and not (Path(d) / "rustc").exists()
    ]
    return {**env, "PATH": os.pathsep.join(keep)}


def fake_tools(folder: Path, **scripts: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, body in scripts.items():
        (folder / name).write_text("#!/bin/sh\n" + body + "\n")
        (folder / name).chmod(0o755)
    return folder


# ------------------------------------------------------------------ prerequisites


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_setup_names_every_missing_prerequisite_before_any_long_step(tmp_path: Path) -> None:
    # Rust too old, Python too old, and an apt-get that records being called: the script
    # must stop before it, with one message naming both and how to get them.
    tools = fake_tools(
        tmp_path / "bin",
        rustc='echo "rustc 1.80.1 (3f5fd8dd4 2024-08-06)"',
        cargo='echo "cargo 1.80.1"',
        **{"apt-get": f"touch {tmp_path / 'apt-ran'}; exit 1"},
        python3="echo 3.9",
    )
    env = without_rust(dict(os.environ))
    env.update(
        PATH=f"{tools}{os.pathsep}{env['PATH']}",
        HOME=str(tmp_path),  # no ~/.cargo/bin to find
        IEC_MOTION_BUILD_DIR=str(tmp_path / "cache"),
        PYTHON=str(tools / "python3"),
    )
    start = time.monotonic()
    out = subprocess.run(["bash", str(SETUP)], env=env, capture_output=True, text=True)
    assert out.returncode == 1, out.stdout + out.stderr
    assert time.monotonic() - start < 60
    assert "Rust >= 1.95" in out.stderr and "rustup update" in out.stderr
    assert "Python >= 3.11" in out.stderr and "3.9" in out.stderr
    assert out.stderr.count("\n  - ") >= 2  # both in the one message
    assert not (tmp_path / "apt-ran").exists() and not (tmp_path / "cache").exists()

    # No Rust at all: how to install it, with rustup.
    del env["PYTHON"]
    (tools / "rustc").unlink()
    (tools / "cargo").unlink()
    out = subprocess.run(["bash", str(SETUP)], env=env, capture_output=True, text=True)
    assert out.returncode == 1 and "sh.rustup.rs" in out.stderr, out.stderr
    assert not (tmp_path / "apt-ran").exists()


def test_build_without_rust_stops_at_once_saying_how_to_install_it(tmp_path: Path) -> None:
    # The build backend's check, run as pip runs it first (get_requires_for_build_wheel).
    code = (
        f"import sys; sys.path.insert(0, {str(BACKEND.parent)!r}); import iec_motion_build as b;"
        " b.get_requires_for_build_wheel()"
    )
    env = without_rust(dict(os.environ))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 1, out.stderr
    assert "Rust >= 1.95" in out.stderr and "sh.rustup.rs" in out.stderr
    # A Rust that is too old is named with its version and how to update it.
    tools = fake_tools(tmp_path / "bin", rustc='echo "rustc 1.70.0 (x)"', cargo="echo cargo")
    env["PATH"] = f"{tools}{os.pathsep}{env['PATH']}"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 1 and "1.70" in out.stderr and "rustup update" in out.stderr


# ------------------------------------------------------------------ the README, as written


def readme_user_path() -> list[str]:
    """The commands of the README's "As a user, no root" block."""
    text = (REPO / "README.md").read_text()
    after = text[text.index("**As a user, no root.**") :]
    block = re.search(r"```sh\n(.*?)```", after, flags=re.S)
    assert block is not None
    return [line for line in block[1].splitlines() if line.strip()]


@pytest.mark.slow
def test_readme_user_path_in_a_fresh_clone_from_scratch(tmp_path: Path) -> None:
    install, run_line = readme_user_path()
    assert ".venv/bin/pip install ." in install and run_line == ".venv/bin/iec-motion run"
    src = clone(tmp_path / "iec-motion")
    env = no_protoc_env(tmp_path)
    env.pop("IEC_MOTION_VIEWER", None)  # the viewer must be the one this install made
    if not env.pop("IEC_MOTION_COLD_BUILD_DONE", ""):
        # An empty build folder: the clone's own target/, as a user's first build has.
        env.pop("CARGO_TARGET_DIR", None)
    assert not (src / "target").exists()

    # Without Rust it stops within seconds, and says how to install it.
    start = time.monotonic()
    out = subprocess.run(
        ["bash", "-c", install], cwd=src, env=without_rust(env), capture_output=True, text=True
    )
    assert out.returncode != 0 and "sh.rustup.rs" in out.stdout + out.stderr, out.stderr
    assert time.monotonic() - start < 180
    shutil.rmtree(src / ".venv")

    start = time.monotonic()
    build = subprocess.run(
        ["bash", "-c", install], cwd=src, env=env, capture_output=True, text=True, timeout=3600
    )
    took = time.monotonic() - start
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-6000:]
    assert "system protoc was called" not in build.stdout + build.stderr
    print(f"README install: {took / 60:.1f} min (CARGO_TARGET_DIR={env.get('CARGO_TARGET_DIR')})")
    bin_dir = src / ".venv" / "bin"

    # Both commands are in the venv's bin, the viewer next to the CLI that starts it.
    viewer = bin_dir / "iec-motion-viewer"
    assert viewer.is_file() and os.access(viewer, os.X_OK)
    out = subprocess.run([str(viewer), "--help"], capture_output=True, text=True, env=env)
    assert out.returncode == 0 and "--server" in out.stdout
    cli = subprocess.run(
        [str(bin_dir / "iec-motion"), "--help"], capture_output=True, text=True, env=env
    )
    assert cli.returncode == 0 and "run" in cli.stdout

    # The README's next line, as written, under Xvfb: the server and the viewer start,
    # and SIGTERM ends them both.
    if shutil.which("Xvfb") is not None and sys.platform.startswith("linux"):
        _run_line_under_xvfb(run_line, src, env, tmp_path, str(viewer.resolve()))

    _serve_from_the_install(bin_dir, env, tmp_path, src)


def _run_line_under_xvfb(
    line: str, src: Path, env: dict[str, str], tmp_path: Path, viewer: str
) -> None:
    log_path = tmp_path / "run.log"
    run_env = {
        **env,
        "IEC_MOTION_DATA": str(tmp_path / "user-data"),  # never the user's own
        "IEC_MOTION_VIEWER_DATA": str(tmp_path / "viewer-data"),
    }
    run_env.pop("WAYLAND_DISPLAY", None)
    with xvfb_display() as display, log_path.open("w") as log:
        run = subprocess.Popen(
            line.split(),
            cwd=src,
            env={**run_env, "DISPLAY": display},
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        try:
            wait_until_up(run, viewer, log_path)
            run.terminate()
            assert run.wait(60) == 128 + 15, log_path.read_text()
            assert wait_until_gone(run.pid) == {}, session_members(run.pid)
        finally:
            kill_session(run.pid)


def _serve_from_the_install(bin_dir: Path, env: dict[str, str], tmp_path: Path, src: Path) -> None:
    """The installed server (not the repository's code: no PYTHONPATH, another cwd) serves
    the bundled library that the wheel carries."""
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
    site = next((src / ".venv" / "lib").glob("python3*/site-packages/iec_motion"))
    assert not (site / "__init__.py").resolve().is_relative_to(REPO)
    assert not (site / "__init__.py").resolve().is_relative_to(src / "server_py")
