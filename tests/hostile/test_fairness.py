"""One client's heavy but legal request does not hold up the other sessions of its
engine host: an Edit of a long upload (its preparation and generations a minute of one
core before) runs in the host's heavy lane, while a bystander's Rate and CreateSession
on the same host (the shared server has one) are answered as if it were not there.
Before: the bystander's Rate waited 58 s behind it at load 12."""

from __future__ import annotations

import threading
import time

import grpc
from probes import chain_bvh, code_of, timed
from service_harness import Client, Server, pb

#: How long a bystander's call may take while the heavy work runs (a quiet machine
#: answers in well under a second; the heavy Edit alone takes 10-50 s of a core).
BOUND_S = 5.0


def test_a_heavy_edit_does_not_hold_up_the_bystanders_on_its_host(server: Server) -> None:
    with Client(server.address) as heavy, Client(server.address) as bystander:
        long = heavy.library.UploadMotion(
            pb.UploadMotionRequest(name="long-fair", bvh=chain_bvh(12, 20_000, 1 / 100)),
            timeout=120,
        )
        small = bystander.library.UploadMotion(
            pb.UploadMotionRequest(name="small-fair", bvh=chain_bvh(4, 120)), timeout=120
        )
        mine = bystander.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=small.id))
        sid, secret = mine.session.session_id, mine.secret
        count = mine.session.generations[0].candidate_count

        made: dict[str, object] = {}

        def heavy_work() -> None:
            # Legal: population 12 of 20,000 frames x 12 joints is 2.9 M joint-frames a
            # generation (the limit is 32 M), and the motion's preparation is more.
            req = pb.CreateSessionRequest(
                engine=pb.ENGINE_EDIT, seed=3, edit=pb.EditOptions(motion_id=long.id)
            )
            req.ga.population = 12
            try:
                made["created"] = heavy.sessions.CreateSession(req, timeout=300)
            except grpc.RpcError as exc:
                made["created"] = exc

        worker = threading.Thread(target=heavy_work)
        worker.start()
        try:
            time.sleep(1.0)  # the heavy creation is in the server (its host, before)
            rounds = 0
            generation = 0
            while worker.is_alive() and rounds < 4:
                scores = [5] + [1] * (count - 1)
                req = pb.RateRequest(
                    session_id=sid, secret=secret, generation_id=generation, scores=scores
                )
                rated, _ = timed(lambda req=req: bystander.sessions.Rate(req, timeout=120), BOUND_S)
                assert code_of(rated) == grpc.StatusCode.OK, rated
                assert isinstance(rated, pb.GenerationInfo)
                generation = rated.generation_id
                other, _ = timed(
                    lambda seed=rounds: bystander.create(
                        pb.ENGINE_EDIT, seed=seed, edit=pb.EditOptions(motion_id=small.id)
                    ),
                    BOUND_S,
                )
                assert isinstance(other, pb.CreateSessionResponse), other
                bystander.sessions.DeleteSession(
                    pb.SessionRef(session_id=other.session.session_id, secret=other.secret)
                )
                rounds += 1
            # Served while the heavy work ran, not after it: otherwise this proved nothing.
            assert rounds >= 2 or worker.is_alive(), f"the heavy Edit ended after {rounds} rounds"
        finally:
            worker.join(timeout=300)
            bystander.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))
        created = made["created"]
        assert isinstance(created, pb.CreateSessionResponse), created  # served, too
        heavy.sessions.DeleteSession(
            pb.SessionRef(session_id=created.session.session_id, secret=created.secret)
        )
        for motion in (long, small):
            heavy.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=motion.id))
