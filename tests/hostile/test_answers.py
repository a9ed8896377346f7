"""Answers that say whose fault it is: a reused request_id with other ratings is an
error (also after a restart), an upload Generate cannot use is the client's to fix and
fails nobody else, absurd stream rates and server flags are refused."""

from __future__ import annotations

import subprocess
import sys
import time

import grpc
import pytest
from probes import ADMIN_TOKEN, USER_TOKEN, chain_bvh, code_of, timed
from service_harness import SERVER_PY, Client, Server, pb


def rate(client: Client, sid: str, secret: str, scores: list[int]) -> object:
    req = pb.RateRequest(session_id=sid, secret=secret, generation_id=0, scores=scores)
    req.request_id = "one-id"
    return timed(lambda: client.sessions.Rate(req, timeout=120), 120.0)[0]


def test_a_request_id_reused_with_other_ratings_is_refused(server: Server) -> None:
    with Client(server.address) as client:
        info = client.library.UploadMotion(
            pb.UploadMotionRequest(name="edit-me", bvh=chain_bvh(4, 120)), timeout=120
        )
        created = client.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=info.id))
        sid, secret = created.session.session_id, created.secret
        n = created.session.generations[0].candidate_count
        first = rate(client, sid, secret, [5] + [1] * (n - 1))
        assert code_of(first) == grpc.StatusCode.OK
        again = rate(client, sid, secret, [5] + [1] * (n - 1))  # a true retry
        assert code_of(again) == grpc.StatusCode.OK and again == first
        other = rate(client, sid, secret, [1] * (n - 1) + [5])
        assert code_of(other) == grpc.StatusCode.ALREADY_EXISTS
        assert isinstance(other, grpc.RpcError) and "other ratings" in (other.details() or "")
    server.restart()
    with Client(server.address) as client:
        other = rate(client, sid, secret, [1] * (n - 1) + [5])
        assert code_of(other) == grpc.StatusCode.ALREADY_EXISTS


def upload_retrying(client: Client, req: pb.UploadMotionRequest) -> pb.MotionInfo:
    """UploadMotion, retried (for at most a minute) while the server says it is busy and
    to retry, as a client told so would: on a loaded machine the upload worker may still
    be busy with an earlier test's work or being replaced."""
    give_up = time.monotonic() + 60.0
    while True:
        try:
            return client.library.UploadMotion(req, timeout=120)
        except grpc.RpcError as exc:
            busy = exc.code() == grpc.StatusCode.UNAVAILABLE
            if not busy or "retry" not in (exc.details() or "") or time.monotonic() > give_up:
                raise
            time.sleep(1.0)


def test_generate_on_an_unusable_upload_is_the_clients_to_fix(client: Client) -> None:
    """A skeleton Generate cannot join (one joint, positions only): FAILED_PRECONDITION
    or INVALID_ARGUMENT saying so, never INTERNAL; the library stays ready for others."""
    data = (
        b"HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Xposition\nEnd Site\n{\n"
        b"OFFSET 0 1 0\n}\n}\nMOTION\nFrames: 300\nFrame Time: 0.0083333\n"
        + b"".join(f"{i % 10}\n".encode() for i in range(300))
    )
    info = upload_retrying(client, pb.UploadMotionRequest(name="dot", bvh=data))
    for _ in range(2):
        req = pb.GenerateOptions()
        req.motion_ids.append(info.id)
        answer, _ = timed(lambda req=req: client.create(pb.ENGINE_GENERATE, generate=req), 120.0)
        assert code_of(answer) in (
            grpc.StatusCode.FAILED_PRECONDITION,
            grpc.StatusCode.INVALID_ARGUMENT,
        ), answer
    status = client.library.GetLibraryStatus(pb.GetLibraryStatusRequest())
    assert not any("fail" in t.message for t in status.tasks), status


@pytest.mark.parametrize("rate_", [1e-9, 0.05, -1.0, 1e6])
def test_absurd_stream_rates_are_invalid_argument(client: Client, rate_: float) -> None:
    motion = client.library.ListMotions(pb.ListMotionsRequest()).motions[0]
    req = pb.StreamMotionRequest(motion_id=motion.id, max_frame_rate=rate_)
    answer, _ = timed(lambda: list(client.library.StreamMotion(req, timeout=120)), 60.0)
    assert code_of(answer) == grpc.StatusCode.INVALID_ARGUMENT


#: Server flags no server can serve with: each must be refused at start.
UNSERVABLE = [["--max-streams", "0"], ["--max-connections", "-1"], ["--max-sessions", "0"]]


def serve_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "iec_motion", "serve", "--port", "0", *args]


@pytest.fixture(scope="module")
def refusals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, str]]:
    """(exit status, stderr) of `serve` with each of UNSERVABLE, all started at once (a
    start is mostly Python's imports: one at a time they took 7 s each under load)."""
    env = {"PYTHONPATH": str(SERVER_PY), "PATH": "/usr/bin:/bin"}
    procs = {}
    for flags in UNSERVABLE:
        data = tmp_path_factory.mktemp("refused")
        procs[" ".join(flags)] = subprocess.Popen(
            serve_command("--data-dir", str(data), *flags),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
    out = {}
    try:
        for key, proc in procs.items():
            _, err = proc.communicate(timeout=60)
            out[key] = (proc.returncode, err)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return out


@pytest.mark.parametrize("flags", UNSERVABLE)
def test_server_flags_that_cannot_serve_are_refused(
    refusals: dict[str, tuple[int, str]], flags: list[str]
) -> None:
    returncode, stderr = refusals[" ".join(flags)]
    assert returncode == 2 and "must be positive" in stderr, stderr


def test_the_admin_token_variable_is_the_one_help_names(token_server: Server) -> None:
    """The shared token server is started with $IEC_MOTION_ADMIN_TOKEN set (conftest)."""
    help_text = subprocess.run(
        [sys.executable, "-m", "iec_motion", "serve", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PYTHONPATH": str(SERVER_PY), "PATH": "/usr/bin:/bin", "COLUMNS": "200"},
    ).stdout
    assert "$IEC_MOTION_ADMIN_TOKEN" in help_text
    with (
        Client(token_server.address, token=USER_TOKEN) as owner,
        Client(token_server.address, token=ADMIN_TOKEN) as root,
    ):
        info = owner.library.UploadMotion(
            pb.UploadMotionRequest(name="mine", bvh=chain_bvh(4, 120)), metadata=owner.metadata
        )
        # Only the uploader or an admin may remove it: the variable made this an admin.
        root.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=info.id), metadata=root.metadata)
