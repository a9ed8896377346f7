"""Worker processes: one that dies under a call is the server's trouble, not the
client's (UNAVAILABLE "retry", never RESOURCE_EXHAUSTED "ask for less"), and upload
workers are replaced before they grow."""

from __future__ import annotations

import asyncio
import os
import signal
import time

import grpc
import pytest
from probes import code_of, hosts_of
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


def test_a_call_while_the_pool_warms_or_recycles_waits_for_it() -> None:
    """A server's first upload came while its one upload worker was still starting (or
    being replaced after its jobs) and was refused "busy, retry"; it waits instead."""

    async def probe() -> list[int]:
        pool = WorkerPool(workers=1, queue=0, max_jobs=1)
        try:
            warming = asyncio.ensure_future(pool.warm())
            await asyncio.sleep(0.05)  # the warm call has taken the worker (a start: ~1 s)
            first = await pool.run(os.getpid)  # the worker is recycled after it
            second = await pool.run(os.getpid)  # ... and warmed meanwhile
            await warming
            return [first, second]
        finally:
            pool.close()

    first, second = asyncio.run(probe())
    assert first != second  # recycled between them, and neither call was refused


def test_a_rate_after_its_host_died_is_served_or_told_to_retry(server: Server) -> None:
    assert server.proc is not None
    with Client(server.address) as client:
        # An Edit of a library clip: it waits for no preparation (Retrieve's index of a
        # library that the other probes grew is rebuilt at idle priority).
        created = client.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id="cmu/mb/02_01"))
        sid, secret = created.session.session_id, created.secret
        count = created.session.generations[0].candidate_count
        hosts = hosts_of(server.proc.pid)
        assert hosts
        for pid in hosts:
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        scores = [5] + [1] * (count - 1)
        req = pb.RateRequest(session_id=sid, secret=secret, generation_id=0, scores=scores)
        req.request_id = "after-the-kill"
        try:
            answer = client.sessions.Rate(req, timeout=120)
        except grpc.RpcError as exc:
            assert code_of(exc) == grpc.StatusCode.UNAVAILABLE, exc.details()
            assert "retry" in (exc.details() or "")
            answer = client.sessions.Rate(req, timeout=120)  # the retry is served
        assert answer.generation_id == 1
