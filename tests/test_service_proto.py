"""The checked-in Python gRPC code is what proto/ generates today."""

from __future__ import annotations

from pathlib import Path

from iec_motion.proto import iec_motion_pb2 as pb
from iec_motion.proto import regen


def test_checked_in_code_is_current(tmp_path: Path) -> None:
    fresh = regen.generate(tmp_path)
    for name, text in fresh.items():
        checked_in = (regen.HERE / name).read_text(encoding="utf-8")
        assert checked_in == text, f"{name} is stale: run python -m iec_motion.proto.regen"


def test_descriptor_keeps_the_proto_path_for_reflection() -> None:
    assert pb.DESCRIPTOR.name == "iec_motion/v1/iec_motion.proto"
    assert pb.DESCRIPTOR.package == "iec_motion.v1"
    assert set(pb.DESCRIPTOR.services_by_name) == {"LibraryService", "SessionService"}
