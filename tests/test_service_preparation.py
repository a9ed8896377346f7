"""Generate tables are prepared off the request path: UNAVAILABLE with the progress
while building, GetLibraryStatus reports it, other sessions keep working."""

from __future__ import annotations

import time
from pathlib import Path

import grpc
import pytest
from service_harness import Client, Server

from iec_motion.proto import iec_motion_pb2 as pb


def _status(c: Client) -> pb.LibraryStatus:
    return c.library.GetLibraryStatus(pb.GetLibraryStatusRequest(), metadata=c.metadata)


def test_generate_waits_for_the_background_table(tmp_path: Path) -> None:
    # Every table prepared in the background (as for a large archive).
    env = {"IEC_MOTION_AWAIT_TABLE_WINDOWS": "0"}
    with Server(tmp_path / "data", env=env) as server:
        c = Client(server.address)
        other = c.create(pb.ENGINE_EDIT, seed=3, edit=pb.EditOptions(motion_id="cmu/mb/02_01"))
        with pytest.raises(grpc.RpcError) as err:
            c.create(pb.ENGINE_GENERATE, seed=1)
        assert err.value.code() == grpc.StatusCode.UNAVAILABLE
        assert "being prepared" in err.value.details()
        assert "transitions" in err.value.details()
        status = _status(c)
        assert status.motion_count > 0 and not status.ready
        tasks = {t.name: t for t in status.tasks}
        assert set(tasks) == {"library", "skeletons", "retrieve index", "transitions"}
        assert tasks["library"].ready and not tasks["transitions"].ready
        # Another session is served meanwhile.
        gen0 = other.session.generations[0]
        rated = c.sessions.Rate(
            pb.RateRequest(
                session_id=other.session.session_id,
                secret=other.secret,
                generation_id=gen0.generation_id,
                scores=[3] * gen0.candidate_count,
            ),
            metadata=c.metadata,
        )
        assert rated.generation_id == gen0.generation_id + 1
        deadline = time.monotonic() + 180
        while not _status(c).ready:
            assert time.monotonic() < deadline, _status(c)
            time.sleep(0.2)
        task = next(t for t in _status(c).tasks if t.name == "transitions")
        assert task.ready and task.done == task.total
        made = c.create(pb.ENGINE_GENERATE, seed=1)
        assert made.session.engine == pb.ENGINE_GENERATE
        c.close()
    # A prepared folder: the next server loads the library and finds the table on disk,
    # building nothing.
    with Server(tmp_path / "data", env=env) as server:
        c = Client(server.address)
        deadline = time.monotonic() + 30
        while not _status(c).ready:
            assert time.monotonic() < deadline, _status(c)
            time.sleep(0.1)
        assert c.create(pb.ENGINE_GENERATE, seed=2).session.engine == pb.ENGINE_GENERATE
        c.close()


def test_a_small_table_is_awaited_not_refused(tmp_path: Path) -> None:
    with Server(tmp_path / "data") as server:
        c = Client(server.address)
        made = c.create(pb.ENGINE_GENERATE, seed=1)
        assert made.session.engine == pb.ENGINE_GENERATE
        assert _status(c).ready
        c.close()
