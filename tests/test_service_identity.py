"""The server's identity: one random id per data dir, the same on every run whatever the
port, so clients key saved sessions by it (issue 26: `iec-motion run` picks a new port
each time)."""

from __future__ import annotations

from pathlib import Path

from service_harness import Client, Server, pb

from iec_motion.service import identity


def test_the_id_is_made_once_and_kept(tmp_path: Path) -> None:
    a = identity.server_id(tmp_path / "")
    assert len(a) == 32 and int(a, 16) >= 0
    assert identity.server_id(tmp_path) == a
    assert (tmp_path / identity.FILE).read_text().strip() == a
    other = tmp_path / "other"
    other.mkdir()
    assert identity.server_id(other) != a


def _status(server: Server) -> pb.LibraryStatus:
    with Client(server.address) as c:
        return c.library.GetLibraryStatus(pb.GetLibraryStatusRequest())


def test_two_runs_on_one_data_dir_answer_with_one_id_on_different_ports(
    tmp_path: Path,
) -> None:
    data, cache = tmp_path / "data", tmp_path / "cache"
    with Server(data, cache_dir=cache) as first:
        first_id = _status(first).server_id
    assert len(first_id) == 32
    # Each run binds a free port of its own (--port 0), as `iec-motion run` does.
    with Server(data, cache_dir=cache) as second:
        assert _status(second).server_id == first_id
    with Server(tmp_path / "elsewhere", cache_dir=cache) as third:
        assert _status(third).server_id not in ("", first_id)
