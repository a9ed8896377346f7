"""Generate engine figures: transition-table time (default library and 10x the frames,
with the growth ratio), seam quality, and the time to breed and build a generation.

    python benchmarks/generate.py [--genes N] [--repeat N] [--skip-10x]
    python benchmarks/generate.py --archive [--skip-rate] [--big] | --big-only

1. Table time: the default group's clips on the reference skeleton, distance minima
   ("point_cloud", blocked numpy), cutting with the seam screen; not using the disk
   cache. Then the same for a library of 10x the frames (each clip repeated 10 times
   under its own id); the growth ratio is time(10x) / time(1x) (O(frames^2) would be 100).
   Also the counts of transitions within and between clips, with and without the
   per-pair guarantee (pair_transitions), and how many random genes mix clips.
2. Seams: the worst seam of N random genes (L = 6) relative to the sources' own 99th
   percentile of per-frame largest joint acceleration (second differences ~1/30 s apart);
   also for the paper's Euler lerp on the same genes.
3. A generation: rate 8 candidates, breed the next 8 (L = 6) and build their motions
   (best and median of --repeat); target <= 50 ms.
4. Archives (benchmarks/archive.py: mirrored, time-warped, cut variants of the default
   group's clips at 30 fps), --archive:
   - table time of the default library (auto search: exhaustive there) and of a 10x
     archive (index search), the growth ratio (target <= x15), and the recall of the
     index against the exhaustive search for minima below the automatic threshold, on
     both (target >= 95%);
   - other sessions' Rate p99 while a server builds the 10x archive's table in the
     background, against the same server idle (target: within 20%);
   - with --big (or alone: --big-only): an archive of at least --big-frames frames
     (165,000: 1.5 h) prepared as `iec-motion index --workers 2` does, wall time by
     phase and peak memory (targets <= 5 min, <= 2 GB).
   The figures end with a summary, each timing with the load average beside it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "server_py"))

from iec_motion.engines.generate import transitions as tr  # noqa: E402
from iec_motion.engines.generate.blend import Joiner  # noqa: E402
from iec_motion.engines.generate.engine import GenerateOps, GenerateSession  # noqa: E402
from iec_motion.engines.generate.seams import (  # noqa: E402
    SeamScreen,
    joint_accelerations,
    source_acceleration_p99,
)
from iec_motion.library import Library  # noqa: E402


def table_time(
    ids: list[str], clips: list, pair_transitions: int = tr.PAIR_TRANSITIONS
) -> tuple[float, float, tr.TransitionTable]:
    params = tr.Params.of(clips[0].frame_time)
    t0 = time.perf_counter()
    cand = tr.compute_candidates(clips, "point_cloud", params)
    t1 = time.perf_counter()
    screen = SeamScreen(clips, params.blend_frames, params.stride)
    table = tr.build_table(
        ids, clips, candidates=cand, accept=screen, pair_transitions=pair_transitions
    )
    t2 = time.perf_counter()
    return t1 - t0, t2 - t0, table


def describe(table: tr.TransitionTable) -> str:
    cross = sum(1 for a, b in table.edge_distance if table.seg_clip[a] != table.seg_clip[b])
    pairs = {
        (int(table.seg_clip[a]), int(table.seg_clip[b]))
        for a, b in table.edge_distance
        if table.seg_clip[a] != table.seg_clip[b]
    }
    n = len(table.clip_ids)
    return (
        f"{len(table)} sub-motions, {len(table.edge_distance)} transitions "
        f"({len(table.edge_distance) - cross} within clips, {cross} between clips, "
        f"{len(pairs)}/{n * (n - 1)} ordered clip pairs joined), threshold "
        f"{table.meta['threshold_option'] * 100:.1f} cm RMS, pair limit "
        f"{table.meta['pair_threshold_option'] * 100:.1f} cm"
    )


def mixing(table: tr.TransitionTable, genes: list) -> str:
    mixed = sum(len({int(table.seg_clip[s]) for s in g}) > 1 for g in genes)
    return f"{mixed}/{len(genes)} random genes (L = 6) use more than one clip"


def recall(ex: tr.Candidates, found: tr.Candidates, limit: float) -> tuple[float, int]:
    """Of the exhaustive minima within limit, the fraction the index found."""

    def keys(c: tr.Candidates) -> set[tuple[int, int, int, int]]:
        return set(
            zip(
                c.clip_a.tolist(),
                c.frame_a.tolist(),
                c.clip_b.tolist(),
                c.frame_b.tolist(),
                strict=True,
            )
        )

    below = ex.distance <= limit
    want = set(
        zip(
            ex.clip_a[below].tolist(),
            ex.frame_a[below].tolist(),
            ex.clip_b[below].tolist(),
            ex.frame_b[below].tolist(),
            strict=True,
        )
    )
    return len(want & keys(found)) / max(len(want), 1), len(want)


def load() -> str:
    """The 1, 5 and 15 minute load averages: timings on a shared machine need them."""
    return "load " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def archive_figures(args: argparse.Namespace, lib: Library, ids: list[str], frames1x: int) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import archive

    from iec_motion import ops

    work = Path(tempfile.mkdtemp(prefix="iec-archive-"))
    summary: list[str] = []
    # 1x: the default group as served (auto search), the table best of 3.
    clips = tr.reference_clips(lib, ids)
    params = tr.Params.of(clips[0].frame_time)
    times = [table_time(ids, clips)[1] for _ in range(3)]
    t1 = min(times)
    print(f"default library table (auto search = exhaustive): {t1:.2f} s (target <= 1 s)")
    summary.append(f"default library table: {t1:.2f} s (target <= 1 s; {load()})")
    ex1 = tr.compute_candidates(clips, "point_cloud", params, "exhaustive")
    ix1 = tr.compute_candidates(clips, "point_cloud", params, "index")
    lim1 = tr.auto_threshold(ex1, "point_cloud", ops.height(clips[0]))
    r1, n1 = recall(ex1, ix1, lim1)
    print(
        f"recall of the index, default library: {r1 * 100:.1f}% of {n1} minima below the threshold"
    )
    summary.append(f"recall, default library: {r1 * 100:.1f}% of {n1} (target >= 95%)")

    # 10x: an archive of 10x the coarse frames (30 fps) from the same clips.
    coarse = sum(-(-c.num_frames // params.stride) for c in clips)
    folder = work / "x10"
    labels = archive.build(folder, clips=200, frames=10 * coarse, seed=0, sources=ids, library=lib)
    big = Library(folder, cache_dir=work / "cache")
    big_ids = [x.id for x in labels]
    big_clips = tr.reference_clips(big, sorted(big_ids))
    big_params = tr.Params.of(big_clips[0].frame_time)
    frames10 = sum(c.num_frames for c in big_clips)
    t0 = time.perf_counter()
    dist10, total10, table10 = table_time(sorted(big_ids), big_clips)
    print(
        f"10x archive ({len(big_clips)} clips, {frames10} frames at 30 fps = "
        f"{frames10 / coarse:.1f}x the coarse frames): table {total10:.1f} s "
        f"(candidates {dist10:.1f} s), {len(table10)} sub-motions, "
        f"{len(table10.edge_distance)} transitions; growth x{total10 / t1:.1f} (target <= x15)"
    )
    summary.append(
        f"table time growth at {frames10 / coarse:.1f}x the frames: x{total10 / t1:.1f} "
        f"({total10:.1f} s / {t1:.2f} s; target <= x15; {load()})"
    )
    t0 = time.perf_counter()
    ex10 = tr.compute_candidates(big_clips, "point_cloud", big_params, "exhaustive")
    tex = time.perf_counter() - t0
    ix10 = tr.compute_candidates(big_clips, "point_cloud", big_params, "index")
    lim10 = tr.auto_threshold(ex10, "point_cloud", ops.height(big_clips[0]))
    r10, n10 = recall(ex10, ix10, lim10)
    print(
        f"recall of the index, 10x archive: {r10 * 100:.1f}% of {n10} minima below the "
        f"threshold (the exhaustive search took {tex:.1f} s, x{tex / dist10:.1f} the index)"
    )
    summary.append(f"recall, 10x archive: {r10 * 100:.1f}% of {n10} (target >= 95%)")
    if not args.skip_rate:
        summary.append(rate_during_build(folder, work))
    if args.big:
        summary.append(big_build(work, ids, lib, args.big_frames))
    print("\nissue figures:")
    for line in summary:
        print("  " + line)


#: Rates per edit session in rate_during_build, and how many of its first are not timed.
SESSION_RATES = 60
WARM = 10


class _Rater:
    """Rates one session's generations in turn, timing each Rate."""

    def __init__(self, c: Any, session: Any) -> None:
        gen = session.session.generations[0]
        self.c, self.session = c, session
        self.gid, self.count = gen.generation_id, gen.candidate_count
        self.rng = np.random.default_rng(0)

    def times(self, n: int) -> list[float]:
        from iec_motion.proto import iec_motion_pb2 as pb

        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            info = self.c.sessions.Rate(
                pb.RateRequest(
                    session_id=self.session.session.session_id,
                    secret=self.session.secret,
                    generation_id=self.gid,
                    scores=[int(x) for x in self.rng.integers(1, 6, self.count)],
                )
            )
            out.append(time.perf_counter() - t0)
            self.gid, self.count = info.generation_id, info.candidate_count
        return out


def rate_during_build(folder: Path, work: Path) -> str:
    """Rate p99 of edit sessions, idle vs while the 10x table builds in the background.

    Both phases rate sessions of the same depth (a fresh one every SESSION_RATES rates,
    the first WARM of each not timed): a session's Rate costs more as its ratings grow
    (its preference model sees them all), so a phase that ran deeper sessions would
    look slower for that alone."""
    sys.path.insert(0, str(ROOT / "tests"))
    import grpc
    from service_harness import Client, Server

    from iec_motion.proto import iec_motion_pb2 as pb

    env = {"IEC_MOTION_AWAIT_TABLE_WINDOWS": "0"}
    edit = pb.EditOptions(motion_id=sorted(x.name for x in folder.glob("*.bvh"))[0][:-4])

    def rates(c: Any, seed: int) -> list[float]:
        rater = _Rater(c, c.create(pb.ENGINE_EDIT, seed=seed, edit=edit))
        rater.times(WARM)
        return rater.times(SESSION_RATES - WARM)

    with Server(work / "serve", "--library", str(folder), env=env) as server:
        c = Client(server.address)
        # The server starts building the default table at once: wait for it, then time
        # an idle server.
        while not c.library.GetLibraryStatus(pb.GetLibraryStatusRequest()).ready:
            time.sleep(0.5)
        idle = [t for seed in range(4) for t in rates(c, seed)]
    # A fresh cache: the next server builds again, while we rate.
    with Server(work / "serve2", "--library", str(folder), env=env) as server:
        c = Client(server.address)
        busy: list[float] = []
        seed = 0
        while len(busy) < 2000:
            busy += rates(c, seed)
            seed += 1
            if c.library.GetLibraryStatus(pb.GetLibraryStatusRequest()).ready:
                break
        try:
            c.create(pb.ENGINE_GENERATE, seed=1)
        except grpc.RpcError as exc:
            print("generate after the build:", exc.code())
    p_idle = float(np.percentile(idle, 99)) * 1e3
    p_busy = float(np.percentile(busy, 99)) * 1e3
    line = (
        f"other sessions' Rate p99: idle {p_idle:.1f} ms, during the table build "
        f"{p_busy:.1f} ms ({len(busy)} rates; x{p_busy / p_idle:.2f}, target <= x1.2); "
        f"p50 {np.median(idle) * 1e3:.1f} / {np.median(busy) * 1e3:.1f} ms ({load()})"
    )
    print(line)
    return line


class MemorySampler:
    """Samples this process's and its descendants' memory every 0.2 s (Linux /proc):
    the workers' own peaks (ru_maxrss of children counts the parent's pages they
    shared between fork and exec) and the largest sum of private (anonymous) memory
    of all of them at once: what the build takes of the machine."""

    def __init__(self) -> None:
        self.worker_peak = 0.0
        self.worker_private = 0.0
        self.total_private = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _status(pid: int) -> dict[str, float]:
        out = {}
        try:
            for row in Path(f"/proc/{pid}/status").read_text().splitlines():
                key, _, value = row.partition(":")
                if key in ("VmRSS", "VmHWM", "RssAnon"):
                    out[key] = float(value.split()[0]) / 1024
        except OSError:
            pass
        return out

    @staticmethod
    def _children(pid: int) -> list[int]:
        kids: list[int] = []
        try:
            for task in Path(f"/proc/{pid}/task").iterdir():
                kids += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
        return kids + [g for k in kids for g in MemorySampler._children(k)]

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.wait(0.2):
            private = self._status(me).get("RssAnon", 0.0)
            for pid in self._children(me):
                st = self._status(pid)
                self.worker_peak = max(self.worker_peak, st.get("VmHWM", 0.0))
                self.worker_private = max(self.worker_private, st.get("RssAnon", 0.0))
                private += st.get("RssAnon", 0.0)
            self.total_private = max(self.total_private, private)

    def __enter__(self) -> MemorySampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def big_build(work: Path, ids: list[str], lib: Library, frames: int) -> str:
    """An archive of at least `frames` frames at 30 fps, prepared on 2 worker processes
    as `iec-motion index --workers 2` does (the motions parsed first, as the server's
    library does before any table)."""
    import resource

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import archive

    from iec_motion.engines.generate import table as prepare
    from iec_motion.progress import Progress

    folder = work / "big"
    # Short sources give less than the mean asks: more clips until the total is reached.
    labels = archive.build(
        folder, clips=frames // 82, frames=frames, seed=0, sources=ids, library=lib, at_least=True
    )
    total = sum(x.frames for x in labels)
    t0 = time.perf_counter()
    big = Library(folder, cache_dir=work / "big-cache")
    for entry in big.entries:
        entry.motion  # noqa: B018 - parsed (and cached) as a library serving it would
    t_load = time.perf_counter() - t0
    steps: dict[str, float] = {}
    last: dict[str, float] = {}

    class Timed(Progress):
        def start(self, name: str, total: int = 0, message: str = "") -> None:
            steps[name] = time.perf_counter()
            super().start(name, total, message)

        def advance(self, name: str, n: int = 1, message: str | None = None) -> None:
            last[name] = time.perf_counter()
            super().advance(name, n, message)

    t1 = time.perf_counter()
    with MemorySampler() as mem:
        table = prepare.prepare_library(big, workers=2, progress=Timed())
    t2 = time.perf_counter()
    wall = t2 - t1
    feats, blocks = steps.get("features", t1), steps.get("transitions", t1)
    done = last.get("transitions", blocks)
    phases = (
        f"clips onto the reference and the seam screen {feats - t1:.0f} s, features and "
        f"index {blocks - feats:.0f} s, query blocks {done - blocks:.0f} s, merging and "
        f"cutting {t2 - done:.0f} s"
    )
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    line = (
        f"{total} frames at 30 fps ({len(labels)} clips), 2 workers: {wall:.0f} s "
        f"({phases}; parsing before {t_load:.0f} s), {len(table)} sub-motions, "
        f"{len(table.edge_distance)} transitions; peak RSS {me:.0f} MB here, largest "
        f"worker {mem.worker_peak:.0f} MB (private {mem.worker_private:.0f} MB, the rest "
        f"the shared search), all processes' private memory at most {mem.total_private:.0f}"
        f" MB (targets <= 300 s, <= 2048 MB; {load()})"
    )
    print(line)
    return line


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--genes", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--skip-10x", action="store_true")
    ap.add_argument("--archive", action="store_true", help="only the archive figures (4.)")
    ap.add_argument("--skip-rate", action="store_true")
    ap.add_argument("--big", action="store_true")
    ap.add_argument("--big-frames", type=int, default=165_000)
    ap.add_argument("--big-only", action="store_true", help="only the big archive's build")
    args = ap.parse_args()

    lib = Library.default(cache_dir=tempfile.mkdtemp(prefix="iec-bench-"))
    ids = tr.default_motion_ids(lib)
    clips = tr.reference_clips(lib, ids)
    frames = sum(c.num_frames for c in clips)
    print(f"default group: {len(ids)} clips, {frames} frames at {1 / clips[0].frame_time:.0f} fps")
    if args.big_only:
        big_build(Path(tempfile.mkdtemp(prefix="iec-archive-")), ids, lib, args.big_frames)
        return
    if args.archive:
        archive_figures(args, lib, ids, frames)
        return

    _, _, single = table_time(ids, clips, pair_transitions=0)
    print(f"table, global threshold only (pair_transitions=0): {describe(single)}")
    dist1, total1, table = table_time(ids, clips)
    print(f"table (1x):  distances {dist1:.2f} s, total {total1:.2f} s -> {describe(table)}")
    if not args.skip_10x:
        big_ids = [f"{i}#{k}" for k in range(10) for i in ids]
        big = [c for _ in range(10) for c in clips]
        dist10, total10, big_table = table_time(big_ids, big)
        print(
            f"table (10x): distances {dist10:.2f} s, total {total10:.2f} s -> "
            f"{len(big_table)} sub-motions; growth x{dist10 / dist1:.0f} (distances), "
            f"x{total10 / total1:.0f} (total); quadratic would be x100"
        )

    # Seams of random genes, slerp (default) and the paper's Euler lerp.
    step = table.stride
    p99 = source_acceleration_p99(clips, step)
    ops = GenerateOps(table, 6)
    rng = np.random.default_rng(1)
    genes = [ops.random(rng) for _ in range(args.genes)]
    single_ops = GenerateOps(single, 6)
    single_rng = np.random.default_rng(1)
    single_genes = [single_ops.random(single_rng) for _ in range(args.genes)]
    print(f"mixing: {mixing(table, genes)} (global threshold only: {mixing(single, single_genes)})")
    for blend in ("slerp", "euler_lerp"):
        joiner = Joiner(table, clips, blend=blend)
        worst, count = 0.0, 0
        for g in genes:
            joined = joiner.build(g)
            acc = joint_accelerations(joined.motion, step).max(axis=1)
            for s0, s1 in joined.seams:
                worst = max(worst, float(acc[s0 - step : s1 + step].max()) / p99)
                count += 1
        print(f"seams ({blend}): worst of {count} = {worst:.2f} x the sources' 99th percentile")

    # One generation: rate, breed 8, build 8.
    session = GenerateSession(lib, {"gene_length": 6}, None, 3)
    session.candidates(0)
    times = []
    gen = 0
    for r in range(args.repeat):
        ratings = [int(x) for x in np.random.default_rng(r).integers(1, 6, 8)]
        t0 = time.perf_counter()
        gen = session.rate(gen, ratings)
        session.candidates(gen)
        times.append(time.perf_counter() - t0)
    print(
        f"breed + build 8 candidates (L=6): best {min(times) * 1e3:.1f} ms, "
        f"median {statistics.median(times) * 1e3:.1f} ms (target <= 50 ms)"
    )


if __name__ == "__main__":
    main()
