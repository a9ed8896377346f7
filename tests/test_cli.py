"""The `iec-motion` command as a person meets it: `iec-motion run` (a real server and the
real viewer, under Xvfb) ends everything it started when it is told to stop, and the
help and the README tell every option the same way.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from processes import (
    kill_session,
    session_members,
    wait_until_gone,
    wait_until_up,
    xvfb_display,
)
from service_harness import MOCAP, REPO, SERVER_PY

from iec_motion.cli import build_parser

VIEWER = os.environ.get("IEC_MOTION_VIEWER") or shutil.which("iec-motion-viewer") or ""


@pytest.fixture
def display() -> Iterator[str]:
    with xvfb_display() as shown:
        yield shown


def _library(tmp: Path) -> Path:
    """Three small clips of one skeleton: a fast start."""
    lib = tmp / "library"
    lib.mkdir()
    for name in ("01_01", "02_01", "01_03"):
        src = MOCAP / "cmu" / "mb" / f"{name}.bvh"
        shutil.copyfile(src.resolve(), lib / f"{name}.bvh")
    return lib


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="needs Xvfb (xvfb)")
@pytest.mark.skipif(not Path(VIEWER).is_file(), reason="viewer binary not built")
@pytest.mark.parametrize(
    ("name", "to_group"),
    [("SIGTERM", False), ("SIGHUP", True), ("SIGINT", True)],
    # A terminal sends SIGINT (Ctrl-C) and SIGHUP (closed) to its foreground group.
    ids=["SIGTERM", "SIGHUP to the group", "Ctrl-C: SIGINT to the group"],
)
def test_run_ends_server_and_viewer_on_a_signal(
    tmp_path: Path, display: str, name: str, to_group: bool
) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SERVER_PY) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(
        DISPLAY=display,
        IEC_MOTION_VIEWER=VIEWER,
        IEC_MOTION_VIEWER_DATA=str(tmp_path / "viewer-data"),  # never the user's
    )
    env.pop("WAYLAND_DISPLAY", None)
    cmd = [sys.executable, "-m", "iec_motion", "run", "--data-dir", str(tmp_path / "data")]
    cmd += ["--library", str(_library(tmp_path))]
    log = (tmp_path / "run.log").open("w")
    # Its own session, as a terminal gives a command: every process it starts is in it.
    run = subprocess.Popen(cmd, env=env, stdout=log, stderr=log, start_new_session=True)
    sid = run.pid
    try:
        up = wait_until_up(run, VIEWER, tmp_path / "run.log")
        assert len(up) >= 4, up  # run, server, engine process(es), viewer

        sig = getattr(signal, name)
        if to_group:
            os.killpg(sid, sig)
        else:
            run.send_signal(sig)
        assert run.wait(60) == 128 + sig
        assert wait_until_gone(sid) == {}, "left running"
        text = (tmp_path / "run.log").read_text()
        assert "Traceback" not in text, text
    finally:
        kill_session(sid)
        log.close()


# A stand-in for the viewer, for the tests of `run` that need no display: it connects to
# the server it is given (exit 7 if it can, 3 if not) or, with STAND_IN_WAIT set, waits
# until the server is gone (exit 0).
STAND_IN = """\
import os, socket, sys, time
host, port = sys.argv[sys.argv.index("--server") + 1].removeprefix("http://").split(":")
def up():
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
        return True
    except OSError:
        return False
if not os.environ.get("STAND_IN_WAIT"):
    sys.exit(7 if up() else 3)
deadline = time.monotonic() + 60
while up() and time.monotonic() < deadline:
    time.sleep(0.2)
"""


def _run_with_a_stand_in(
    tmp_path: Path, *extra: str, wait: bool = False
) -> tuple[subprocess.Popen[str], Path]:
    """`iec-motion run` in a session of its own with the stand-in viewer; the run and
    its log (stdout and stderr)."""
    viewer = tmp_path / "viewer"
    viewer.write_text(f"#!{sys.executable}\n{STAND_IN}")
    viewer.chmod(0o755)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SERVER_PY) + os.pathsep + env.get("PYTHONPATH", "")
    env["IEC_MOTION_VIEWER"] = str(viewer)
    env.pop("STAND_IN_WAIT", None)
    env.update({"STAND_IN_WAIT": "1"} if wait else {})
    cmd = [sys.executable, "-m", "iec_motion", "run", "--data-dir", str(tmp_path / "data")]
    log = tmp_path / "run.log"
    with log.open("w") as out:
        run = subprocess.Popen(
            [*cmd, *extra], env=env, stdout=out, stderr=out, text=True, start_new_session=True
        )
    return run, log


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_run_gives_the_viewer_its_server_and_ends_it_with_the_viewer(tmp_path: Path) -> None:
    run, log = _run_with_a_stand_in(tmp_path, "--library", str(_library(tmp_path)))
    try:
        # 7: the viewer reached the server at the address it was given; its exit status
        # is the command's.
        assert run.wait(120) == 7, log.read_text()
        assert wait_until_gone(run.pid) == {}, "left running"
        assert log.read_text() == ""
    finally:
        kill_session(run.pid)


def test_run_says_why_the_server_did_not_start(tmp_path: Path) -> None:
    run, log = _run_with_a_stand_in(tmp_path, "--library", str(tmp_path / "none"))
    try:
        assert run.wait(120) == 1
        text = log.read_text()
        # The server's own message, passed on; no traceback.
        assert "iec-motion run: the server did not start" in text, text
        assert "does not exist" in text and "Traceback" not in text, text
    finally:
        kill_session(run.pid)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_run_says_when_the_server_ends_on_its_own(tmp_path: Path) -> None:
    run, log = _run_with_a_stand_in(tmp_path, "--library", str(_library(tmp_path)), wait=True)
    try:
        deadline = time.monotonic() + 120
        servers: list[int] = []
        while not servers and time.monotonic() < deadline:
            assert run.poll() is None, log.read_text()
            members = session_members(run.pid)
            viewers = [p for p, c in members.items() if "viewer" in c]
            servers = [p for p, c in members.items() if " serve " in c] if viewers else []
            time.sleep(0.2)
        assert len(servers) == 1, session_members(run.pid)
        os.kill(servers[0], signal.SIGKILL)
        # The viewer saw it go and closed (exit 0): the command still fails, and says so.
        assert run.wait(60) == 1, log.read_text()
        text = log.read_text()
        assert "iec-motion run: the server ended on its own (exit status -9)" in text, text
        assert wait_until_gone(run.pid) == {}, "left running"
    finally:
        kill_session(run.pid)


# ------------------------------------------------------------------ help and README


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_option_of_every_command_has_help() -> None:
    commands = _commands()
    assert {"serve", "run", "rate", "index"} <= set(commands)
    for name, parser in commands.items():
        for action in parser._actions:
            flags = "/".join(action.option_strings) or action.dest
            assert action.help and action.help.strip(), f"iec-motion {name} {flags}: no help"


def test_every_option_of_the_viewer_has_help() -> None:
    viewer_help = _viewer_help()
    # The viewer's own list: each option line says what it does.
    listed = [line for line in viewer_help.splitlines() if line.startswith("  -")]
    assert len(listed) >= 10, viewer_help
    for line in listed:
        # "  --flag [VALUE]" then at least two spaces, then the description.
        assert re.match(r"  --?\S+(?: \S+)?\s{2,}\S", line), f"iec-motion-viewer: {line!r}"


def _options(usage: str) -> dict[str, bool]:
    """Each --option of a usage text -> whether it stands inside [...] (optional)."""
    out: dict[str, bool] = {}
    depth = 0
    for m in re.finditer(r"\[|\]|--[a-z][a-z-]*", usage):
        tok = m.group()
        if tok == "[":
            depth += 1
        elif tok == "]":
            depth -= 1
        else:
            out.setdefault(tok, depth > 0)
    return out


def _readme_usage() -> dict[str, list[str]]:
    """The README's usage lines (with their continuation lines), by command."""
    text = (REPO / "README.md").read_text()
    out: dict[str, list[str]] = {}
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        current: list[str] | None = None
        for line in block.splitlines():
            found = re.match(r"(?:\S*/)?(iec-motion(?:-viewer)?)((?: [a-z]+)?)\b(.*)", line)
            if found and not line.startswith(" "):
                cmd = found[1] + (found[2] if found[1] == "iec-motion" else "")
                current = out.setdefault(cmd.strip(), [])
                current.append(found[3].split("#")[0])
            elif line.startswith(" ") and current is not None:
                current[-1] += " " + line.split("#")[0]
            else:
                current = None
    return out


def _viewer_help() -> str:
    if not Path(VIEWER).is_file():
        pytest.skip("viewer binary not built")
    out = subprocess.run([VIEWER, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_readme_usage_lines_match_the_help() -> None:
    readme = _readme_usage()
    commands = _commands()
    shown = {name for name in readme if name.startswith("iec-motion ")}
    assert {"iec-motion run", "iec-motion serve", "iec-motion rate", "iec-motion index"} <= shown
    for name in sorted(shown):
        parser = commands[name.split()[1]]
        helped = _options(parser.format_usage())
        required = {o for o, optional in helped.items() if not optional}
        for line in readme[name]:
            given = _options(line)
            for option, optional in given.items():
                assert option in helped, f"README: {name} {option} is not in its --help"
                assert optional == helped[option], (
                    f"README: {name} shows {option} as "
                    f"{'optional' if optional else 'required'}; --help says otherwise"
                )
            assert required <= set(given), f"README: {name} lacks {required - set(given)}"


def test_readme_viewer_lines_match_its_help() -> None:
    readme = _readme_usage()
    viewer = _options(_viewer_help())
    assert "iec-motion-viewer" in readme
    for line in readme["iec-motion-viewer"]:
        for option in _options(line):
            assert option in viewer, f"README: iec-motion-viewer {option} is not in its --help"
