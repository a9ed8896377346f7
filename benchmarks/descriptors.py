"""Descriptor quality: nearest-neighbour precision on labelled windows of the shared clips.

    python benchmarks/descriptors.py [--window 2] [--hop 1] [--no-variants]
        [--sets shared one-skeleton styles styles-one-walker]

Compares, on the same entries, these spaces:

- trivial: mean speed of the five end nodes + their mean position from the hips in the
  body frame, z-scored, Euclidean (the issue's "mean joint speed plus mean pose");
- lma-raw: the paper's 18 features, raw cosine;
- lma: the 18 features, log-z-scored, profile correlation (retrieve's `log-zscore`);
- motion-z: our descriptor (engines/descriptors.py), log + z-score, cosine;
- motion-whiten: our descriptor whitened as a whole (retrieve's scaling before the blocks);
- motion: our descriptor, each family of statistics whitened on its own with an equal
  share of the cosine (what retrieve searches with).

Sets (benchmarks/labelled.py):

- shared: windows of the shared clips labelled by action, plus mirrored and 0.8x / 1.25x
  time-warped variants; style within walking by who / how;
- one-skeleton: the same, every clip first given one skeleton's limb proportions;
- styles: each base walk re-performed in eight styles (posture, tempo, stride, arm swing),
  labelled by style, neighbours only from other walkers;
- styles-one-walker: six takes of every style of one walk, neighbours from other takes,
  per base walk (an archive of one actor), averaged over the five base walks.

Prints P@1 and P@5 by action (neighbours from the query's own clip and its variants are
excluded), the same for style within walking, and for the shared set the share of
mirrored / warped queries whose nearest neighbour (own clip allowed, same variant
excluded) is the same moment of the same clip: how well a descriptor sees through
handedness and tempo.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server_py"))

import labelled  # noqa: E402

from iec_motion.engines import descriptors, laban, retrieve_index  # noqa: E402


def spaces(data: labelled.LabelledSet) -> dict[str, np.ndarray]:
    """name -> (E, D) vectors compared by cosine (unit rows) or, for trivial, Euclidean."""
    t0 = time.perf_counter()
    rich = labelled.raw_matrix(data, descriptors.range_descriptors)
    t_rich = time.perf_counter() - t0
    lma = labelled.raw_matrix(data, lambda t, r: laban.range_features(t.lma, r))
    triv = labelled.raw_matrix(data, descriptors.trivial)
    z = (triv - triv.mean(axis=0)) / np.maximum(triv.std(axis=0), 1e-9)
    print(f"{len(data)} entries; motion descriptors in {t_rich:.1f} s")
    return {
        "trivial": z,
        "lma-raw": retrieve_index.Normaliser(lma, "raw")(lma),
        "lma": retrieve_index.Normaliser(lma, "log-zscore")(lma),
        "motion-z": descriptors.Scaler(rich, descriptors.DIM_POSITIVE, whiten=False)(rich),
        "motion-whiten": descriptors.Scaler(rich, descriptors.DIM_POSITIVE)(rich),
        "motion": descriptors.Scaler(rich, descriptors.DIM_POSITIVE, blocks=descriptors.DIM_BLOCK)(
            rich
        ),
    }


def variant_recall(vectors: np.ndarray, data: labelled.LabelledSet, metric: str) -> float:
    """Share of variant queries whose nearest entry of another variant is an overlapping
    window of the same source clip (mirrored / warped copies recognised)."""
    x = vectors
    sims = x @ x.T if metric == "cosine" else -((x[:, None] - x[None]) ** 2).sum(-1)
    src = np.asarray(data.source)
    var = np.asarray(data.variant)
    # Window midpoints in the original clip's seconds (warped clips play faster).
    speed = np.array([float(v[1:]) if v.startswith("x") else 1.0 for v in var])
    ft = np.array([data.clips[k].frame_time for k in data.clip_of])
    mid = data.ranges.mean(axis=1) * ft * speed
    hits = total = 0
    for q in np.flatnonzero(var != "original"):
        allowed = var == "original"
        s = np.where(allowed, sims[q], -np.inf)
        best = int(np.argmax(s))
        total += 1
        hits += int(src[best] == src[q] and abs(mid[best] - mid[q]) <= 1.0)
    return hits / max(total, 1)


def per_walker(vec: np.ndarray, data: labelled.LabelledSet, metric: str) -> dict[int, float]:
    """Style precision within each base walk's takes (styles-one-walker), averaged."""
    var = np.asarray(data.variant)
    out: dict[int, list[float]] = {1: [], 5: []}
    for base in labelled.STYLE_BASES:
        sel = np.flatnonzero(var == base)
        if not len(sel):
            continue
        p = labelled.precision(
            vec[sel], [data.style[i] for i in sel], [data.source[i] for i in sel], metric=metric
        )
        for k in out:
            out[k].append(p[k])
    return {k: float(np.mean(v)) for k, v in out.items()}


SETS = ("shared", "one-skeleton", "styles", "styles-one-walker")


def build_set(name: str, args: argparse.Namespace) -> labelled.LabelledSet:
    variants = dict(warps=() if args.no_variants else (0.8, 1.25), mirror=not args.no_variants)
    if name == "shared":
        return labelled.build(args.mocap, window=args.window, hop=args.hop, **variants)
    if name == "one-skeleton":
        return labelled.build_one_skeleton(args.mocap, window=args.window, hop=args.hop, **variants)
    takes = 6 if name == "styles-one-walker" else 1
    return labelled.build_styles(args.mocap, takes=takes, window=args.window, hop=args.hop)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--window", type=float, default=2.0)
    p.add_argument("--hop", type=float, default=1.0)
    p.add_argument("--no-variants", action="store_true")
    p.add_argument("--mocap", type=Path, default=labelled.MOCAP)
    p.add_argument("--sets", nargs="+", choices=SETS, default=list(SETS))
    args = p.parse_args()
    for set_name in args.sets:
        data = build_set(set_name, args)
        styles_only = set_name.startswith("styles")
        print(f"\n== {set_name}")
        walking = [a == "walk" for a in data.action]
        print(
            f"{'space':13} {'act P@1':>8} {'act P@5':>8} {'style P@1':>9} {'style P@5':>9} "
            f"{'variants':>8}"
        )
        results = {}
        for name, vec in spaces(data).items():
            metric = "euclidean" if name == "trivial" else "cosine"
            if styles_only:
                act = {1: float("nan"), 5: float("nan")}
            else:
                act = labelled.precision(vec, data.action, data.source, metric=metric)
            if set_name == "styles-one-walker":
                sty = per_walker(vec, data, metric)
            else:
                sty = labelled.precision(vec, data.style, data.source, metric=metric, only=walking)
            var = (
                variant_recall(vec, data, metric)
                if set_name == "shared" and not args.no_variants
                else float("nan")
            )
            results[name] = (act, sty)
            print(
                f"{name:13} {act[1]:8.3f} {act[5]:8.3f} {sty[1]:9.3f} {sty[5]:9.3f} {var:8.3f}",
                flush=True,
            )
        (a0, s0), (a1, s1) = results["trivial"], results["motion"]
        verdict = [
            f"{what} P@{k} {ours[k] - base[k]:+.3f}"
            for what, ours, base in (("action", a1, a0), ("style", s1, s0))
            if not (styles_only and what == "action")
            for k in (1, 5)
        ]
        ahead = all(
            ours[k] > base[k]
            for what, ours, base in (("action", a1, a0), ("style", s1, s0))
            if not (styles_only and what == "action")
            for k in (1, 5)
        )
        print(f"motion vs trivial: {', '.join(verdict)} ({'better' if ahead else 'NOT BETTER'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
