"""SessionService end to end over a real server: every engine, persistence across
SIGKILL, one test per error status, and per-session secrets."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest
from service_harness import Client, Server, pb, status_of

from iec_motion import bvh
from iec_motion.service import convert

WALKS = ["cmu/mb/02_01", "cmu/mb/unidentified_walk"]


def generate_request(seed: int = 3) -> dict[str, object]:
    return dict(
        engine=pb.ENGINE_GENERATE,
        seed=seed,
        generate=pb.GenerateOptions(gene_length=3, motion_ids=WALKS),
    )


def edit_request(seed: int = 3) -> dict[str, object]:
    return dict(engine=pb.ENGINE_EDIT, seed=seed, edit=pb.EditOptions(motion_id="cmu/mb/02_01"))


def retrieve_request(seed: int = 3) -> dict[str, object]:
    return dict(engine=pb.ENGINE_RETRIEVE, seed=seed, retrieve=pb.RetrieveOptions(results=6))


REQUESTS = {"generate": generate_request, "edit": edit_request, "retrieve": retrieve_request}


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, cache: Path) -> Iterator[Server]:
    with Server(tmp_path_factory.mktemp("data"), cache_dir=cache) as s:
        yield s


@pytest.fixture(scope="module")
def client(server: Server) -> Iterator[Client]:
    with Client(server.address) as c:
        yield c


def create(client: Client, kind: str, seed: int = 3) -> pb.CreateSessionResponse:
    return client.sessions.CreateSession(pb.CreateSessionRequest(**REQUESTS[kind](seed)))


def ratings_for(state: pb.SessionState, count: int, rng: np.random.Generator) -> dict:
    if state.engine == pb.ENGINE_RETRIEVE:
        return {"levels": [int(x) for x in rng.integers(0, 3, count)]}
    return {"scores": [int(x) for x in rng.integers(1, 6, count)]}


def candidates(chunks: list[pb.MotionChunk]) -> list[tuple[pb.CandidateHeader, np.ndarray]]:
    heads: dict[int, pb.CandidateHeader] = {}
    frames: dict[int, list[pb.FrameChunk]] = {}
    for c in chunks:
        if c.HasField("header"):
            assert c.candidate_index not in heads, "one header per candidate"
            assert c.candidate_index not in frames, "the header comes before the frames"
            heads[c.candidate_index] = c.header
            frames[c.candidate_index] = []
        else:
            frames[c.candidate_index].append(c.frames)
    out = []
    for i in sorted(heads):
        h = heads[i]
        joints = len(h.skeleton.joint_names)
        parts = frames[i]
        assert [p.first_frame for p in parts] == sorted(p.first_frame for p in parts)
        assert all(p.num_joints == joints for p in parts)
        if any(p.positions_int16 for p in parts):
            assert not any(p.positions for p in parts), "one encoding per stream"
        pos = np.concatenate([convert.frame_positions(p) for p in parts]).reshape(-1, joints, 3)
        assert len(pos) == h.num_frames == sum(p.num_frames for p in parts)
        out.append((h, pos))
    return out


# ------------------------------------------------------------------ end to end


@pytest.mark.parametrize("kind", ["generate", "edit", "retrieve"])
def test_engine_end_to_end(client: Client, kind: str) -> None:
    created = create(client, kind)
    sid, secret, state = created.session.session_id, created.secret, created.session
    assert len(secret) >= 32 and len(sid) >= 16
    assert state.seed == 3 and state.current_generation_id == 0
    assert state.WhichOneof("options") == kind
    assert state.ga.preset == "default" and state.ga.population > 0
    gen0 = state.generations[0]
    assert not gen0.rated and len(gen0.labels) == gen0.candidate_count > 0
    if kind == "edit":
        assert state.band_count >= 3 and state.min_score == 1 and state.max_score == 5
        assert state.edit.weight_max == 2.0 and state.edit.representation
    if kind == "generate":
        assert list(state.generate.motion_ids) == WALKS and state.generate.gene_length == 3

    shown = candidates(client.stream(sid, secret, chunk=64))
    assert len(shown) == gen0.candidate_count
    for header, pos in shown:
        assert header.frame_time > 0 and header.label
        assert np.all(np.isfinite(pos))
        # Standing people in metres, Y up.
        assert 0.8 < float(np.median(pos[..., 1].max(axis=1))) < 2.2
        if kind == "retrieve":
            assert header.motion_id and header.end_time > header.start_time
    rng = np.random.default_rng(0)
    info = client.sessions.Rate(
        pb.RateRequest(
            session_id=sid,
            secret=secret,
            generation_id=0,
            **ratings_for(state, gen0.candidate_count, rng),
        )
    )
    assert info.generation_id == 1 and info.parent_id == 0 and info.depth == 1
    assert not info.rated and len(info.labels) == info.candidate_count
    state = client.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret))
    assert state.current_generation_id == 1 and state.generations[0].rated
    assert len(candidates(client.stream(sid, secret))) == info.candidate_count

    # Back to generation 0, branch, rate the copy: a second branch from the same parent.
    branch = client.sessions.Branch(
        pb.BranchRequest(session_id=sid, secret=secret, generation_id=0)
    )
    assert branch.generation_id == 2 and branch.parent_id == 0 and branch.depth == 0
    first = candidates(client.stream(sid, secret, generation=0))
    copy = candidates(client.stream(sid, secret, generation=2))
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(first, copy, strict=True))
    client.sessions.Rate(
        pb.RateRequest(
            session_id=sid,
            secret=secret,
            generation_id=2,
            **ratings_for(state, branch.candidate_count, rng),
        )
    )
    exported = client.sessions.ExportCandidate(
        pb.CandidateRef(session_id=sid, secret=secret, generation_id=3, candidate_index=0)
    )
    motion = bvh.loads(exported.bvh)
    assert exported.filename.endswith(".bvh") and motion.num_frames > 0
    client.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))
    assert (
        status_of(lambda: client.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret)))
        == grpc.StatusCode.NOT_FOUND
    )


def test_sigkill_restart_resume_identical(tmp_path: Path, cache: Path) -> None:
    server = Server(tmp_path, cache_dir=cache).start()
    try:
        c = Client(server.address)
        sessions = []
        rng = np.random.default_rng(1)
        for kind in REQUESTS:
            created = create(c, kind, seed=11)
            sid, secret = created.session.session_id, created.secret
            for _ in range(2):
                state = c.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret))
                gen = state.generations[state.current_generation_id]
                c.sessions.Rate(
                    pb.RateRequest(
                        session_id=sid,
                        secret=secret,
                        generation_id=gen.generation_id,
                        **ratings_for(state, gen.candidate_count, rng),
                    )
                )
            c.sessions.Branch(pb.BranchRequest(session_id=sid, secret=secret, generation_id=1))
            before = c.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret))
            streams = {g: client_positions(c, sid, secret, g) for g in (0, 2, 3)}
            sessions.append((sid, secret, before, streams))
        c.close()
        server.kill()  # SIGKILL: only what was committed survives
        server.start()
        c = Client(server.address)
        for sid, secret, before, streams in sessions:
            after = c.sessions.GetSession(pb.SessionRef(session_id=sid, secret=secret))
            assert after == before
            for g, positions in streams.items():
                again = client_positions(c, sid, secret, g)
                assert all(np.array_equal(a, b) for a, b in zip(positions, again, strict=True))
            # And the session goes on from where it was.
            gen = after.generations[after.current_generation_id]
            nxt = c.sessions.Rate(
                pb.RateRequest(
                    session_id=sid,
                    secret=secret,
                    generation_id=gen.generation_id,
                    **ratings_for(after, gen.candidate_count, rng),
                )
            )
            assert nxt.generation_id == len(after.generations)
        c.close()
    finally:
        server.stop()


def client_positions(c: Client, sid: str, secret: str, gen: int) -> list[np.ndarray]:
    return [p for _, p in candidates(c.stream(sid, secret, generation=gen))]


def test_every_tuning_option_reaches_the_engine(client: Client) -> None:
    ga = pb.GaOptions(immigrants=2, mutation_steps=2, elitism=0)
    generate = pb.GenerateOptions(
        gene_length=3,
        motion_ids=WALKS,
        seam_limit=0.0,
        pair_transitions=0,
        mutation="point",
    )
    created = client.sessions.CreateSession(
        pb.CreateSessionRequest(engine=pb.ENGINE_GENERATE, seed=5, ga=ga, generate=generate)
    )
    state = created.session
    assert (state.ga.immigrants, state.ga.mutation_steps, state.ga.elitism) == (2, 2, 0)
    assert state.generate.mutation == "point"
    assert state.generate.HasField("seam_limit") and state.generate.seam_limit == 0.0
    assert state.generate.pair_transitions == 0
    bad = pb.CreateSessionRequest(
        engine=pb.ENGINE_GENERATE, generate=pb.GenerateOptions(mutation="swap")
    )
    with pytest.raises(grpc.RpcError) as err:
        client.sessions.CreateSession(bad)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "mutation" in err.value.details()


# ------------------------------------------------------------------ errors


def test_invalid_argument(client: Client) -> None:
    bad_requests = [
        pb.CreateSessionRequest(engine=pb.ENGINE_UNSPECIFIED),
        pb.CreateSessionRequest(engine=pb.ENGINE_EDIT),  # no motion
        pb.CreateSessionRequest(engine=pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id="nope")),
        pb.CreateSessionRequest(engine=pb.ENGINE_GENERATE, ga=pb.GaOptions(preset="fast")),
        pb.CreateSessionRequest(engine=pb.ENGINE_GENERATE, ga=pb.GaOptions(population=1000)),
        pb.CreateSessionRequest(
            engine=pb.ENGINE_GENERATE, generate=pb.GenerateOptions(metric="cosine")
        ),
        pb.CreateSessionRequest(engine=pb.ENGINE_GENERATE, edit=pb.EditOptions(motion_id="x")),
    ]
    for req in bad_requests:
        with pytest.raises(grpc.RpcError) as err:
            client.sessions.CreateSession(req)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, req
        assert err.value.details()

    created = create(client, "edit")
    sid, secret = created.session.session_id, created.secret
    n = created.session.generations[0].candidate_count
    for kw in (
        {"scores": [3] * (n - 1)},  # wrong number
        {"scores": [3] * (n - 1) + [6]},  # off the scale
        {"scores": [0] * n},
        {"levels": [pb.LEVEL_GOOD] * n},  # levels for an edit session
    ):
        req = pb.RateRequest(session_id=sid, secret=secret, generation_id=0, **kw)
        with pytest.raises(grpc.RpcError) as err:
            client.sessions.Rate(req)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    # A refused rating changes nothing: the generation can still be rated.
    client.sessions.Rate(
        pb.RateRequest(session_id=sid, secret=secret, generation_id=0, scores=[3] * n)
    )
    for rate in (-1.0, float("nan"), float("inf")):
        req = pb.StreamGenerationRequest(session_id=sid, secret=secret, max_frame_rate=rate)
        with pytest.raises(grpc.RpcError) as err:
            list(client.sessions.StreamGeneration(req))
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "max_frame_rate" in err.value.details()


@pytest.mark.parametrize("kind", ["generate", "retrieve"])
def test_max_frame_rate_sends_every_kth_frame(client: Client, kind: str) -> None:
    created = create(client, kind)
    sid, secret = created.session.session_id, created.secret
    full = candidates(client.stream(sid, secret))
    req = pb.StreamGenerationRequest(session_id=sid, secret=secret, max_frame_rate=60)
    capped = candidates(list(client.sessions.StreamGeneration(req)))
    assert len(capped) == len(full)
    for (h_full, p_full), (h, p) in zip(full, capped, strict=True):
        assert h_full.frame_step == 1
        step = h.frame_step
        assert step == max(1, round(1 / h_full.frame_time / 60))  # 120 fps -> 2, 30 -> 1
        assert 1 / h.frame_time <= 60 * (1 + 1e-4) or step == 1
        assert h.frame_time == pytest.approx(h_full.frame_time * step)
        assert h.label == h_full.label and h.skeleton == h_full.skeleton
        np.testing.assert_allclose(p, p_full[::step], atol=1e-6)
    # The full rate again afterwards: the same bytes as the first time.
    again = candidates(client.stream(sid, secret))
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(full, again, strict=True))
    client.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))


@pytest.mark.parametrize("kind", ["generate", "edit", "retrieve"])
def test_int16_positions_are_half_the_bytes_and_within_half_a_step(
    client: Client, kind: str
) -> None:
    created = create(client, kind)
    sid, secret = created.session.session_id, created.secret
    exact_chunks = client.stream(sid, secret)
    req = pb.StreamGenerationRequest(
        session_id=sid,
        secret=secret,
        max_frame_rate=60,
        position_encoding=pb.POSITION_ENCODING_INT16,
    )
    small_chunks = list(client.sessions.StreamGeneration(req))
    req.position_encoding = pb.POSITION_ENCODING_FLOAT32
    exact = candidates(list(client.sessions.StreamGeneration(req)))
    small = candidates(small_chunks)
    for (h, p), (hs, ps) in zip(exact, small, strict=True):
        assert hs.num_frames == h.num_frames and hs.frame_step == h.frame_step
        frames = [c.frames for c in small_chunks if c.HasField("frames")]
        scale = max(f.scale for f in frames)
        assert 0 < scale < 1e-3  # a person's motion: well under a millimetre a step
        assert np.abs(ps - p).max() <= scale * 0.5 + 1e-6
        assert np.abs(ps - p).max() > 0  # it is a real quantisation, not float32 again
    size = lambda chunks: sum(  # noqa: E731
        len(c.frames.positions) + len(c.frames.positions_int16)
        for c in chunks
        if c.HasField("frames")
    )
    full = sum(len(c.frames.positions) for c in exact_chunks if c.HasField("frames"))
    assert size(small_chunks) * 2 <= size(list(client.sessions.StreamGeneration(req))) < full
    # StreamMotion takes the same choice.
    motion_id = exact[0][0].motion_id or "cmu/mb/02_01"
    one = pb.StreamMotionRequest(motion_id=motion_id, position_encoding=pb.POSITION_ENCODING_INT16)
    chunks = list(client.library.StreamMotion(one))
    assert all(not c.frames.positions for c in chunks if c.HasField("frames"))
    assert candidates(chunks)[0][1].shape[0] > 0
    # An encoding this server does not know is refused, saying which it knows.
    req.position_encoding = 7  # type: ignore[assignment]
    with pytest.raises(grpc.RpcError) as err:
        list(client.sessions.StreamGeneration(req))
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "POSITION_ENCODING_INT16" in err.value.details()
    client.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=secret))


def test_not_found(client: Client) -> None:
    created = create(client, "edit")
    sid, secret = created.session.session_id, created.secret
    calls = [
        lambda: client.sessions.GetSession(pb.SessionRef(session_id="nope", secret="x")),
        lambda: client.stream(sid, secret, generation=7),
        lambda: client.sessions.Branch(
            pb.BranchRequest(session_id=sid, secret=secret, generation_id=9)
        ),
        lambda: client.sessions.ExportCandidate(
            pb.CandidateRef(session_id=sid, secret=secret, generation_id=0, candidate_index=99)
        ),
        lambda: client.sessions.Rate(
            pb.RateRequest(session_id=sid, secret=secret, generation_id=5, scores=[1])
        ),
    ]
    for call in calls:
        assert status_of(call) == grpc.StatusCode.NOT_FOUND


def test_failed_precondition_rating_a_non_current_generation(client: Client) -> None:
    created = create(client, "edit")
    sid, secret = created.session.session_id, created.secret
    n = created.session.generations[0].candidate_count
    client.sessions.Rate(
        pb.RateRequest(session_id=sid, secret=secret, generation_id=0, scores=[5] + [1] * (n - 1))
    )
    again = pb.RateRequest(session_id=sid, secret=secret, generation_id=0, scores=[3] * n)
    with pytest.raises(grpc.RpcError) as err:
        client.sessions.Rate(again)
    assert err.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "branch" in err.value.details()


def test_resource_exhausted_too_many_sessions(tmp_path: Path, cache: Path) -> None:
    with Server(tmp_path, "--max-sessions", "2", cache_dir=cache) as s:
        c = Client(s.address)
        made = [create(c, "edit"), create(c, "edit")]
        assert status_of(lambda: create(c, "edit")) == grpc.StatusCode.RESOURCE_EXHAUSTED
        first = made[0]
        c.sessions.DeleteSession(
            pb.SessionRef(session_id=first.session.session_id, secret=first.secret)
        )
        create(c, "edit")  # room again
        c.close()


def test_permission_denied_without_the_secret(client: Client) -> None:
    mine = create(client, "edit")
    sid, n = mine.session.session_id, mine.session.generations[0].candidate_count
    other = create(client, "edit")
    for secret in ("", "guess", other.secret, mine.secret[:-1]):
        calls = [
            lambda s=secret: client.sessions.GetSession(pb.SessionRef(session_id=sid, secret=s)),
            lambda s=secret: client.stream(sid, s),
            lambda s=secret: client.sessions.Rate(
                pb.RateRequest(session_id=sid, secret=s, generation_id=0, scores=[3] * n)
            ),
            lambda s=secret: client.sessions.Branch(
                pb.BranchRequest(session_id=sid, secret=s, generation_id=0)
            ),
            lambda s=secret: client.sessions.ExportCandidate(
                pb.CandidateRef(session_id=sid, secret=s, generation_id=0)
            ),
            lambda s=secret: client.sessions.DeleteSession(pb.SessionRef(session_id=sid, secret=s)),
        ]
        for call in calls:
            assert status_of(call) == grpc.StatusCode.PERMISSION_DENIED
    # Untouched by all that: still generation 0, unrated.
    state = client.sessions.GetSession(pb.SessionRef(session_id=sid, secret=mine.secret))
    assert len(state.generations) == 1 and not state.generations[0].rated
    listed = client.sessions.ListSessions(
        pb.ListSessionsRequest(
            sessions=[
                pb.SessionRef(session_id=sid, secret=mine.secret),
                pb.SessionRef(session_id=other.session.session_id, secret="wrong"),
                pb.SessionRef(session_id="gone", secret="x"),
            ]
        )
    )
    assert [s.session_id for s in listed.sessions] == [sid]
