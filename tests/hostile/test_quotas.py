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


def upload(client: Client, name: str, frames: int = 120) -> object:
    req = pb.UploadMotionRequest(name=name, bvh=chain_bvh(4, frames))
    return timed(lambda: client.library.UploadMotion(req, metadata=client.metadata), 120.0)[0]


def edit(client: Client, motion_id: str) -> object:
    req = pb.CreateSessionRequest(
        engine=pb.ENGINE_EDIT, seed=1, edit=pb.EditOptions(motion_id=motion_id)
    )
    call = lambda: client.sessions.CreateSession(req, metadata=client.metadata)  # noqa: E731
    return timed(call, 120.0)[0]


def test_removed_uploads_still_in_use_count_toward_the_quota(tmp_path: Path) -> None:
    with Server(tmp_path, "--max-uploads-per-client", "2") as s, Client(s.address) as c:
        first = upload(c, "a")
        assert isinstance(first, pb.MotionInfo)
        assert code_of(edit(c, first.id)) == grpc.StatusCode.OK  # pins it
        c.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=first.id))
        assert code_of(upload(c, "b", 121)) == grpc.StatusCode.OK
        refused = upload(c, "c", 122)
        assert code_of(refused) == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert isinstance(refused, grpc.RpcError) and "still used" in (refused.details() or "")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    args = ("--max-sessions", "10", "--max-sessions-per-client", "10")
    with Server(tmp_path_factory.mktemp("data"), *args) as s:
        yield s


def test_a_few_heavy_clients_cannot_fill_the_server(server: Server) -> None:
    with Client(server.address) as one:
        motion = upload(one, "shared")
        assert isinstance(motion, pb.MotionInfo)
    heavy = Named(server.address, "heavy")
    other = Named(server.address, "other")
    try:
        made = [edit(heavy, motion.id) for _ in range(9)]
        assert all(code_of(m) == grpc.StatusCode.OK for m in made)
        # The last tenth is kept for clients that hold few: the heavy one is refused ...
        refused = edit(heavy, motion.id)
        assert code_of(refused) == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert isinstance(refused, grpc.RpcError) and "kept for" in (refused.details() or "")
        # ... another program, which names itself, is not.
        assert code_of(edit(other, motion.id)) == grpc.StatusCode.OK
    finally:
        heavy.close()
        other.close()


def test_every_loopback_address_is_one_client(tmp_path: Path) -> None:
    """::1 and 127.0.0.1 are the same machine: one quota, not one each."""
    with Server(tmp_path, "--max-sessions-per-client", "2", host="localhost") as s:
        with Client(f"127.0.0.1:{s.port}") as v4, Client(f"[::1]:{s.port}") as v6:
            motion = upload(v4, "shared")
            assert isinstance(motion, pb.MotionInfo)
            assert code_of(edit(v4, motion.id)) == grpc.StatusCode.OK
            assert code_of(edit(v6, motion.id)) == grpc.StatusCode.OK
            assert code_of(edit(v6, motion.id)) == grpc.StatusCode.RESOURCE_EXHAUSTED
