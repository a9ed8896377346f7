"""Quotas count every byte kept and every way in: a removed upload a session still
uses counts; 127.0.0.2 is the same machine as 127.0.0.1; a local program that names
itself gets its own quota; a few heavy clients cannot fill the server."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from probes import chain_bvh, code_of, timed
from service_harness import Client, Server, pb


class Named(Client):
    """A local program that names itself (metadata iec-client)."""

    def __init__(self, address: str, name: str) -> None:
        super().__init__(address)
        self.metadata = (("iec-client", name),)


#: The library's own clip the sessions edit (the upload quotas are the first probe's).
MOTION = "cmu/mb/02_01"


def upload(client: Client, name: str, frames: int = 120) -> object:
    req = pb.UploadMotionRequest(name=name, bvh=chain_bvh(4, frames))
    return timed(lambda: client.library.UploadMotion(req, metadata=client.metadata), 120.0)[0]


def edit(client: Client, motion_id: str) -> object:
    req = pb.CreateSessionRequest(
        engine=pb.ENGINE_EDIT, seed=1, edit=pb.EditOptions(motion_id=motion_id)
    )
    call = lambda: client.sessions.CreateSession(req, metadata=client.metadata)  # noqa: E731
    return timed(call, 120.0)[0]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path) -> Iterator[Server]:
    """Both loopback addresses (localhost), 10 sessions in all, 2 sessions and 2 uploads
    a client. Each probe uses client identities of its own (named programs, or plain
    loopback) and deletes its sessions, so none depends on what the others made."""
    args = ("--max-sessions", "10", "--max-sessions-per-client", "2")
    args += ("--max-uploads-per-client", "2", "--engine-processes", "1")
    data = tmp_path_factory.mktemp("data")
    with Server(data, *args, host="localhost", cache_dir=prepared_cache) as s:
        yield s


def delete_all(client: Client, made: list[object]) -> None:
    for m in made:
        if isinstance(m, pb.CreateSessionResponse):
            ref = pb.SessionRef(session_id=m.session.session_id, secret=m.secret)
            client.sessions.DeleteSession(ref, metadata=client.metadata)


def test_removed_uploads_still_in_use_count_toward_the_quota(server: Server) -> None:
    c = Named(server.address, "remover")
    made: list[object] = []
    try:
        first = upload(c, "a")
        assert isinstance(first, pb.MotionInfo)
        made.append(edit(c, first.id))  # pins it
        assert code_of(made[0]) == grpc.StatusCode.OK
        c.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=first.id), metadata=c.metadata)
        assert code_of(upload(c, "b", 121)) == grpc.StatusCode.OK
        refused = upload(c, "c", 122)
        assert code_of(refused) == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert isinstance(refused, grpc.RpcError) and "still used" in (refused.details() or "")
    finally:
        delete_all(c, made)
        c.close()


def test_every_loopback_address_is_one_client(server: Server) -> None:
    """::1 and 127.0.0.1 are the same machine: one quota, not one each."""
    port = server.port
    with Client(f"127.0.0.1:{port}") as v4, Client(f"[::1]:{port}") as v6:
        made: list[object] = []
        try:
            made.append(edit(v4, MOTION))
            assert code_of(made[-1]) == grpc.StatusCode.OK
            made.append(edit(v6, MOTION))
            assert code_of(made[-1]) == grpc.StatusCode.OK
            made.append(edit(v6, MOTION))
            assert code_of(made[-1]) == grpc.StatusCode.RESOURCE_EXHAUSTED
        finally:
            delete_all(v4, made)


def test_a_few_heavy_clients_cannot_fill_the_server(server: Server) -> None:
    """Five programs at their quota of 2 would fill all 10; the last tenth is kept for
    clients that hold few."""
    heavy = [Named(server.address, f"heavy-{i}") for i in range(5)]
    other = Named(server.address, "other")
    made: dict[Client, list[object]] = {c: [] for c in [*heavy, other]}
    try:
        for c in heavy[:4]:
            made[c] += [edit(c, MOTION), edit(c, MOTION)]
        made[heavy[4]].append(edit(heavy[4], MOTION))
        assert all(code_of(m) == grpc.StatusCode.OK for ms in made.values() for m in ms)
        # The tenth is kept: the fifth heavy client, already holding one, is refused ...
        refused = edit(heavy[4], MOTION)
        assert code_of(refused) == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert isinstance(refused, grpc.RpcError) and "kept for" in (refused.details() or "")
        # ... another program, which names itself and holds none, is not.
        made[other].append(edit(other, MOTION))
        assert code_of(made[other][0]) == grpc.StatusCode.OK
    finally:
        for c, ms in made.items():
            delete_all(c, ms)
            c.close()
