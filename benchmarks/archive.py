"""A synthetic motion archive made from the bundled clips, for benchmarks anyone can rerun.

Each archive clip is a variant of one source clip of the package's default library
(server_py/iec_motion/data, the shared CMU and FAIR captures): optionally mirrored
(left and right swapped), time-warped (a random overall speed and a smooth speed
wobble), cut to a random span, and resampled to 30 fps. Everything flows from `seed`:
clip i depends only on (seed, i) and the sources, so a larger archive extends a smaller
one. The clips are written as BVH files into a folder (with a manifest.json the library
reads, and labels.json), so the folder can be served as a library:

    python benchmarks/archive.py OUT_DIR [--clips 2000] [--frames 165000] [--seed 0] [--at-least]
                                 [--capture]

With --figures SIZES (e.g. `--figures 300 3000`), it builds capture-like archives of those
sizes in OUT_DIR (six channels on every joint, travelling actors, FIGURE_FRAMES frames a
clip on average: 3,000 clips are about 420k frames) and measures a server on each, pinned
to two cores (--cores): from a cold cache, the time to answer health, to each engine's
first CreateSession that works (UNAVAILABLE with the progress until then), to Generate's
default table, the longest any CreateSession took to answer, the peak memory of the
server and its workers (PSS), and a restart on the prepared cache; then how each grows
from the first size to the last.

With --table SIZES (e.g. `--table 300 3000`), only Generate's default table of each such
archive, built in this process with no table cache: wall and CPU time, and their growth.

    from archive import build          # with benchmarks/ on sys.path
    labels = build(out_dir, clips=2000, frames=165_000)
    labels[0].source, labels[0].action, labels[0].variant

Each label names the source clip, its action (the manifest's description without the
provenance notes) and the variant, so that retrieval benchmarks can score by source or
action.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "server_py") not in sys.path:
    sys.path.insert(0, str(ROOT / "server_py"))

from iec_motion import bvh, ops, rotations  # noqa: E402
from iec_motion.library import DEFAULT_DATA_DIR, Library  # noqa: E402
from iec_motion.motion import POSITION_CHANNELS, Motion  # noqa: E402

__all__ = ["ClipLabel", "build", "mirror", "time_warp", "load_labels"]

FPS = 30.0
#: Overall speed factors are drawn log-uniformly from this range ...
SPEED_RANGE = (0.8, 1.25)
#: ... with a sinusoidal speed wobble of up to this relative amplitude ...
WOBBLE_MAX = 0.2
#: ... and a period of this many seconds.
WOBBLE_PERIOD_S = (1.0, 4.0)
#: Without a frame target, clips last this many seconds on average.
MEAN_CLIP_S = 4.0
#: The shortest clip written (frames at FPS): shorter cuts leave no room for transitions.
MIN_FRAMES = 45
#: build(capture=True): how far from the origin a clip's actor may start (metres).
CAPTURE_REACH_M = 20.0
#: Left/right spellings in joint names ("LeftArm", "LHipJoint", "lThigh", "lhand",
#: "hand_L"); a rewrite counts only if the other side's name exists in the skeleton.
_SIDES = [
    (re.compile(r"Left"), "Right"),
    (re.compile(r"Right"), "Left"),
    (re.compile(r"left"), "right"),
    (re.compile(r"right"), "left"),
    (re.compile(r"^L"), "R"),
    (re.compile(r"^R"), "L"),
    (re.compile(r"^l"), "r"),
    (re.compile(r"^r"), "l"),
    (re.compile(r"([._])L$"), r"\1R"),
    (re.compile(r"([._])R$"), r"\1L"),
]


@dataclass(frozen=True)
class ClipLabel:
    """What an archive clip is made of."""

    id: str  # its library id in the archive folder (file name without .bvh)
    source: str  # the source clip's library id, e.g. "cmu/mb/02_01"
    action: str  # the source's description without provenance notes
    variant: str  # e.g. "mirror speed=0.91 wobble=0.12 cut=3.20s+4.10s"
    mirrored: bool
    speed: float
    wobble: float
    start_s: float  # where the cut starts in the source (seconds)
    frames: int  # frames written (at FPS)


# ------------------------------------------------------------------- variants (pure)


def _partner(name: str, names: set[str]) -> str | None:
    for pattern, other in _SIDES:
        swapped = pattern.sub(other, name, count=1)
        if swapped != name and swapped in names:
            return swapped
    return None


def mirror(motion: Motion) -> Motion:
    """The motion reflected through the vertical plane across the body's left-right axis,
    with left and right joints exchanged (so that the skeleton stays the same one).

    A reflection S maps a rotation R to S R S; for S negating one axis that keeps the
    quaternion's component along that axis and negates the other two. The lateral axis
    is the horizontal axis along which the rest pose's left/right partners lie apart.
    """
    names = set(motion.joint_names)
    index = {n: j for j, n in enumerate(motion.joint_names)}
    partner = np.arange(motion.num_joints)
    for j, name in enumerate(motion.joint_names):
        other = _partner(name, names)
        if other is not None:
            partner[j] = index[other]
    rest = motion.rest_positions()
    spread = np.abs(rest - rest[partner]).sum(axis=0)
    # Library motions are Y-up: the lateral axis is x or z.
    lateral = 0 if spread[0] >= spread[2] else 2
    q = motion.local_rotations()[:, partner]
    flip = np.array([-1.0, -1.0, -1.0, 1.0])
    flip[lateral] = 1.0
    t = motion.local_translations()[:, partner]
    t[..., lateral] *= -1.0
    return motion.with_pose(q * flip, t)


def time_warp(motion: Motion, times: np.ndarray, frame_time: float) -> Motion:
    """The motion sampled at `times` (seconds, increasing, within its span), written
    at `frame_time`: rotations by quaternion slerp, translations linearly."""
    f = motion.num_frames
    t = np.clip(np.asarray(times, dtype=np.float64) / motion.frame_time, 0.0, f - 1)
    i0 = np.minimum(np.floor(t).astype(np.int64), max(f - 2, 0))
    i1 = np.minimum(i0 + 1, f - 1)
    a = t - i0
    q = rotations.make_continuous(motion.local_rotations(), axis=0)
    rot = rotations.quat_slerp(q[i0], q[i1], np.broadcast_to(a[:, None], q[i0].shape[:2]))
    tr = motion.local_translations()
    trans = tr[i0] * (1.0 - a)[:, None, None] + tr[i1] * a[:, None, None]
    return motion.with_pose(rot, trans, frame_time=frame_time)


def _warp_times(
    rng: np.random.Generator, frames: int, span_s: float
) -> tuple[np.ndarray, float, float]:
    """Source times of `frames` output frames at FPS, warped: (times from 0, speed,
    wobble). Shortened if the warped clip would not fit in span_s seconds."""
    speed = float(np.exp(rng.uniform(np.log(SPEED_RANGE[0]), np.log(SPEED_RANGE[1]))))
    wobble = float(rng.uniform(0.0, WOBBLE_MAX))
    period = float(rng.uniform(*WOBBLE_PERIOD_S))
    phase = float(rng.uniform(0.0, 2.0 * np.pi))
    n = np.arange(frames)
    rate = speed * (1.0 + wobble * np.sin(2.0 * np.pi * n / (FPS * period) + phase))
    times = np.concatenate([[0.0], np.cumsum(rate[:-1] / FPS)])
    return times[times <= span_s], speed, wobble


def _action(description: str) -> str:
    """The action of a manifest description, without its provenance notes:
    'walk (subject 2); stored upstream as ...' -> 'walk'."""
    text = re.sub(r"\s*\([^)]*\)", "", description).split(";")[0]
    text = re.sub(r"^same take as [^:]*:\s*", "", text).strip()
    return text or description.strip()


def six_channels(motion: Motion) -> Motion:
    """The same motion with position and rotation channels on every joint (the habit of
    some capture software): positions hold the bone offsets where the file had none."""
    channels: list[tuple[str, ...]] = []
    for j in range(motion.num_joints):
        if motion.is_end_site[j]:
            channels.append(())
            continue
        order = motion.rotation_order(j)
        order += "".join(a for a in "ZXY" if a not in order)
        channels.append(POSITION_CHANNELS + tuple(f"{a}rotation" for a in order))
    width = sum(len(c) for c in channels)
    layout = replace(motion, channels=channels, values=np.zeros((motion.num_frames, width)))
    return layout.with_pose(motion.local_rotations(), motion.local_translations())


def travel(motion: Motion, rng: np.random.Generator, repeats: int, reach_m: float) -> Motion:
    """The motion repeated `repeats` times end to end (each repeat starts where the last
    left the root, in the ground plane), turned to a random heading and moved to a
    random place up to `reach_m` metres from the origin: an actor that travels and does
    not start at the origin, as in a real capture. Library motions are Y-up."""
    q = motion.local_rotations()
    t = motion.local_translations()
    step = t[-1, 0] - t[0, 0]
    step[1] = 0.0
    q = np.concatenate([q] * repeats)
    t = np.concatenate([t + r * step for r in range(repeats)])
    yaw = rotations.yaw_quat(np.array(rng.uniform(0.0, 2.0 * np.pi)))
    q[:, 0] = rotations.quat_mul(np.broadcast_to(yaw, q[:, 0].shape), q[:, 0])
    t[:, 0] = rotations.quat_rotate(np.broadcast_to(yaw, q[:, 0].shape), t[:, 0])
    unit = ops.metres_per_unit(motion)
    place = rng.uniform(-reach_m, reach_m, size=2) / max(unit, 1e-12)
    t[:, 0, 0] += place[0]
    t[:, 0, 2] += place[1]
    out = motion.with_values(np.zeros((len(q), motion.num_channels)))
    return out.with_pose(q, t)


def variant(
    source: Motion, rng: np.random.Generator, frames: int
) -> tuple[Motion, dict[str, float | bool]]:
    """One random variant of a source clip, about `frames` frames long at FPS."""
    mirrored = bool(rng.random() < 0.5)
    span = (source.num_frames - 1) * source.frame_time
    times, speed, wobble = _warp_times(rng, max(frames, 2), span)
    start = float(rng.uniform(0.0, max(span - times[-1], 0.0)))
    clip = time_warp(source, start + times, 1.0 / FPS)
    if mirrored:
        clip = mirror(clip)
    return clip, {"mirrored": mirrored, "speed": speed, "wobble": wobble, "start_s": start}


# ------------------------------------------------------------------- the archive (I/O)


def build(
    folder: str | Path,
    *,
    clips: int = 2000,
    frames: int | None = None,
    seed: int = 0,
    sources: Sequence[str] | None = None,
    library: Library | None = None,
    at_least: bool = False,
    capture: bool = False,
) -> list[ClipLabel]:
    """Write `clips` variants into `folder` (BVH files, manifest.json, labels.json) and
    return their labels. frames: the archive's total frames at 30 fps (about; each clip
    gets 0.5x to 1.5x the mean, clamped to what its source can give); None: clips of
    about MEAN_CLIP_S seconds. at_least: more clips (numbered on, the same mean) until
    the total reaches `frames` (short sources give less than the mean asks). sources:
    library ids to draw from (default: every clip of the bundled library), taken in
    turn. capture: as a capture studio's archive is: six channels on every joint, and
    actors that travel (a third of the clips their cut twice end to end), each clip at
    its own place and heading up to CAPTURE_REACH_M from the origin."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    lib = library or Library(DEFAULT_DATA_DIR)
    ids = list(sources) if sources is not None else lib.ids
    ids = [i for i in ids if lib.get(i).frames >= 2]
    if not ids:
        raise ValueError("no source clips with at least two frames")
    mean = frames / clips if frames is not None else MEAN_CLIP_S * FPS
    labels: list[ClipLabel] = []
    manifest: dict[str, dict[str, object]] = {}
    total = 0
    i = 0
    while i < int(clips) or (at_least and frames is not None and total < frames):
        rng = np.random.default_rng([seed, i])
        src_id = ids[i % len(ids)]
        entry = lib.get(src_id)
        want = max(MIN_FRAMES, int(round(mean * rng.uniform(0.5, 1.5))))
        repeats = 2 if capture and rng.random() < 1 / 3 else 1
        clip, how = variant(entry.motion, rng, -(-want // repeats))
        if capture:
            clip = six_channels(travel(clip, rng, repeats, CAPTURE_REACH_M))
        name = f"{i:05d}_{src_id.replace('/', '_')}" + ("_mirror" if how["mirrored"] else "")
        clip = clip.with_values(clip.values, name=name)
        bvh.dump(clip, out / f"{name}.bvh", precision=7)
        desc = (
            f"{'mirror ' if how['mirrored'] else ''}speed={how['speed']:.2f} "
            f"wobble={how['wobble']:.2f} cut={how['start_s']:.2f}s+{clip.duration:.2f}s"
        )
        label = ClipLabel(
            id=name,
            source=src_id,
            action=_action(entry.description) or src_id,
            variant=desc,
            mirrored=bool(how["mirrored"]),
            speed=float(how["speed"]),
            wobble=float(how["wobble"]),
            start_s=float(how["start_s"]),
            frames=clip.num_frames,
        )
        labels.append(label)
        manifest[name] = {
            "file": f"{name}.bvh",
            "description": f"{label.action} ({desc}; from {src_id})",
            "source": f"synthetic variant of {src_id}",
            "licence": entry.licence,
            # Already preprocessed: no T-pose frame to drop, already Y-up.
            "tpose_frame0": False,
        }
        total += clip.num_frames
        i += 1
    (out / "manifest.json").write_text(json.dumps({"version": 1, "clips": manifest}, indent=1))
    (out / "labels.json").write_text(json.dumps([asdict(x) for x in labels], indent=1))
    return labels


def load_labels(folder: str | Path) -> list[ClipLabel]:
    """The labels `build` wrote into an archive folder."""
    rows = json.loads((Path(folder) / "labels.json").read_text())
    return [ClipLabel(**row) for row in rows]


# ------------------------------------------------------------------- figures (a server)

#: Frames a clip of a figures archive, on average (3,000 clips: about 420k frames).
FIGURE_FRAMES = 140
ENGINES = ("edit", "retrieve", "generate")


@dataclass
class Figures:
    """One cold start and one restart of a server on an archive of `files` clips."""

    files: int
    frames: int
    health_s: float = float("nan")
    usable_s: dict[str, float] | None = None  # engine -> first CreateSession that worked
    table_s: float = float("nan")  # Generate's default table ready (GetLibraryStatus)
    worst_create_s: float = 0.0  # the longest any CreateSession took to answer
    unavailable: int = 0  # CreateSession answers UNAVAILABLE
    last_message: str = ""  # an UNAVAILABLE message, as a user reads it
    peak_mib: float = 0.0  # the server and its workers together (PSS)
    restart_health_s: float = float("nan")
    restart_usable_s: float = float("nan")  # every engine usable after a restart
    # engine -> the longest of READY_CREATES CreateSessions once it is usable (restart)
    ready_create_s: dict[str, float] | None = None


#: CreateSessions timed per engine once a restarted server is usable.
READY_CREATES = 3


def _tree(pid: int) -> list[int]:
    """The process and its descendants."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            continue
        todo += [int(k) for k in kids]
    return out


def _pss_mib(pid: int) -> float:
    """Proportional set size of the tree (shared pages counted once), MiB."""
    total = 0
    for p in _tree(pid):
        try:
            for line in Path(f"/proc/{p}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1])
        except OSError:
            continue
    return total / 1024


def _serve(folder: Path, data: Path, cores: str) -> tuple[Any, str]:
    from iec_motion.client.server import ServeProcess

    server = ServeProcess(
        data,
        "--library",
        str(folder),
        log="discard",
        wrapper=["taskset", "-c", cores] if cores else [],
    ).start()
    return server.proc, server.address


def _request(engine: str, motion_id: str) -> Any:
    from iec_motion.proto import iec_motion_pb2 as pb

    kind = {"edit": pb.ENGINE_EDIT, "retrieve": pb.ENGINE_RETRIEVE, "generate": pb.ENGINE_GENERATE}
    req = pb.CreateSessionRequest(engine=kind[engine], seed=1)
    if engine == "edit":
        req.edit.motion_id = motion_id
    return req


def _run(folder: Path, data: Path, cores: str, fig: Figures, first: bool, limit_s: float) -> None:
    """Start a server, poll until every engine is usable (and, first time, the table is
    ready); fill `fig`."""
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    from iec_motion.proto import iec_motion_pb2 as pb
    from iec_motion.proto import iec_motion_pb2_grpc as rpc

    started = time.monotonic()
    proc, address = _serve(folder, data, cores)
    channel = grpc.insecure_channel(address)
    health = health_pb2_grpc.HealthStub(channel)
    library, sessions = rpc.LibraryServiceStub(channel), rpc.SessionServiceStub(channel)
    edit_id = sorted(p.stem for p in folder.glob("*.bvh"))[0]
    usable: dict[str, float] = {}
    ready: dict[str, float] = {}
    table = float("nan")
    try:
        while True:
            try:
                health.Check(health_pb2.HealthCheckRequest(), timeout=1.0)
                break
            except grpc.RpcError:
                time.sleep(0.02)
        at = time.monotonic() - started
        if first:
            fig.health_s = at
        else:
            fig.restart_health_s = at
        while time.monotonic() - started < limit_s:
            fig.peak_mib = max(fig.peak_mib, _pss_mib(proc.pid))
            for engine in ENGINES:
                if engine in usable:
                    continue
                t = time.monotonic()
                try:
                    made = sessions.CreateSession(_request(engine, edit_id), timeout=60)
                    usable[engine] = time.monotonic() - started
                    ref = pb.SessionRef(session_id=made.session.session_id, secret=made.secret)
                    sessions.DeleteSession(ref)
                except grpc.RpcError as exc:
                    if exc.code() != grpc.StatusCode.UNAVAILABLE:
                        raise RuntimeError(f"{engine}: {exc.code()} {exc.details()}") from None
                    fig.unavailable += 1
                    fig.last_message = exc.details() or ""
                fig.worst_create_s = max(fig.worst_create_s, time.monotonic() - t)
            status = library.GetLibraryStatus(pb.GetLibraryStatusRequest(), timeout=5)
            if table != table and any(x.name == "transitions" and x.ready for x in status.tasks):
                table = time.monotonic() - started
            if len(usable) == len(ENGINES) and (table == table or not first):
                break
            time.sleep(0.5)
        if not first and len(usable) == len(ENGINES):
            ready = {e: _time_creates(sessions, e, edit_id) for e in ENGINES}
    finally:
        channel.close()
        proc.terminate()
        proc.wait(30)
    if first:
        fig.usable_s, fig.table_s = usable, table
    else:
        fig.restart_usable_s = max(usable.values()) if len(usable) == len(ENGINES) else float("nan")
        fig.ready_create_s = ready


def _time_creates(sessions: Any, engine: str, edit_id: str) -> float:
    """The longest of READY_CREATES CreateSessions of a usable engine (each deleted)."""
    from iec_motion.proto import iec_motion_pb2 as pb

    worst = 0.0
    for _ in range(READY_CREATES):
        t = time.monotonic()
        made = sessions.CreateSession(_request(engine, edit_id), timeout=60)
        worst = max(worst, time.monotonic() - t)
        ref = pb.SessionRef(session_id=made.session.session_id, secret=made.secret)
        sessions.DeleteSession(ref)
    return worst


def figures(
    sizes: Sequence[int], work: Path, cores: str, seed: int, limit_s: float
) -> list[Figures]:
    """Per size: build the archive (once; kept in `work`), then a cold start (an empty
    data folder: no cache) and a restart on what it prepared."""
    import shutil

    out = []
    for n in sizes:
        folder = work / f"archive-{n}"
        if not (folder / "labels.json").is_file():
            build(folder, clips=n, frames=n * FIGURE_FRAMES, seed=seed, capture=True)
        frames = sum(x.frames for x in load_labels(folder))
        data = work / f"data-{n}"
        shutil.rmtree(data, ignore_errors=True)
        fig = Figures(n, frames)
        _run(folder, data, cores, fig, True, limit_s)
        try:
            _run(folder, data, cores, fig, False, 120.0)
        except RuntimeError as exc:  # the cold start's figures still count
            print(f"restart: {exc}", flush=True)
        out.append(fig)
        _print([fig])
    return out


def table_figures(sizes: Sequence[int], work: Path, seed: int) -> None:
    """Per size: Generate's default table of the capture archive built in this process,
    its motions parsed before (cached in `work`) and no table cache, as the background
    builder does it; wall and CPU time, what it holds, then the growth."""
    from iec_motion.engines.generate import table as generate_table
    from iec_motion.engines.generate.options import resolve_generate_options

    rows = []
    for n in sizes:
        folder = work / f"archive-{n}"
        if not (folder / "labels.json").is_file():
            build(folder, clips=n, frames=n * FIGURE_FRAMES, seed=seed, capture=True)
        library = Library(folder, cache_dir=work / f"table-cache-{n}")
        o = resolve_generate_options(library, {})
        view = generate_table.LibraryView(library, o["motion_ids"])
        view.use_cache = False
        frames = sum(library.get(i).frames for i in o["motion_ids"])
        wall, cpu = time.perf_counter(), time.process_time()
        built = generate_table.generate_table(view, o)
        assert built is not None
        table = built[0]
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        rows.append((n, wall, cpu))
        print(
            f"{n} files: default table of {len(o['motion_ids'])} clips, {frames:,} frames: "
            f"{wall:.1f} s wall, {cpu:.1f} s CPU; {len(table)} sub-motions, "
            f"{len(table.edge_distance)} transitions (load {os.getloadavg()[0]:.1f})",
            flush=True,
        )
    if len(rows) >= 2:
        (a, wa, ca), (b, wb, cb) = rows[0], rows[-1]
        print(f"table growth {a} -> {b} files: wall x{wb / wa:.1f}, CPU x{cb / ca:.1f}")


def _print(figs: Sequence[Figures]) -> None:
    for f in figs:
        u = f.usable_s or {}
        print(
            f"{f.files} files, {f.frames:,} frames: health {f.health_s:.2f} s; usable: "
            + ", ".join(f"{e} {u.get(e, float('nan')):.1f} s" for e in ENGINES)
            + f"; Generate's table {f.table_s:.1f} s; worst CreateSession {f.worst_create_s:.2f} s"
            f" ({f.unavailable} UNAVAILABLE); peak {f.peak_mib:,.0f} MiB; restart: health "
            f"{f.restart_health_s:.2f} s, all usable {f.restart_usable_s:.2f} s; CreateSession "
            "once usable (longest of 3): "
            + ", ".join(f"{e} {s:.2f} s" for e, s in (f.ready_create_s or {}).items())
            + f" (load {os.getloadavg()[0]:.1f})",
            flush=True,
        )
    if len(figs) >= 2:
        a, b = figs[0], figs[-1]
        ua, ub = a.usable_s or {}, b.usable_s or {}
        grow = {"health": (a.health_s, b.health_s), "table": (a.table_s, b.table_s)}
        grow.update({e: (ua.get(e, float("nan")), ub.get(e, float("nan"))) for e in ENGINES})
        grow["restart"] = (a.restart_usable_s, b.restart_usable_s)
        grow["peak memory"] = (a.peak_mib, b.peak_mib)
        print(
            f"growth {a.files} -> {b.files} files (x{b.files / a.files:g}): "
            + ", ".join(f"{k} x{y / x:.1f}" for k, (x, y) in grow.items() if x > 0)
        )
        print(f"last UNAVAILABLE message: {b.last_message}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", help="where the archive goes (--figures: a work folder)")
    ap.add_argument("--clips", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--at-least", action="store_true", help="add clips until --frames")
    ap.add_argument(
        "--capture", action="store_true", help="six channels a joint, travelling actors"
    )
    ap.add_argument(
        "--figures",
        type=int,
        nargs="*",
        default=None,
        help="archive sizes to start a server on (e.g. 300 3000): preparation figures",
    )
    ap.add_argument(
        "--table",
        type=int,
        nargs="+",
        default=None,
        help="archive sizes whose Generate default table is built here, timed (e.g. 300 3000)",
    )
    ap.add_argument("--cores", default="0,1", help="taskset CPU list for the server ('' all)")
    ap.add_argument("--limit-s", type=float, default=1800.0, help="give up a start after")
    args = ap.parse_args()
    if args.table is not None:
        table_figures(args.table, Path(args.folder), args.seed)
        return
    if args.figures is not None:
        figs = figures(
            args.figures or [300], Path(args.folder), args.cores, args.seed, args.limit_s
        )
        _print(figs)
        return
    labels = build(
        args.folder,
        clips=args.clips,
        frames=args.frames,
        seed=args.seed,
        at_least=args.at_least,
        capture=args.capture,
    )
    total = sum(x.frames for x in labels)
    print(f"{len(labels)} clips, {total} frames at {FPS:.0f} fps in {args.folder}")


if __name__ == "__main__":
    main()
