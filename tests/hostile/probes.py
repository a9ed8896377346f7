"""What the hostile probes share: small legal BVH files of a chosen size, a server with
its client, and a bound on how long one call may take."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import TypeVar

import grpc

T = TypeVar("T")

#: The shared token server's client token and admin token (conftest.token_server; the
#: admin one is given by the variable `serve --help` names).
USER_TOKEN = "hostile-user-token-0123456789-abcdef"
ADMIN_TOKEN = "hostile-admin-token-0123456789-abcdef"


def chain_bvh(joints: int, frames: int, frame_time: float = 1 / 120) -> bytes:
    """A legal chain of `joints` joints (the root with 6 channels, the rest 3 rotations)
    and `frames` frames of a gentle swing: what any exporter writes, at any size."""
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0"]
    lines.append("CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
    for j in range(1, joints):
        lines += [f"JOINT j{j}", "{", "OFFSET 0 10 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 10 0", "}"]
    lines += ["}"] * joints
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time:.7f}"]
    head = ("\n".join(lines) + "\n").encode()
    rest = " ".join(["0"] * (3 * (joints - 1)))
    rows = [f"0 90 0 {f % 7} 0 0 {rest}\n".encode() for f in range(7)]
    return head + b"".join(rows[f % 7] for f in range(frames))


def timed(call: Callable[[], T], bound_s: float) -> tuple[T | grpc.RpcError, float]:
    """(its result or its RpcError, seconds); fails if it took longer than `bound_s`."""
    start = time.monotonic()
    try:
        out: T | grpc.RpcError = call()
    except grpc.RpcError as exc:
        out = exc
    spent = time.monotonic() - start
    assert spent < bound_s, f"took {spent:.1f} s (bound {bound_s} s)"
    return out, spent


def code_of(result: object) -> grpc.StatusCode:
    return result.code() if isinstance(result, grpc.RpcError) else grpc.StatusCode.OK


def niceness(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[16])  # field 19, "nice"


def hosts_of(pid: int) -> list[int]:
    """The server's engine hosts (their light lanes): its spawned children (not
    multiprocessing's resource tracker) at the server's own niceness; upload workers,
    heavy lanes and background workers run nicer (5, 19), and are left alone so that a
    shared server's other work goes on."""
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            for child in (int(x) for x in f.read().split()):
                with open(f"/proc/{child}/cmdline", "rb") as g:
                    cmdline = g.read()
                spawned = b"spawn_main" in cmdline and b"resource_tracker" not in cmdline
                if spawned and niceness(child) == niceness(pid):
                    out.append(child)
    return out
