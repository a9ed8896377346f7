"""Labelled archives for the label rater: contents x styles, made from the bundled clips.

A clip's labels are its content and its style. Contents are what is performed: the
source clips of the package's default library (server_py/iec_motion/data, the freely
licensed CMU and FAIR captures), grouped by action as their own descriptions say
(benchmarks/labelled.py LABELS: walk, jump, run, ...). Styles are measured, visible
transformations of the local joint rotations, applied to a take:

- tempo: played 0.7x ("slow") or 1.4x ("fast") as fast;
- lean: the spine turned 20 degrees forward at the pelvis (about the hip line);
- swing: the arms' rotations twice as far from their mean over the clip;
- stride: the legs' rotations 1.6 times as far from their mean;
- stiff: every joint's rotations half as far from their mean;
- crouch: the legs bent (thighs forward 25 degrees, knees back 50, ankles forward 25)
  and the root lowered by what that shortens the legs;
- neutral: none; the diverse archive also combines two of them ("slow+lean").

A take is a random cut of a random source clip of the content, mirrored half the time
and played at 0.92-1.08x (smaller than the tempo styles' change, so tempo stays
visible), resampled to 30 fps. Everything flows from `seed`: clip i depends only on
(seed, i) and the sources.

- "many": many takes a class (default 2,200 clips: 7 contents x 7 styles, about 45 takes
  each, chance of a class about 2 %).
- "diverse": the 15 source clips each their own content x 14 styles, one take of a
  class, about 60 % of the classes present (about 126 clips).

The folder gets BVH files, a manifest.json the library reads, and labels.json
({motion id: [content, style]}, the label rater's file):

    python benchmarks/labelled_archive.py OUT_DIR [--kind many|diverse] [--clips N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "server_py") not in sys.path:
    sys.path.insert(0, str(ROOT / "server_py"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import archive  # noqa: E402
import labelled  # noqa: E402

from iec_motion import bvh, rotations  # noqa: E402
from iec_motion.engines import laban  # noqa: E402
from iec_motion.library import DEFAULT_DATA_DIR, Library  # noqa: E402
from iec_motion.motion import Motion  # noqa: E402

__all__ = ["STYLES", "build", "crouched", "styled"]

FPS = 30.0
TAKE_SPEED = (0.92, 1.08)
CLIP_S = (3.0, 5.0)
#: style -> transformations (name, amount), applied in order.
STYLES: dict[str, tuple[tuple[str, float], ...]] = {
    "neutral": (),
    "slow": (("tempo", 0.7),),
    "fast": (("tempo", 1.4),),
    "lean": (("lean", 20.0),),
    "swing": (("arms", 2.0),),
    "stride": (("legs", 1.6),),
    "stiff": (("all", 0.5),),
    "crouch": (("crouch", 25.0),),
}
MANY_STYLES = ("neutral", "slow", "fast", "lean", "swing", "stiff", "crouch")
COMBOS = (
    ("slow", "lean"),
    ("fast", "swing"),
    ("stiff", "lean"),
    ("stride", "swing"),
    ("slow", "stiff"),
    ("fast", "stride"),
    ("crouch", "swing"),
)


# ------------------------------------------------------------------ body parts


def _world_rotations(q: np.ndarray, parents: np.ndarray) -> np.ndarray:
    out = q.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            out[:, j] = rotations.quat_mul(out[:, p], q[:, j])
    return out


def _amplify(q: np.ndarray, joints: np.ndarray, factor: float) -> np.ndarray:
    """Each joint's rotation `factor` times as far from its mean over the clip."""
    out = q.copy()
    for j in joints:
        r = rotations.make_continuous(q[:, j], axis=0)
        mean = rotations.quat_normalize(r.mean(axis=0))
        rel = rotations.quat_log(rotations.quat_mul(rotations.quat_inv(mean), r))
        out[:, j] = rotations.quat_mul(mean, rotations.quat_exp(factor * rel))
    return out


def _turn_about_hip_line(
    q: np.ndarray, parents: np.ndarray, joint: int, deg: float, side: np.ndarray
) -> np.ndarray:
    """The joint's local rotation turned by `deg` about the body's sideways axis (world,
    (F, 3)) as seen in its parent's frame: the subtree below turns about that axis."""
    world = _world_rotations(q, parents)
    p = int(parents[joint])
    axis = rotations.quat_rotate(rotations.quat_inv(world[:, p]), side) if p >= 0 else side
    turn = rotations.quat_exp(np.radians(deg) * axis)
    out = q.copy()
    out[:, joint] = rotations.quat_mul(turn, q[:, joint])
    return out


def _sideways(motion: Motion, nodes: laban.EndNodes) -> np.ndarray:
    """(F, 3) the body's sideways axis: the hip line, horizontal (laban.hip_frame)."""
    p = motion.positions()
    side, _ = laban.hip_frame(p[:, nodes.left_hip], p[:, nodes.right_hip], 1)
    return side


def _forward_sign(motion: Motion, joint: int, probe: int, side: np.ndarray) -> float:
    """+1 or -1: the turn of `joint` about `side` that takes `probe` (a joint below it)
    forward, measured: the facing axis is side x up (laban.hip_frame's)."""
    base = motion.positions()
    q = motion.local_rotations()
    par = np.asarray(motion.parents, dtype=np.int64)
    trial = motion.with_pose(_turn_about_hip_line(q, par, joint, 10.0, side))
    moved = trial.positions()[:, probe] - base[:, probe]
    facing = np.cross(side, np.array([0.0, 1.0, 0.0]))
    return 1.0 if float(np.mean(np.sum(moved * facing, axis=1))) >= 0 else -1.0


def styled(motion: Motion, style: str, nodes: laban.EndNodes | None = None) -> Motion:
    """The motion in `style` (STYLES; "a+b" applies both). nodes: its end nodes (found
    on its source clip: a short cut can hide which chains are limbs)."""
    steps = [s for part in style.split("+") for s in STYLES[part]]
    nodes = nodes or laban.end_nodes(motion)
    par = np.asarray(motion.parents, dtype=np.int64)
    tempo = 1.0
    for name, amount in steps:
        q = motion.local_rotations()
        t = motion.local_translations()
        if name == "tempo":
            tempo *= amount
            continue
        if name in ("arms", "legs", "all"):
            if name == "all":
                joints = np.arange(1, motion.num_joints)
            else:
                tops = (
                    (nodes.left_hand, nodes.right_hand)
                    if name == "arms"
                    else (
                        nodes.left_foot,
                        nodes.right_foot,
                    )
                )
                base = nodes.chest if name == "arms" else nodes.pelvis
                joints = np.concatenate(
                    [labelled.subtree(par, labelled.chain(par, base, k)[0]) for k in tops]
                )
            motion = motion.with_pose(_amplify(q, joints, amount), t)
        elif name == "lean":
            side = _sideways(motion, nodes)
            spine = labelled.chain(par, nodes.pelvis, nodes.chest)[0]
            sign = _forward_sign(motion, spine, nodes.head, side)
            motion = motion.with_pose(_turn_about_hip_line(q, par, spine, sign * amount, side), t)
        elif name == "crouch":
            motion = crouched(motion, nodes, amount)
    if tempo != 1.0:
        span = (motion.num_frames - 1) * motion.frame_time
        motion = archive.time_warp(motion, np.arange(0.0, span, tempo / FPS), 1.0 / FPS)
    return motion


def crouched(motion: Motion, nodes: laban.EndNodes, deg: float) -> Motion:
    """Thighs forward `deg`, knees back 2 deg, ankles forward `deg`, root lowered by the
    legs' shortening (so the feet stay near the floor)."""
    par = np.asarray(motion.parents, dtype=np.int64)
    side = _sideways(motion, nodes)
    before = motion.positions()
    q = motion.local_rotations()
    t = motion.local_translations()
    for foot in (nodes.left_foot, nodes.right_foot):
        chain = labelled.chain(par, nodes.pelvis, foot)
        if len(chain) < 3:
            continue
        hip, knee, ankle = chain[-3], chain[-2], chain[-1]
        sign = _forward_sign(motion, hip, foot, side)
        for joint, amount in ((hip, deg), (knee, -2.0 * deg), (ankle, deg)):
            q = _turn_about_hip_line(q, par, joint, sign * amount, side)
            motion = motion.with_pose(q, t)
    after = motion.positions()

    def low(p: np.ndarray) -> np.ndarray:  # the lower foot's height, frame by frame
        return np.minimum(p[:, nodes.left_foot, 1], p[:, nodes.right_foot, 1])

    lift = float(np.median(low(after) - low(before)))
    root = int(np.flatnonzero(par < 0)[0])
    t = motion.local_translations()
    t[:, root, 1] -= lift  # bent legs lift the feet: lower the root as much
    return motion.with_pose(motion.local_rotations(), t)


# ------------------------------------------------------------------ the archives


def _content(entry_id: str) -> str:
    return labelled.LABELS.get(f"{entry_id}.bvh", (entry_id.split("/")[-1], ""))[0]


def _take(source: Motion, rng: np.random.Generator) -> Motion:
    speed = float(rng.uniform(*TAKE_SPEED))
    span = (source.num_frames - 1) * source.frame_time
    length = min(float(rng.uniform(*CLIP_S)) * speed, span)
    start = float(rng.uniform(0.0, max(span - length, 0.0)))
    clip = archive.time_warp(source, start + np.arange(0.0, length, speed / FPS), 1.0 / FPS)
    return archive.mirror(clip) if rng.random() < 0.5 else clip


def build(
    folder: str | Path, kind: str = "many", *, clips: int | None = None, seed: int = 0
) -> dict[str, list[str]]:
    """Write the archive into `folder`; return its labels {motion id: [content, style]}."""
    lib = Library(DEFAULT_DATA_DIR)
    nodes = {}
    for e in lib.entries:
        if e.motion.num_frames >= archive.MIN_FRAMES:
            try:
                nodes[e.id] = laban.end_nodes(e.motion)
            except laban.EndNodeError:
                continue  # not a humanoid the styles understand
    sources = sorted(nodes)
    plan: list[tuple[str, str, str]] = []  # (source, content, style)
    if kind == "many":
        by_content: dict[str, list[str]] = {}
        for s in sources:
            by_content.setdefault(_content(s), []).append(s)
        classes = [(c, st) for c in sorted(by_content) for st in MANY_STYLES]
        for i in range(clips or 2200):
            rng = np.random.default_rng([seed, 1, i])
            content, style = classes[i % len(classes)]
            src = by_content[content][int(rng.integers(len(by_content[content])))]
            plan.append((src, content, style))
    elif kind == "diverse":
        styles = [*MANY_STYLES, *("+".join(c) for c in COMBOS)]
        rng = np.random.default_rng([seed, 2])
        for s in sources:
            for st in styles:
                if rng.random() < 0.6:
                    plan.append((s, s.split("/")[-1], st))
        if clips:
            plan = plan[:clips]
    else:
        raise ValueError(f"kind must be 'many' or 'diverse', got {kind!r}")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    labels: dict[str, list[str]] = {}
    manifest: dict[str, dict[str, object]] = {}
    for i, (src, content, style) in enumerate(plan):
        rng = np.random.default_rng([seed, 3, i])
        entry = lib.get(src)
        motion = styled(_take(entry.motion, rng), style, nodes[src])
        name = f"{i:05d}_{content}_{style.replace('+', '-')}"
        bvh.dump(motion.with_values(motion.values, name=name), out / f"{name}.bvh", precision=6)
        labels[name] = [content, style]
        manifest[name] = {
            "file": f"{name}.bvh",
            "description": f"{content} in style {style} (a take of {src})",
            "source": f"synthetic variant of {src}",
            "licence": entry.licence,
            "tpose_frame0": False,
        }
    (out / "manifest.json").write_text(json.dumps({"version": 1, "clips": manifest}, indent=1))
    (out / "labels.json").write_text(json.dumps(labels, indent=1))
    return labels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder")
    ap.add_argument("--kind", choices=("many", "diverse"), default="many")
    ap.add_argument("--clips", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    labels = build(args.folder, args.kind, clips=args.clips, seed=args.seed)
    classes = {tuple(v) for v in labels.values()}
    print(f"{len(labels)} clips, {len(classes)} classes in {args.folder}")


if __name__ == "__main__":
    main()
