"""GenerateOptions.search over the real server: each search gives a working session whose
state echoes it (after a restart too); an unknown search is INVALID_ARGUMENT naming the
choices."""

from __future__ import annotations

from pathlib import Path

import grpc
import pytest
from service_harness import Client, Server

from iec_motion.proto import iec_motion_pb2 as pb


def _rate(c: Client, made: pb.CreateSessionResponse) -> pb.GenerationInfo:
    gen0 = made.session.generations[0]
    return c.sessions.Rate(
        pb.RateRequest(
            session_id=made.session.session_id,
            secret=made.secret,
            generation_id=gen0.generation_id,
            scores=[1 + i % 5 for i in range(gen0.candidate_count)],
        ),
        metadata=c.metadata,
    )


def test_each_search_gives_a_working_session_and_a_bad_one_is_refused(
    tmp_path: Path, prepared_cache: Path
) -> None:
    with Server(tmp_path / "data", cache_dir=prepared_cache) as server:
        c = Client(server.address)
        made = {}
        for search in ("index", "exhaustive"):
            got = c.create(pb.ENGINE_GENERATE, seed=1, generate=pb.GenerateOptions(search=search))
            assert got.session.generate.search == search
            assert int(got.session.engine_info["transitions"]) > 0
            assert _rate(c, got).generation_id == got.session.generations[0].generation_id + 1
            assert c.stream(got.session.session_id, got.secret)  # candidates build
            made[search] = got
        # Not set: the default, echoed resolved.
        plain = c.create(pb.ENGINE_GENERATE, seed=1)
        assert plain.session.generate.search == "auto"
        with pytest.raises(grpc.RpcError) as err:
            c.create(pb.ENGINE_GENERATE, seed=1, generate=pb.GenerateOptions(search="fast"))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        for choice in ("auto", "index", "exhaustive"):
            assert choice in err.value.details()
        c.close()
        server.restart()
        c = Client(server.address)
        for search, got in made.items():
            again = c.sessions.GetSession(
                pb.SessionRef(session_id=got.session.session_id, secret=got.secret),
                metadata=c.metadata,
            )
            assert again.generate.search == search
            assert again.engine_info["transitions"] == got.session.engine_info["transitions"]
        c.close()
