"""Regenerate the checked-in Python gRPC code from proto/ (the one API contract).

    python -m iec_motion.proto.regen            # rewrite server_py/iec_motion/proto/
    python -m iec_motion.proto.regen --check    # exit 1 if the checked-in code is stale

The generated modules live flat in this package (iec_motion_pb2.py, iec_motion_pb2_grpc.py,
iec_motion_pb2.pyi); protoc's absolute import `from iec_motion.v1 import ...` would collide
with our own `iec_motion` package, so it is rewritten to a relative import. The descriptor
keeps its proto path (iec_motion/v1/iec_motion.proto), which is what reflection serves.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTO_ROOT = HERE.parents[2] / "proto"
PROTO_FILE = "iec_motion/v1/iec_motion.proto"
OUTPUTS = ("iec_motion_pb2.py", "iec_motion_pb2.pyi", "iec_motion_pb2_grpc.py")


def generate(out_dir: Path, proto_root: Path = PROTO_ROOT) -> dict[str, str]:
    """Run protoc (grpc_tools) into a scratch folder; return {file name: text}."""
    from grpc_tools import protoc  # a development dependency only

    if not (proto_root / PROTO_FILE).is_file():
        raise FileNotFoundError(f"{proto_root / PROTO_FILE} not found (run from a source tree)")
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            "grpc_tools.protoc",
            f"-I{proto_root}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(proto_root / PROTO_FILE),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError("protoc failed on " + PROTO_FILE)
        gen = Path(tmp) / "iec_motion" / "v1"
        texts = {name: (gen / name).read_text(encoding="utf-8") for name in OUTPUTS}
    texts["iec_motion_pb2_grpc.py"] = re.sub(
        r"^from iec_motion\.v1 import iec_motion_pb2 as",
        "from . import iec_motion_pb2 as",
        texts["iec_motion_pb2_grpc.py"],
        flags=re.M,
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (out_dir / name).write_text(text, encoding="utf-8")
    return texts


def stale(out_dir: Path = HERE) -> list[str]:
    """Names of checked-in files that differ from freshly generated ones."""
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(Path(tmp))
    return [
        name
        for name, text in fresh.items()
        if not (out_dir / name).is_file() or (out_dir / name).read_text(encoding="utf-8") != text
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m iec_motion.proto.regen")
    parser.add_argument("--check", action="store_true", help="only report stale files")
    args = parser.parse_args(argv)
    if args.check:
        bad = stale()
        for name in bad:
            print(f"stale: {HERE / name}; run python -m iec_motion.proto.regen", file=sys.stderr)
        return 1 if bad else 0
    generate(HERE)
    print(f"regenerated {', '.join(OUTPUTS)} in {HERE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
