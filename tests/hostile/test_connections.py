"""One program cannot lock others out by opening connections that never finish their
handshake: the server's connection cap is far above a program's quick burst (it follows
the file limit), and a connection that sends no HTTP/2 SETTINGS is closed after the
handshake timeout."""

from __future__ import annotations

import resource
import socket
import time

from grpc_health.v1 import health_pb2, health_pb2_grpc
from service_harness import Client, Server, pb

PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
#: More than the old fixed cap of 1,024, which this many locked everyone out for a minute.
CONNECTIONS = 1100
HANDSHAKE_S = 5.0  # ServerConfig.handshake_timeout_s


def open_prefaces(port: int, count: int) -> list[socket.socket]:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < count + 256:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, count + 512), hard))
    out = []
    for _ in range(count):
        sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        sock.sendall(PREFACE)  # the preface alone: no SETTINGS frame follows
        out.append(sock)
    return out


def served_within(server: Server, seconds: float) -> float:
    """Seconds a fresh client waits for a health check and a library call."""
    start = time.monotonic()
    with Client(server.address) as client:
        health = health_pb2_grpc.HealthStub(client.channel)
        reply = health.Check(health_pb2.HealthCheckRequest(), timeout=seconds)
        assert reply.status == health_pb2.HealthCheckResponse.SERVING
        # Answered (the library may still be loading: the server listens before it is).
        client.library.GetLibraryStatus(pb.GetLibraryStatusRequest(), timeout=seconds)
    return time.monotonic() - start


def test_preface_only_connections_lock_nobody_out(server: Server) -> None:
    socks = open_prefaces(server.port, CONNECTIONS)
    try:
        assert served_within(server, 3.0) < 3.0
        # ... and the server lets go of them: each is closed once its handshake times out.
        probe = socks[0]
        probe.settimeout(HANDSHAKE_S + 10)
        start = time.monotonic()
        while probe.recv(65536):  # the server's SETTINGS, then the close
            pass
        assert time.monotonic() - start < HANDSHAKE_S + 10
    finally:
        for sock in socks:
            sock.close()
    assert served_within(server, 3.0) < 3.0
