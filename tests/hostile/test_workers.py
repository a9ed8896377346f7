"""Worker processes: one that dies under a call is the server's trouble, not the
client's (UNAVAILABLE "retry", never RESOURCE_EXHAUSTED "ask for less"), and upload
workers are replaced before they grow."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections.abc import Iterator

import grpc
import pytest
from probes import code_of
from service_harness import Client, Server, pb

from iec_motion.errors import Unavailable
from iec_motion.service.workers import Worker, WorkerLost, WorkerPool


def test_a_worker_dying_under_a_call_says_retry() -> None:
    async def probe() -> None:
        process = Worker(timeout_s=30)
        try:
            with pytest.raises(WorkerLost) as died:
                await process.run(os._exit, 1)
            assert isinstance(died.value, Unavailable) and "retry" in str(died.value)
            assert await process.run(os.getpid) != os.getpid()  # a fresh one answers
        finally:
            process.close()

    asyncio.run(probe())


def test_upload_workers_are_recycled_after_their_jobs() -> None:
    async def probe() -> list[int]:
        pool = WorkerPool(workers=1, max_jobs=2)
        try:
            return [await pool.run(os.getpid) for _ in range(3)]
        finally:
            pool.close()

    pids = asyncio.run(probe())
    assert pids[0] == pids[1] != pids[2]


def workers_of(pid: int) -> list[int]:
    """The server's worker processes (engine hosts, upload workers): its spawned
    children, not multiprocessing's resource tracker."""
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            for child in (int(x) for x in f.read().split()):
                with open(f"/proc/{child}/cmdline", "rb") as g:
                    cmdline = g.read()
                if b"spawn_main" in cmdline and b"resource_tracker" not in cmdline:
                    out.append(child)
    return out


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with Server(tmp_path_factory.mktemp("data"), "--engine-processes", "1") as s:
        yield s


def test_a_rate_after_its_host_died_is_served_or_told_to_retry(server: Server) -> None:
    assert server.proc is not None
    with Client(server.address) as client:
        created = client.create(pb.ENGINE_RETRIEVE)
        sid, secret = created.session.session_id, created.secret
        count = created.session.generations[0].candidate_count
        workers = workers_of(server.proc.pid)
        assert workers
        for pid in workers:
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        req = pb.RateRequest(
            session_id=sid, secret=secret, generation_id=0, levels=[pb.LEVEL_GOOD] * count
        )
        req.request_id = "after-the-kill"
        try:
            answer = client.sessions.Rate(req, timeout=120)
        except grpc.RpcError as exc:
            assert code_of(exc) == grpc.StatusCode.UNAVAILABLE, exc.details()
            assert "retry" in (exc.details() or "")
            answer = client.sessions.Rate(req, timeout=120)  # the retry is served
        assert answer.generation_id == 1
