"""Processes as a user's terminal sees them, for the tests of `iec-motion run`: the live
members of a session (what a command left running), an Xvfb display, and `iec-motion run`
started in its own session and waited on until its server and viewer are up (Linux).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest


def _stat(pid: str) -> tuple[str, int] | None:
    """(state, session id) of a process, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces and parentheses: split after the last ")".
    fields = text[text.rindex(")") + 2 :].split()
    return fields[0], int(fields[3])


def session_members(sid: int) -> dict[int, str]:
    """The live processes of a session (zombies are dead, waiting to be reaped): pid ->
    command line. Every process `iec-motion run` starts stays in its session unless it
    calls setsid, which none does, so an orphan shows up here."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        st = _stat(entry.name)
        if st is None or st[1] != sid or st[0] == "Z":
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        out[int(entry.name)] = cmdline.strip()
    return out


def free_display() -> int:
    for n in range(140, 190):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    raise RuntimeError("no free X display number")


@contextlib.contextmanager
def xvfb_display() -> Iterator[str]:
    """An Xvfb server on a free display number: yields its DISPLAY (":N")."""
    n = free_display()
    xvfb = subprocess.Popen(
        ["Xvfb", f":{n}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(100):
            if Path(f"/tmp/.X11-unix/X{n}").exists():
                break
            time.sleep(0.1)
        yield f":{n}"
    finally:
        xvfb.terminate()
        xvfb.wait(10)


def wait_until_up(run: subprocess.Popen[bytes], viewer: str, log: Path) -> dict[int, str]:
    """Waits until `iec-motion run` (started with start_new_session) has its viewer and
    the server's engine processes running; returns its session's processes."""
    deadline = time.monotonic() + 120
    members: dict[int, str] = {}
    while time.monotonic() < deadline:
        members = session_members(run.pid)
        viewers = [c for c in members.values() if c.startswith(viewer)]
        engines = [c for c in members.values() if "multiprocessing" in c]
        if viewers and engines:
            time.sleep(1.0)  # let the viewer reach its event loop
            return session_members(run.pid)
        assert run.poll() is None, log.read_text()
        time.sleep(0.5)
    pytest.fail(f"never saw the viewer and the engines: {members}")


def wait_until_gone(sid: int, timeout: float = 20.0) -> dict[int, str]:
    """The session's processes still alive after `timeout` (empty: all ended)."""
    deadline = time.monotonic() + timeout
    while session_members(sid) and time.monotonic() < deadline:
        time.sleep(0.2)
    return session_members(sid)


def kill_session(sid: int) -> None:
    for pid in session_members(sid):
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass
