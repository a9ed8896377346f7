"""A real `iec-motion serve` in a subprocess on a free loopback port (the client
package's launcher, iec_motion/client/server.py), and typed stubs.

Shared by tests/test_service*.py, tests/test_rate.py and the benchmarks.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import grpc

REPO = Path(__file__).resolve().parents[1]
SERVER_PY = REPO / "server_py"
MOCAP = REPO / "tests" / "data" / "mocap"  # the same folder as tests/mocap.py's
sys.path.insert(0, str(SERVER_PY))

from iec_motion.client.server import ServeProcess  # noqa: E402
from iec_motion.proto import iec_motion_pb2 as pb  # noqa: E402
from iec_motion.proto import iec_motion_pb2_grpc as rpc  # noqa: E402

MiB = 1 << 20
CHANNEL_OPTIONS = [
    ("grpc.max_receive_message_length", 256 * MiB),
    ("grpc.max_send_message_length", 64 * MiB),
]


class Server(ServeProcess):
    """`python -m iec_motion serve --port 0` through the client package's launcher (the
    one way every program here starts a server); waits for its `listening on` line."""

    def start(self) -> Server:
        super().start()
        return self

    def restart(self) -> Server:
        super().restart()
        return self

    def __enter__(self) -> Server:
        return self.start()


class Client:
    def __init__(self, address: str, token: str | None = None) -> None:
        self.channel = grpc.insecure_channel(address, options=CHANNEL_OPTIONS)
        self.metadata: Sequence[tuple[str, str]] = (
            (("authorization", f"Bearer {token}"),) if token else ()
        )
        self.library = rpc.LibraryServiceStub(self.channel)
        self.sessions = rpc.SessionServiceStub(self.channel)

    def close(self) -> None:
        self.channel.close()

    # A context manager like Server, so a fixture reads `with Client(...) as c: yield c`.
    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def create(self, engine: int, seed: int = 1, **kw: object) -> pb.CreateSessionResponse:
        req = pb.CreateSessionRequest(engine=engine, seed=seed, **kw)  # type: ignore[arg-type]
        return self.sessions.CreateSession(req, metadata=self.metadata)

    def stream(
        self, session_id: str, secret: str, generation: int | None = None, chunk: int = 0
    ) -> list[pb.MotionChunk]:
        req = pb.StreamGenerationRequest(
            session_id=session_id, secret=secret, max_frames_per_chunk=chunk
        )
        if generation is not None:
            req.generation_id = generation
        return list(self.sessions.StreamGeneration(req, metadata=self.metadata))


def status_of(call: object) -> grpc.StatusCode:
    """Run a zero-argument callable and return the status code of the RpcError it raises."""
    try:
        result = call()  # type: ignore[operator]
        if hasattr(result, "__iter__") and not isinstance(result, (bytes, str)):
            list(result)
    except grpc.RpcError as exc:
        return exc.code()  # type: ignore[no-any-return]
    raise AssertionError("the call succeeded")


def run_rate(
    args: Sequence[str], cache_dir: Path, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """`python -m iec_motion rate ARGS` in a subprocess, on this checkout's code and with a
    cache folder of its own (so a test never reads another run's prepared files)."""
    env = dict(os.environ, PYTHONPATH=str(SERVER_PY), IEC_MOTION_CACHE=str(cache_dir))
    return subprocess.run(
        [sys.executable, "-m", "iec_motion", "rate", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def json_lines(proc: subprocess.CompletedProcess[str]) -> list[dict[str, Any]]:
    """The `rate --json` lines of a run that must have succeeded (its stderr shown if not)."""
    assert proc.returncode == 0, proc.stderr
    return [json.loads(x) for x in proc.stdout.splitlines()]
