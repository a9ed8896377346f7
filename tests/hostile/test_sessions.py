"""Sessions in use stay, and a client finds all of its own: a session that is only
streamed is in use (not idle), and ListSessions pages through more than one answer."""

from __future__ import annotations

import time
from pathlib import Path

import grpc
from probes import chain_bvh
from service_harness import Client, Server, pb

TOKEN = "hostile-sessions-token-0123456789"


def test_a_session_only_streamed_does_not_expire(tmp_path: Path) -> None:
    idle_days = 4.0 / 86400  # four seconds
    with Server(tmp_path, "--session-idle-days", f"{idle_days:.10f}") as s, Client(s.address) as c:
        info = c.library.UploadMotion(pb.UploadMotionRequest(name="m", bvh=chain_bvh(4, 120)))
        streamed = c.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=info.id))
        left = c.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=info.id))
        end = time.monotonic() + 7.0
        while time.monotonic() < end:
            c.stream(streamed.session.session_id, streamed.secret)
            time.sleep(0.3)
        still = c.sessions.GetSession(
            pb.SessionRef(session_id=streamed.session.session_id, secret=streamed.secret)
        )
        assert still.session_id == streamed.session.session_id
        try:
            c.sessions.GetSession(
                pb.SessionRef(session_id=left.session.session_id, secret=left.secret)
            )
        except grpc.RpcError as exc:
            assert exc.code() == grpc.StatusCode.NOT_FOUND  # the idle one went
        else:
            raise AssertionError("a session idle past its limit was kept")


def test_list_sessions_pages_through_all_of_a_clients_own(tmp_path: Path) -> None:
    with Server(tmp_path, "--token", TOKEN) as s, Client(s.address, token=TOKEN) as c:
        info = c.library.UploadMotion(
            pb.UploadMotionRequest(name="m", bvh=chain_bvh(4, 120)), metadata=c.metadata
        )
        made = {
            c.create(
                pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=info.id), seed=i
            ).session.session_id
            for i in range(105)
        }
        seen: list[str] = []
        token = ""
        for _ in range(5):
            page = c.sessions.ListSessions(
                pb.ListSessionsRequest(page_token=token), metadata=c.metadata
            )
            seen += [x.session_id for x in page.sessions]
            token = page.next_page_token
            if not token:
                break
        assert len(seen) == len(set(seen)) == 105 and set(seen) == made
        bad = pb.ListSessionsRequest(page_token="not-a-token")
        try:
            c.sessions.ListSessions(bad, metadata=c.metadata)
        except grpc.RpcError as exc:
            assert exc.code() == grpc.StatusCode.INVALID_ARGUMENT
        else:
            raise AssertionError("a made-up page token was taken")
