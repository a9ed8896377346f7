"""Test certificates made with the openssl command line, so TLS tests run the real
handshake on loopback without key files kept in the repository."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

needs_openssl = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="openssl makes the test certificates"
)


def openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


def self_signed(cert: Path, key: Path, subject: str, *extra: str) -> None:
    """A new RSA key and a certificate it signs itself, valid two days (a test's lifetime
    with margin). `extra`: more `openssl req` options, e.g. `-addext subjectAltName=...`."""
    openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "2",
        "-subj",
        subject,
        *extra,
        "-keyout",
        str(key),
        "-out",
        str(cert),
    )
