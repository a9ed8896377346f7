"""Large answers of the engine hosts through shared memory instead of a pipe.

A host's answer of megabytes (a generation's wire forms) through the executor's pipe
kept the host blocked until the server had read it all, 64 KB at a time, while the
server's process had the GIL for other work: the host sat idle, and so did its users. A
file in /dev/shm (a tmpfs: memory, not disk) is written in one copy and read in one.
The host writes it (`spool`); the server reads it back and deletes it as soon as the
answer arrives (`SpooledWire.load`, called by hosts.unspool); files nobody read (a call
that timed out, a server that died) are swept (`sweep`).
"""

from __future__ import annotations

import os
import secrets
import time
from dataclasses import dataclass
from pathlib import Path

from ..proto import iec_motion_pb2 as pb
from . import convert

#: Where spool files go, and their names: NAME + server pid + "-" + host pid + "-" + random.
DIR = Path("/dev/shm")
NAME = "iec-motion-spool-"
#: A spool file older than this was never read (its call timed out): deleted.
MAX_AGE_S = 600.0
#: In a host: this server's spool prefix (set by engine_host.start), or None: the pipe.
PREFIX: str | None = None


@dataclass(frozen=True)
class SpooledWire:
    """A wire form whose position bytes wait in a spool file."""

    skeleton: bytes
    frame_time: float
    num_frames: int
    num_joints: int
    frame_step: int
    path: str
    encoding: int = convert.FLOAT32
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 0.0

    def load(self) -> convert.WireMotion:
        path = Path(self.path)
        try:
            positions = path.read_bytes()
        finally:
            path.unlink(missing_ok=True)
        return convert.WireMotion(
            pb.Skeleton.FromString(self.skeleton),
            self.frame_time,
            self.num_frames,
            self.num_joints,
            positions,
            self.frame_step,
            self.encoding,
            self.origin,
            self.scale,
        )


#: Wire forms at least this large are spooled: a pipe holds 64 KB; smaller ones pass in one go.
SPOOL_MIN_BYTES = 64 << 10


def spool(wire: convert.WireMotion) -> convert.WireMotion | SpooledWire:
    """The wire form to send back: spooled to a file if this host has a spool folder."""
    if PREFIX is None or len(wire.positions) < SPOOL_MIN_BYTES:
        return wire
    path = f"{PREFIX}{os.getpid()}-{secrets.token_hex(8)}"
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        try:
            with memoryview(wire.positions) as view:
                written = 0
                while written < len(view):
                    written += os.write(fd, view[written:])
        finally:
            os.close(fd)
    except OSError:  # shared memory full or gone: the pipe still works
        Path(path).unlink(missing_ok=True)
        return wire
    return SpooledWire(
        wire.skeleton.SerializeToString(),
        wire.frame_time,
        wire.num_frames,
        wire.num_joints,
        wire.frame_step,
        path,
        wire.encoding,
        wire.origin,
        wire.scale,
    )


def prefix_for_this_server() -> str | None:
    """This server's spool file prefix, or None where there is no writable tmpfs (the
    answers then come through the pipe)."""
    if not (DIR.is_dir() and os.access(DIR, os.W_OK | os.X_OK)):
        return None
    return str(DIR / f"{NAME}{os.getpid()}-")


def sweep(max_age_s: float = MAX_AGE_S) -> None:
    """Delete spool files nobody will read: a dead server's, and this one's older than
    `max_age_s`."""
    if not DIR.is_dir():
        return
    now = time.time()
    for path in DIR.glob(f"{NAME}*"):
        try:
            pid = int(path.name[len(NAME) :].split("-", 1)[0])
            mine = pid == os.getpid()
            if (mine and now - path.stat().st_mtime > max_age_s) or (not mine and not _alive(pid)):
                path.unlink(missing_ok=True)
        except (ValueError, OSError):
            continue


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process: not ours to judge
    return True
