"""The port answers before anything slow is done, and a restart on a prepared cache
redoes nothing (issue 21, "Never block on preparation").

Asserted on the mechanism, not on wall time (CI machines are slower and loaded): the
server runs in a fresh interpreter whose import of the engines' code is held back
until health has answered (so health cannot have waited for it), and on a cache whose
per-file motion cache was emptied (so any file parsed again on the restart would leave
a file there).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from service_harness import SERVER_PY

#: Runs in its own interpreter: argv = data dir, cache dir. Prints one JSON line.
SCRIPT = r"""
import asyncio, importlib.abc, importlib.machinery, json, sys, threading, time
from pathlib import Path

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from iec_motion.proto import iec_motion_pb2 as pb
from iec_motion.proto import iec_motion_pb2_grpc as rpc
from iec_motion.service.server import ServerConfig, start

ENGINES = ("iec_motion.engines.edit", "iec_motion.engines.retrieve",
           "iec_motion.engines.generate.engine")
release = threading.Event()
seen = {"on_main_thread": [], "held": [], "executed": []}


class Held(importlib.abc.Loader):
    # The engine module's own loader, its execution held until `release` (in the
    # loader, not the finder: a finder runs under the interpreter's global import lock,
    # and holding it would stall every import of every thread).
    def __init__(self, real, name):
        self.real, self.name = real, name

    def create_module(self, spec):
        return self.real.create_module(spec)

    def exec_module(self, module):
        seen["held"].append(self.name)
        release.wait(60)
        self.real.exec_module(module)
        seen["executed"].append(self.name)


class HoldEngines(importlib.abc.MetaPathFinder):
    # An engine module imported off the event loop's thread is held; one imported on
    # it (the server's start, a request) is recorded.
    def find_spec(self, name, path=None, target=None):
        if name not in ENGINES:
            return None
        if threading.current_thread() is threading.main_thread():
            seen["on_main_thread"].append(name)
            return None
        if release.is_set():
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None:
            spec.loader = Held(spec.loader, name)
        return spec


sys.meta_path.insert(0, HoldEngines())
assert not any(m in sys.modules for m in ENGINES), "the server module imported an engine"


async def main():
    config = ServerConfig(port=0, data_dir=Path(sys.argv[1]), cache_dir=Path(sys.argv[2]))
    running = await start(config)
    out = {}
    async with grpc.aio.insecure_channel(f"127.0.0.1:{running.port}") as channel:
        health = health_pb2_grpc.HealthStub(channel)
        answer = await health.Check(health_pb2.HealthCheckRequest(), timeout=60)
        out["health"] = health_pb2.HealthCheckResponse.ServingStatus.Name(answer.status)
        sessions = rpc.SessionServiceStub(channel)
        kinds = {"edit": pb.ENGINE_EDIT, "retrieve": pb.ENGINE_RETRIEVE,
                 "generate": pb.ENGINE_GENERATE}

        def request(kind):
            req = pb.CreateSessionRequest(engine=kinds[kind], seed=1)
            if kind == "edit":
                req.edit.motion_id = "cmu/mb/02_01"
            return req

        # While the engines' import is held: answered at once, UNAVAILABLE.
        try:
            await sessions.CreateSession(request("edit"), timeout=60)
            out["held_create"] = "OK"
        except grpc.aio.AioRpcError as exc:
            out["held_create"] = exc.code().name
            out["held_message"] = exc.details()
        out["held"] = list(seen["held"])
        out["executed_while_held"] = list(seen["executed"])
        release.set()
        deadline = time.monotonic() + 240
        made = {}
        while len(made) < len(kinds) and time.monotonic() < deadline:
            for kind in kinds:
                if kind in made:
                    continue
                try:
                    await sessions.CreateSession(request(kind), timeout=120)
                    made[kind] = True
                except grpc.aio.AioRpcError as exc:
                    if exc.code() != grpc.StatusCode.UNAVAILABLE:
                        made[kind] = exc.code().name + ": " + exc.details()
            await asyncio.sleep(0.1)
        out["made"] = made
    out["on_main_thread"] = seen["on_main_thread"]
    await running.stop()
    print(json.dumps(out))


asyncio.run(main())
"""


def test_health_answers_before_the_engines_load_and_a_restart_parses_nothing(
    tmp_path: Path, prepared_cache: Path
) -> None:
    # A restart on a prepared cache: the library's snapshot and Retrieve's index are
    # there, the per-file motion cache is emptied: a file parsed again would refill it.
    cache = tmp_path / "cache"
    shutil.copytree(prepared_cache, cache)
    shutil.rmtree(cache / "motions")
    (cache / "motions").mkdir()
    snapshots = sorted(p.parent.name for p in (cache / "libraries").rglob("entries.json"))
    assert len(snapshots) == 1
    env = dict(
        os.environ,
        PYTHONPATH=str(SERVER_PY),
        # Every request that needs unfinished preparation answers UNAVAILABLE, as on a
        # large library (a small one waits).
        IEC_MOTION_AWAIT_ENTRIES="0",
    )
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path / "data"), str(cache)],
        capture_output=True,
        text=True,
        timeout=400,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    # Health answered while the import of the engines was held back: it waits for
    # nothing they do.
    assert out["health"] == "SERVING"
    assert out["held"], "the engines were never imported beside serving"
    assert out["executed_while_held"] == [], out
    # A CreateSession meanwhile is told to come back, at once, saying why.
    assert out["held_create"] == "UNAVAILABLE", out
    assert "starting" in out["held_message"] or "being" in out["held_message"], out
    # No engine module was imported on the event loop's thread (that would stall health).
    assert out["on_main_thread"] == [], out["on_main_thread"]
    # Every engine usable on the restart ...
    assert out["made"] == {"edit": True, "retrieve": True, "generate": True}, out["made"]
    # ... with no file parsed again, and the snapshot the one that was there.
    assert sorted(p.name for p in (cache / "motions").iterdir()) == []
    assert sorted(p.parent.name for p in (cache / "libraries").rglob("entries.json")) == snapshots
