"""`iec-motion`: serve the API, run the simulated rater, or start everything for a person.

iec-motion serve [--host 127.0.0.1] [--port 50051] [--library DIR] [--data-dir DIR]
                 [--token T ...] [--admin-token T] [--tls-cert F --tls-key F] [limits]
iec-motion rate --engine {generate,edit,retrieve} [--target ...] [--server HOST:PORT] ...
iec-motion run      # local server + the viewer; the server stops when the viewer exits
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
import socket
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .service.server import ServerConfig

MiB = 1 << 20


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


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


# ------------------------------------------------------------------ serve


def add_serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument("--port", type=int, default=50051, help="0 = any free port")
    p.add_argument("--library", type=Path, default=None, help="folder of BVH files")
    p.add_argument("--data-dir", type=Path, default=None, help="sessions, uploads, caches")
    p.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="parsed motions, engine tables "
        "(default DATA_DIR/cache); safe to share between servers",
    )
    p.add_argument(
        "--token",
        action="append",
        default=None,
        help="a client token (repeat for several clients): every call must carry "
        "'authorization: Bearer <token>' (default: $IEC_MOTION_TOKEN); at least 16 visible "
        "characters; required to bind anything but loopback (127.0.0.0/8, ::1, localhost)",
    )
    p.add_argument(
        "--admin-token",
        action="append",
        default=None,
        help="a token that may also remove any upload and delete any session "
        "(default: $IEC_MOTION_ADMIN_TOKEN)",
    )
    p.add_argument("--tls-cert", type=Path, default=None)
    p.add_argument("--tls-key", type=Path, default=None)
    p.add_argument("--max-upload-mb", type=float, default=16.0)
    p.add_argument("--max-upload-frames", type=int, default=200_000)
    p.add_argument("--max-upload-joints", type=int, default=1024)
    p.add_argument(
        "--max-uploads-per-client",
        type=int,
        default=100,
        help="uploads one client may hold (each at most --max-upload-mb)",
    )
    p.add_argument("--max-sessions", type=int, default=1000)
    p.add_argument(
        "--max-sessions-per-client",
        type=int,
        default=250,
        help="sessions one client (token, or peer address without tokens) may hold",
    )
    p.add_argument(
        "--session-idle-days",
        type=float,
        default=30.0,
        help="a session nobody touched for this long is deleted (default 30)",
    )
    p.add_argument("--max-streams", type=int, default=256, help="streams sent at once")
    p.add_argument(
        "--stream-idle-seconds",
        type=float,
        default=120.0,
        help="a stream whose client reads nothing for this long is ended",
    )
    p.add_argument(
        "--engine-processes",
        type=int,
        default=0,
        help="processes running the sessions' engines (default 0: one per core)",
    )
    p.add_argument("--log-level", default="WARNING")


def _config(args: argparse.Namespace) -> ServerConfig:
    from .service.limits import MotionLimits
    from .service.server import TOKEN_ENV, ServerConfig

    tokens = args.token or [t for t in [os.environ.get(TOKEN_ENV)] if t]
    admin = args.admin_token or [t for t in [os.environ.get(TOKEN_ENV + "_ADMIN")] if t]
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
    for sig in (signal.SIGINT, signal.SIGTERM):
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
    name = "iec-motion-viewer" + (".exe" if sys.platform == "win32" else "")
    here = Path(sys.argv[0]).resolve().parent
    for folder in (here, Path(sys.executable).resolve().parent):
        if (folder / name).is_file():
            return str(folder / name)
    return shutil.which(name)


def cmd_run(args: argparse.Namespace) -> int:
    viewer = find_viewer()
    if viewer is None:
        print(
            "iec-motion run: the viewer binary iec-motion-viewer was found neither next to "
            "this script nor on PATH; install with `pip install .` or build viewer_rs",
            file=sys.stderr,
        )
        return 2
    port = args.port or free_port()
    cmd = [sys.executable, "-m", "iec_motion", "serve", "--port", str(port)]
    cmd += ["--data-dir", str(args.data_dir or user_data_dir())]
    if args.library:
        cmd += ["--library", str(args.library)]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None
        line = server.stdout.readline()
        if not line.startswith("listening on "):
            print("iec-motion run: the server did not start", file=sys.stderr)
            return 1
        return subprocess.call([viewer, "--server", f"http://127.0.0.1:{port}"])
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()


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
    index.add_argument("folder", type=Path, help="folder of BVH files (as for --library)")
    index.add_argument(
        "--workers", type=int, default=max(1, os.cpu_count() or 1), help="worker processes"
    )
    index.add_argument(
        "--scheduler",
        default=None,
        help="a Dask scheduler (tcp://HOST:PORT): the work units run on its cluster",
    )
    index.add_argument("--data-dir", type=Path, default=None, help="as for serve")
    index.add_argument("--cache-dir", type=Path, default=None, help="as for serve")
    index.add_argument("--quiet", action="store_true", help="no progress bars")
    index.set_defaults(func=cmd_index)

    run = sub.add_parser("run", help="start a local server and the viewer")
    run.add_argument("--port", type=int, default=0)
    run.add_argument("--library", type=Path, default=None)
    run.add_argument("--data-dir", type=Path, default=None)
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
