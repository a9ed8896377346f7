"""UploadMotion on a full disk says so (RESOURCE_EXHAUSTED, what to do), not INTERNAL.
Needs a small tmpfs (root in CI); skipped where mounting is not permitted."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from probes import chain_bvh, code_of, timed
from service_harness import Client, Server, pb


@pytest.fixture()
def small_disk(tmp_path: Path) -> Iterator[Path]:
    disk = tmp_path / "disk"
    disk.mkdir()
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)],
            capture_output=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired):
        done = None
    if done is None or done.returncode != 0:
        pytest.skip("mounting a small tmpfs is not permitted here")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True, timeout=120)


def test_an_upload_on_a_full_disk_says_the_disk_is_full(
    small_disk: Path, prepared_cache: Path
) -> None:
    # The cache off the small disk: only the data dir is full.
    data = small_disk / "data"
    with (
        Server(data, "--engine-processes", "1", cache_dir=prepared_cache) as s,
        Client(s.address) as c,
    ):
        with open(small_disk / "filler", "wb", buffering=0) as f:
            for size in (65536, 4096, 1):  # to the last byte
                try:
                    while True:
                        f.write(b"\0" * size)
                except OSError:
                    pass
        req = pb.UploadMotionRequest(name="late", bvh=chain_bvh(4, 2000))
        answer, _ = timed(lambda: c.library.UploadMotion(req, timeout=120), 60.0)
        assert code_of(answer) == grpc.StatusCode.RESOURCE_EXHAUSTED, answer
        assert isinstance(answer, grpc.RpcError) and "disk is full" in (answer.details() or "")
