"""Start-up failures, a damaged store, a full disk, unread streams and bind rules (issue
13), over real `iec-motion serve` processes on loopback."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest
from service_harness import MOCAP, SERVER_PY, Client, Server, pb, status_of

from iec_motion import bvh


def serve(data_dir: Path, *args: str, timeout: float = 90) -> subprocess.CompletedProcess[str]:
    """Run `iec-motion serve` expecting it NOT to start."""
    env = dict(os.environ, PYTHONPATH=str(SERVER_PY))
    env.pop("IEC_MOTION_TOKEN", None)
    cmd = [sys.executable, "-m", "iec_motion", "serve", "--port", "0"]
    cmd += ["--data-dir", str(data_dir), *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


def one_clear_line(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith("iec-motion serve: ") and "Traceback" not in proc.stderr
    for word in words:
        assert word in lines[0], lines[0]


def make_store(data: Path, cache: Path, sessions: int = 3) -> None:
    with Server(data, cache_dir=cache) as s:
        c = Client(s.address)
        for i in range(sessions):
            c.create(pb.ENGINE_RETRIEVE, seed=i)
        c.close()


def test_garbage_store(tmp_path: Path) -> None:
    (tmp_path / "sessions.sqlite3").write_bytes(os.urandom(20000))
    one_clear_line(serve(tmp_path), "sessions.sqlite3", "damaged", "move it away")


def test_truncated_store(tmp_path: Path, prepared_cache: Path) -> None:
    make_store(tmp_path, prepared_cache, 30)
    store = tmp_path / "sessions.sqlite3"
    assert store.stat().st_size > 8192
    with open(store, "r+b") as f:
        f.truncate(store.stat().st_size // 2)
    (tmp_path / "sessions.sqlite3-wal").unlink(missing_ok=True)
    proc = serve(tmp_path)
    one_clear_line(proc, "sessions.sqlite3")


def test_zeroed_pages_are_found_at_start(tmp_path: Path, prepared_cache: Path) -> None:
    make_store(tmp_path, prepared_cache, 30)
    store = tmp_path / "sessions.sqlite3"
    size = store.stat().st_size
    page = 4096
    assert size >= 4 * page
    with open(store, "r+b") as f:
        for n in (1, size // page - 1):  # two pages: an early one and the last
            f.seek(n * page)
            f.write(b"\0" * page)
    one_clear_line(serve(tmp_path), "damaged")


def test_port_in_use(tmp_path: Path) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        env = dict(os.environ, PYTHONPATH=str(SERVER_PY))
        proc = subprocess.run(
            [sys.executable, "-m", "iec_motion", "serve", "--port", str(port)]
            + ["--data-dir", str(tmp_path)],
            capture_output=True,
            text=True,
            env=env,
            timeout=90,
        )
    one_clear_line(proc, "cannot listen", str(port))


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")
def test_certificate_key_mismatch(tmp_path: Path) -> None:
    for name in ("a", "b"):
        subprocess.run(
            ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2"]
            + ["-subj", "/CN=localhost", "-keyout", str(tmp_path / f"{name}.key")]
            + ["-out", str(tmp_path / f"{name}.pem")],
            check=True,
            capture_output=True,
            timeout=60,
        )
    proc = serve(
        tmp_path / "d", "--tls-cert", str(tmp_path / "a.pem"), "--tls-key", str(tmp_path / "b.key")
    )
    one_clear_line(proc, "--tls-cert", "private key")


def test_tokens_must_be_long_and_only_loopback_starts_without_one(tmp_path: Path) -> None:
    one_clear_line(serve(tmp_path, "--host", "0.0.0.0", "--token", " "), "16 visible")
    one_clear_line(serve(tmp_path, "--token", "short"), "16 visible")
    one_clear_line(serve(tmp_path, "--host", "0.0.0.0"), "needs a token")
    # Loopback in all its spellings starts without one.
    for host in ("127.0.0.2", "localhost", "::1"):
        try:
            with Server(tmp_path / host.replace(":", "_"), host=host):
                pass
        except RuntimeError as exc:  # e.g. no IPv6 loopback on this machine
            if host == "::1" and "cannot listen" in str(exc):
                continue
            raise


def _mount_tmpfs(path: Path, size: str, *options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    opts = ",".join([f"size={size}", *options])
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
            capture_output=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)


@pytest.fixture()
def small_disk(tmp_path: Path) -> Iterator[Path]:
    disk = tmp_path / "disk"
    if not _mount_tmpfs(disk, "3m"):
        pytest.skip("mounting a small tmpfs is not permitted here")
    try:
        yield disk
    finally:
        _umount(disk)


def test_read_only_data_dir(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    if not _mount_tmpfs(ro, "1m", "ro"):
        pytest.skip("mounting a read-only tmpfs is not permitted here")
    try:
        one_clear_line(serve(ro), str(ro))
    finally:
        _umount(ro)


def test_a_full_disk_is_resource_exhausted_and_survived(
    small_disk: Path, prepared_cache: Path
) -> None:
    data = small_disk / "data"
    with Server(data, cache_dir=prepared_cache) as s:
        c = Client(s.address)
        made = c.create(pb.ENGINE_GENERATE, seed=5)
        ref = pb.SessionRef(session_id=made.session.session_id, secret=made.secret)
        # Fill the disk.
        filler = small_disk / "filler"
        with open(filler, "wb") as f:
            try:
                while True:
                    f.write(b"\0" * 65536)
                    f.flush()
            except OSError:
                pass
        codes = []
        for i in range(40):  # keep writing sessions until the store hits the full disk
            try:
                c.create(pb.ENGINE_GENERATE, seed=100 + i)
            except grpc.RpcError as exc:
                codes.append((exc.code(), exc.details()))
                break
        assert codes, "the disk never filled"
        code, details = codes[0]
        assert code == grpc.StatusCode.RESOURCE_EXHAUSTED, details
        assert "full" in details and "free space" in details
        # Rating: refused the same way, nothing half-stored; reads keep working.
        n = made.session.generations[0].candidate_count
        rate = pb.RateRequest(
            session_id=ref.session_id,
            secret=ref.secret,
            generation_id=made.session.current_generation_id,
            scores=[3] * n,
            request_id=uuid.uuid4().hex,
        )
        assert status_of(lambda: c.sessions.Rate(rate)) == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert c.sessions.GetSession(ref).current_generation_id == 0
        assert c.stream(ref.session_id, ref.secret)
        # Deleting works on the full disk, and frees space.
        c.sessions.DeleteSession(ref)
        assert status_of(lambda: c.sessions.GetSession(ref)) == grpc.StatusCode.NOT_FOUND
        # Space returns: the server recovers without a restart.
        filler.unlink()
        again = c.create(pb.ENGINE_GENERATE, seed=7)
        rate.session_id, rate.secret = again.session.session_id, again.secret
        assert c.sessions.Rate(rate).generation_id == 1
        c.close()
        # And it starts again on that store.
        s.kill()
        s.start()
        c = Client(s.address)
        assert (
            c.sessions.GetSession(
                pb.SessionRef(session_id=again.session.session_id, secret=again.secret)
            ).current_generation_id
            == 1
        )
        c.close()


def test_unread_streams_are_bounded(tmp_path: Path, prepared_cache: Path) -> None:
    from iec_motion.proto import iec_motion_pb2_grpc as rpc

    walk = bvh.load(MOCAP / "cmu" / "mb" / "02_01.bvh")
    # 20,000 frames (9 MB of positions): more than HTTP/2 windows let through unread.
    long = walk.with_values(np.tile(walk.values, (60, 1)))
    with Server(
        tmp_path, "--stream-idle-seconds", "8", "--max-streams", "6", cache_dir=prepared_cache
    ) as s:
        c = Client(s.address)
        info = c.library.UploadMotion(
            pb.UploadMotionRequest(name="long", bvh=bvh.dumps(long).encode())
        )
        channels = [grpc.insecure_channel(s.address) for _ in range(3)]
        stuck = []
        for ch in channels:
            lib = rpc.LibraryServiceStub(ch)
            for _ in range(2):
                call = lib.StreamMotion(
                    pb.StreamMotionRequest(motion_id=info.id, max_frames_per_chunk=1)
                )
                next(call)  # read one message, then stop reading
                stuck.append(call)
        # The limit: a seventh stream is refused at once, "retry" (the server's share is
        # full, not this client's 128).
        code = status_of(
            lambda: list(c.library.StreamMotion(pb.StreamMotionRequest(motion_id="fair/dab")))
        )
        assert code == grpc.StatusCode.UNAVAILABLE
        # Stalled streams are ended after the idle timeout, freeing their slots.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                list(c.library.StreamMotion(pb.StreamMotionRequest(motion_id="fair/dab")))
                break
            except grpc.RpcError:
                time.sleep(0.5)
        else:
            raise AssertionError("stalled streams were never ended")
        ended = []
        for call in stuck:
            try:
                for _ in call:
                    pass
                ended.append(grpc.StatusCode.OK)
            except grpc.RpcError as exc:
                ended.append(exc.code())
        assert grpc.StatusCode.DEADLINE_EXCEEDED in ended, ended
        for ch in channels:
            ch.close()
        c.close()
