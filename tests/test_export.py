"""Exports every tool opens: ExportMotion / ExportCandidate write three rotation channels on
every rotating joint and full position triples (bvh.portable), and bvhio reads them back
with our joint positions (1e-5 m). Blender's side is tests/test_export_blender.py (slow)."""

from __future__ import annotations

from pathlib import Path

import bvhio
import numpy as np
import pytest
from mocap import FILES, MOCAP, rel
from service_harness import Client, Server, pb

from iec_motion import bvh, ops
from iec_motion.motion import Motion

TOLERANCE_M = 1e-5


def bvhio_positions(path: Path, frames: list[int]) -> tuple[list[str], np.ndarray]:
    """World positions of every joint bvhio reads (it drops End Sites), (frames, J, 3)."""
    root = bvhio.readAsHierarchy(str(path))
    layout = [joint for joint, _, _ in root.layout()]
    out = []
    for f in frames:
        root.loadPose(f)
        out.append([list(j.PositionWorld) for j in layout])
    return [j.Name for j in layout], np.array(out, dtype=np.float64)


def assert_bvhio_agrees(text: str, ours: Motion, tmp_path: Path, name: str = "out") -> None:
    """bvhio reading `text` gives `ours`' joint positions within 1e-5 m, on a spread of
    frames (first, last and between)."""
    path = tmp_path / f"{name}.bvh"
    path.write_text(text, encoding="utf-8")
    frames = sorted({0, ours.num_frames - 1, *np.linspace(0, ours.num_frames - 1, 6, dtype=int)})
    names, theirs = bvhio_positions(path, frames)
    joints = [j for j in range(ours.num_joints) if not ours.is_end_site[j]]
    assert names == [ours.joint_names[j] for j in joints]
    expected = ours.positions()[frames][:, joints]
    atol = TOLERANCE_M / ops.metres_per_unit(ours)
    np.testing.assert_allclose(theirs, expected, rtol=0, atol=atol)


# ----------------------------------------------------------------- the layout rule


def odd_layout() -> Motion:
    """A real clip (CMU 02_01, 24 frames) re-written with the layouts some exporters use:
    one and two rotation channels, a lone position channel, position channels after
    rotations, six channels in a scrambled order, and a joint with none."""
    src = bvh.load(MOCAP / "cmu" / "mb" / "02_01.bvh").slice_frames(1, 25)
    lines, values = [], src.values.copy()
    layout = {
        "LeftUpLeg": ("Zrotation",),  # a hinge about Z (the other two axes set to 0)
        "LeftLeg": ("Xrotation", "Zrotation"),
        "LeftArm": ("Yposition", "Zrotation", "Yrotation", "Xrotation"),  # a lone Y bounce
        "Neck": ("Xrotation", "Yposition", "Zrotation", "Xposition", "Yrotation", "Zposition"),
        "RightShoulder": (),
    }
    channels = []
    for j, chans in enumerate(src.channels):
        name = src.joint_names[j]
        if name not in layout:
            channels.append(chans)
            lines.append(values[:, src.channel_start[j] : src.channel_start[j] + len(chans)])
            continue
        new = layout[name]
        rotation = {c: values[:, src.channel_start[j] + chans.index(c)] for c in chans}
        cols = []
        for k, c in enumerate(new):
            if c.endswith("rotation"):
                cols.append(rotation[c])
            else:  # a wobble around the OFFSET, so the channel carries something
                axis = "XYZ".index(c[0])
                cols.append(src.offsets[j, axis] + 0.3 * np.sin(np.arange(src.num_frames) + k))
        channels.append(new)
        lines.append(np.column_stack(cols) if cols else np.zeros((src.num_frames, 0)))
    motion = Motion(
        name="odd",
        joint_names=src.joint_names,
        parents=src.parents,
        offsets=src.offsets,
        is_end_site=src.is_end_site,
        channels=channels,
        frame_time=src.frame_time,
        values=np.column_stack(lines),
    )
    return bvh.loads(bvh.dumps(motion))  # as a file of that layout reads


def test_portable_gives_every_rotating_joint_three_rotations_and_full_positions() -> None:
    m = odd_layout()
    p = bvh.portable(m)
    for j in range(m.num_joints):
        rot = [c for c in p.channels[j] if c.endswith("rotation")]
        pos = [c for c in p.channels[j] if c.endswith("position")]
        assert len(rot) == (3 if m.rotation_order(j) else 0), m.joint_names[j]
        assert len(pos) == (3 if m.position_columns(j) else 0), m.joint_names[j]
        # the listed axes first, in their order: the same rotation
        assert p.rotation_order(j).startswith(m.rotation_order(j))
    j = m.joint_index("LeftUpLeg")
    assert p.channels[j] == ("Zrotation", "Xrotation", "Yrotation")
    j = m.joint_index("LeftArm")
    assert p.channels[j] == (
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Yrotation",
        "Xrotation",
    )
    # the missing position components are the OFFSET's, as our reader takes them
    cols = p.position_columns(j)
    np.testing.assert_array_equal(p.values[:, cols[0][0]], m.offsets[j, 0])
    np.testing.assert_array_equal(p.values[:, cols[2][0]], m.offsets[j, 2])
    # full layouts are left alone, scrambled order included
    for name in ("Hips", "Neck", "RightShoulder"):
        assert p.channels[m.joint_index(name)] == m.channels[m.joint_index(name)]
    # nothing moved, and it is a fixed point
    np.testing.assert_allclose(p.positions(), m.positions(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        bvh.loads(bvh.export_text(m)).positions(), m.positions(), rtol=0, atol=1e-6
    )
    assert bvh.portable(p) is p


def test_bvhio_reads_the_odd_layout_and_its_export_alike(tmp_path: Path) -> None:
    """bvhio takes partial rotations in listed order and missing position components from
    OFFSET, as we do, before and after the export."""
    m = odd_layout()
    assert_bvhio_agrees(bvh.dumps(m), m, tmp_path, "odd")
    assert_bvhio_agrees(bvh.export_text(m), m, tmp_path, "exported")


# -------------------------------------------------------------- every test-data file


@pytest.mark.parametrize("path", FILES, ids=rel)
def test_every_file_exports_unchanged_and_bvhio_reads_it(path: Path, tmp_path: Path) -> None:
    m = bvh.load(path)
    assert bvh.portable(m) is m  # full triples already: the round trip stays exact
    assert bvh.export_text(m) == bvh.dumps(m)
    # a spread of frames keeps bvhio (pure Python per frame) quick on the long clips
    frames = np.unique(np.linspace(0, m.num_frames - 1, 8, dtype=int))
    short = m.with_values(m.values[frames])
    text = bvh.export_text(short)
    np.testing.assert_allclose(bvh.loads(text).positions(), short.positions(), atol=1e-5)
    assert_bvhio_agrees(text, short, tmp_path)


# ------------------------------------------------------------ through the service


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory, prepared_cache: Path):  # type: ignore[no-untyped-def]
    server = Server(tmp_path_factory.mktemp("data"), cache_dir=prepared_cache)
    server.start()
    c = Client(server.address)
    yield c
    c.close()
    server.stop()


def test_export_motion_of_every_library_motion_reads_in_bvhio(
    client: Client, tmp_path: Path
) -> None:
    motions = client.library.ListMotions(pb.ListMotionsRequest()).motions
    assert motions
    for info in motions:
        text = client.library.ExportMotion(pb.GetMotionRequest(motion_id=info.id)).bvh
        ours = bvh.loads(text)
        assert bvh.portable(ours) is ours
        frames = np.unique(np.linspace(0, ours.num_frames - 1, 5, dtype=int))
        short = ours.with_values(ours.values[frames])
        assert_bvhio_agrees(bvh.export_text(short), short, tmp_path, info.id.replace("/", "_"))


REQUESTS = {
    "generate": dict(
        engine=pb.ENGINE_GENERATE,
        generate=pb.GenerateOptions(
            gene_length=3, motion_ids=["cmu/mb/02_01", "cmu/mb/unidentified_walk"]
        ),
    ),
    "edit": dict(engine=pb.ENGINE_EDIT, edit=pb.EditOptions(motion_id="cmu/max/131_03")),
    "retrieve": dict(engine=pb.ENGINE_RETRIEVE, retrieve=pb.RetrieveOptions(results=6)),
}


@pytest.mark.parametrize("engine", sorted(REQUESTS))
def test_every_candidate_export_reads_in_bvhio(client: Client, engine: str, tmp_path: Path) -> None:
    created = client.create(seed=7, **REQUESTS[engine])  # type: ignore[arg-type]
    state, secret = created.session, created.secret
    generation = state.generations[-1]
    assert generation.candidate_count > 0
    for index in range(generation.candidate_count):
        exported = client.sessions.ExportCandidate(
            pb.CandidateRef(
                session_id=state.session_id,
                secret=secret,
                generation_id=generation.generation_id,
                candidate_index=index,
            )
        )
        ours = bvh.loads(exported.bvh)
        assert bvh.portable(ours) is ours  # three rotations on every rotating joint
        assert_bvhio_agrees(exported.bvh, ours, tmp_path, f"{engine}{index}")


def test_an_uploaded_odd_layout_exports_in_three_rotation_channels(
    client: Client, tmp_path: Path
) -> None:
    """ExportMotion and the Edit engine's ExportCandidate of a motion with one and two
    rotation channels and a lone position channel: converted, same positions."""
    odd = odd_layout()
    info = client.library.UploadMotion(
        pb.UploadMotionRequest(name="odd", bvh=bvh.dumps(odd).encode())
    )
    exported = bvh.loads(client.library.ExportMotion(pb.GetMotionRequest(motion_id=info.id)).bvh)
    assert bvh.portable(exported) is exported
    assert exported.channels[odd.joint_index("LeftLeg")] == ("Xrotation", "Zrotation", "Yrotation")
    assert_bvhio_agrees(bvh.dumps(exported), exported, tmp_path, "motion")
    created = client.create(engine=pb.ENGINE_EDIT, seed=2, edit=pb.EditOptions(motion_id=info.id))
    generation = created.session.generations[-1]
    for index in range(generation.candidate_count):
        ref = pb.CandidateRef(
            session_id=created.session.session_id,
            secret=created.secret,
            generation_id=generation.generation_id,
            candidate_index=index,
        )
        text = client.sessions.ExportCandidate(ref).bvh
        ours = bvh.loads(text)
        assert bvh.portable(ours) is ours
        assert_bvhio_agrees(text, ours, tmp_path, f"edit{index}")
