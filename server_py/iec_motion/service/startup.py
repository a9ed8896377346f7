"""What the server checks of its environment before it serves, each failure one line.

gRPC reports most of these only as a core log line or "Failed to bind"; checking first
lets the server say what to do (StartError).
"""

from __future__ import annotations

import os
import socket
import ssl
from pathlib import Path

import grpc

from .config import ServerConfig, StartError


def check_data_dir(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StartError(f"cannot create the data dir {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise StartError(
            f"the data dir {path} is not writable by this user: give the server a "
            "writable --data-dir"
        )


def tls_credentials(config: ServerConfig) -> grpc.ServerCredentials | None:
    if config.tls_cert is None or config.tls_key is None:
        return None
    try:
        cert, key = config.tls_cert.read_bytes(), config.tls_key.read_bytes()
    except OSError as exc:
        raise StartError(f"cannot read the TLS files: {exc}") from None
    # gRPC only reports a bad pair as "Failed to bind": check it with ssl first.
    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(
            config.tls_cert, config.tls_key
        )
    except (ssl.SSLError, ValueError) as exc:
        raise StartError(
            f"--tls-cert {config.tls_cert} and --tls-key {config.tls_key} are not a "
            f"certificate and its private key in PEM ({getattr(exc, 'reason', None) or exc})"
        ) from None
    return grpc.ssl_server_credentials([(key, cert)])


def check_port(host: str, port: int, address: str) -> None:
    """Try the address with a plain socket first: gRPC only logs a core error line and
    returns 0 for a port in use."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise StartError(f"cannot listen on {address}: {exc.strerror or exc}") from None
    for family, kind, proto, _, sockaddr in infos[:1]:
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(sockaddr)
            except OSError as exc:
                raise StartError(
                    f"cannot listen on {address}: {exc.strerror or exc} (is another server "
                    "running there? pick another --port)"
                ) from None


#: File descriptors kept for everything but connections: the store, library files,
#: worker pipes, the spool.
FD_RESERVE = 512


def connection_limit(configured: int) -> int:
    """The open-connection cap: `configured`, or what the file limit allows.

    The soft limit on open files is raised to the hard one first (often 1,024 -> 524,288):
    each connection is a descriptor, and one program should not be able to take the
    last of a small soft limit. Connections also end on their own (handshake and idle
    timeouts above), so holding many takes a steady stream of new ones."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        want = hard if hard != resource.RLIM_INFINITY else 1 << 20
        if soft != resource.RLIM_INFINITY and soft < want:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
    except (ImportError, ValueError, OSError):  # pragma: no cover - not POSIX
        soft = 1024
    available = max(64, min(soft, 1 << 20) - FD_RESERVE)
    return min(configured, available) if configured > 0 else min(available, 65536)
