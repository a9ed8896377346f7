"""`iec-motion`: serve the API, run the simulated rater, or start everything for a person.

iec-motion serve [--host 127.0.0.1] [--port 50051] [--library DIR] [--data-dir DIR]
                 [--token T ...] [--admin-token T] [--tls-cert F --tls-key F] [limits]
iec-motion rate --engine {generate,edit,retrieve} [--target ...] [--server HOST:PORT] ...
iec-motion run [--port N] [--library DIR] [--data-dir DIR]
                    # a local server and the viewer: both end when the viewer is closed,
                    # and on Ctrl-C, SIGTERM or SIGHUP
iec-motion index DIR [--workers N | --scheduler tcp://HOST:PORT] [--data-dir D]
                    # prepare a library folder for `serve --library DIR` (resumable)
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .client.server import ServeProcess
    from .service.server import ServerConfig

MiB = 1 << 20
LIBRARY_HELP = "folder of BVH files to serve (default: the bundled library)"
DATA_DIR_HELP = (
    "sessions, uploads and caches (default: $IEC_MOTION_DATA, else the user's data folder, "
    "~/.local/share/iec-motion on Linux)"
)


def user_data_dir() -> Path:
    """$IEC_MOTION_DATA, else $XDG_DATA_HOME/iec-motion, else ~/.local/share/iec-motion
    (%LOCALAPPDATA% on Windows, ~/Library/Application Support on macOS)."""
    env = os.environ.get("IEC_MOTION_DATA")
    if env:
        return Path(env)
    if sys.platform == "win32" and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"]) / "iec-motion"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Application Support" / "iec-motion"
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "iec-motion"


# ------------------------------------------------------------------ serve


# The server's limits, as `serve` takes them: option -> (type, default, what it limits).
LIMITS: dict[str, tuple[type, float, str]] = {
    "--max-upload-mb": (float, 16.0, "largest upload, in MiB"),
    "--max-upload-frames": (int, 200_000, "most frames an uploaded motion may have"),
    "--max-upload-joints": (int, 1024, "most joints an uploaded motion may have"),
    "--max-uploads-per-client": (int, 100, "uploads a client may hold (each <= --max-upload-mb)"),
    "--max-sessions": (int, 1000, "sessions the server holds"),
    "--max-sessions-per-client": (int, 250, "sessions one client (token, else address) may hold"),
    "--session-idle-days": (float, 30.0, "a session nobody touched for this long is deleted"),
    "--max-streams": (int, 256, "streams sent at once"),
    "--max-connections": (int, 0, "open connections in all, 0: as many as the file limit allows"),
    "--stream-idle-seconds": (
        float,
        120.0,
        "a stream is ended once its client reads nothing this long",
    ),
}


def add_serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, loopback only)"
    )
    p.add_argument(
        "--port", type=int, default=50051, metavar="N", help="default 50051; 0: any free port"
    )
    p.add_argument(
        "--library",
        type=Path,
        default=None,
        metavar="DIR",
        help=LIBRARY_HELP,
    )
    p.add_argument("--data-dir", type=Path, default=None, metavar="DIR", help=DATA_DIR_HELP)
    p.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="parsed motions, engine tables "
        "(default DATA_DIR/cache); safe to share between servers",
    )
    p.add_argument(
        "--token",
        action="append",
        default=None,
        metavar="T",
        help="a client token (repeat for several clients): every call must carry "
        "'authorization: Bearer <token>' (default: $IEC_MOTION_TOKEN); at least 16 visible "
        "characters; required to bind anything but loopback (127.0.0.0/8, ::1, localhost)",
    )
    p.add_argument(
        "--admin-token",
        action="append",
        default=None,
        metavar="T",
        help="a token that may also remove any upload and delete any session "
        "(default: $IEC_MOTION_ADMIN_TOKEN)",
    )
    p.add_argument(
        "--tls-cert",
        type=Path,
        default=None,
        metavar="FILE",
        help="serve TLS with this certificate (PEM; with --tls-key)",
    )
    p.add_argument(
        "--tls-key", type=Path, default=None, metavar="FILE", help="the private key of --tls-cert"
    )
    for flag, (kind, default, text) in LIMITS.items():
        p.add_argument(flag, type=kind, default=default, help=f"{text} (default %(default)s)")
    p.add_argument(
        "--engine-processes",
        type=int,
        default=0,
        metavar="N",
        help="processes running the sessions' engines (default 0: one per core)",
    )
    p.add_argument(
        "--log-level",
        default="WARNING",
        help="DEBUG, INFO, WARNING (default) or ERROR: what the server logs to stderr",
    )


def _config(args: argparse.Namespace) -> ServerConfig:
    from .service.limits import MotionLimits
    from .service.server import ADMIN_TOKEN_ENV, TOKEN_ENV, ServerConfig

    tokens = args.token or [t for t in [os.environ.get(TOKEN_ENV)] if t]
    admin = args.admin_token or [t for t in [os.environ.get(ADMIN_TOKEN_ENV)] if t]
    return ServerConfig(
        host=args.host,
        port=args.port,
        library_dir=args.library,
        data_dir=args.data_dir or user_data_dir(),
        cache_dir=args.cache_dir,
        tokens=tokens,
        admin_tokens=admin,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        motion_limits=MotionLimits(
            max_bytes=int(args.max_upload_mb * MiB),
            max_frames=args.max_upload_frames,
            max_joints=args.max_upload_joints,
        ),
        max_sessions=args.max_sessions,
        max_sessions_per_client=args.max_sessions_per_client,
        max_uploads_per_client=args.max_uploads_per_client,
        session_idle_days=args.session_idle_days,
        max_streams=args.max_streams,
        max_connections=args.max_connections,
        stream_idle_s=args.stream_idle_seconds,
        engine_processes=args.engine_processes,
    )


async def _serve(args: argparse.Namespace) -> int:
    from .service.server import start

    try:
        config = _config(args)
        running = await start(config)
    except Exception as exc:  # noqa: BLE001 - every start-up failure: one line, exit 2
        message = " ".join(str(exc).split()) or type(exc).__name__
        logging.getLogger("iec_motion.service").debug("start-up failed", exc_info=exc)
        print(f"iec-motion serve: {message}", file=sys.stderr)
        return 2
    host = config.host
    # The viewer's tests and `iec-motion run` wait for exactly this line.
    print(f"listening on {host}:{running.port}", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    # SIGHUP too: a closed terminal ends the server as cleanly as Ctrl-C does.
    for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is None:  # pragma: no cover - Windows
            continue
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # pragma: no cover - Windows
            pass
    await stop.wait()
    await running.stop(grace=2.0)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr)
    return asyncio.run(_serve(args))


# ------------------------------------------------------------------ run


def find_viewer() -> str | None:
    """$IEC_MOTION_VIEWER (a viewer built elsewhere, as the tests use), else the one
    installed beside this script or this Python (`pip install .`), else PATH's."""
    if os.environ.get("IEC_MOTION_VIEWER"):
        return os.environ["IEC_MOTION_VIEWER"]
    name = "iec-motion-viewer" + (".exe" if sys.platform == "win32" else "")
    here = Path(sys.argv[0]).resolve().parent
    for folder in (here, Path(sys.executable).resolve().parent):
        if (folder / name).is_file():
            return str(folder / name)
    return shutil.which(name)


class _StopSignals:
    """SIGTERM, SIGINT and SIGHUP while `iec-motion run` runs: noted, and passed on as
    SIGTERM to the children it watches (the viewer, the server), so the command's own
    flow ends as when the viewer is closed, and its cleanup runs. (Python's default for
    SIGTERM and SIGHUP is to die at once, leaving both running.) The handler raises
    nothing: no point in the flow, its cleanup included, can be cut short."""

    NAMES = ("SIGTERM", "SIGINT", "SIGHUP")

    def __init__(self) -> None:
        self.pending: int | None = None
        # Each child as a function giving its process (None before it is started).
        self._children: list[Callable[[], subprocess.Popen[Any] | None]] = []
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopSignals:
        for name in self.NAMES:
            sig = getattr(signal, name, None)
            if sig is not None:  # Windows has no SIGHUP
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def watch(self, child: Callable[[], subprocess.Popen[Any] | None]) -> None:
        """A signal from now on ends `child()`'s process. One that came while it was
        being started is seen in `pending`: the caller ends it then."""
        self._children.append(child)

    def _handle(self, signum: int, _frame: object) -> None:
        self.pending = self.pending or signum
        for child in self._children:
            proc = child()
            if proc is not None and proc.returncode is None:
                try:
                    os.kill(proc.pid, signal.SIGTERM)
                except (ProcessLookupError, PermissionError):
                    pass  # just ended


def cmd_run(args: argparse.Namespace) -> int:
    from .client.server import ServeProcess, end_process

    viewer = find_viewer()
    if viewer is None:
        print(
            "iec-motion run: the viewer binary iec-motion-viewer was found neither next to "
            "this script nor on PATH; install with `pip install .` or build viewer_rs",
            file=sys.stderr,
        )
        return 2
    # The client package's launcher: the server's output is read on for as long as it
    # runs (its last lines are shown if it fails), and it is ended by SIGTERM, then
    # SIGKILL after 15 s. In a process group of its own: a terminal's Ctrl-C or hang-up
    # reaches this process and the viewer, not the server's engine processes halfway
    # through their start; the server is ended from here, in order.
    server = ServeProcess(
        args.data_dir or user_data_dir(),
        *(["--library", str(args.library)] if args.library else []),
        log="capture",
        own_group=True,
    )
    server.port = args.port  # 0: the server takes a free one and says which
    shown: subprocess.Popen[bytes] | None = None
    with _StopSignals() as signals:
        signals.watch(lambda: server.proc)
        signals.watch(lambda: shown)
        try:
            try:
                server.start()
            except RuntimeError as exc:  # it ended before it listened
                if signals.pending is None:
                    print(f"iec-motion run: {exc}".rstrip(), file=sys.stderr)
                    return 1
            code = 0
            if signals.pending is None:
                shown = subprocess.Popen([viewer, "--server", f"http://{server.address}"])
                if signals.pending is None:  # else it came while Popen ran: ended below
                    code = shown.wait()  # the window closed, or a signal ended the viewer
            if signals.pending is not None:
                return 128 + signals.pending  # as a shell reports a command a signal ended
            if not server.alive():
                print(_ended_early(server), file=sys.stderr)
                return code or 1
            return code
        finally:
            # The viewer first (its window goes at once), then the server, which ends its
            # engine processes itself.
            end_process(shown, 5.0)
            server.stop()


def _ended_early(server: ServeProcess) -> str:
    """What `run` says of a server that ended while the viewer was open."""
    assert server.proc is not None
    lines = "".join(server.tail).rstrip()
    return f"iec-motion run: the server ended on its own (exit status {server.proc.returncode})" + (
        f"; its last output:\n{lines}" if lines else ""
    )


# ------------------------------------------------------------------ index


def cmd_index(args: argparse.Namespace) -> int:
    """Prepare a library folder ahead of serving: parsed motions and Generate's default
    transition table cached where `serve` with the same --data-dir/--cache-dir looks."""
    import time

    from .engines.generate.table import prepare_library
    from .library import Library
    from .progress import Progress

    data = args.data_dir or user_data_dir()
    cache = args.cache_dir or data / "cache"
    t0 = time.perf_counter()
    try:
        library = Library(args.folder, uploads_dir=data / "uploads", cache_dir=cache)
    except (OSError, ValueError) as exc:
        print(f"iec-motion index: cannot load {args.folder}: {exc}", file=sys.stderr)
        return 2
    for err in library.errors:
        print(f"skipped {err}", file=sys.stderr)
    if args.workers < 1:
        print("iec-motion index: --workers must be at least 1", file=sys.stderr)
        return 2
    try:
        table = prepare_library(
            library,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=Progress(bars=not args.quiet),
        )
    except KeyboardInterrupt:
        print("interrupted: run the same command again to resume", file=sys.stderr)
        return 130
    except (OSError, ValueError) as exc:
        print(f"iec-motion index: {exc}", file=sys.stderr)
        return 1
    print(
        f"prepared {len(library)} motions in {time.perf_counter() - t0:.1f} s: "
        f"{len(table.clip_ids)} clips in Generate's default table, {len(table)} "
        f"sub-motions, {len(table.edge_distance)} transitions; cache {cache}"
    )
    return 0


# ------------------------------------------------------------------ main


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="iec-motion", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="serve the gRPC API")
    add_serve_args(serve)
    serve.set_defaults(func=cmd_serve)

    from . import rate

    rater = sub.add_parser("rate", help="a simulated user rating towards a hidden target")
    rate.add_args(rater)
    rater.set_defaults(func=rate.cmd_rate)

    index = sub.add_parser("index", help="prepare a library folder ahead of serving")
    index.add_argument(
        "folder", type=Path, metavar="DIR", help="folder of BVH files (as for --library)"
    )
    index.add_argument(
        "--workers",
        type=int,
        default=max(1, os.cpu_count() or 1),
        metavar="N",
        help="worker processes (default: one per core)",
    )
    index.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="a Dask scheduler: the work units run on its cluster",
    )
    index.add_argument(
        "--data-dir", type=Path, default=None, metavar="DIR", help="as for serve: " + DATA_DIR_HELP
    )
    index.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="as for serve (default DATA_DIR/cache)",
    )
    index.add_argument("--quiet", action="store_true", help="no progress bars")
    index.set_defaults(func=cmd_index)

    run = sub.add_parser(
        "run",
        help="start a local server and the viewer on it",
        description="Start a local server and the viewer on it; closing the viewer stops "
        "the server, and so do Ctrl-C, SIGTERM and SIGHUP (both end).",
    )
    run.add_argument(
        "--port",
        type=int,
        default=0,
        metavar="N",
        help="the local server's port (default 0: any free port)",
    )
    run.add_argument("--library", type=Path, default=None, metavar="DIR", help=LIBRARY_HELP)
    run.add_argument("--data-dir", type=Path, default=None, metavar="DIR", help=DATA_DIR_HELP)
    run.set_defaults(func=cmd_run)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Every command's parallelism is its own (the server's request threads and worker
    # processes, index workers); a multi-threaded BLAS inside each oversubscribes the
    # cores: under load one generation's preference model ran ~10x slower. Set before
    # numpy is first imported (the parser imports it); the environment's own setting wins.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
