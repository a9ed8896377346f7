"""LibraryService over a real server: list, get, stream, upload, remove, export, and a
malformed-upload corpus that must give clear errors and leave the server serving."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from service_harness import MOCAP, Client, Server, pb, status_of

from iec_motion import bvh

WALK = MOCAP / "cmu" / "mb" / "02_01.bvh"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("data")
    with Server(data, "--max-upload-mb", "4") as s:
        yield s


@pytest.fixture()
def client(server: Server) -> Iterator[Client]:
    with Client(server.address) as c:
        yield c


def test_list_has_default_library_with_metadata(client: Client) -> None:
    motions = {m.id: m for m in client.library.ListMotions(pb.ListMotionsRequest()).motions}
    assert "cmu/mb/02_01" in motions and "fair/dab" in motions
    walk = motions["cmu/mb/02_01"]
    # 344 frames in the file, the T-pose frame 0 dropped by the library.
    assert walk.num_frames == 343
    assert walk.frame_rate == pytest.approx(120.0, rel=1e-3)
    assert walk.duration == pytest.approx(343 / 120.0, rel=1e-3)
    assert walk.num_joints == 38
    assert "CMU" in walk.licence and walk.source and not walk.uploaded


def test_stream_motion_is_metres_y_up_and_chunked(client: Client) -> None:
    chunks = list(
        client.library.StreamMotion(
            pb.StreamMotionRequest(motion_id="cmu/mb/02_01", max_frames_per_chunk=100)
        )
    )
    header = chunks[0].header
    assert chunks[0].HasField("header") and all(c.HasField("frames") for c in chunks[1:])
    assert len(header.skeleton.joint_names) == 38
    assert header.skeleton.parents[0] == -1
    assert sum(header.skeleton.is_end_site) == 7
    assert [c.frames.num_frames for c in chunks[1:]] == [100, 100, 100, 43]
    data = b"".join(c.frames.positions for c in chunks[1:])
    pos = np.frombuffer(data, dtype="<f4").reshape(header.num_frames, 38, 3)
    # A person standing: about 1.5-1.9 m from feet to head, up along Y.
    heights = pos[..., 1].max(axis=1) - pos[..., 1].min(axis=1)
    assert 1.3 < float(np.median(heights)) < 2.0
    offsets = np.frombuffer(header.skeleton.rest_offsets, dtype="<f4").reshape(38, 3)
    assert float(np.linalg.norm(offsets[1:], axis=1).max()) < 0.6  # bones, in metres

    # At most 30 frames a second: every 4th frame of the 120 fps clip.
    slow = list(
        client.library.StreamMotion(
            pb.StreamMotionRequest(motion_id="cmu/mb/02_01", max_frame_rate=30)
        )
    )
    assert slow[0].header.frame_step == 4 and slow[0].header.num_frames == 86
    assert slow[0].header.frame_time == pytest.approx(4 * header.frame_time)
    sent = np.frombuffer(b"".join(c.frames.positions for c in slow[1:]), dtype="<f4")
    np.testing.assert_allclose(sent.reshape(86, 38, 3), pos[::4], atol=1e-6)


def test_get_unknown_motion_is_not_found(client: Client) -> None:
    code = status_of(lambda: client.library.GetMotion(pb.GetMotionRequest(motion_id="nope")))
    assert code == grpc.StatusCode.NOT_FOUND


def test_upload_get_export_remove(client: Client) -> None:
    info = client.library.UploadMotion(
        pb.UploadMotionRequest(name="my walk", bvh=WALK.read_bytes())
    )
    assert info.uploaded and info.id.startswith("uploads/")
    assert client.library.GetMotion(pb.GetMotionRequest(motion_id=info.id)).id == info.id
    exported = client.library.ExportMotion(pb.GetMotionRequest(motion_id=info.id))
    motion = bvh.loads(exported.bvh)
    assert motion.num_frames == info.num_frames and motion.num_joints == 38
    client.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=info.id))
    code = status_of(lambda: client.library.GetMotion(pb.GetMotionRequest(motion_id=info.id)))
    assert code == grpc.StatusCode.NOT_FOUND


def test_builtin_motion_cannot_be_removed(client: Client) -> None:
    code = status_of(
        lambda: client.library.RemoveMotion(pb.RemoveMotionRequest(motion_id="fair/dab"))
    )
    assert code == grpc.StatusCode.FAILED_PRECONDITION


def test_upload_too_large_is_resource_exhausted(client: Client) -> None:
    big = b"HIERARCHY\n" + b" " * (5 << 20)
    code = status_of(
        lambda: client.library.UploadMotion(pb.UploadMotionRequest(name="big", bvh=big))
    )
    assert code == grpc.StatusCode.RESOURCE_EXHAUSTED


def _corpus() -> dict[str, bytes]:
    text = WALK.read_bytes()
    motion_at = text.index(b"MOTION")
    header = text[:motion_at]
    data_at = text.index(b"\n", text.index(b"Frame Time")) + 1
    first_value = re.match(rb"\s*(\S+)", text[data_at:])
    assert first_value is not None
    nested = b"JOINT b\n{\nOFFSET 0 0 1\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
    return {
        "empty": b"",
        "truncated_hierarchy": text[: motion_at // 2],
        "truncated_motion": text[: len(text) - 5000],
        "binary_garbage": bytes(np.random.default_rng(7).integers(0, 256, 20000, np.uint8)),
        "garbage_in_motion": text[:data_at]
        + bytes(np.random.default_rng(8).integers(0, 256, 5000, np.uint8)),
        "huge_frame_count": re.sub(rb"Frames:\s*\d+", b"Frames: 999999999999", text),
        "huge_channel_count": text.replace(b"CHANNELS 6", b"CHANNELS 999999999", 1),
        "nan_value": text[:data_at] + b"nan" + text[data_at + first_value.end(1) :],
        "deep_nesting": b"HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n" + nested * 50000,
        "no_motion_block": header,
    }


@pytest.mark.parametrize("case", sorted(_corpus()))
def test_malformed_upload_is_clear_invalid_argument(client: Client, case: str) -> None:
    data = _corpus()[case]
    with pytest.raises(grpc.RpcError) as err:
        client.library.UploadMotion(pb.UploadMotionRequest(name=case, bvh=data))
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, err.value.details()
    details = err.value.details()
    assert details and len(details) < 500 and "Traceback" not in details
    trailing = dict(err.value.trailing_metadata() or ())
    if "line" in details:
        assert int(trailing["bvh-line"]) >= 1
    # The server is still serving, and the bad file was not kept.
    listing = client.library.ListMotions(pb.ListMotionsRequest()).motions
    assert not any(m.id.startswith(f"uploads/{case}") for m in listing)


def test_health_and_reflection(server: Server) -> None:
    channel = grpc.insecure_channel(server.address)
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", "iec_motion.v1.SessionService", "iec_motion.v1.LibraryService"):
        reply = health.Check(health_pb2.HealthCheckRequest(service=service))
        assert reply.status == health_pb2.HealthCheckResponse.SERVING
    from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

    stub = reflection_pb2_grpc.ServerReflectionStub(channel)
    replies = list(
        stub.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]))
    )
    names = {s.name for s in replies[0].list_services_response.service}
    assert {"iec_motion.v1.SessionService", "iec_motion.v1.LibraryService"} <= names
    channel.close()


def test_uploads_survive_a_restart(tmp_path: Path) -> None:
    with Server(tmp_path) as s:
        c = Client(s.address)
        info = c.library.UploadMotion(pb.UploadMotionRequest(name="w", bvh=WALK.read_bytes()))
        c.close()
        s.kill()
        s.start()
        c = Client(s.address)
        assert c.library.GetMotion(pb.GetMotionRequest(motion_id=info.id)).num_frames == 343
        c.close()


def test_names_tell_entries_apart_in_the_list_and_in_labels(client: Client) -> None:
    motions = list(client.library.ListMotions(pb.ListMotionsRequest()).motions)
    names = [m.name for m in motions]
    assert len(set(names)) == len(names), names
    stems = [m.id.rsplit("/", 1)[-1] for m in motions]
    twice = {s for s in stems if stems.count(s) > 1}
    assert twice, "the bundled library has no two entries of one name to tell apart"
    for m, stem in zip(motions, stems, strict=True):
        # A shared name shows a longer tail of the id (the folder); a unique one is kept.
        assert m.name == stem if stem not in twice else m.id.endswith("/" + m.name)
    by_id = {m.id: m.name for m in motions}
    # A library motion's stream is labelled by the same name.
    dup = next(m for m in motions if m.id.rsplit("/", 1)[-1] in twice)
    chunks = client.library.StreamMotion(pb.StreamMotionRequest(motion_id=dup.id))
    assert next(iter(chunks)).header.label == by_id[dup.id]

    # Generate's labels name each piece's clip as the list does.
    created = client.sessions.CreateSession(
        pb.CreateSessionRequest(engine=pb.ENGINE_GENERATE, seed=3), timeout=300
    )
    gen = created.session.generations[-1]
    shown = set(by_id.values())
    assert gen.labels, gen
    for label in gen.labels:
        for piece in label.split(" > "):
            assert piece.rsplit(" ", 1)[0] in shown, (piece, shown)
