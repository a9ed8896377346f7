"""Wavelet bands (the paper's eq. 5.1-5.5): additivity, band count, boundaries, edits."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import pywt
from hypothesis import given, settings
from hypothesis import strategies as st
from mocap import MOCAP

from iec_motion import bvh
from iec_motion.engines import wavelets as wv


def random_walk(frames: int, channels: int, seed: int, scale: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return scale * np.cumsum(rng.normal(size=(frames, channels)), axis=0)


def jerk_energy(x: np.ndarray) -> float:
    return float(np.sum(np.diff(x, n=3, axis=0) ** 2))


@pytest.fixture(scope="module")
def real_channels() -> np.ndarray:
    """Root translation and unwrapped rotations of a real CMU walk (343 frames)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        motion = bvh.load(MOCAP / "cmu" / "mb" / "02_01.bvh")
    values = motion.values[1:].copy()  # frame 0 is the synthetic T-pose
    values[:, 3:] = np.rad2deg(np.unwrap(np.deg2rad(values[:, 3:]), axis=0))
    return values


# ------------------------------------------------------------------ eq. 5.1


@settings(max_examples=25, deadline=None)
@given(
    frames=st.integers(16, 700),
    seed=st.integers(0, 10_000),
    transform=st.sampled_from(wv.TRANSFORMS),
    wavelet=st.sampled_from(["haar", "db2", "sym4", "coif1"]),
)
def test_bands_add_up_to_the_signal(frames: int, seed: int, transform: str, wavelet: str) -> None:
    x = random_walk(frames, 3, seed, scale=50.0)  # values in the hundreds, like root paths
    boundary = "antireflect" if transform == "swt" else "symmetric"
    d = wv.decompose(x, wavelet, boundary, transform)
    assert d.details.shape == (d.levels, frames, 3)
    assert np.max(np.abs(d.coarse + d.details.sum(axis=0) - x)) < 1e-9


@pytest.mark.parametrize("boundary", wv.SWT_BOUNDARIES)
def test_every_swt_boundary_is_additive(boundary: str) -> None:
    x = random_walk(257, 4, 1, scale=100.0)
    d = wv.decompose(x, "db3", boundary, "swt")
    assert np.max(np.abs(d.coarse + d.details.sum(axis=0) - x)) < 1e-9


def test_swt_bands_are_pywavelets_mra_bands() -> None:
    # pywt's own SWT is periodic and needs 2^fb | frames; on such a signal ours must agree.
    x = random_walk(512, 3, 2)
    d = wv.decompose(x, "sym4", "periodization", "swt")
    ref = pywt.mra(x, "sym4", level=d.levels, axis=0, transform="swt")
    assert np.allclose(d.coarse, ref[0], atol=1e-9)
    for k in range(1, d.levels + 1):
        assert np.allclose(d.details[k - 1], ref[-k], atol=1e-9), k


@pytest.mark.parametrize("mode", ["symmetric", "periodization", "smooth"])
def test_dwt_bands_are_pywavelets_mra_bands(mode: str) -> None:
    x = random_walk(300, 2, 3)
    d = wv.decompose(x, "db4", mode, "dwt")
    ref = pywt.mra(x, "db4", level=d.levels, axis=0, transform="dwt", mode=mode)
    assert np.allclose(d.coarse, ref[0], atol=1e-9)
    for k in range(1, d.levels + 1):
        assert np.allclose(d.details[k - 1], ref[-k], atol=1e-9)


# ------------------------------------------------------------------ band count


@pytest.mark.parametrize(
    ("frames", "paper"), [(1, 0), (2, 1), (3, 1), (1000, 9), (1023, 9), (1024, 10), (4510, 12)]
)
def test_paper_band_count(frames: int, paper: int) -> None:
    assert wv.paper_band_count(frames) == paper
    assert 2**paper <= frames < 2 ** (paper + 1)


def test_band_count_is_capped_by_the_wavelet() -> None:
    assert wv.band_count(1000, "haar") == (9, 9)  # haar fits the paper's count
    assert wv.band_count(1000, "sym4") == (7, 9)  # an 8-tap filter allows 7 levels
    assert wv.band_count(1000, "sym4")[0] == pywt.dwt_max_level(1000, 8)
    d = wv.decompose(random_walk(1000, 1, 0), "sym4")
    assert (d.levels, d.paper_levels) == (7, 9)


# ------------------------------------------------------------------ boundaries


def trending(frames: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(frames, dtype=np.float64)
    trend = 0.2 * t  # a root walking 0.2 units a frame
    noise = np.random.default_rng(0).normal(0.0, 0.5, frames)
    return (trend + noise)[:, None], trend


def end_error(coarse: np.ndarray, trend: np.ndarray, n: int = 20) -> float:
    err = np.abs(coarse[:, 0] - trend)
    return float(max(err[:n].max(), err[-n:].max()))


def test_default_boundary_keeps_a_trend_at_the_ends() -> None:
    x, trend = trending()
    d = wv.decompose(x)  # swt, sym4, antireflect
    assert end_error(d.coarse, trend) < 2.5  # the noise alone is +-1.5
    middle = np.abs(d.coarse[100:-100, 0] - trend[100:-100]).max()
    assert middle < 1.0


def test_periodization_shifts_the_coarse_band_at_the_ends() -> None:
    x, trend = trending()
    periodic = wv.decompose(x, boundary="periodization")
    symmetric = wv.decompose(x, boundary="symmetric")
    default = wv.decompose(x)
    assert end_error(periodic.coarse, trend) > 50.0  # tens of units, as the issue says
    assert end_error(default.coarse, trend) < end_error(symmetric.coarse, trend)
    dwt_periodic = wv.decompose(x, transform="dwt", boundary="periodization")
    assert end_error(dwt_periodic.coarse, trend) > 50.0


# ------------------------------------------------------------------ eq. 5.4, 5.5


def test_weights_one_and_zero(real_channels: np.ndarray) -> None:
    for transform in wv.TRANSFORMS:
        d = wv.decompose(real_channels, transform=transform)
        assert np.max(np.abs(d.reconstruct(np.ones(d.levels)) - real_channels)) < 1e-9
        assert np.array_equal(d.reconstruct(np.zeros(d.levels)), d.coarse)


def test_one_band_weight_is_linear(real_channels: np.ndarray) -> None:
    d = wv.decompose(real_channels)
    weights = np.ones(d.levels)
    weights[2] = 0.3
    expected = real_channels + (0.3 - 1.0) * d.details[2]
    assert np.allclose(d.reconstruct(weights), expected, atol=1e-9)


@pytest.mark.parametrize("transform", wv.TRANSFORMS)
def test_high_frequency_energy_grows_with_the_weights(
    real_channels: np.ndarray, transform: str
) -> None:
    d = wv.decompose(real_channels, transform=transform)
    energies = [jerk_energy(d.reconstruct(np.full(d.levels, a))) for a in np.linspace(0, 2, 9)]
    assert np.all(np.diff(energies) > 0), energies


def test_high_frequency_energy_grows_with_one_band_weight(real_channels: np.ndarray) -> None:
    # Raising the finest band's weight alone. (Not so with the decimated dwt: its coarser
    # bands carry some aliased high frequency that L_1 partly cancels, so the jerk is
    # lowest near a_1 = 0.1, not 0.)
    d = wv.decompose(real_channels)
    fine = []
    for a in np.linspace(0, 2, 9):
        weights = np.ones(d.levels)
        weights[0] = a
        fine.append(jerk_energy(d.reconstruct(weights)))
    assert np.all(np.diff(fine) > 0), fine


def test_low_pass_series_gets_smoother_step_by_step(real_channels: np.ndarray) -> None:
    # The paper's figure 5.3: G_0, G_0 - L_1, G_0 - L_1 - L_2, ..., G_fb.
    d = wv.decompose(real_channels)
    series = wv.low_pass_series(d)
    assert len(series) == d.levels + 1
    assert np.allclose(series[0], real_channels, atol=1e-9)
    assert np.array_equal(series[-1], d.coarse)
    jerks = [jerk_energy(s) for s in series]
    assert np.all(np.diff(jerks) < 0), jerks
    assert jerks[-1] < 1e-3 * jerks[0]


def test_swt_coarse_band_is_smoother_than_the_paper_dwt(real_channels: np.ndarray) -> None:
    # Why swt is the default: the decimated transform's coarse band has kinks.
    swt = wv.decompose(real_channels, transform="swt")
    dwt = wv.decompose(real_channels, transform="dwt", boundary="symmetric")
    assert jerk_energy(swt.coarse) < 0.1 * jerk_energy(dwt.coarse)


# ------------------------------------------------------------------ errors


def test_bad_options_are_named() -> None:
    x = random_walk(200, 2, 0)
    with pytest.raises(ValueError, match="wavelet must be a discrete"):
        wv.decompose(x, wavelet="nope")
    with pytest.raises(ValueError, match="orthogonal"):
        wv.decompose(x, wavelet="bior2.2", transform="swt")
    wv.decompose(x, wavelet="bior2.2", transform="dwt", boundary="symmetric")  # fine
    with pytest.raises(ValueError, match="boundary mode for the swt"):
        wv.decompose(x, boundary="smooth")
    with pytest.raises(ValueError, match="transform must be"):
        wv.decompose(x, transform="cwt")
    with pytest.raises(ValueError, match="too few"):
        wv.decompose(random_walk(10, 1, 0), wavelet="sym4")
    with pytest.raises(ValueError, match="levels must be"):
        wv.decompose(x, levels=40)
    with pytest.raises(ValueError, match="NaN"):
        wv.decompose(np.array([0.0, np.nan] * 50))
    d = wv.decompose(x)
    with pytest.raises(ValueError, match="band weights"):
        d.reconstruct(np.ones(d.levels + 1))
