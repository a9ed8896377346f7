"""The hostile probes (issue 25): each against a real `iec-motion serve`, each bounded in
time. tests/ holds the shared harness (and tests/conftest.py the prepared cache).

Servers are shared where a probe leaves the server as it found it: `server` (plain flags,
one engine host) by the probes of answers, connections, work and workers, `token_server`
by the probes that need tokens. Each starts on the prepared cache, so it loads a
snapshot instead of reading the library in its idle-priority workers. A probe that
fills, slows or breaks a server for others (quotas, idle expiry, a full disk) starts its
own."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # service_harness
sys.path.insert(0, str(HERE))  # probes

from probes import ADMIN_TOKEN, USER_TOKEN  # noqa: E402
from service_harness import Server  # noqa: E402


@pytest.fixture(scope="package")
def server(tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path) -> Iterator[Server]:
    # One engine host: the probe that kills hosts kills all of them, and a start spawns
    # one process fewer.
    data = tmp_path_factory.mktemp("data")
    with Server(data, "--engine-processes", "1", cache_dir=prepared_cache) as s:
        yield s


@pytest.fixture(scope="package")
def token_server(
    tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path
) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("data-tokens")
    env = {"IEC_MOTION_ADMIN_TOKEN": ADMIN_TOKEN}
    args = ("--token", USER_TOKEN, "--engine-processes", "1")
    with Server(data, *args, cache_dir=prepared_cache, env=env) as s:
        yield s
