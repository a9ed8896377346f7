"""Fixtures shared by the tests that talk to a real server: a disk cache with the
default library prepared once per run, a plain server on it (one per module) and a
client of it (one per test).

A fresh cache makes every server read and group the library's files and build
Retrieve's index in its background workers (SCHED_IDLE: under load they wait for idle
CPU, and a server's first upload waited 40 s for them). Prepared once here, at normal
priority, each server only loads the snapshot. A module that needs other flags defines
its own `server` (taking `prepared_cache` where it wants the head start)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from service_harness import Client, Server


@pytest.fixture(scope="session")
def prepared_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache folder (`--cache-dir`, safe to share between servers) holding the default
    library's parsed motions, its snapshot and Retrieve's default index."""
    from iec_motion import engines
    from iec_motion.engines.retrieve import build_default_index
    from iec_motion.library import Library
    from iec_motion.progress import Progress

    cache = tmp_path_factory.mktemp("prepared-cache")
    library = Library(None, cache_dir=cache, support=engines.support)
    build_default_index(library.recipe(), Progress())
    return cache


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path) -> Iterator[Server]:
    with Server(tmp_path_factory.mktemp("data"), cache_dir=prepared_cache) as s:
        yield s


@pytest.fixture()
def client(server: Server) -> Iterator[Client]:
    with Client(server.address) as c:
        yield c
