"""One local server launcher: `iec-motion serve` on a free loopback port in a
subprocess, for `iec-motion rate` without --server, the benchmarks and the tests.

ServeProcess is the launcher itself (start, stop, kill, restart on the same port);
LocalServer is what `rate` and the benchmarks use: started at once, its data in a
temporary folder, the shared cache (so indexes and tables built once are reused).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, Literal

__all__ = ["LocalServer", "ServeProcess", "end_process"]

#: How many of the server's last output lines a launcher keeps (ServeProcess.tail).
TAIL_LINES = 400

#: The folder this package is imported from: the server runs the same code.
SOURCE = Path(__file__).resolve().parents[2]


def end_process(proc: subprocess.Popen[Any] | None, grace_s: float) -> None:
    """SIGTERM, then SIGKILL if it has not ended within `grace_s`; always reaped."""
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class ServeProcess:
    """`python -m iec_motion serve --port 0` (the first start; a restart takes the same
    port) on this checkout's code (PYTHONPATH); waits for its `listening on` line.
    `args`: more `serve` arguments; `cache_dir` None: the server's default (under the
    data dir); `env`: more environment; `log`: the server's stderr kept ("capture": all of
    it in the error a failed start raises, then its last TAIL_LINES lines in `tail`),
    passed to this process's stderr ("inherit") or dropped ("discard"); `wrapper`: a
    command the server runs under (`taskset -c 0-3`, say); `own_group`: the server in a
    process group of its own, so that a terminal's Ctrl-C or hang-up (sent to its
    foreground group) does not reach it: whoever started it ends it (POSIX only)."""

    def __init__(
        self,
        data_dir: Path,
        *args: str,
        cache_dir: Path | None = None,
        env: dict[str, str] | None = None,
        host: str = "127.0.0.1",
        log: Literal["capture", "inherit", "discard"] = "capture",
        wrapper: Sequence[str] = (),
        own_group: bool = False,
    ) -> None:
        self.data_dir = data_dir
        self.args = list(args)
        self.cache_dir = cache_dir
        self.env = env
        self.host = host
        self.log = log
        self.wrapper = list(wrapper)
        self.own_group = own_group and sys.platform != "win32"
        self.proc: subprocess.Popen[str] | None = None
        self.port = 0
        # The last lines of the server's output, read on after its start (_drain).
        self.tail: deque[str] = deque(maxlen=TAIL_LINES)

    def command(self) -> list[str]:
        cmd = [*self.wrapper, sys.executable, "-m", "iec_motion", "serve", "--host", self.host]
        cmd += ["--port", str(self.port), "--data-dir", str(self.data_dir)]
        if self.cache_dir is not None:
            cmd += ["--cache-dir", str(self.cache_dir)]
        return cmd + self.args

    def start(self) -> ServeProcess:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(SOURCE) + os.pathsep + env.get("PYTHONPATH", "")
        env.update(self.env or {})
        self.proc = subprocess.Popen(
            self.command(),
            stdout=subprocess.PIPE,
            stderr={"capture": subprocess.PIPE, "inherit": None, "discard": subprocess.DEVNULL}[
                self.log
            ],
            text=True,
            env=env,
            process_group=0 if self.own_group else None,
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("listening on "):
            err = self.proc.stderr.read() if self.proc.stderr else ""
            self.proc.kill()
            code = self.proc.wait()
            self._close_pipes()
            what = f"it printed {line.strip()!r}" if line else f"exit status {code}"
            raise RuntimeError(f"the server did not start ({what})\n{err}".rstrip())
        self.port = int(line.strip().rsplit(":", 1)[1])
        # Read on from both pipes for as long as the server runs: a server writing into a
        # pipe nothing reads blocks once the pipe's 64 KiB are full (its log, mid-test).
        self.tail.clear()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                threading.Thread(target=self._drain, args=(stream,), daemon=True).start()
        return self

    def _drain(self, stream: IO[str]) -> None:
        """Keeps the last lines of a pipe (for a failing test's message) until it closes."""
        try:
            for line in stream:
                self.tail.append(line)
        except (OSError, ValueError):  # closed by stop() while reading
            pass

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def kill(self) -> None:
        """SIGKILL: no shutdown handler runs, nothing is flushed."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL if it has not ended within 15 s."""
        end_process(self.proc, 15.0)
        self._close_pipes()

    def restart(self) -> ServeProcess:
        """Start again on the same port and data dir (after kill or stop)."""
        self.stop()
        return self.start()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def _close_pipes(self) -> None:
        for stream in (self.proc.stdout, self.proc.stderr) if self.proc else ():
            if stream:
                stream.close()

    def __enter__(self) -> ServeProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class LocalServer(ServeProcess):
    """Started at once, with its data in a temporary folder unless `data_dir` is given,
    the shared cache dir, and its log on this process's stderr. `extra`: more `serve`
    arguments."""

    def __init__(
        self, data_dir: Path | None = None, *extra: str, library: Path | None = None
    ) -> None:
        from ..library import default_cache_dir

        self._tmp = tempfile.TemporaryDirectory(prefix="iec-motion-rate-")
        super().__init__(
            data_dir or Path(self._tmp.name),
            *(["--library", str(library)] if library is not None else []),
            *extra,
            cache_dir=default_cache_dir(),
            log="inherit",
        )
        try:
            self.start()
        except RuntimeError:
            self._tmp.cleanup()
            raise

    def close(self) -> None:
        self.stop()
        self._tmp.cleanup()

    def __enter__(self) -> LocalServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
