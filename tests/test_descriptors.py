"""The motion descriptor: layout, scaling, and that it beats a trivial descriptor."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from mocap import MOCAP, needs_mocap

from iec_motion.engines import descriptors, laban

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def test_layout_covers_every_lma_group() -> None:
    assert len(descriptors.DIM_NAMES) == descriptors.NUM_DIMS == len(descriptors.DIM_GROUP)
    assert set(descriptors.DIM_GROUP.tolist()) == set(range(len(laban.FEATURE_NAMES)))
    for name, g in zip(descriptors.DIM_NAMES, descriptors.DIM_GROUP, strict=True):
        assert name.split(".")[0] == laban.FEATURE_NAMES[g]
    # the LMA features themselves are in the descriptor, three per group
    lma = [i for i, n in enumerate(descriptors.DIM_NAMES) if n.endswith(".lma")]
    assert descriptors.DIM_GROUP[lma].tolist() == list(range(18))


def test_scaler_shrinks_small_libraries_and_whitens_large_ones() -> None:
    rng = np.random.default_rng(3)
    base = rng.normal(size=(400, 3))
    # 12 statistics, 4 copies of each of 3 underlying factors: whitening counts each once
    raw = np.exp(np.repeat(base, 4, axis=1) + 0.05 * rng.normal(size=(400, 12)))
    big = descriptors.Scaler(raw)
    assert descriptors.MIN_SHRINKAGE <= big.shrinkage < 1
    x = big.features(raw)
    z = (np.log(raw + big.offset) - big.mean) / big.std

    # the correlated copies are squeezed: the whitened covariance is closer to a multiple
    # of the identity than the z-scores' covariance
    def spread(c: np.ndarray) -> float:
        e = np.linalg.eigvalsh(c)
        return float(e.max() / e.min())

    assert spread(np.cov(x, rowvar=False)) < spread(np.cov(z, rowvar=False)) / 4
    unit = big(raw)
    np.testing.assert_allclose(np.linalg.norm(unit, axis=1), 1.0, rtol=1e-5)
    small = descriptors.Scaler(np.exp(rng.normal(size=(5, 12))))
    assert small.shrinkage > 0.6  # five samples say nothing about 12x12 correlations
    with pytest.raises(ValueError, match="at least one"):
        descriptors.Scaler(np.zeros((0, 4)))


def _default(rich: np.ndarray) -> np.ndarray:
    return descriptors.Scaler(rich, descriptors.DIM_POSITIVE, blocks=descriptors.DIM_BLOCK)(rich)


def _trivial(data: object) -> np.ndarray:
    import labelled

    assert isinstance(data, labelled.LabelledSet)
    triv = labelled.raw_matrix(data, descriptors.trivial)
    return (triv - triv.mean(axis=0)) / np.maximum(triv.std(axis=0), 1e-9)


@needs_mocap
def test_default_descriptor_beats_the_trivial_one() -> None:
    import labelled

    data = labelled.build(MOCAP, window=2.0, hop=2.0, warps=(1.25,), mirror=True)
    assert len({a for a in data.action}) >= 7 and len(data) > 150
    ours = _default(labelled.raw_matrix(data, descriptors.range_descriptors))
    triv = _trivial(data)
    p_ours = labelled.precision(ours, data.action, data.source)
    p_triv = labelled.precision(triv, data.action, data.source, metric="euclidean")
    assert p_ours[1] > p_triv[1] + 0.1, (p_ours, p_triv)
    assert p_ours[5] > p_triv[5] + 0.1, (p_ours, p_triv)


@needs_mocap
def test_default_descriptor_tells_walking_styles_apart_better_than_the_trivial_one() -> None:
    """Styles of walking where the skeleton cannot tell (benchmarks/labelled.py
    build_styles: every walker in every style), by style against other walkers."""
    import labelled

    data = labelled.build_styles(MOCAP, hop=2.0)
    assert len(set(data.style)) == len(labelled.STYLES) and len(data) > 80
    ours = _default(labelled.raw_matrix(data, descriptors.range_descriptors))
    p_ours = labelled.precision(ours, data.style, data.source)
    p_triv = labelled.precision(_trivial(data), data.style, data.source, metric="euclidean")
    assert p_ours[1] > p_triv[1] + 0.1, (p_ours, p_triv)
    assert p_ours[5] > p_triv[5] + 0.1, (p_ours, p_triv)


def test_blocks_get_equal_shares() -> None:
    """Whatever their number of statistics, the families weigh the same on average."""
    rng = np.random.default_rng(4)
    blocks = np.array([0] * 20 + [1] * 4 + [2] * 2)
    raw = np.exp(rng.normal(size=(300, len(blocks))))
    x = descriptors.Scaler(raw, blocks=blocks).features(raw)
    shares = [float((x[:, blocks == b] ** 2).sum(axis=1).mean()) for b in range(3)]
    np.testing.assert_allclose(shares, shares[0], rtol=0.05)
    assert set(descriptors.DIM_BLOCK.tolist()) == set(range(len(descriptors.BLOCK_NAMES)))


@needs_mocap
def test_mirrored_and_warped_copies_are_near() -> None:
    """A clip's mirror image and its 1.25x copy are nearer to it than other actions are."""
    import labelled

    clips = {c.name: c for c in labelled.load_clips(MOCAP)}
    walk = clips["cmu/mb/02_01.bvh"]
    others = [clips[n] for n in ("fair/wave_hello.bvh", "cmu/max/jumping_jacks_30fps.bvh")]

    def whole(c: labelled.Clip) -> np.ndarray:
        t = descriptors.frame_terms(c.positions, c.frame_time, c.nodes, c.height)
        return descriptors.range_descriptors(t, np.array([[0, t.num_frames]]))[0]

    rows = np.array(
        [whole(walk), whole(labelled.mirrored(walk)), whole(labelled.warped(walk, 1.25))]
        + [whole(c) for c in others]
    )
    unit = descriptors.Scaler(rows, descriptors.DIM_POSITIVE, whiten=False)(rows)
    sims = unit @ unit[0]
    assert min(sims[1], sims[2]) > max(sims[3:])
