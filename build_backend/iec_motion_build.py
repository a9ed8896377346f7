"""The package's build backend: maturin's, after a check of what the viewer's build needs.

`pip install .` compiles the viewer (Rust). Without Rust, maturin itself would try to
download a private Rust toolchain, which takes minutes where it works and fails with a
bare TLS or network error where it does not. This shim checks first (Rust >= the
workspace's rust-version, a C compiler for the native dependencies) and stops with one
message naming what to install and how; it never downloads a toolchain.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from typing import Any

# Read by maturin's backend: never download a Rust toolchain of its own.
os.environ["MATURIN_NO_INSTALL_RUST"] = "1"

RUST_MIN = (1, 95)  # Cargo.toml's rust-version
RUSTUP = "curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y"


def _rust_version() -> tuple[int, int] | None:
    """rustc's (major, minor), or None when cargo or rustc is missing or does not run."""
    if shutil.which("cargo") is None or shutil.which("rustc") is None:
        return None
    try:
        out = subprocess.run(
            ["rustc", "--version"], capture_output=True, text=True, timeout=60
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    found = re.match(r"rustc (\d+)\.(\d+)", out)
    return (int(found[1]), int(found[2])) if found else None


def _has_c_compiler() -> bool:
    if sys.platform == "win32":
        return True  # MSVC is found by rustc itself (rustup installs or names it)
    cc = os.environ.get("CC", "").split()
    return any(shutil.which(c) for c in [*cc[:1], "cc", "gcc", "clang"])


def problems() -> list[str]:
    """What the build lacks, each with how to install it (empty: ready)."""
    out = []
    want = ".".join(map(str, RUST_MIN))
    rust = _rust_version()
    if rust is None:
        out.append(
            f"Rust >= {want} (cargo and rustc) is not on PATH. Install it with rustup "
            f'(https://rustup.rs), then open a new shell or run `. "$HOME/.cargo/env"`:\n'
            f"      {RUSTUP}"
        )
    elif rust < RUST_MIN:
        out.append(
            f"Rust >= {want} is needed; rustc on PATH is {rust[0]}.{rust[1]}. "
            "Update it: rustup update stable"
        )
    if not _has_c_compiler():
        out.append(
            "A C compiler (cc, gcc or clang) is needed for the viewer's native "
            "dependencies: on Debian/Ubuntu `apt-get install build-essential`, on macOS "
            "`xcode-select --install`"
        )
    return out


def _check() -> None:
    found = problems()
    if found:
        lines = "\n".join(f"  - {p}" for p in found)
        sys.stderr.write(
            "\nerror: building iec-motion (its viewer is written in Rust) needs:\n"
            f"{lines}\n"
            "Then run the same `pip install` again. (The first build takes 10-25 minutes "
            "on two cores; see the README.)\n\n"
        )
        raise SystemExit(1)


def _maturin() -> Any:
    """maturin's backend, imported only once the check passed (and testable without it)."""
    import maturin

    return maturin


# The hooks pip calls first (get_requires_*) check; all of them then are maturin's own.
def get_requires_for_build_wheel(config_settings: dict[str, Any] | None = None) -> list[str]:
    _check()
    return list(_maturin().get_requires_for_build_wheel(config_settings))


def get_requires_for_build_editable(
    config_settings: dict[str, Any] | None = None,
) -> list[str]:
    _check()
    return list(_maturin().get_requires_for_build_editable(config_settings))


def get_requires_for_build_sdist(config_settings: dict[str, Any] | None = None) -> list[str]:
    return list(_maturin().get_requires_for_build_sdist(config_settings))


def prepare_metadata_for_build_wheel(
    metadata_directory: str, config_settings: dict[str, Any] | None = None
) -> str:
    _check()
    return str(_maturin().prepare_metadata_for_build_wheel(metadata_directory, config_settings))


def prepare_metadata_for_build_editable(
    metadata_directory: str, config_settings: dict[str, Any] | None = None
) -> str:
    _check()
    return str(_maturin().prepare_metadata_for_build_editable(metadata_directory, config_settings))


def build_wheel(
    wheel_directory: str,
    config_settings: dict[str, Any] | None = None,
    metadata_directory: str | None = None,
) -> str:
    _check()
    return str(_maturin().build_wheel(wheel_directory, config_settings, metadata_directory))


def build_editable(
    wheel_directory: str,
    config_settings: dict[str, Any] | None = None,
    metadata_directory: str | None = None,
) -> str:
    _check()
    return str(_maturin().build_editable(wheel_directory, config_settings, metadata_directory))


def build_sdist(sdist_directory: str, config_settings: dict[str, Any] | None = None) -> str:
    return str(_maturin().build_sdist(sdist_directory, config_settings))


if __name__ == "__main__":  # `python build_backend/iec_motion_build.py`: the check alone
    _check()
    print("ready to build: Rust and a C compiler found")
