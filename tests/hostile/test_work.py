"""Work that would hold a worker or an engine host for a minute is refused before it
starts: a hostile number in an upload is read in linear time, and a session whose one
generation is too much work is refused at creation, with what to ask for instead."""

from __future__ import annotations

import threading

import grpc
from probes import chain_bvh, code_of, timed
from service_harness import Client, pb


def test_a_long_digit_run_is_refused_at_once_and_others_upload_meanwhile(
    client: Client,
) -> None:
    """The old reader took 21 s for 30,000 digits and a bad character; 1 MB of them held
    the only upload worker for its 120 s limit. Now: refused with its line, quickly,
    and a bystander's small upload beside it is served."""
    good = chain_bvh(4, 40)
    hostile = good.replace(b"0 90 0 0 0 0", b"0 90 0 " + b"7" * 1_000_000 + b"x 0 0", 1)
    answers: dict[str, object] = {}

    def upload(name: str, data: bytes) -> None:
        req = pb.UploadMotionRequest(name=name, bvh=data)
        answers[name], _ = timed(lambda: client.library.UploadMotion(req, timeout=120), 30.0)

    threads = [
        threading.Thread(target=upload, args=("hostile", hostile)),
        threading.Thread(target=upload, args=("bystander", good)),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert code_of(answers["hostile"]) == grpc.StatusCode.INVALID_ARGUMENT
    assert code_of(answers["bystander"]) == grpc.StatusCode.OK


def test_a_generation_too_big_to_build_is_refused_before_any_work(client: Client) -> None:
    """Edit with population 64 on a long upload: a minute of one host's time before;
    now RESOURCE_EXHAUSTED at once, naming the population."""
    info = client.library.UploadMotion(
        pb.UploadMotionRequest(name="long", bvh=chain_bvh(12, 60_000)), timeout=120
    )
    req = pb.CreateSessionRequest(
        engine=pb.ENGINE_EDIT, seed=1, edit=pb.EditOptions(motion_id=info.id)
    )
    req.ga.population = 64
    refused, _ = timed(lambda: client.sessions.CreateSession(req, timeout=120), 30.0)
    assert code_of(refused) == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert isinstance(refused, grpc.RpcError) and "population" in (refused.details() or "")
