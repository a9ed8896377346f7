"""Owned, immutable uploads, quotas, expiry, one's own sessions, idempotent Rate (issue
13), each over a real server on loopback."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest
from service_harness import MOCAP, Client, Server, pb, status_of

from iec_motion import bvh

WALK = MOCAP / "cmu" / "mb" / "02_01.bvh"
ALICE = "alice-token-0123456789"
BOB = "bob-token-0123456789ab"
ADMIN = "admin-token-0123456789"


def tokens(*extra: str) -> list[str]:
    return ["--token", ALICE, "--token", BOB, "--admin-token", ADMIN, *extra]


@pytest.fixture(scope="module")
def token_server(
    tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path
) -> Iterator[Server]:
    """One server with tokens and both per-client limits, shared by the tests of owners and
    quotas: each leaves its clients with no sessions and no uploads, as it found them."""
    limits = ("--max-sessions-per-client", "3", "--max-uploads-per-client", "2")
    with Server(tmp_path_factory.mktemp("owned"), *tokens(*limits), cache_dir=prepared_cache) as s:
        yield s


def upload(c: Client, name: str, data: bytes) -> pb.MotionInfo:
    return c.library.UploadMotion(pb.UploadMotionRequest(name=name, bvh=data), metadata=c.metadata)


def streamed(c: Client, sid: str, secret: str, gen: int | None = None) -> bytes:
    return b"".join(ch.SerializeToString() for ch in c.stream(sid, secret, generation=gen))


def test_uploads_belong_to_their_uploader_and_sessions_pin_them(token_server: Server) -> None:
    text = WALK.read_bytes()
    s = token_server
    alice, bob, admin = (
        Client(s.address, ALICE),
        Client(s.address, BOB),
        Client(s.address, ADMIN),
    )
    mine = upload(alice, "walk", text)
    assert mine.owned_by_caller and len(mine.content_hash) == 64
    listed = {
        m.id: m
        for m in bob.library.ListMotions(pb.ListMotionsRequest(), metadata=bob.metadata).motions
    }
    assert not listed[mine.id].owned_by_caller
    # Bob's session on Alice's upload.
    created = bob.sessions.CreateSession(
        pb.CreateSessionRequest(
            engine=pb.ENGINE_EDIT, seed=3, edit=pb.EditOptions(motion_id=mine.id)
        ),
        metadata=bob.metadata,
    )
    sid, secret = created.session.session_id, created.secret
    before = streamed(bob, sid, secret)
    # Bob may not remove it; Alice may.
    assert (
        status_of(
            lambda: bob.library.RemoveMotion(
                pb.RemoveMotionRequest(motion_id=mine.id), metadata=bob.metadata
            )
        )
        == grpc.StatusCode.PERMISSION_DENIED
    )
    # The same name, other bytes: another id; the first is unchanged.
    other = upload(alice, "walk", bvh.dumps(bvh.loads(text).slice_frames(0, 100)).encode())
    assert other.id != mine.id and other.content_hash != mine.content_hash
    alice.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=mine.id), metadata=alice.metadata)
    ids = [
        m.id
        for m in bob.library.ListMotions(pb.ListMotionsRequest(), metadata=bob.metadata).motions
    ]
    assert mine.id not in ids and other.id in ids
    # New sessions cannot use it; Bob's session is unchanged, after a restart too.
    assert (
        status_of(
            lambda: bob.sessions.CreateSession(
                pb.CreateSessionRequest(
                    engine=pb.ENGINE_EDIT, seed=3, edit=pb.EditOptions(motion_id=mine.id)
                ),
                metadata=bob.metadata,
            )
        )
        == grpc.StatusCode.NOT_FOUND
    )
    assert streamed(bob, sid, secret) == before
    for c in (alice, bob, admin):
        c.close()
    s.kill()
    s.start()
    bob = Client(s.address, BOB)
    assert streamed(bob, sid, secret) == before
    # Deleting the last session using it collects its bytes.
    blobs = s.data_dir / "uploads" / "blobs"
    assert (blobs / f"{mine.content_hash}.bvh").exists()
    bob.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret), metadata=bob.metadata)
    assert not (blobs / f"{mine.content_hash}.bvh").exists()
    assert (blobs / f"{other.content_hash}.bvh").exists()
    # An admin may remove anyone's upload.
    admin = Client(s.address, ADMIN)
    admin.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=other.id), metadata=admin.metadata)
    admin.close()
    bob.close()


def test_session_quota_is_per_client_and_own_sessions_can_be_found(token_server: Server) -> None:
    s = token_server
    alice, bob = Client(s.address, ALICE), Client(s.address, BOB)

    def create(c: Client) -> pb.CreateSessionResponse:
        return c.sessions.CreateSession(
            pb.CreateSessionRequest(engine=pb.ENGINE_RETRIEVE, seed=1), metadata=c.metadata
        )

    made = [create(alice) for _ in range(3)]
    assert status_of(lambda: create(alice)) == grpc.StatusCode.RESOURCE_EXHAUSTED
    create(bob)  # another client is not locked out
    # Alice lost her secrets: she finds her sessions and deletes them by her token.
    own = alice.sessions.ListSessions(pb.ListSessionsRequest(), metadata=alice.metadata)
    assert sorted(x.session_id for x in own.sessions) == sorted(m.session.session_id for m in made)
    assert (
        len(bob.sessions.ListSessions(pb.ListSessionsRequest(), metadata=bob.metadata).sessions)
        == 1
    )
    assert (
        status_of(
            lambda: bob.sessions.DeleteSession(
                pb.SessionRef(session_id=made[0].session.session_id), metadata=bob.metadata
            )
        )
        == grpc.StatusCode.PERMISSION_DENIED
    )
    for m in made:
        alice.sessions.DeleteSession(
            pb.SessionRef(session_id=m.session.session_id), metadata=alice.metadata
        )
    create(alice)
    # Still enforced after a restart (counts come from the store).
    s.kill()
    s.start()
    alice.close()
    alice = Client(s.address, ALICE)
    create(alice)
    create(alice)
    assert status_of(lambda: create(alice)) == grpc.StatusCode.RESOURCE_EXHAUSTED
    # Left as found: the module's other tests count on empty quotas.
    bob.close()
    bob = Client(s.address, BOB)
    for c in (alice, bob):
        for x in c.sessions.ListSessions(pb.ListSessionsRequest(), metadata=c.metadata).sessions:
            c.sessions.DeleteSession(pb.SessionRef(session_id=x.session_id), metadata=c.metadata)
    alice.close()
    bob.close()


def test_list_sessions_cost_is_bounded(server: Server) -> None:
    s = server
    c = Client(s.address)
    refs = [pb.SessionRef(session_id=f"id{i}", secret="x") for i in range(200_000)]
    started = time.monotonic()
    code = status_of(lambda: c.sessions.ListSessions(pb.ListSessionsRequest(sessions=refs)))
    assert code == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert time.monotonic() - started < 5
    c.close()


def test_idle_sessions_expire(tmp_path: Path, prepared_cache: Path) -> None:
    # 2 s of idleness (the default is 30 days); the sweep runs at start and every
    # tenth of the idle time.
    idle = str(2 / 86400)
    with Server(tmp_path, "--session-idle-days", idle, cache_dir=prepared_cache) as s:
        c = Client(s.address)
        created = c.create(pb.ENGINE_RETRIEVE)
        ref = pb.SessionRef(session_id=created.session.session_id, secret=created.secret)
        c.sessions.GetSession(ref)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            # Every call is a use: look less often than the idle time, or it never idles.
            time.sleep(3.0)
            if status_of_or_none(lambda: c.sessions.GetSession(ref)) == grpc.StatusCode.NOT_FOUND:
                break
        assert status_of(lambda: c.sessions.GetSession(ref)) == grpc.StatusCode.NOT_FOUND
        c.close()


def status_of_or_none(call: object) -> grpc.StatusCode | None:
    try:
        call()  # type: ignore[operator]
    except grpc.RpcError as exc:
        return exc.code()  # type: ignore[no-any-return]
    return None


def test_rate_is_idempotent_by_request_id(server: Server) -> None:
    s = server
    c = Client(s.address)
    created = c.create(pb.ENGINE_RETRIEVE, seed=4)
    sid, secret = created.session.session_id, created.secret
    gen = created.session.current_generation_id
    n = created.session.generations[0].candidate_count
    req = pb.RateRequest(
        session_id=sid,
        secret=secret,
        generation_id=gen,
        levels=[pb.LEVEL_GOOD] + [pb.LEVEL_NORMAL] * (n - 1),
        request_id=uuid.uuid4().hex,
    )
    first = c.sessions.Rate(req)
    again = c.sessions.Rate(req)  # the reply was "lost": the same answer, no new rating
    assert again.generation_id == first.generation_id and again.labels == first.labels
    state = c.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret))
    assert len(state.generations) == 2
    # ...after a restart too.
    s.kill()
    s.start()
    c.close()
    c = Client(s.address)
    assert c.sessions.Rate(req).generation_id == first.generation_id
    # Without an id a second Rate of the same generation is still refused.
    req.request_id = ""
    assert status_of(lambda: c.sessions.Rate(req)) == grpc.StatusCode.FAILED_PRECONDITION
    c.close()


def test_a_rate_past_its_deadline_is_safe_to_retry(server: Server) -> None:
    s = server
    c = Client(s.address)
    created = c.create(pb.ENGINE_GENERATE, seed=2)
    sid, secret = created.session.session_id, created.secret
    n = created.session.generations[0].candidate_count
    req = pb.RateRequest(
        session_id=sid,
        secret=secret,
        generation_id=created.session.current_generation_id,
        scores=[3] * n,
        request_id="retry-me",
    )
    with pytest.raises(grpc.RpcError) as err:
        c.sessions.Rate(req, timeout=0.001)
    assert err.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    # Stored or not, the retry answers with exactly one next generation.
    reply = c.sessions.Rate(req, timeout=120)
    state = c.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret))
    assert state.current_generation_id == reply.generation_id
    assert len(state.generations) == 2
    c.close()


def test_an_upload_does_not_change_others_default_sessions(server: Server) -> None:
    """Generate's default clips are the server's library: a compatible upload (here a
    copy of a library walk, 4x longer) no longer joins everyone's new sessions, which
    rebuilt the transition tables for all (184 s for a 16 MB upload)."""
    walk = bvh.load(WALK)
    longer = bvh.dumps(walk.with_values(np.tile(walk.values, (4, 1)))).encode()
    s = server
    c = Client(s.address)
    before = c.create(pb.ENGINE_GENERATE, seed=1).session.generate.motion_ids
    info = upload(c, "long_walk", longer)
    after = c.create(pb.ENGINE_GENERATE, seed=1).session.generate.motion_ids
    assert list(after) == list(before) and info.id not in after
    c.close()


def test_uploads_per_client_are_bounded(token_server: Server) -> None:
    walk = bvh.load(WALK)
    s = token_server
    alice, bob = Client(s.address, ALICE), Client(s.address, BOB)
    clips = [bvh.dumps(walk.slice_frames(0, 50 + i)).encode() for i in range(3)]
    first = upload(alice, "a", clips[0])
    upload(alice, "b", clips[1])
    code = status_of(lambda: upload(alice, "c", clips[2]))
    assert code == grpc.StatusCode.RESOURCE_EXHAUSTED
    upload(bob, "c", clips[2])  # another client is not affected
    alice.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=first.id), metadata=alice.metadata)
    upload(alice, "c", clips[2])
    # Left as found: no uploads of theirs remain.
    for c in (alice, bob):
        for m in c.library.ListMotions(pb.ListMotionsRequest(), metadata=c.metadata).motions:
            if m.owned_by_caller:
                c.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=m.id), metadata=c.metadata)
    alice.close()
    bob.close()
