"""Engine hosts (service/hosts.py, engine_host.py) over a real server: engines run in
worker processes, a session survives its host's death, and uploads reach every host."""

from __future__ import annotations

import hashlib
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from service_harness import MOCAP, Client, Server, pb

WALKS = ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]
HOSTS = 2

REQUESTS = {
    "generate": lambda seed: pb.CreateSessionRequest(
        engine=pb.ENGINE_GENERATE,
        seed=seed,
        generate=pb.GenerateOptions(gene_length=3, motion_ids=WALKS),
    ),
    "edit": lambda seed: pb.CreateSessionRequest(
        engine=pb.ENGINE_EDIT, seed=seed, edit=pb.EditOptions(motion_id="cmu/mb/02_01")
    ),
    "retrieve": lambda seed: pb.CreateSessionRequest(
        engine=pb.ENGINE_RETRIEVE, seed=seed, retrieve=pb.RetrieveOptions(results=6)
    ),
}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with Server(
        tmp_path_factory.mktemp("data"),
        "--engine-processes",
        str(HOSTS),
        cache_dir=tmp_path_factory.mktemp("cache"),
    ) as s:
        yield s


@pytest.fixture(scope="module")
def client(server: Server) -> Iterator[Client]:
    with Client(server.address) as c:
        yield c


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out.extend(int(x) for x in text)
    return out


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ratings(kind: str, step: int) -> dict[str, list[int]]:
    if kind == "retrieve":
        return {"levels": [(step + i) % 3 for i in range(9)]}
    return {"scores": [1 + (step * 3 + i) % 5 for i in range(8)]}


def rate(client: Client, made: pb.CreateSessionResponse, step: int) -> pb.GenerationInfo:
    state = client.sessions.GetSession(
        pb.SessionRef(session_id=made.session.session_id, secret=made.secret)
    )
    current = state.current_generation_id
    count = next(g.candidate_count for g in state.generations if g.generation_id == current)
    given = ratings(pb.Engine.Name(state.engine).removeprefix("ENGINE_").lower(), step)
    given = {k: v[:count] for k, v in given.items()}
    return client.sessions.Rate(
        pb.RateRequest(
            session_id=made.session.session_id,
            secret=made.secret,
            generation_id=current,
            **given,
        )
    )


def digest(client: Client, made: pb.CreateSessionResponse) -> str:
    """A hash of everything the current generation streams."""
    h = hashlib.sha256()
    for chunk in client.stream(made.session.session_id, made.secret):
        h.update(chunk.SerializeToString(deterministic=True))
    return h.hexdigest()


def test_engine_work_runs_in_the_hosts_not_the_server(server: Server, client: Client) -> None:
    assert server.proc is not None
    pid = server.proc.pid
    assert len(children(pid)) >= HOSTS
    made = client.sessions.CreateSession(REQUESTS["generate"](5))
    before = cpu_seconds(pid)
    for step in range(6):
        rate(client, made, step)
        digest(client, made)
    used = cpu_seconds(pid) - before
    # Breeding, building, FK of 6 generations of 8 blended candidates: hundreds of ms of
    # engine work in the hosts; the server's own process only relays.
    hosts = sum(cpu_seconds(c) for c in children(pid))
    assert hosts > 0
    assert used < 0.5 * hosts, (used, hosts)


@pytest.mark.parametrize("kind", ["generate", "edit", "retrieve"])
def test_a_session_survives_its_host_dying(server: Server, client: Client, kind: str) -> None:
    assert server.proc is not None
    seed = 11
    first = client.sessions.CreateSession(REQUESTS[kind](seed))
    for step in range(2):
        rate(client, first, step)
    for child in children(server.proc.pid):
        os.kill(child, signal.SIGKILL)  # every worker: hosts, upload parser, tracker
    time.sleep(0.5)
    rate(client, first, 2)  # restored from the store in a fresh host
    after_kill = digest(client, first)

    second = client.sessions.CreateSession(REQUESTS[kind](seed))
    for step in range(3):
        rate(client, second, step)
    assert digest(client, second) == after_kill  # replay is exact
    assert server.alive()


def test_an_upload_reaches_every_host(server: Server, client: Client) -> None:
    data = (MOCAP / "cmu" / "mb" / "02_01.bvh").read_bytes()
    info = client.library.UploadMotion(pb.UploadMotionRequest(name="hosted-walk", bvh=data))
    # Sessions land on hosts by their id's hash: with several, some land on each.
    made = [
        client.sessions.CreateSession(
            pb.CreateSessionRequest(
                engine=pb.ENGINE_EDIT, seed=s, edit=pb.EditOptions(motion_id=info.id)
            )
        )
        for s in range(8)
    ]
    for m in made:
        assert digest(client, m)
    streamed = list(
        client.library.StreamMotion(pb.StreamMotionRequest(motion_id=info.id)) for _ in range(HOSTS)
    )
    assert all(len(list(s)) > 0 for s in streamed)


def test_a_restored_sessions_table_is_built_by_the_preparer(tmp_path: Path) -> None:
    """After a restart with the table cache gone, a generate session's table is built in
    the table preparer's process (GetLibraryStatus shows it), never inline in the host
    that restores the session; with every build in the background the call answers
    UNAVAILABLE until the table is ready, then the session goes on where it was."""
    data = tmp_path / "data"
    with Server(data, cache_dir=tmp_path / "cache-1") as first, Client(first.address) as c:
        made = c.sessions.CreateSession(REQUESTS["generate"](21))
        rate(c, made, 0)
        before = digest(c, made)
    env = {"IEC_MOTION_AWAIT_TABLE_WINDOWS": "0"}
    with Server(data, cache_dir=tmp_path / "cache-2", env=env) as second:
        with Client(second.address) as c:
            ref = pb.SessionRef(session_id=made.session.session_id, secret=made.secret)
            codes = []
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                try:
                    state = c.sessions.GetSession(ref)
                    break
                except grpc.RpcError as exc:
                    codes.append(exc.code())
                    assert exc.code() == grpc.StatusCode.UNAVAILABLE, exc.details()
                    assert "prepared" in exc.details()
                    time.sleep(0.2)
            else:
                raise AssertionError("the table was never ready")
            assert codes, "the first call must not wait for (or build) the table"
            assert state.current_generation_id == 1
            assert digest(c, made) == before
            # The default table builds beside the session's: the one task is ready once
            # both are on disk, never before.
            while time.monotonic() < deadline:
                status = c.library.GetLibraryStatus(pb.GetLibraryStatusRequest())
                task = next(t for t in status.tasks if t.name == "transitions")
                if task.ready:
                    break
                time.sleep(0.2)
            assert task.ready, task


def test_new_sessions_spread_evenly_over_the_hosts(tmp_path: Path) -> None:
    """A new session goes to the host with the fewest sessions in use (its id is drawn
    to land there), so 8 sessions on 2 hosts are 4 and 4, not what a hash happens to give."""
    from iec_motion.service.hosts import host_of

    with (
        Server(tmp_path / "data", "--engine-processes", str(HOSTS)) as s,
        Client(s.address) as c,
    ):
        made = [c.sessions.CreateSession(REQUESTS["edit"](seed)) for seed in range(8)]
    counts = [0] * HOSTS
    for m in made:
        counts[host_of(m.session.session_id, HOSTS)] += 1
    assert counts == [8 // HOSTS] * HOSTS, counts


def _descendants(pid: int) -> list[int]:
    out = []
    for child in children(pid):
        out += [child, *_descendants(child)]
    return out


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")  # a zombie holds nothing but its exit status


def test_no_worker_outlives_a_killed_server(tmp_path: Path) -> None:
    """SIGKILL gives the server no time to stop anything: its engine hosts, upload
    worker, table builder and the builder's progress queue must go with it."""
    env = {"IEC_MOTION_AWAIT_TABLE_WINDOWS": "0"}  # the default table builds at start
    server = Server(tmp_path / "data", cache_dir=tmp_path / "cache", env=env).start()
    try:
        with Client(server.address) as c:
            c.sessions.CreateSession(REQUESTS["edit"](1))
        assert server.proc is not None
        deadline = time.monotonic() + 60
        while len(workers := _descendants(server.proc.pid)) < 4:  # hosts, builder, queue
            assert time.monotonic() < deadline, workers
            time.sleep(0.2)
    finally:
        server.kill()
    deadline = time.monotonic() + 20
    while not all(_gone(p) for p in workers):
        assert time.monotonic() < deadline, [p for p in workers if not _gone(p)]
        time.sleep(0.2)
