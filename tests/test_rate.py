"""The simulated remote rater: the CLI against its own local server, the client
package's gRPC driver against a running one (the target itself scores 1, ranks are
where it was shown), and the in-process driver giving the same records as the gRPC one."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from service_harness import Server, json_lines, run_rate

from iec_motion import client


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path) -> Iterator[Server]:
    with Server(tmp_path_factory.mktemp("data"), cache_dir=prepared_cache) as s:
        yield s


@pytest.fixture(scope="module")
def api(server: Server) -> Iterator[client.Api]:
    a = client.Api(server.address)
    yield a
    a.channel.close()


def test_cli_json_lines_with_its_own_local_server(prepared_cache: Path) -> None:
    proc = run_rate(
        ["--engine", "edit", "--generations", "3", "--seed", "4", "--json"], prepared_cache
    )
    lines = json_lines(proc)
    assert [x["generation"] for x in lines] == [0, 1, 2]
    assert [x["ratings"] for x in lines] == [0, 4, 8]
    assert all(0.0 <= x["best_similarity"] <= 1.0 for x in lines)
    assert all("target_rank" not in x for x in lines)


def test_edit_rates_towards_hidden_weights(api: client.Api) -> None:
    # Hidden weights drawn from the seed: random candidates are clearly less than 1.
    settings = client.Settings(
        engine="edit", generations=2, seed=5, motion="cmu/mb/02_01", target=None
    )
    records = list(client.run(client.GrpcDriver(api), settings))
    assert len(records) == 2 and 0 < records[0]["best_similarity"] < 1


def test_retrieve_target_is_found_with_similarity_one(api: client.Api) -> None:
    settings = client.Settings(
        engine="retrieve", generations=12, seed=3, target="fair/dab", population=4, stop_at=0.999999
    )
    records = list(client.run(client.GrpcDriver(api), settings))
    found = [r for r in records if "target_rank" in r]
    assert found, records
    assert found[0]["best_similarity"] == pytest.approx(1.0)
    assert 1 <= found[0]["target_rank"] <= 4
    assert all(r["best_similarity"] < 1.0 for r in records if "target_rank" not in r)
    assert [r["ratings"] for r in records] == sorted(r["ratings"] for r in records)


def test_generate_similarity_is_in_range_and_deterministic(api: client.Api) -> None:
    settings = client.Settings(engine="generate", generations=3, seed=9)
    a = list(client.run(client.GrpcDriver(api), settings))
    b = list(client.run(client.GrpcDriver(api), settings))
    assert [x["best_similarity"] for x in a] == [x["best_similarity"] for x in b]
    assert all(0 < x["best_similarity"] <= 1 for x in a)
    assert [x["ratings"] for x in a] == [0, 8, 16]


def test_rating_policies() -> None:
    assert client.scores_for([0.1, 0.5, 0.9]) == [1, 3, 5]
    assert client.scores_for([0.4, 0.4]) == [3, 3]
    levels = client.levels_for(list(np.linspace(0, 1, 8)))
    assert levels.count("good") == 2 and levels.count("bad") == 2
    assert levels[-1] == "good" and levels[0] == "bad"


def test_noisy_ratings_are_honest_but_imprecise() -> None:
    scores = [1, 2, 3, 4, 5, 5, 3, 1] * 500
    assert client.noisy_scores(scores, 0.0, np.random.default_rng(1)) == scores
    noisy = client.noisy_scores(scores, 0.2, np.random.default_rng(1))
    assert noisy == client.noisy_scores(scores, 0.2, np.random.default_rng(1))  # seeded
    diff = np.abs(np.array(noisy) - np.array(scores))
    assert set(noisy) <= {1, 2, 3, 4, 5}
    # off by one with p = 0.2 (less at the ends, where one way is clipped), random with
    # p = 0.05 (of which 1/5 lands on the same score)
    assert 0.17 < np.mean(diff > 0) < 0.27
    assert np.mean(diff > 1) < 0.05
    levels = ["bad", "normal", "good", "normal"] * 500
    noisy_levels = client.noisy_levels(levels, 0.2, np.random.default_rng(2))
    assert set(noisy_levels) <= {"bad", "normal", "good"}
    changed = np.mean([a != b for a, b in zip(levels, noisy_levels, strict=True)])
    assert 0.1 < changed < 0.3


def test_cli_noise_on_another_library(tmp_path: Path) -> None:
    """`rate --library DIR` serves that folder (here six clips of the test data) and
    --noise is accepted; an out-of-range noise is refused before anything starts."""
    lib = tmp_path / "lib"
    mocap = Path(__file__).resolve().parent / "data" / "mocap"
    picks = [
        "cmu/mb/02_01",
        "cmu/mb/unidentified_walk",
        "cmu/max/131_01",
        "fair/dab",
        "fair/wave_hello",
        "cmu/max/jumping_jacks_30fps",
    ]
    for name in picks:
        dest = lib / f"{name.replace('/', '_')}.bvh"
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes((mocap / f"{name}.bvh").read_bytes())
    base = ["--engine", "retrieve", "--json"]
    proc = run_rate(
        [
            *base,
            "--library",
            str(lib),
            "--noise",
            "0.2",
            "--generations",
            "3",
            "--population",
            "3",
            "--seed",
            "2",
        ],
        tmp_path / "c",
    )
    lines = json_lines(proc)
    assert [x["generation"] for x in lines] == [0, 1, 2]
    bad = run_rate([*base, "--noise", "0.9"], tmp_path / "c", timeout=60)
    assert bad.returncode == 2 and "--noise" in bad.stderr


def test_rater_prints_its_session_first_and_skips_others_uploads(
    server: Server, api: client.Api, capsys: pytest.CaptureFixture[str]
) -> None:
    from service_harness import MOCAP, pb

    from iec_motion import bvh

    walk = bvh.load(MOCAP / "cmu" / "mb" / "02_01.bvh")
    big = bvh.dumps(walk.with_values(np.tile(walk.values, (4, 1)))).encode()
    info = api.library.UploadMotion(pb.UploadMotionRequest(name="someone_elses", bvh=big))
    streamed: list[str] = []
    original = api.stream_motion

    def counting(motion_id: str) -> client.Shown:
        streamed.append(motion_id)
        return original(motion_id)

    api.stream_motion = counting  # type: ignore[method-assign]
    try:
        settings = client.Settings(engine="retrieve", generations=2, seed=3)
        records = list(client.run(client.GrpcDriver(api), settings))
    finally:
        api.stream_motion = original  # type: ignore[method-assign]
    assert len(records) == 2
    assert info.id not in streamed and streamed
    err = capsys.readouterr().err
    assert err.startswith("iec-motion rate: session ") and " secret " in err
    api.library.RemoveMotion(pb.RemoveMotionRequest(motion_id=info.id))


def test_in_process_driver_gives_the_grpc_records(api: client.Api) -> None:
    """The two drivers run one rater policy: the same session, rated the same, gives the
    same records (what the benchmarks measure in process is what a remote client sees)."""
    settings = client.Settings(engine="retrieve", generations=3, seed=3, population=4)
    over_grpc = list(client.run(client.GrpcDriver(api), settings))
    in_process = list(client.run(client.InProcessDriver(), settings))
    for r in over_grpc + in_process:
        r.pop("generation_id")
    assert over_grpc == in_process
    assert [r["generation"] for r in in_process] == [0, 1, 2]


def test_label_rater_judges_by_the_wanted_labels() -> None:
    labels = {
        "a": frozenset({"walk", "plain"}),
        "b": frozenset({"walk", "mj"}),
        "c": frozenset({"jump", "forward"}),
    }
    rater = client.LabelRater(labels, frozenset({"walk", "plain"}))
    shown = [
        client.Shown(i, "", m, 0.0, 1.0, 0.1, None, np.zeros((1, 1, 3)))
        for i, m in enumerate(["c", "b", "a", "unlabelled"])
    ]
    sims = rater.similarities(shown)
    assert sims == [0.0, 0.5, 1.0, 0.0]
    assert rater.levels(shown, sims) == ["bad", "normal", "good", "bad"]
    assert rater.scores(shown, sims) == [1, 3, 5, 1]
    assert rater.rank(shown) == 3 and rater.share(shown) == 0.25
    with pytest.raises(ValueError, match="elderly"):
        client.LabelRater(labels, frozenset({"walk", "elderly"}))


def test_label_and_pose_raters_over_grpc(api: client.Api, tmp_path: Path) -> None:
    """A wanted class from a labels file: target_rank is where a class member is shown,
    share how many are; the pose rater finds its hidden clip with similarity 1."""
    ids = api.motion_ids(uploaded=False)
    walks = {"cmu/mb/02_01", "cmu/mb/unidentified_walk", "cmu/max/131_01", "cmu/max/131_02"}
    labels = {m: ["walk" if m in walks else "other", "plain"] for m in ids}
    path = tmp_path / "labels.json"
    path.write_text(json.dumps(labels))
    settings = client.Settings(
        engine="retrieve",
        generations=4,
        seed=2,
        population=4,
        rater="labels",
        labels=path,
        want=["walk", "plain"],
    )
    records = list(client.run(client.GrpcDriver(api), settings))
    assert len(records) == 4
    for r in records:
        # similarity 1 = a walk shown; then it has a place and a share of at least 1/4
        assert (r["best_similarity"] == 1.0) == ("target_rank" in r) == (r["share"] >= 0.25)
    assert any("target_rank" in r for r in records)
    pose = client.Settings(
        engine="retrieve",
        generations=12,
        seed=3,
        target="fair/dab",
        population=4,
        stop_at=0.999999,
        rater="pose",
    )
    found = [r for r in client.run(client.GrpcDriver(api), pose) if "target_rank" in r]
    assert found and found[0]["best_similarity"] == pytest.approx(1.0)


def test_pose_features_are_histograms_blind_to_the_engines() -> None:
    from iec_motion.client import features
    from iec_motion.client.bodies import Bodies
    from iec_motion.client.drivers import shown_of
    from iec_motion.library import Library

    lib = Library.default()
    bodies = Bodies()
    walk = shown_of(lib.get("cmu/mb/02_01").motion, 0)
    f = features.pose_features(walk, bodies)
    blocks = np.split(f[: 6 * 17], np.cumsum([9, 8] * 6)[:-1])
    assert all(b.sum() == pytest.approx(1.0) for b in blocks)  # every histogram sums to 1
    assert f[6 * 17 :].sum() == pytest.approx(1.0)
    # Slower: the root-speed histogram moves to lower bins; the pose ones hardly change.
    slow = shown_of(lib.get("cmu/mb/02_01").motion, 0)
    slow.frame_time *= 2.0
    g = features.pose_features(slow, bodies)
    bins = np.arange(len(features.SPEED_BINS) - 1)
    assert (g[6 * 17 :] * bins).sum() < (f[6 * 17 :] * bins).sum()
    assert np.allclose(g[: 6 * 17], f[: 6 * 17])


def test_cli_label_rater_refuses_a_bad_labels_file(tmp_path: Path) -> None:
    base = ["--engine", "retrieve", "--rater", "labels", "--json"]
    missing = run_rate(base, tmp_path / "c", timeout=60)
    assert missing.returncode == 2 and "--labels" in missing.stderr
    bad = tmp_path / "labels.json"
    bad.write_text('{"a": "walk"}')
    wrong = run_rate([*base, "--labels", str(bad)], tmp_path / "c", timeout=60)
    assert wrong.returncode == 2 and "lists of labels" in wrong.stderr
    assert "Traceback" not in wrong.stderr
