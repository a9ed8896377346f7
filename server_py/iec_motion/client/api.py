"""The gRPC API as a client sees it: stubs with the call metadata, and streamed
candidates gathered into arrays (`Shown`)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Api", "Shown", "collect", "rate_with_retries", "tls_credentials"]


@dataclass
class Shown:
    """One streamed candidate: header fields plus (F, J, 3) float64 positions (metres)."""

    index: int
    label: str
    motion_id: str
    start_time: float
    end_time: float
    frame_time: float
    skeleton: Any  # pb.Skeleton, or anything with its four fields
    positions: np.ndarray


def collect(chunks: Iterator[Any]) -> tuple[int, list[Shown]]:
    """(generation id, candidates in order) from a StreamGeneration / StreamMotion reply."""
    shown: dict[int, Shown] = {}
    parts: dict[int, list[Any]] = {}
    generation = 0
    for c in chunks:
        generation = c.generation_id
        if c.HasField("header"):
            h = c.header
            shown[c.candidate_index] = Shown(
                c.candidate_index,
                h.label,
                h.motion_id,
                h.start_time,
                h.end_time,
                h.frame_time,
                h.skeleton,
                np.zeros((0,)),
            )
            parts[c.candidate_index] = []
        else:
            parts[c.candidate_index].append(c.frames)
    for index, s in shown.items():
        frames = sorted(parts[index], key=lambda f: f.first_frame)
        joints = len(s.skeleton.joint_names)
        data = b"".join(f.positions for f in frames)
        s.positions = np.frombuffer(data, dtype="<f4").reshape(-1, joints, 3).astype(np.float64)
    return generation, [shown[i] for i in sorted(shown)]


class Api:
    """Stubs plus the call metadata (token)."""

    def __init__(
        self,
        address: str,
        token: str | None = None,
        channel: Any = None,
        tls: Any = None,
    ) -> None:
        """`tls`: grpc.ssl_channel_credentials (see `tls_credentials`), else plaintext."""
        import grpc

        from ..proto import iec_motion_pb2 as pb
        from ..proto import iec_motion_pb2_grpc as rpc

        self.pb = pb
        options = [
            ("grpc.max_receive_message_length", 256 << 20),
            ("grpc.max_send_message_length", 64 << 20),
        ]
        if channel is None:
            channel = (
                grpc.secure_channel(address, tls, options=options)
                if tls is not None
                else grpc.insecure_channel(address, options=options)
            )
        self.channel = channel
        self.md = (("authorization", f"Bearer {token}"),) if token else ()
        self.library = rpc.LibraryServiceStub(self.channel)
        self.sessions = rpc.SessionServiceStub(self.channel)

    def motion_ids(self, uploaded: bool = True) -> list[str]:
        """The library's motion ids (uploaded=False: the server's own library only)."""
        reply = self.library.ListMotions(self.pb.ListMotionsRequest(), metadata=self.md)
        return [m.id for m in reply.motions if uploaded or not m.uploaded]

    def stream_motion(self, motion_id: str) -> Shown:
        req = self.pb.StreamMotionRequest(motion_id=motion_id)
        _, shown = collect(self.library.StreamMotion(req, metadata=self.md))
        return shown[0]

    def stream(self, session_id: str, secret: str, generation: int) -> tuple[int, list[Shown]]:
        req = self.pb.StreamGenerationRequest(
            session_id=session_id, secret=secret, generation_id=generation
        )
        return collect(self.sessions.StreamGeneration(req, metadata=self.md))

    def close(self) -> None:
        self.channel.close()


def rate_with_retries(api: Api, req: Any, attempts: int = 4) -> Any:
    """Rate; if the reply is lost (UNAVAILABLE, DEADLINE_EXCEEDED) send the same request
    again: its request_id makes the server answer a stored Rate with what it produced
    instead of rating twice or refusing."""
    import grpc

    for attempt in range(attempts):
        try:
            return api.sessions.Rate(req, metadata=api.md, timeout=120)
        except grpc.RpcError as exc:
            retry = exc.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
            if not retry or attempt == attempts - 1:
                raise
            time.sleep(0.5 * 2**attempt)
    raise AssertionError("unreachable")


def tls_credentials(ca: Path | None, cert: Path | None = None, key: Path | None = None) -> Any:
    """Credentials that verify the server against `ca` (PEM; None = the system's roots)
    and, with cert and key, present a client certificate."""
    import grpc

    if (cert is None) != (key is None):
        raise ValueError("a client certificate needs both --tls-cert and --tls-key")
    try:
        return grpc.ssl_channel_credentials(
            root_certificates=ca.read_bytes() if ca else None,
            private_key=key.read_bytes() if key else None,
            certificate_chain=cert.read_bytes() if cert else None,
        )
    except OSError as exc:
        raise ValueError(f"cannot read the TLS files: {exc}") from None
