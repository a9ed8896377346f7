"""What the server is started with (ServerConfig) and the one error a bad start raises.

Kept apart from the servicers so that the command line (cli.py) builds a configuration
without importing the server's machinery.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from . import limits
from .auth import check_token, is_loopback

TOKEN_ENV = "IEC_MOTION_TOKEN"
ADMIN_TOKEN_ENV = "IEC_MOTION_ADMIN_TOKEN"


class StartError(Exception):
    """The server cannot start as configured; one line saying what to do."""


@dataclass
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 50051
    library_dir: Path | None = None  # None = the default library shipped in the package
    data_dir: Path = Path("iec-motion-data")
    cache_dir: Path | None = None  # None = data_dir / "cache"
    tokens: Sequence[str] = ()
    admin_tokens: Sequence[str] = ()
    tls_cert: Path | None = None
    tls_key: Path | None = None
    motion_limits: limits.MotionLimits = field(default_factory=limits.MotionLimits)
    max_sessions: int = 1000
    max_sessions_per_client: int = 250
    max_uploads_per_client: int = 100
    session_idle_days: float = 30.0
    cache_sessions: int = 1024  # engines kept in the hosts, in all (engine_host.py)
    max_streams: int = 256
    max_streams_per_client: int = 128
    #: Open connections in all; 0 = as many as this process's file limit allows (raised
    #: to its hard limit at start), less a reserve for the store, caches and workers.
    max_connections: int = 0
    #: A connection must finish its handshake (TLS, then HTTP/2 SETTINGS) within this.
    handshake_timeout_s: float = 5.0
    #: A connection with no call for this long is closed (the client reconnects).
    connection_idle_s: float = 120.0
    stream_idle_s: float = 120.0
    upload_workers: int = 1
    engine_processes: int = 0  # 0 = one per core (hosts.py)
    switch_interval_s: float = float(os.environ.get("IEC_MOTION_SWITCH_INTERVAL", "0.001"))
    workers: int = max(2, min(8, os.cpu_count() or 2))

    @property
    def max_upload_bytes(self) -> int:
        return self.motion_limits.max_bytes

    def check(self) -> None:
        for token in self.tokens:
            check_token(token)
        for token in self.admin_tokens:
            check_token(token, "admin token")
        if not is_loopback(self.host) and not (self.tokens or self.admin_tokens):
            raise ValueError(
                f"binding {limits.excerpt(self.host)} (not loopback: 127.0.0.0/8, ::1, "
                f"localhost) needs a token: pass --token or set {TOKEN_ENV}"
            )
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("TLS needs both --tls-cert and --tls-key")
        if self.max_upload_bytes <= 0 or self.max_sessions <= 0:
            raise ValueError("limits must be positive")
        if self.max_sessions_per_client <= 0 or not self.session_idle_days > 0:
            raise ValueError("--max-sessions-per-client and --session-idle-days must be positive")
        if self.max_streams <= 0 or self.max_streams_per_client <= 0:
            raise ValueError("--max-streams must be positive (streams sent at once)")
        if self.max_connections < 0:
            raise ValueError("--max-connections must be positive (0: from the file limit)")
        if not (self.handshake_timeout_s > 0 and self.connection_idle_s > 0):
            raise ValueError("the handshake and idle timeouts must be positive")
