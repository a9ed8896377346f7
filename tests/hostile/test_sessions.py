"""Sessions in use stay, and a client finds all of its own: a session that is only
streamed is in use (not idle), and ListSessions pages through more than one answer."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
from probes import USER_TOKEN, chain_bvh
from service_harness import Client, Server, pb

TOKEN = "hostile-sessions-token-0123456789"
IDLE_S = 3.0


def owned_ids(client: Client) -> set[str]:
    """The caller's sessions as the store lists them: ListSessions without refs reads
    the store and is no use of any session (GetSession would be one)."""
    page = client.sessions.ListSessions(pb.ListSessionsRequest(), metadata=client.metadata)
    return {s.session_id for s in page.sessions}


def test_a_session_only_streamed_does_not_expire(tmp_path: Path, prepared_cache: Path) -> None:
    idle_days = IDLE_S / 86400
    args = ("--session-idle-days", f"{idle_days:.10f}", "--token", TOKEN)
    with (
        Server(tmp_path, *args, "--engine-processes", "1", cache_dir=prepared_cache) as s,
        Client(s.address, token=TOKEN) as c,
    ):
        info = c.library.UploadMotion(
            pb.UploadMotionRequest(name="m", bvh=chain_bvh(4, 120)), metadata=c.metadata
        )
        streamed = c.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=info.id))
        left = c.create(pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id=info.id))
        sid, lid = streamed.session.session_id, left.session.session_id
        # Stream one until the other has expired (its idle time and a sweep, every
        # second at this idle time): the streamed one was idle as long, but in use.
        give_up = time.monotonic() + 30.0
        while lid in owned_ids(c):
            assert time.monotonic() < give_up, "an idle session was kept past its limit"
            c.stream(sid, streamed.secret)
            time.sleep(0.3)
        assert sid in owned_ids(c)
        still = c.sessions.GetSession(
            pb.SessionRef(session_id=sid, secret=streamed.secret), metadata=c.metadata
        )
        assert still.session_id == sid
        try:
            c.sessions.GetSession(
                pb.SessionRef(session_id=lid, secret=left.secret), metadata=c.metadata
            )
        except grpc.RpcError as exc:
            assert exc.code() == grpc.StatusCode.NOT_FOUND  # the idle one went
        else:
            raise AssertionError("a session idle past its limit was kept")


def test_list_sessions_pages_through_all_of_a_clients_own(token_server: Server) -> None:
    with Client(token_server.address, token=USER_TOKEN) as c:
        info = c.library.UploadMotion(
            pb.UploadMotionRequest(name="m", bvh=chain_bvh(4, 120)), metadata=c.metadata
        )

        def make(seed: int) -> str:
            edit = pb.EditOptions(motion_id=info.id)
            return c.create(pb.ENGINE_EDIT, edit=edit, seed=seed).session.session_id

        # Made a few at a time, as several programs of one user would.
        with ThreadPoolExecutor(8) as pool:
            made = set(pool.map(make, range(105)))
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
