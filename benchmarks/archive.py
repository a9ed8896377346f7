"""A synthetic motion archive made from the bundled clips, for benchmarks anyone can rerun.

Each archive clip is a variant of one source clip of the package's default library
(server_py/iec_motion/data, the shared CMU and FAIR captures): optionally mirrored
(left and right swapped), time-warped (a random overall speed and a smooth speed
wobble), cut to a random span, and resampled to 30 fps. Everything flows from `seed`:
clip i depends only on (seed, i) and the sources, so a larger archive extends a smaller
one. The clips are written as BVH files into a folder (with a manifest.json the library
reads, and labels.json), so the folder can be served as a library:

    python benchmarks/archive.py OUT_DIR [--clips 2000] [--frames 165000] [--seed 0] [--at-least]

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
import re
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "server_py") not in sys.path:
    sys.path.insert(0, str(ROOT / "server_py"))

from iec_motion import bvh, rotations  # noqa: E402
from iec_motion.library import DEFAULT_DATA_DIR, Library  # noqa: E402
from iec_motion.motion import Motion  # noqa: E402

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
) -> list[ClipLabel]:
    """Write `clips` variants into `folder` (BVH files, manifest.json, labels.json) and
    return their labels. frames: the archive's total frames at 30 fps (about; each clip
    gets 0.5x to 1.5x the mean, clamped to what its source can give); None: clips of
    about MEAN_CLIP_S seconds. at_least: more clips (numbered on, the same mean) until
    the total reaches `frames` (short sources give less than the mean asks). sources:
    library ids to draw from (default: every clip of the bundled library), taken in
    turn."""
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
        clip, how = variant(entry.motion, rng, want)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--clips", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--at-least", action="store_true", help="add clips until --frames")
    args = ap.parse_args()
    labels = build(
        args.folder, clips=args.clips, frames=args.frames, seed=args.seed, at_least=args.at_least
    )
    total = sum(x.frames for x in labels)
    print(f"{len(labels)} clips, {total} frames at {FPS:.0f} fps in {args.folder}")


if __name__ == "__main__":
    main()
