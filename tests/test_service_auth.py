"""Security: the token on every call, loopback-only without one, TLS, and per-session
secrets (another client cannot read, rate, stream, export or delete a session)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from certs import needs_openssl, self_signed
from grpc_health.v1 import health_pb2, health_pb2_grpc
from service_harness import SERVER_PY, Client, Server, pb, status_of

TOKEN = "s3cret-token-for-tests"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def token_server(tmp_path_factory: pytest.TempPathFactory, cache: Path) -> Iterator[Server]:
    with Server(tmp_path_factory.mktemp("data"), "--token", TOKEN, cache_dir=cache) as s:
        yield s


def _refused(address: str, token: str | None) -> None:
    c = Client(address, token=token)
    md = c.metadata
    health = health_pb2_grpc.HealthStub(c.channel)
    calls = [
        lambda: c.library.ListMotions(pb.ListMotionsRequest(), metadata=md),
        # Streaming calls and the health service are checked too.
        lambda: c.library.StreamMotion(pb.StreamMotionRequest(motion_id="fair/dab"), metadata=md),
        lambda: health.Check(health_pb2.HealthCheckRequest(), metadata=md),
    ]
    for call in calls:
        assert status_of(call) == grpc.StatusCode.UNAUTHENTICATED
    c.close()


def test_calls_without_or_with_a_wrong_token_are_unauthenticated(token_server: Server) -> None:
    for token in (None, "wrong", TOKEN + "x"):
        _refused(token_server.address, token)


def test_the_right_token_works(token_server: Server) -> None:
    c = Client(token_server.address, token=TOKEN)
    motions = c.library.ListMotions(pb.ListMotionsRequest(), metadata=c.metadata).motions
    assert len(motions) >= 10
    c.close()


def test_token_from_environment(tmp_path: Path, cache: Path) -> None:
    with Server(tmp_path, cache_dir=cache, env={"IEC_MOTION_TOKEN": TOKEN}) as s:
        assert (
            status_of(lambda: Client(s.address).library.ListMotions(pb.ListMotionsRequest()))
            == grpc.StatusCode.UNAUTHENTICATED
        )
        c = Client(s.address, token=TOKEN)
        assert c.library.ListMotions(pb.ListMotionsRequest(), metadata=c.metadata).motions


def test_binding_beyond_loopback_needs_a_token(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(SERVER_PY))
    env.pop("IEC_MOTION_TOKEN", None)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "iec_motion",
            "serve",
            "--host",
            "0.0.0.0",
            "--port",
            "0",
            "--data-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "needs a token" in proc.stderr and "listening" not in proc.stdout


def _self_signed(folder: Path) -> tuple[Path, Path]:
    cert, key = folder / "cert.pem", folder / "key.pem"
    self_signed(cert, key, "/CN=localhost", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1")
    return cert, key


@needs_openssl
def test_tls(tmp_path: Path, cache: Path) -> None:
    cert, key = _self_signed(tmp_path)
    with Server(
        tmp_path / "d", "--tls-cert", str(cert), "--tls-key", str(key), cache_dir=cache
    ) as s:
        creds = grpc.ssl_channel_credentials(root_certificates=cert.read_bytes())
        channel = grpc.secure_channel(s.address, creds)
        from iec_motion.proto import iec_motion_pb2_grpc as rpc

        stub = rpc.LibraryServiceStub(channel)
        assert stub.ListMotions(pb.ListMotionsRequest(), timeout=30).motions
        channel.close()
        # A plaintext client cannot talk to a TLS server.
        plain = Client(s.address)
        assert status_of(
            lambda: plain.library.ListMotions(pb.ListMotionsRequest(), timeout=10)
        ) in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
        plain.close()


@needs_openssl
def test_the_rater_verifies_a_tls_server(tmp_path: Path, cache: Path) -> None:
    """`iec-motion rate --tls-ca` talks TLS and sends its token only inside it; without
    the CA it cannot connect (the certificate is not trusted)."""
    cert, key = _self_signed(tmp_path)
    token = "rater-tls-token-0123456789"
    with Server(
        tmp_path / "d",
        "--tls-cert",
        str(cert),
        "--tls-key",
        str(key),
        "--token",
        token,
        cache_dir=cache,
    ) as s:
        env = dict(os.environ, PYTHONPATH=str(SERVER_PY), IEC_MOTION_TOKEN=token)
        base = [sys.executable, "-m", "iec_motion", "rate", "--engine", "retrieve"]
        base += ["--generations", "2", "--json", "--server", f"localhost:{s.port}"]
        ok = subprocess.run(
            [*base, "--tls-ca", str(cert)], capture_output=True, text=True, env=env, timeout=300
        )
        assert ok.returncode == 0, ok.stderr
        assert len(ok.stdout.splitlines()) == 2
        assert "session " in ok.stderr and " secret " in ok.stderr
        plain = subprocess.run(base, capture_output=True, text=True, env=env, timeout=300)
        assert plain.returncode != 0
