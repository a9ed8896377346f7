# Prebuilt wheels, so that `pip install iec-motion` needs no Rust: one wheel a platform
# (the package's Python is pure; the wheel's platform is the viewer binary's), built by
# maturin on a version tag (v*) or by hand (workflow_dispatch). Each wheel is installed
# and smoke-tested on its own platform before the release job uploads it.
#
# Publishing to PyPI needs a trusted publisher set up for this repository; until a run
# has published, no wheel exists and `pip install .` builds from source (README).
name: release

on:
  push:
    tags: ["v*"]
  workflow_dispatch:

permissions:
  contents: read

jobs:
  wheels:
    name: wheel ${{ matrix.os }} ${{ matrix.target }}
    runs-on: ${{ matrix.os }}
    strategy:
      fail-fast: false
      matrix:
        include:
          # manylinux_2_28: glibc 2.28+ (Debian 10+, Ubuntu 18.10+, RHEL 8+). The viewer
          # loads Vulkan and X11 at run time (dlopen), so it links no desktop library.
          - { os: ubuntu-latest, target: x86_64, manylinux: "2_28" }
          - { os: ubuntu-24.04-arm, target: aarch64, manylinux: "2_28" }
          # macOS: the viewer draws through Vulkan; it needs MoltenVK at run time.
          - { os: macos-14, target: aarch64, manylinux: "" }
          - { os: macos-13, target: x86_64, manylinux: "" }
          - { os: windows-latest, target: x64, manylinux: "" }
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: build the wheel
        uses: PyO3/maturin-action@v1
        with:
          target: ${{ matrix.target }}
          manylinux: ${{ matrix.manylinux || 'auto' }}
          args: --release --out dist
      - name: install it and start both commands
        shell: bash
        run: |
          python -m venv smoke
          bin=smoke/bin; [ -d smoke/Scripts ] && bin=smoke/Scripts
          "$bin/python" -m pip install dist/*.whl
          "$bin/python" -m iec_motion --help
          "$bin/python" -m iec_motion run --help
          "$bin/iec-motion-viewer" --version
      - uses: actions/upload-artifact@v4
        with:
          name: wheel-${{ matrix.os }}-${{ matrix.target }}
          path: dist/*.whl

  sdist:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: PyO3/maturin-action@v1
        with:
          command: sdist
          args: --out dist
      - uses: actions/upload-artifact@v4
        with:
          name: sdist
          path: dist/*.tar.gz

  publish:
    # Only for a tag, after every wheel built and passed its smoke test.
    if: startsWith(github.ref, 'refs/tags/v')
    needs: [wheels, sdist]
    runs-on: ubuntu-latest
    environment: pypi
    permissions:
      id-token: write  # PyPI trusted publishing: no token stored in the repository
    steps:
      - uses: actions/download-artifact@v4
        with:
          path: dist
          merge-multiple: true
      - uses: pypa/gh-action-pypi-publish@release/v1
