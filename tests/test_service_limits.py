"""Limits at the door (issue 13): absurd values, costly requests, undecodable bytes and
oversized ids are refused with the right status and a short message, before any work;
heavy uploads are parsed off the event loop, so health checks keep answering."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from service_harness import MOCAP, Client, Server, pb, status_of

from iec_motion.errors import InvalidArgument
from iec_motion.service import errors

WALK = MOCAP / "cmu" / "mb" / "02_01.bvh"
TOKEN = "limits-test-token-0123456789"


def one_joint(frames: int, frame_time: str = "0.0083333", value: str = "0") -> bytes:
    head = (
        "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 1 Xposition\n"
        " End Site\n {\n  OFFSET 0 1 0\n }\n}\n"
        f"MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n"
    )
    return head.encode() + (value + "\n").encode() * frames


def refused(client: Client, data: bytes, name: str = "x") -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as err:
        client.library.UploadMotion(pb.UploadMotionRequest(name=name, bvh=data))
    return err.value


@pytest.mark.parametrize("frame_time", ["5e-324", "1e-300", "1e308", "0", "-0.01"])
def test_absurd_frame_times_are_invalid_argument(client: Client, frame_time: str) -> None:
    err = refused(client, one_joint(10, frame_time))
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, err.details()
    assert len(err.details()) < 300 and "internal" not in err.details().lower()


def test_huge_finite_values_are_refused(client: Client) -> None:
    err = refused(client, one_joint(10, value="1e308"))
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "finite" in err.details() and len(err.details()) < 300
    text = WALK.read_text()
    huge_offset = text.replace("OFFSET", "OFFSET 1e300 0 0 #", 1).replace("#", "\n", 1)
    err = refused(client, huge_offset.encode())
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, err.details()


def test_an_upload_without_frames_is_refused(client: Client) -> None:
    err = refused(client, one_joint(0))
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "no frames" in err.details()


def test_cost_limits_are_checked_before_parsing(client: Client) -> None:
    # 50,000 joints in a chain: refused by the header scan, naming the limit.
    nested = b"JOINT b\n{\nOFFSET 0 0 1\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
    chain = b"HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n" + nested * 50000
    started = time.monotonic()
    err = refused(client, chain)
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "50001 joints" in err.details() and "--max-upload-joints" in err.details()
    # Declared frames over the limit: refused without reading them.
    err = refused(client, one_joint(300_000))
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "--max-upload-frames" in err.details()
    assert time.monotonic() - started < 30  # the slow part is sending the bytes


@pytest.mark.parametrize(
    ("engine", "options", "ga"),
    [
        (pb.ENGINE_GENERATE, {"generate": pb.GenerateOptions(blend_frames=4294967295)}, None),
        (pb.ENGINE_GENERATE, {"generate": pb.GenerateOptions(threshold=float("nan"))}, None),
        (
            pb.ENGINE_EDIT,
            {"edit": pb.EditOptions(motion_id="cmu/mb/02_01", weight_max=1e308)},
            None,
        ),
        (pb.ENGINE_RETRIEVE, {"retrieve": pb.RetrieveOptions(results=4294967295)}, None),
        (pb.ENGINE_RETRIEVE, {}, pb.GaOptions(population=4294967295)),
        (pb.ENGINE_RETRIEVE, {}, pb.GaOptions(mutation_rate=float("inf"))),
        (pb.ENGINE_EDIT, {"edit": pb.EditOptions(motion_id="x" * 100_000)}, None),
    ],
)
def test_option_ranges(client: Client, engine: int, options: dict, ga: pb.GaOptions) -> None:
    req = pb.CreateSessionRequest(engine=engine, seed=1, **options)
    if ga is not None:
        req.ga.CopyFrom(ga)
    with pytest.raises(grpc.RpcError) as err:
        client.sessions.CreateSession(req)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, err.value.details()
    assert len(err.value.details()) < 300


def test_huge_ids_are_not_found_without_echo(client: Client) -> None:
    big = "A" * (1 << 20)
    for call in (
        lambda: client.sessions.GetSession(pb.SessionRef(session_id=big, secret="s")),
        lambda: client.sessions.DeleteSession(pb.SessionRef(session_id=big, secret="s")),
        lambda: client.library.GetMotion(pb.GetMotionRequest(motion_id=big)),
    ):
        with pytest.raises(grpc.RpcError) as err:
            call()
        assert err.value.code() in (grpc.StatusCode.NOT_FOUND, grpc.StatusCode.INVALID_ARGUMENT)
        assert len(err.value.details()) < 300, err.value.details()[:100]


def test_undecodable_requests_are_invalid_argument(server: Server) -> None:
    channel = grpc.insecure_channel(server.address)
    try:
        for method in ("GetSession", "DeleteSession"):
            raw = channel.unary_unary(
                f"/iec_motion.v1.SessionService/{method}",
                request_serializer=lambda b: b,
                response_deserializer=lambda b: b,
            )
            # Field 1 (session_id), 2 bytes that are not UTF-8.
            code = status_of(lambda raw=raw: raw(b"\x0a\x02\xff\xfe"))
            assert code == grpc.StatusCode.INVALID_ARGUMENT
        stream = channel.unary_stream(
            "/iec_motion.v1.SessionService/StreamGeneration",
            request_serializer=lambda b: b,
            response_deserializer=lambda b: b,
        )
        assert status_of(lambda: stream(b"\x0a\x02\xff\xfe")) == grpc.StatusCode.INVALID_ARGUMENT
    finally:
        channel.close()


def test_a_huge_token_is_unauthenticated(tmp_path: Path, prepared_cache: Path) -> None:
    with Server(tmp_path, "--token", TOKEN, cache_dir=prepared_cache) as s:
        c = Client(s.address, token="x" * 17_000)
        code = status_of(lambda: c.library.ListMotions(pb.ListMotionsRequest()))
        assert code == grpc.StatusCode.UNAUTHENTICATED
        c.close()


def test_internal_errors_carry_a_log_id_not_numpy_text() -> None:
    try:
        np.zeros(0).reshape(0, -1)
    except ValueError as exc:
        code, message = errors.status_of(exc)
    assert code == grpc.StatusCode.INTERNAL
    assert "log id" in message and "reshape" not in message
    # A refusal says so by its type; a bare ValueError is a bug, whatever raised it.
    code, message = errors.status_of(InvalidArgument("population must be at least 2"))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and message == "population must be at least 2"
    code, message = errors.status_of(ValueError("population must be at least 2"))
    assert code == grpc.StatusCode.INTERNAL and "population" not in message
    code, message = errors.status_of(InvalidArgument("x" * 100_000))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and len(message) < 1000
    code, message = errors.status_of(KeyError("session 'abc'"))
    assert code == grpc.StatusCode.INTERNAL and "abc" not in message


def test_health_answers_while_a_heavy_upload_parses(tmp_path: Path, prepared_cache: Path) -> None:
    """3 million one-channel frames (6 MB): seconds of parsing, in a worker process; the
    event loop keeps answering health checks meanwhile (before: an 8 s stall)."""
    with Server(tmp_path, "--max-upload-frames", "4000000", cache_dir=prepared_cache) as s:
        c = Client(s.address)
        health = health_pb2_grpc.HealthStub(c.channel)
        health.Check(health_pb2.HealthCheckRequest())
        result: dict[str, object] = {}

        def upload() -> None:
            try:
                info = c.library.UploadMotion(
                    pb.UploadMotionRequest(name="long", bvh=one_joint(3_000_000))
                )
                result["frames"] = info.num_frames
            except grpc.RpcError as exc:
                result["error"] = exc.code()

        worker = threading.Thread(target=upload)
        worker.start()
        waits = []
        while worker.is_alive():
            t = time.perf_counter()
            health.Check(health_pb2.HealthCheckRequest(), timeout=10)
            waits.append(time.perf_counter() - t)
            time.sleep(0.02)
        worker.join()
        assert result.get("frames") == 3_000_000, result
        assert len(waits) >= 5
        assert float(np.median(waits)) < 0.05, waits
        assert max(waits) < 1.0, max(waits)
        c.close()


def test_wire_copies_per_motion_are_bounded() -> None:
    """Each max_frame_rate is another frame step; 60 rates once kept 60 copies."""
    from iec_motion import bvh
    from iec_motion.service import convert

    motion = bvh.load(WALK)
    for rate in range(1, 61):
        convert.wire_motion(motion, convert.frame_step(motion.frame_time, rate))
    kept = convert._WIRE_CACHE[motion]
    assert len(kept) <= convert.WIRE_STEPS_KEPT
