"""The motion library: default clips, ids, preprocessing, cache, errors, uploads."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from mocap import MOCAP

from iec_motion import bvh, engines, library, ops
from iec_motion.errors import NotFound
from iec_motion.library import Library


@pytest.fixture(scope="module")
def default_lib(tmp_path_factory: pytest.TempPathFactory) -> Library:
    return Library.default(cache_dir=tmp_path_factory.mktemp("cache"), support=engines.support)


def test_default_library(default_lib: Library) -> None:
    assert default_lib.errors == []
    ids = default_lib.ids
    assert len(ids) == 15
    assert ids == sorted(ids)
    assert "cmu/mb/02_01" in default_lib and "fair/zombie" in ids
    assert not any(i.startswith(("cmu/mb_retargeted", "cmu/daz_scaled")) for i in ids)
    for e in default_lib.entries:
        meta = e.metadata()
        assert meta["description"] and meta["licence"] and meta["provenance"]
        assert meta["frames"] == e.motion.num_frames > 0
        assert meta["duration"] == pytest.approx(e.frames * e.frame_time)
        assert ops.up_axis(e.motion) == "+Y"
        assert e.facts is not None and e.facts.standing_height_m > 0.9
        assert set(e.engines) == {"generate", "edit", "retrieve"}
    assert default_lib.get("fair/dab").licence.startswith("MIT")
    with pytest.raises(NotFound):
        default_lib.get("nope")


def test_default_library_preprocessing(default_lib: Library) -> None:
    mb = default_lib.get("cmu/mb/02_01")
    raw = bvh.load(library.DEFAULT_DATA_DIR / "cmu" / "mb" / "02_01.bvh")
    assert mb.tpose_dropped and mb.frames == raw.num_frames - 1
    np.testing.assert_array_equal(mb.motion.values, raw.values[1:])
    fair = default_lib.get("fair/jumping")
    assert fair.original_up_axis == "+Z" and not fair.tpose_dropped
    assert not default_lib.get("cmu/daz/85_02").tpose_dropped


def test_licences_ship_with_the_package() -> None:
    text = (library.DEFAULT_DATA_DIR / "LICENCES.md").read_text()
    assert (
        "The data used in this project was obtained from mocap.cs.cmu.edu. "
        "The database was\ncreated with funding from NSF EIA-0196217."
        in text
        or "obtained from mocap.cs.cmu.edu" in text
    )
    assert "MIT License" in text and "Meta Platforms, Inc. and affiliates" in text


def test_cache_means_no_reparse(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "clips"
    (folder / "a").mkdir(parents=True)
    shutil.copy(MOCAP / "fair" / "dab.bvh", folder / "a" / "dab.bvh")
    shutil.copy(MOCAP / "cmu" / "mb" / "02_01.bvh", folder / "walk.bvh")
    first = Library(folder, cache_dir=tmp_path / "cache")
    assert first.ids == ["a/dab", "walk"]
    assert len(list((tmp_path / "cache").rglob("*.npz"))) == 2

    def no_parsing(*args: object, **kwargs: object) -> None:
        raise AssertionError("the cache should have been used")

    monkeypatch.setattr(bvh, "loads", no_parsing)
    second = Library(folder, cache_dir=tmp_path / "cache")
    assert second.content_key == first.content_key
    for a, b in zip(first.entries, second.entries, strict=True):
        assert a.id == b.id and a.motion.joint_names == b.motion.joint_names
        np.testing.assert_array_equal(a.motion.values, b.motion.values)
        assert a.motion.channels == b.motion.channels
        assert a.tpose_dropped == b.tpose_dropped
    monkeypatch.undo()
    # A damaged cache file is only a miss.
    for f in (tmp_path / "cache").rglob("*.npz"):
        f.write_bytes(b"not a zip")
    third = Library(folder, cache_dir=tmp_path / "cache")
    np.testing.assert_array_equal(third.get("walk").motion.values, first.get("walk").motion.values)


def test_bad_files_are_reported_and_skipped(tmp_path: Path) -> None:
    shutil.copy(MOCAP / "fair" / "dab.bvh", tmp_path / "good.bvh")
    text = (MOCAP / "fair" / "dab.bvh").read_text()
    (tmp_path / "cut.bvh").write_text(text[: len(text) // 2])
    (tmp_path / "junk.BVH").write_bytes(b"\x00\x01 not a bvh")
    (tmp_path / "notes.txt").write_text("ignored")
    lib = Library(tmp_path, cache_dir=tmp_path / "cache")
    assert lib.ids == ["good"]
    errors = {Path(e.path).name: e for e in lib.errors}
    assert set(errors) == {"cut.bvh", "junk.BVH"}
    cut = errors["cut.bvh"]
    assert cut.line is not None and cut.line > 100 and "values in this row" in cut.reason
    assert "cut.bvh, line" in str(cut)
    assert errors["junk.BVH"].line == 1


def test_content_key_follows_the_content(tmp_path: Path) -> None:
    folder = tmp_path / "clips"
    folder.mkdir()
    shutil.copy(MOCAP / "fair" / "dab.bvh", folder / "dab.bvh")
    key = Library(folder, cache_dir=tmp_path / "c").content_key
    assert Library(folder, cache_dir=tmp_path / "c").content_key == key
    m = bvh.load(folder / "dab.bvh")
    bvh.dump(m.slice_frames(0, 10), folder / "dab.bvh")
    assert Library(folder, cache_dir=tmp_path / "c").content_key != key


def test_uploads_are_owned_content_addressed_and_pinned(tmp_path: Path) -> None:
    folder = tmp_path / "clips"
    folder.mkdir()
    uploads = tmp_path / "uploads"
    lib = Library(folder, uploads_dir=uploads, cache_dir=tmp_path / "cache")
    assert len(lib) == 0
    key = lib.content_key
    text = (MOCAP / "cmu" / "max" / "jumping_jacks_30fps.bvh").read_text()
    e = lib.add("My Jumps!.bvh", text, owner="token:a")
    digest = hashlib.sha256(text.encode()).hexdigest()
    assert e.id == f"uploads/My_Jumps-{digest[:12]}" and e.source == "upload"
    assert e.content_hash == digest and e.owner == "token:a" and e.name == "My_Jumps"
    assert (uploads / "blobs" / f"{digest}.bvh").read_text() == text
    assert lib.content_key != key
    # The same bytes under the same name: the same upload, still its first owner's.
    assert lib.add("My Jumps!.bvh", text.encode(), owner="token:b").id == e.id
    assert lib.owner_of(e.id) == "token:a"
    # Other bytes under the same name: another id; the first is unchanged.
    shorter = bvh.dumps(lib.get(e.id).motion.slice_frames(0, 20))
    e2 = lib.add("My Jumps!.bvh", shorter, owner="token:b")
    assert e2.id != e.id and lib.get(e.id).frames == e.frames
    with pytest.raises(bvh.BvhError):
        lib.add("broken", text[:500])
    assert sorted(p.name for p in (uploads / "blobs").iterdir()) == sorted(
        f"{h}.bvh" for h in {e.content_hash, e2.content_hash}
    )
    again = Library(folder, uploads_dir=uploads, cache_dir=tmp_path / "cache")
    assert again.ids == sorted([e.id, e2.id])
    assert again.owner_of(e.id) == "token:a"
    # Removed: hidden from listings, still found by id (sessions use it), after a restart.
    again.remove(e.id)
    assert again.ids == [e2.id] and again.get(e.id).frames == e.frames
    assert again.is_removed(e.id)
    with pytest.raises(NotFound):
        again.remove(e.id)
    third = Library(folder, uploads_dir=uploads, cache_dir=tmp_path / "cache")
    assert third.ids == [e2.id] and third.get(e.id).content_hash == digest
    # Collected once nothing refers to it: the bytes and the parsed cache go.
    assert third.collect({e.id}) == []
    assert third.collect(set()) == [e.id]
    assert not (uploads / "blobs" / f"{digest}.bvh").exists()
    assert not list((tmp_path / "cache" / "motions").glob(f"{digest}-*"))
    assert e.id not in Library(folder, uploads_dir=uploads, cache_dir=tmp_path / "cache")
    with pytest.raises(ValueError):
        Library(folder, cache_dir=tmp_path / "cache").add("x", text)


def test_uploads_stored_by_an_older_server_still_load(tmp_path: Path) -> None:
    folder = tmp_path / "clips"
    folder.mkdir()
    uploads = tmp_path / "uploads"
    uploads.mkdir()
    shutil.copy(MOCAP / "fair" / "dab.bvh", uploads / "old_dab.bvh")
    lib = Library(folder, uploads_dir=uploads, cache_dir=tmp_path / "cache")
    assert lib.ids == ["uploads/old_dab"]
    lib.remove("uploads/old_dab")
    again = Library(folder, uploads_dir=uploads, cache_dir=tmp_path / "cache")
    assert again.ids == [] and "uploads/old_dab" in again


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        Library(tmp_path / "nope")


def test_a_snapshot_loads_what_the_files_give_and_follows_the_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The folder's snapshot holds every entry as reading the files one by one makes it;
    a file added (or changed) makes another snapshot, reading only that file again."""
    folder = tmp_path / "clips"
    folder.mkdir()
    for name in ("dab", "wave_hello"):
        shutil.copy(MOCAP / "fair" / f"{name}.bvh", folder / f"{name}.bvh")
    (folder / "bad.bvh").write_text("HIERARCHY\n")
    fresh = Library(folder, cache_dir=tmp_path / "cache", use_cache=False)
    Library(folder, cache_dir=tmp_path / "cache")  # writes the caches and the snapshot
    assert list((tmp_path / "cache" / "libraries").rglob("entries.json"))

    def no_parsing(*args: object, **kwargs: object) -> None:
        raise AssertionError("the snapshot should have been used")

    monkeypatch.setattr(bvh, "loads", no_parsing)
    snap = Library(folder, cache_dir=tmp_path / "cache")
    assert snap.ids == fresh.ids and [str(e) for e in snap.errors] == [str(e) for e in fresh.errors]
    for a, b in zip(fresh.entries, snap.entries, strict=True):
        assert (a.id, a.content_hash, a.facts, a.skeleton_group) == (
            b.id,
            b.content_hash,
            b.facts,
            b.skeleton_group,
        )
        assert a.motion.channels == b.motion.channels and a.motion.frame_time == b.motion.frame_time
        np.testing.assert_array_equal(a.motion.values, b.motion.values)
        np.testing.assert_array_equal(a.motion.offsets, b.motion.offsets)
        np.testing.assert_array_equal(a.motion.parents, b.motion.parents)
        np.testing.assert_array_equal(a.motion.positions(), b.motion.positions())
    monkeypatch.undo()
    # A new file: only it is parsed, the others come from the motion cache.
    shutil.copy(MOCAP / "fair" / "zombie.bvh", folder / "zombie.bvh")
    parsed: list[str] = []
    real = bvh.loads

    def counting(data: bytes, **kwargs: object) -> object:
        parsed.append(str(kwargs.get("name")))
        return real(data, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(bvh, "loads", counting)
    grown = Library(folder, cache_dir=tmp_path / "cache")
    assert grown.ids == ["dab", "wave_hello", "zombie"]
    assert sorted(parsed) == ["bad", "zombie"]  # the unreadable file is tried again
    assert len(list((tmp_path / "cache" / "libraries").rglob("entries.json"))) == 1
