"""One local server launcher: `iec-motion serve` on a free loopback port in a
subprocess, for `iec-motion rate` without --server and for the benchmarks."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["LocalServer"]


class LocalServer:
    """The server runs this checkout's code (PYTHONPATH), with its data in a temporary
    folder unless `data_dir` is given, and the shared cache dir (so indexes and tables
    built once are reused). `extra`: more `serve` arguments."""

    def __init__(
        self, data_dir: Path | None = None, *extra: str, library: Path | None = None
    ) -> None:
        from ..library import default_cache_dir

        self._tmp = tempfile.TemporaryDirectory(prefix="iec-motion-rate-")
        data = data_dir or Path(self._tmp.name)
        cmd = [
            sys.executable,
            "-m",
            "iec_motion",
            "serve",
            "--port",
            "0",
            "--data-dir",
            str(data),
            "--cache-dir",
            str(default_cache_dir()),
            *(["--library", str(library)] if library is not None else []),
            *extra,
        ]
        env = dict(os.environ)
        src = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("listening on "):
            self.proc.kill()
            self.proc.wait()
            self._tmp.cleanup()
            raise RuntimeError(f"the local server did not start ({line!r})")
        self.address = line.split()[-1]

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout:
            self.proc.stdout.close()
        self._tmp.cleanup()

    def __enter__(self) -> LocalServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
