"""A library may mix anything (issue 21): humanoids of several skeletons, non-humanoids,
single-frame clips, zero-length bones, 26- and 27-joint variants of one rig, bodies under
a static reference root, long walks. A property test draws random mixtures, serves each
with a real server (`--library DIR`) and checks that every engine's CreateSession either
works (its first generation streams) or answers FAILED_PRECONDITION with a reason a user
can act on, never INTERNAL or UNKNOWN; and that ListMotions says, per entry, why an
engine cannot use it.

Every variant is built once (a module fixture) and each drawn library is a folder of
links to them, so an example costs one server start and its preparation only.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable
from pathlib import Path

import grpc
import numpy as np
import pytest
from bodies import long_walk, under_reference, with_zero_bone, without
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st
from service_harness import MOCAP, Client, Server, pb

from iec_motion import bvh
from iec_motion.library import DEFAULT_DATA_DIR
from iec_motion.motion import Motion

#: Frames kept of each clip: enough for every engine, small enough to prepare quickly.
FRAMES = 240


def _clip(path: Path, frames: int = FRAMES) -> Motion:
    m = bvh.load(path)
    return m.slice_frames(0, min(frames, m.num_frames))


def _chain() -> Motion:
    """A non-humanoid: a root and three joints in a line (a tail, a tentacle), swaying."""
    frames = 120
    t = np.arange(frames) / 30.0
    values = np.zeros((frames, 6 + 3 * 3))
    values[:, 0] = np.linspace(0.0, 20.0, frames)  # travels along X
    values[:, 1] = 10.0
    for k in range(4):
        values[:, 3 + 3 * k] = 25.0 * np.sin(2.0 * np.pi * (t + 0.2 * k))  # Z rotation
    rot = ("Zrotation", "Xrotation", "Yrotation")
    return Motion(
        name="chain",
        joint_names=["Base", "Seg1", "Seg2", "Seg3", "Seg3_End"],
        parents=np.array([-1, 0, 1, 2, 3]),
        offsets=np.array([[0, 10, 0], [0, 8, 0], [0, 8, 0], [0, 8, 0], [0, 5, 0]], dtype=float),
        is_end_site=np.array([False, False, False, False, True]),
        channels=[("Xposition", "Yposition", "Zposition", *rot), rot, rot, rot, ()],
        frame_time=1.0 / 30.0,
        values=values,
    )


def _named(name: str, m: Motion) -> Motion:
    return m.with_values(m.values, name=name)


#: name -> builder of one library entry. Humanoids of four skeletons (CMU mb/max/daz,
#: FAIR), the package's own files, and variants that are no humanoid or are odd.
VARIANTS: dict[str, Callable[[], Motion]] = {
    "mb_walk": lambda: _clip(MOCAP / "cmu/mb/02_01.bvh"),
    "mb_walk2": lambda: _clip(MOCAP / "cmu/mb/unidentified_walk.bvh"),
    "max_jacks": lambda: _clip(MOCAP / "cmu/max/jumping_jacks_30fps.bvh"),
    "daz_01": lambda: _clip(MOCAP / "cmu/daz/01_01.bvh"),
    "quirk_lying": lambda: _clip(MOCAP / "quirks/lying/85_02.bvh"),
    "pkg_zombie": lambda: _clip(DEFAULT_DATA_DIR / "fair/zombie.bvh"),
    "fair27_dab": lambda: _clip(MOCAP / "fair/dab.bvh"),
    # The same rig with one joint fewer (the right thumb and its End Site): 26 joints.
    "fair26_dab": lambda: without(_clip(MOCAP / "fair/dab.bvh"), 14),
    "fair26_wave": lambda: without(_clip(MOCAP / "fair/wave_hello.bvh"), 14),
    "one_frame": lambda: _clip(MOCAP / "cmu/mb/02_01.bvh", frames=1),
    "two_frames": lambda: _clip(MOCAP / "fair/zombie.bvh", frames=2),
    "zero_bone": lambda: with_zero_bone(_clip(MOCAP / "cmu/mb/02_01.bvh"), 2),
    "one_arm": lambda: without(_clip(MOCAP / "fair/dab.bvh"), 16),  # no left arm
    "chain": _chain,
    "reference_root": lambda: under_reference(
        _clip(MOCAP / "cmu/mb/unidentified_walk.bvh"), np.array([300.0, 0.0, -200.0])
    ),
    "long_walk_ref": lambda: under_reference(
        long_walk(bvh.load(MOCAP / "cmu/mb/02_01.bvh"), 12.0), np.zeros(3)
    ),
}

ENGINES = {
    "generate": pb.ENGINE_GENERATE,
    "edit": pb.ENGINE_EDIT,
    "retrieve": pb.ENGINE_RETRIEVE,
}

#: Words of a Python exception's text that a user's reason must not carry.
PYTHONIC = re.compile(
    r"Traceback|Error\b|Exception|shape mismatch|broadcast|index \d+ is out of bounds|"
    r"NoneType|object has no attribute|unexpected keyword|\bnumpy\b|\.py\b"
)


@pytest.fixture(scope="module")
def variants(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("variants")
    out = {}
    for name, build in VARIANTS.items():
        out[name] = folder / f"{name}.bvh"
        out[name].write_text(bvh.dumps(build()))
    return out


def _readable(reason: str) -> None:
    assert reason.strip(), "an empty reason"
    assert not PYTHONIC.search(reason), f"a Python exception's text, not a reason: {reason!r}"


def _create(client: Client, engine: int, **options: object) -> pb.CreateSessionResponse | None:
    """The session, or None where the server refuses with FAILED_PRECONDITION (its reason
    checked). UNAVAILABLE (preparing) is asked again, bounded."""
    deadline = time.monotonic() + 120
    while True:
        try:
            return client.create(engine, seed=7, **options)
        except grpc.RpcError as exc:
            code, details = exc.code(), exc.details() or ""
            if code == grpc.StatusCode.UNAVAILABLE and time.monotonic() < deadline:
                time.sleep(0.5)
                continue
            assert code == grpc.StatusCode.FAILED_PRECONDITION, (code, details)
            _readable(details)
            return None


def _streams(client: Client, made: pb.CreateSessionResponse) -> None:
    chunks = client.stream(made.session.session_id, made.secret)
    assert chunks and chunks[0].HasField("header"), "the first generation did not stream"
    assert sum(c.frames.num_frames for c in chunks if c.HasField("frames")) > 0


@settings(
    # One server start and preparation per example (about 20 s on 2 busy cores): a few
    # drawn libraries besides the explicit everything-at-once one, and no shrinking.
    max_examples=3,
    deadline=None,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    # The same libraries every run (IEC_FUZZ_RANDOM=1 draws new ones), as test_bvh_fuzz.
    derandomize=not os.environ.get("IEC_FUZZ_RANDOM"),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@example(names=sorted(VARIANTS))  # everything at once, always tried
@given(names=st.lists(st.sampled_from(sorted(VARIANTS)), min_size=2, max_size=6, unique=True))
def test_every_engine_works_or_says_why_on_a_mixed_library(
    names: list[str], variants: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> None:
    folder = tmp_path_factory.mktemp("library")
    for name in names:
        (folder / f"{name}.bvh").symlink_to(variants[name])
    data = tmp_path_factory.mktemp("data")
    with Server(data, "--library", str(folder), cache_dir=data / "cache") as server:
        with Client(server.address) as c:
            _check_library(c, names)


def _check_library(c: Client, names: list[str]) -> None:
    # Every engine first (it waits for preparation), then the entries' reasons.
    made = _create(c, ENGINES["generate"], generate=pb.GenerateOptions(gene_length=3))
    if made is not None:
        _streams(c, made)
    made = _create(c, ENGINES["retrieve"])
    if made is not None:
        _streams(c, made)
    infos = c.library.ListMotions(pb.ListMotionsRequest()).motions
    # An entry that failed to load is no entry; every other one is listed.
    assert {m.id for m in infos} <= set(names)
    assert infos, "no entry of the library was served"
    for info in infos:
        support = {e.engine: e for e in info.engines}
        assert set(support) == set(ENGINES.values()), info.id
        for e in support.values():
            if not e.usable:
                _readable(e.reason)
        # Edit on every entry: it works where the entry says so, else it says why.
        made = _create(c, ENGINES["edit"], edit=pb.EditOptions(motion_id=info.id))
        if made is None and support[ENGINES["edit"]].usable:
            # Usable, but too short for the default wavelet: the reason names the option
            # to change, and that change works.
            made = _create(
                c, ENGINES["edit"], edit=pb.EditOptions(motion_id=info.id, wavelet="haar")
            )
        assert (made is not None) == support[ENGINES["edit"]].usable, (info.id, support)
        if made is not None:
            _streams(c, made)
