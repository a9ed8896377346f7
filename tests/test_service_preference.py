"""The preference model's GA options over the wire (GaOptions preference, offspring,
exploration): a real server on loopback, CreateSession, SessionState and Rate."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from service_harness import Client, Server, pb

EDIT = pb.EditOptions(motion_id="cmu/mb/02_01")


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    cache: Path = tmp_path_factory.mktemp("cache")
    with Server(tmp_path_factory.mktemp("data"), cache_dir=cache) as server:
        with Client(server.address) as c:
            yield c


def edit_session(client: Client, ga: pb.GaOptions) -> pb.CreateSessionResponse:
    return client.sessions.CreateSession(
        pb.CreateSessionRequest(engine=pb.ENGINE_EDIT, seed=7, ga=ga, edit=EDIT)
    )


def labels_after_rating(client: Client, created: pb.CreateSessionResponse) -> list[str]:
    """Rate generation 0 with fixed scores; the labels (band weights) of generation 1."""
    sid, secret = created.session.session_id, created.secret
    n = created.session.generations[0].candidate_count
    scores = [5, 1, 3, 2, 4, 1, 2, 3][:n]
    rated = client.sessions.Rate(
        pb.RateRequest(session_id=sid, secret=secret, generation_id=0, scores=scores)
    )
    chunks = client.stream(sid, secret, generation=rated.generation_id)
    return [c.header.label for c in chunks if c.HasField("header")]


def test_the_preference_options_reach_the_engine_and_are_echoed(client: Client) -> None:
    default = edit_session(client, pb.GaOptions())
    ga = default.session.ga
    assert ga.preference and ga.offspring == 160 and ga.exploration == 2.0  # Edit's own
    plain = edit_session(client, pb.GaOptions(preference=False))
    assert not plain.session.ga.preference
    tuned = edit_session(client, pb.GaOptions(offspring=20, exploration=0.0))
    assert tuned.session.ga.preference
    assert tuned.session.ga.offspring == 20
    assert tuned.session.ga.HasField("exploration") and tuned.session.ga.exploration == 0.0
    # Same seed, same first generation, same ratings: what each breeds differs.
    firsts = {
        tuple(
            c.header.label
            for c in client.stream(s.session.session_id, s.secret, 0)
            if c.HasField("header")
        )
        for s in (default, plain, tuned)
    }
    assert len(firsts) == 1
    bred = [labels_after_rating(client, s) for s in (default, plain, tuned)]
    assert bred[0] != bred[1] and bred[0] != bred[2]
    # The model keeps the best rated (score 5, candidate 0) shown first, unchanged.
    first = next(iter(firsts))
    assert bred[0][0] == first[0] and bred[2][0] == first[0]
    # GetSession reports the options the session was made with.
    got = client.sessions.GetSession(
        pb.SessionRef(session_id=tuned.session.session_id, secret=tuned.secret)
    )
    assert (got.ga.offspring, got.ga.exploration) == (20, 0.0)


@pytest.mark.parametrize(
    ("ga", "name"),
    [
        (pb.GaOptions(offspring=2000), "offspring"),
        (pb.GaOptions(offspring=2), "offspring"),  # fewer than the population shown
        (pb.GaOptions(exploration=11.0), "exploration"),
        (pb.GaOptions(exploration=-0.5), "exploration"),
        (pb.GaOptions(exploration=float("nan")), "exploration"),
        (pb.GaOptions(preset="paper", preference=True), "offspring"),  # paper: none bred
    ],
)
def test_bad_preference_options_are_invalid_arguments(
    client: Client, ga: pb.GaOptions, name: str
) -> None:
    with pytest.raises(grpc.RpcError) as err:
        edit_session(client, ga)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert name in err.value.details()
