"""Descriptor quality: nearest-neighbour precision on labelled windows of the shared clips.

    python benchmarks/descriptors.py [--window 2] [--hop 1] [--no-variants]

Compares, on the same entries (benchmarks/labelled.py: windows of the shared clips,
labelled by action, plus mirrored and 0.8x / 1.25x time-warped variants):

- trivial: mean speed of the five end nodes + their mean position from the hips in the
  body frame, z-scored, Euclidean (the issue's "mean joint speed plus mean pose");
- lma-raw: the paper's 18 features, raw cosine;
- lma: the 18 features, log-z-scored, profile correlation (retrieve's `log-zscore`);
- motion-z: our descriptor (engines/descriptors.py), log + z-score, cosine;
- motion: our descriptor with the library-learned whitening (the default).

Prints P@1 and P@5 by action (neighbours from the query's own clip and its variants are
excluded), the same for style within walking, and the share of mirrored / warped queries
whose nearest neighbour (own clip allowed, same variant excluded) is the same moment of
the same clip: how well a descriptor sees through handedness and tempo.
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

from iec_motion.engines import descriptors, laban, retrieve  # noqa: E402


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
        "lma-raw": retrieve.Normaliser(lma, "raw")(lma),
        "lma": retrieve.Normaliser(lma, "log-zscore")(lma),
        "motion-z": descriptors.Scaler(rich, descriptors.DIM_POSITIVE, whiten=False)(rich),
        "motion": descriptors.Scaler(rich, descriptors.DIM_POSITIVE)(rich),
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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--window", type=float, default=2.0)
    p.add_argument("--hop", type=float, default=1.0)
    p.add_argument("--no-variants", action="store_true")
    p.add_argument("--mocap", type=Path, default=labelled.MOCAP)
    args = p.parse_args()
    data = labelled.build(
        args.mocap,
        window=args.window,
        hop=args.hop,
        warps=() if args.no_variants else (0.8, 1.25),
        mirror=not args.no_variants,
    )
    walking = [a == "walk" for a in data.action]
    print(
        f"{'space':9} {'act P@1':>8} {'act P@5':>8} {'style P@1':>9} {'style P@5':>9} "
        f"{'variants':>8}"
    )
    results = {}
    for name, vec in spaces(data).items():
        metric = "euclidean" if name == "trivial" else "cosine"
        act = labelled.precision(vec, data.action, data.source, metric=metric)
        sty = labelled.precision(vec, data.style, data.source, metric=metric, only=walking)
        var = variant_recall(vec, data, metric) if not args.no_variants else float("nan")
        results[name] = act
        print(
            f"{name:9} {act[1]:8.3f} {act[5]:8.3f} {sty[1]:9.3f} {sty[5]:9.3f} {var:8.3f}",
            flush=True,
        )
    base = results["trivial"]
    ours = results["motion"]
    print(
        f"motion vs trivial: P@1 {ours[1] - base[1]:+.3f}, P@5 {ours[5] - base[5]:+.3f} "
        f"({'better' if ours[1] > base[1] and ours[5] > base[5] else 'NOT BETTER'})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
