"""How a background worker's scheduling policy shares a saturated machine: the CPU time
the worker gets, and the latency of a foreground task beside it.

    python benchmarks/scheduling.py [--seconds 10] [--rounds 3] [--hogs 2]

Every process is pinned to cores 0 and 1. `--hogs` nice-0 CPU loops saturate them (with
whatever else the machine runs); the worker spins at each policy in turn (nice 10 with
SCHED_IDLE, nice 19, nice 10), while the foreground, at nice 0, does 3 ms of CPU work
every 20 ms and times each. Per policy: the worker's CPU seconds and the foreground's
p50/p99, each round. docs/service.md ("Never blocked on preparation") has the figures.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time
from typing import Any

CORES = {0, 1}
POLICIES = {"nice 10 + SCHED_IDLE": (10, True), "nice 19": (19, False), "nice 10": (10, False)}


def _pin() -> None:
    try:
        os.sched_setaffinity(0, CORES & os.sched_getaffinity(0) or os.sched_getaffinity(0))
    except (AttributeError, OSError):
        pass


def hog(stop: Any) -> None:
    _pin()
    x = 0
    while not stop.is_set():
        for _ in range(10000):
            x += 1


def worker(nice: int, idle: bool, stop: Any, out: Any) -> None:
    _pin()
    os.nice(nice)
    if idle:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    t0 = time.process_time()
    hog(stop)
    out.put(time.process_time() - t0)


def foreground(seconds: float) -> tuple[float, float]:
    """(p50, p99) milliseconds of a 3 ms CPU task, run every 20 ms."""
    _pin()
    times = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t, c = time.perf_counter(), time.process_time()
        while time.process_time() - c < 0.003:
            pass
        times.append(time.perf_counter() - t)
        time.sleep(0.02)
    times.sort()
    return statistics.median(times) * 1e3, times[int(0.99 * (len(times) - 1))] * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--hogs", type=int, default=2)
    args = ap.parse_args()
    for r in range(args.rounds):
        for name, (nice, idle) in POLICIES.items():
            stop, out = mp.Event(), mp.Queue()
            procs = [mp.Process(target=hog, args=(stop,)) for _ in range(args.hogs)]
            procs.append(mp.Process(target=worker, args=(nice, idle, stop, out)))
            for p in procs:
                p.start()
            time.sleep(0.3)
            p50, p99 = foreground(args.seconds)
            stop.set()
            cpu = out.get()
            for p in procs:
                p.join()
            print(
                f"round {r + 1}, {name:20s}: worker {cpu:.2f} CPU s in {args.seconds:.0f} s; "
                f"foreground p50 {p50:.1f} ms, p99 {p99:.1f} ms (load {os.getloadavg()[0]:.1f})",
                flush=True,
            )


if __name__ == "__main__":
    main()
