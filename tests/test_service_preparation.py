"""Generate tables are prepared off the request path: UNAVAILABLE with the progress
while building, GetLibraryStatus reports it, other sessions keep working."""

from __future__ import annotations

import time
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from service_harness import Client, Server

from iec_motion.library import DEFAULT_DATA_DIR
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


#: Clips of the package's library the large test library is made of (two skeletons).
SOURCES = [
    "cmu/mb/02_01",
    "cmu/mb/unidentified_walk",
    "fair/dab",
    "fair/jumping",
    "fair/zombie",
    "fair/wave_hello",
]
ENGINES = {"edit": pb.ENGINE_EDIT, "retrieve": pb.ENGINE_RETRIEVE, "generate": pb.ENGINE_GENERATE}


def _large_library(folder: Path, copies: int) -> None:
    """`copies` of each source, every copy other bytes (so each is read and analysed)."""
    for source in SOURCES:
        data = (DEFAULT_DATA_DIR / f"{source}.bvh").read_bytes()
        for k in range(copies):
            path = folder / f"take{k}" / f"{source}.bvh"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data + b"\n" * (k + 1))


def test_a_large_library_is_served_while_it_is_prepared(tmp_path: Path) -> None:
    """The port answers at once; every CreateSession answers at once, UNAVAILABLE with
    what it waits for and how far along that is, until its engine's preparation is done;
    then each engine works."""
    folder = tmp_path / "library"
    _large_library(folder, copies=4)
    # Every preparation answered with UNAVAILABLE, however small (as for a large archive).
    env = {"IEC_MOTION_AWAIT_ENTRIES": "0", "IEC_MOTION_AWAIT_TABLE_WINDOWS": "0"}
    with Server(tmp_path / "data", "--library", str(folder), env=env) as server:
        c = Client(server.address)
        health = health_pb2_grpc.HealthStub(c.channel)
        answer = health.Check(health_pb2.HealthCheckRequest(), timeout=2.0)
        assert answer.status == health_pb2.HealthCheckResponse.SERVING
        refused: dict[str, list[str]] = {name: [] for name in ENGINES}
        made: dict[str, pb.CreateSessionResponse] = {}
        deadline = time.monotonic() + 600
        while len(made) < len(ENGINES):
            assert time.monotonic() < deadline, (refused, _status(c))
            for name, engine in ENGINES.items():
                if name in made:
                    continue
                edit = pb.EditOptions(motion_id="take0/cmu/mb/02_01") if name == "edit" else None
                started = time.monotonic()
                try:
                    made[name] = c.create(engine, seed=5, edit=edit)
                except grpc.RpcError as exc:
                    took = time.monotonic() - started
                    assert exc.code() == grpc.StatusCode.UNAVAILABLE, exc.details()
                    # "At once": not after the preparation (tens of seconds here); the
                    # bound leaves room for a loaded machine, not for a wait.
                    assert took < 5.0, f"{name}: UNAVAILABLE after {took:.2f} s"
                    refused[name].append(exc.details())
            time.sleep(0.1)
        for name, messages in refused.items():
            # Each was refused before its preparation was done, saying what and how far.
            assert messages, f"{name} never waited: the library is too small for this test"
            assert all("being" in m for m in messages), messages
            assert any(" of " in m for m in messages), messages  # how far along
        assert any("library" in m for m in refused["edit"])
        assert any("Retrieve's feature index" in m for m in refused["retrieve"])
        assert any("transition table" in m for m in refused["generate"])
        for name, response in made.items():
            gen0 = response.session.generations[0]
            rated = c.sessions.Rate(
                pb.RateRequest(
                    session_id=response.session.session_id,
                    secret=response.secret,
                    generation_id=gen0.generation_id,
                    **(
                        {"levels": [pb.LEVEL_GOOD] + [pb.LEVEL_NORMAL] * (gen0.candidate_count - 1)}
                        if name == "retrieve"
                        else {"scores": [3] * gen0.candidate_count}
                    ),
                ),
                metadata=c.metadata,
            )
            assert rated.generation_id == gen0.generation_id + 1, name
        listed = c.library.ListMotions(pb.ListMotionsRequest(), metadata=c.metadata)
        assert len(listed.motions) == 4 * len(SOURCES)
        c.close()
