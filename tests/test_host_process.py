"""The engine hosts' worker process: real processes, called from a real event loop."""

from __future__ import annotations

import asyncio
import contextlib
import operator
import os
import time
from collections.abc import AsyncIterator
from typing import Any

import grpc
import pytest

from iec_motion.service.errors import status_of
from iec_motion.service.workers import (
    BusyError,
    OverTimeError,
    RemoteTraceback,
    Worker,
    WorkerLost,
    WorkerPool,
)


def run(coro):  # type: ignore[no-untyped-def]
    return asyncio.run(coro)


@contextlib.asynccontextmanager
async def a_host(**options: Any) -> AsyncIterator[Worker]:
    host = Worker(**options)
    try:
        yield host
    finally:
        host.close()


def test_calls_run_in_one_worker_and_errors_come_back_with_its_traceback() -> None:
    async def go() -> None:
        async with a_host() as host:
            pid = await host.run(os.getpid)
            assert pid != os.getpid() and pid == host.pid
            assert await host.run(os.getpid) == pid
            assert await host.run(operator.add, 2, 3) == 5
            with pytest.raises(ZeroDivisionError) as raised:
                await host.run(operator.truediv, 1, 0)
            assert isinstance(raised.value.__cause__, RemoteTraceback)
            assert "ZeroDivisionError" in str(raised.value.__cause__)
            assert await host.run(os.getpid) == pid  # an error does not cost the worker

    run(go())


def test_a_call_past_its_limit_replaces_the_worker() -> None:
    async def go() -> None:
        async with a_host() as host:
            pid = await host.run(os.getpid)
            started = time.monotonic()
            with pytest.raises(OverTimeError, match="longer than 0.5 s") as stopped:
                await host.run(time.sleep, 30, timeout_s=0.5)
            # More work than one request gets: RESOURCE_EXHAUSTED, "ask for less".
            code, message = status_of(stopped.value)
            assert code == grpc.StatusCode.RESOURCE_EXHAUSTED and "ask for less" in message
            assert time.monotonic() - started < 5
            assert host.epoch == 1
            assert await host.run(os.getpid) not in (pid, None)

    run(go())


def test_a_worker_that_dies_is_replaced() -> None:
    async def go() -> None:
        async with a_host() as host:
            pid = await host.run(os.getpid)
            with pytest.raises(WorkerLost):  # UNAVAILABLE "retry": not the call's fault
                await host.run(os._exit, 3)  # dies with the call in flight
            again = await host.run(os.getpid)
            assert again != pid
            os.kill(again, 9)  # dies while idle: the next call goes to a new one
            await asyncio.sleep(0.2)
            assert await host.run(os.getpid) not in (pid, again)

    run(go())


def test_a_full_queue_refuses_at_once() -> None:
    async def go() -> None:
        async with a_host(queue=1, busy_message="busy, retry") as host:
            await host.run(os.getpid)
            first = asyncio.ensure_future(host.run(time.sleep, 0.5))
            second = asyncio.ensure_future(host.run(time.sleep, 0.1))
            await asyncio.sleep(0.05)
            started = time.monotonic()
            with pytest.raises(BusyError, match="busy, retry") as refused:
                await host.run(os.getpid)
            assert time.monotonic() - started < 0.1
            # Not the request's fault, and gone in a moment: UNAVAILABLE (gRPC's "retry").
            assert status_of(refused.value)[0] == grpc.StatusCode.UNAVAILABLE
            await asyncio.gather(first, second)

    run(go())


def test_the_event_loop_runs_while_the_worker_works() -> None:
    """No thread of ours stands between the loop and the worker: a long call leaves the
    loop free (the point of this module), measured as the lag of a 10 ms ticker."""

    async def go() -> float:
        async with a_host() as host:
            await host.run(os.getpid)
            job = asyncio.ensure_future(host.run(time.sleep, 1.0))
            worst = 0.0
            while not job.done():
                t = time.monotonic()
                await asyncio.sleep(0.01)
                worst = max(worst, time.monotonic() - t - 0.01)
            await job
            return worst

    assert run(go()) < 0.05


def _report(n: int) -> int:
    """In a worker: report n steps of a task, then answer."""
    from iec_motion.service.workers import channel_progress

    progress = channel_progress()
    progress.start("steps", n, "counting")
    for _ in range(n):
        progress.advance("steps")
    progress.finish("steps")
    return n


def test_a_job_reports_its_progress_to_the_caller_as_it_runs() -> None:
    async def go() -> list[tuple[str, tuple[object, ...]]]:
        seen: list[tuple[str, tuple[object, ...]]] = []
        async with a_host() as host:
            assert await host.run(_report, 3, progress=lambda m, a: seen.append((m, a))) == 3
            # Reports reach only the call that asked for them.
            assert await host.run(_report, 2) == 2
        return seen

    seen = run(go())
    assert seen[0] == ("start", ("steps", 3, "counting"))
    assert [m for m, _ in seen] == ["start", "advance", "advance", "advance", "finish"]


def test_a_pool_runs_jobs_side_by_side_and_refuses_past_its_queue() -> None:
    async def go() -> None:
        pool = WorkerPool(workers=2, queue=1, memory_bytes=0, nice=0, busy_message="full")
        try:
            await pool.warm()
            started = time.monotonic()
            both = asyncio.gather(pool.run(time.sleep, 0.6), pool.run(time.sleep, 0.6))
            waiting = asyncio.ensure_future(pool.run(os.getpid))
            await asyncio.sleep(0.05)
            with pytest.raises(BusyError, match="full"):
                await pool.run(os.getpid)
            await both
            assert time.monotonic() - started < 1.1  # in parallel, not one after the other
            assert await waiting in {w.pid for w in pool.workers}
        finally:
            pool.close()

    run(go())


def test_a_full_stream_share_says_whose_it_is() -> None:
    """Over the client's own share: RESOURCE_EXHAUSTED, read or cancel one (the same
    request fails until it does). The server's share taken by others, this client under
    its own: UNAVAILABLE, retry when one ends (the same request then works)."""
    from iec_motion.service.auth import Caller
    from iec_motion.service.streams import StreamGate

    async def go() -> None:
        gate = StreamGate(max_streams=3, max_streams_per_client=2, wait_s=0.05)
        a, b = Caller("peer:a"), Caller("peer:b")
        async with contextlib.AsyncExitStack() as held:
            for caller in (a, a, b):
                await held.enter_async_context(gate.slot(caller))
            for caller, code, words in (
                (a, grpc.StatusCode.RESOURCE_EXHAUSTED, "read or cancel one"),
                (b, grpc.StatusCode.UNAVAILABLE, "retry when one ends"),
            ):
                with pytest.raises(Exception) as refused:
                    async with gate.slot(caller):
                        pass
                got, message = status_of(refused.value)
                assert got == code and words in message, (got, message)

    run(go())
