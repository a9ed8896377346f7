"""Health checks do not wait behind the server's own work (issue 25, item 12): while an
upload of a long motion is parsed, streamed and cancelled (its memory handed back), a
Rate runs in the engine host and the upload is removed (the library regrouped and
collected), a client probing Health on its own connection is answered at once every
time. Each of those once held the server's GIL for a second or more (engine support of
the upload and of every clip again at its removal, asked in the server's own threads) or
tens of milliseconds after every pause of the streams (a full garbage collection)."""

from __future__ import annotations

import statistics
import threading
import time

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from probes import chain_bvh
from service_harness import Client, Server, pb

#: The slowest health check allowed while the work runs. Generous: a quiet machine answers
#: in a few milliseconds, CI's loaded one in tens; the work it must not wait behind takes
#: seconds of a core.
BOUND_S = 1.0
#: The median allowed (most checks fall between the work's steps).
MEDIAN_S = 0.2


def probe_health(address: str, stop: threading.Event, out: list[float]) -> None:
    with Client(address) as c:
        stub = health_pb2_grpc.HealthStub(c.channel)
        while not stop.is_set():
            started = time.perf_counter()
            reply = stub.Check(health_pb2.HealthCheckRequest(), timeout=30)
            out.append(time.perf_counter() - started)
            assert reply.status == health_pb2.HealthCheckResponse.SERVING
            time.sleep(0.02)


def test_health_is_answered_at_once_while_the_server_works(server: Server) -> None:
    latencies: list[float] = []
    stop = threading.Event()
    with Client(server.address) as c:
        made = c.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id="cmu/mb/02_01"))
        sid, secret = made.session.session_id, made.secret
        count = made.session.generations[0].candidate_count
        probe = threading.Thread(target=probe_health, args=(server.address, stop, latencies))
        probe.start()
        try:
            # 10,000 frames of 40 joints: parsed in the upload worker, its engine support
            # asked there too (forward kinematics of all of it).
            info = c.library.UploadMotion(
                pb.UploadMotionRequest(name="health-long", bvh=chain_bvh(40, 10_000)),
                timeout=120,
            )
            req = pb.StreamMotionRequest(motion_id=info.id)
            list(c.library.StreamMotion(req, timeout=120))
            # Streams cancelled under way: the hand-back after them collects their
            # garbage (a full collection).
            calls = [c.library.StreamMotion(req, timeout=120) for _ in range(4)]
            time.sleep(0.5)
            for call in calls:
                call.cancel()
            rate = pb.RateRequest(
                session_id=sid, secret=secret, generation_id=0, scores=[5] + [1] * (count - 1)
            )
            c.sessions.Rate(rate, timeout=120)
            # The removal regroups the library and collects the upload, here and in the
            # host; then the hand-backs after the cancelled streams settle (up to 10 s).
            c.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=info.id), timeout=120)
            time.sleep(2.0)
        finally:
            stop.set()
            probe.join(timeout=60)
            try:
                c.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))
            except grpc.RpcError:
                pass
    assert len(latencies) >= 20, latencies
    worst, median = max(latencies), statistics.median(latencies)
    assert worst < BOUND_S, f"slowest health check {worst:.3f} s of {len(latencies)}"
    assert median < MEDIAN_S, f"median health check {median:.3f} s"
