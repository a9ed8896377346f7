"""Wavelet frequency bands of motion channels (the paper's section 5), as pure functions.

A signal (frames, channels) is split into additive bands, eq. 5.1:

    G_0 = G_fb + sum_{k=1..fb} L_k

where G_fb is the smoothest (approximation) band and L_1 the finest detail band. Editing
weights the detail bands, eq. 5.4/5.5: G'_0 = G_fb + sum_k a_k L_k.

Two transforms:

- "dwt": the paper's decimated transform (eq. 5.2/5.3), `pywt.mra(transform="dwt")`, with
  PyWavelets' own boundary modes. Its bands alias (they are not shift invariant), so a
  weighted sum shows small kinks; G_fb of a smooth signal is visibly bumpy.
- "swt" (our default): the undecimated (stationary) transform, the same bands
  `pywt.mra(transform="swt")` gives, computed as zero-phase FFT filters on a padded copy
  of the signal. pywt's SWT needs a length divisible by 2^fb and wraps around at the ends
  (periodic), so we pad the signal ourselves with the chosen boundary mode, by at least
  the support of the deepest band's filter, and cut the bands back. It is also ~50x
  faster than pywt.mra's SWT for 96 channels (one FFT, one inverse FFT per band).

Boundary: the default "antireflect" (odd reflection about the end sample) continues a
trend through the ends, so the coarse band of a walking root or a turning heading stays
on the trend; "symmetric" (even reflection) flattens every band's slope to zero at the
ends (a ramp's G_fb bends off by slope x support / 4); "periodization" joins the end to
the start and shifts a trending signal's coarse band by tens of units there. See
docs/edit.md for the measured figures.

Exact additivity: the approximations A_j are computed and the details are taken as the
differences L_j = A_{j-1} - A_j with A_0 = G_0, so eq. 5.1 holds to rounding, whatever the
filters' own precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pywt

from ..errors import InvalidArgument

TRANSFORMS = ("swt", "dwt")
DWT_BOUNDARIES = tuple(pywt.Modes.modes)
# Padding modes we can apply ourselves before the (circular) undecimated transform.
_SWT_PADDING: dict[str, tuple[str, dict[str, str]]] = {
    "antireflect": ("reflect", {"reflect_type": "odd"}),
    "symmetric": ("symmetric", {}),
    "reflect": ("reflect", {}),
    "constant": ("edge", {}),
    "zero": ("constant", {}),
    "periodic": ("wrap", {}),
    "periodization": ("wrap", {}),
}
SWT_BOUNDARIES = tuple(_SWT_PADDING)

DEFAULT_WAVELET = "sym4"
DEFAULT_BOUNDARY = "antireflect"
DEFAULT_TRANSFORM = "swt"


class WaveletOptionError(InvalidArgument):
    """A wavelet, boundary mode, transform or level that cannot be used."""


@dataclass(frozen=True)
class Decomposition:
    """Bands of a (frames, channels) signal. details[k-1] is L_k (finest first)."""

    coarse: np.ndarray  # (F, C): G_fb
    details: np.ndarray  # (fb, F, C): L_1 .. L_fb
    wavelet: str
    boundary: str
    transform: str
    paper_levels: int  # fb by the paper's rule, before the wavelet's cap

    @property
    def levels(self) -> int:
        return int(self.details.shape[0])

    @property
    def frames(self) -> int:
        return int(self.coarse.shape[0])

    def reconstruct(self, weights: np.ndarray) -> np.ndarray:
        """G'_0 = G_fb + sum_k a_k L_k (eq. 5.4, 5.5); weights are a_1 .. a_fb."""
        return reconstruct(self, weights)


def paper_band_count(frames: int) -> int:
    """fb with 2^fb <= frames < 2^(fb+1) (the paper's rule)."""
    if frames < 1:
        raise WaveletOptionError(f"a motion needs at least one frame, got {frames}")
    return int(frames).bit_length() - 1


def check_wavelet(name: str, transform: str = DEFAULT_TRANSFORM) -> pywt.Wavelet:
    if transform not in TRANSFORMS:
        raise WaveletOptionError(f"transform must be one of {TRANSFORMS}, got {transform!r}")
    if not isinstance(name, str) or name not in pywt.wavelist(kind="discrete"):
        raise WaveletOptionError(
            f"wavelet must be a discrete PyWavelets wavelet such as 'sym4', 'db4', 'coif2' "
            f"or 'haar' (see pywt.wavelist(kind='discrete')), got {name!r}"
        )
    wavelet = pywt.Wavelet(name)
    if transform == "swt" and not wavelet.orthogonal:
        raise WaveletOptionError(
            f"the swt transform needs an orthogonal wavelet (haar, dbN, symN, coifN); "
            f"{name!r} is not: use transform='dwt' for it"
        )
    return wavelet


def check_boundary(boundary: str, transform: str = DEFAULT_TRANSFORM) -> str:
    allowed = SWT_BOUNDARIES if transform == "swt" else DWT_BOUNDARIES
    if boundary not in allowed:
        raise WaveletOptionError(
            f"boundary mode for the {transform} transform must be one of {allowed}, "
            f"got {boundary!r}"
        )
    return boundary


def band_count(frames: int, wavelet: str | pywt.Wavelet = DEFAULT_WAVELET) -> tuple[int, int]:
    """(fb used, fb by the paper's rule): the paper's count capped by the deepest level
    at which the wavelet's filter still fits the clip (pywt.dwt_max_level)."""
    w = pywt.Wavelet(wavelet) if isinstance(wavelet, str) else wavelet
    paper = paper_band_count(frames)
    cap = pywt.dwt_max_level(frames, w.dec_len)
    return min(paper, max(cap, 0)), paper


def decompose(
    signal: np.ndarray,
    wavelet: str = DEFAULT_WAVELET,
    boundary: str = DEFAULT_BOUNDARY,
    transform: str = DEFAULT_TRANSFORM,
    levels: int | None = None,
) -> Decomposition:
    """Split signal (frames,) or (frames, channels) into G_fb and L_1..L_fb along frames.

    `levels` defaults to band_count(); asking for more than the wavelet allows raises.
    """
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise WaveletOptionError(f"signal must be (frames,) or (frames, channels), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise WaveletOptionError("signal has NaN or infinite values")
    w = check_wavelet(wavelet, transform)
    check_boundary(boundary, transform)
    frames = x.shape[0]
    fb, paper = band_count(frames, w)
    if levels is not None:
        if not 1 <= levels <= fb:
            raise WaveletOptionError(
                f"levels must be 1..{fb} for {frames} frames with wavelet {wavelet!r}, got {levels}"
            )
        fb = int(levels)
    if fb < 1:
        raise WaveletOptionError(
            f"{frames} frames are too few for even one band with wavelet {wavelet!r} "
            f"(it needs {2 * (w.dec_len - 1)}); use a shorter wavelet such as 'haar'"
        )
    if transform == "swt":
        approximations = _swt_approximations(x, w, fb, boundary)
    else:
        approximations = _dwt_approximations(x, w, fb, boundary)
    chain = np.concatenate([x[None], approximations])  # A_0 .. A_fb
    details = chain[:-1] - chain[1:]
    return Decomposition(
        coarse=approximations[-1],
        details=details,
        wavelet=str(wavelet),
        boundary=boundary,
        transform=transform,
        paper_levels=paper,
    )


def reconstruct(decomposition: Decomposition, weights: np.ndarray) -> np.ndarray:
    """G_fb + sum_k weights[k-1] * L_k (eq. 5.4, 5.5), shape (frames, channels)."""
    a = np.asarray(weights, dtype=np.float64).reshape(-1)
    if a.shape != (decomposition.levels,):
        raise WaveletOptionError(f"expected {decomposition.levels} band weights, got {a.shape[0]}")
    # einsum's own loop: on a busy machine a threaded BLAS matrix-vector product is
    # several times slower for these shapes (measured 1 ms vs 15 ms at 7 x 1100 x 128).
    return decomposition.coarse + np.einsum("k,kfc->fc", a, decomposition.details)


def low_pass_series(decomposition: Decomposition) -> list[np.ndarray]:
    """The paper's figure 5.3: G_0, then G_0 without L_1, without L_1 and L_2, ... G_fb."""
    fb = decomposition.levels
    out = []
    for removed in range(fb + 1):
        weights = np.ones(fb)
        weights[:removed] = 0.0
        out.append(reconstruct(decomposition, weights))
    return out


# ------------------------------------------------------------------- transforms


def _dwt_approximations(x: np.ndarray, w: pywt.Wavelet, fb: int, mode: str) -> np.ndarray:
    """A_1 .. A_fb of the decimated MRA (cumulative: A_j = G_0 - L_1 - ... - L_j)."""
    # pywt.mra returns [A_fb, D_fb, ..., D_1]; the approximation chain follows from it.
    bands = pywt.mra(x, w, level=fb, axis=0, transform="dwt", mode=mode)
    details = np.stack(bands[:0:-1])  # D_1 .. D_fb
    return x[None] - np.cumsum(details, axis=0)


def _swt_approximations(x: np.ndarray, w: pywt.Wavelet, fb: int, boundary: str) -> np.ndarray:
    """A_1 .. A_fb of the undecimated MRA as zero-phase FFT filters.

    With the orthonormal low-pass filter h (pywt's dec_lo / sqrt 2), the level-j
    approximation of pywt's SWT-based MRA is the signal filtered by
    prod_{i<j} |H(2^i w)|^2: analysis then synthesis, averaged over shifts.
    """
    # scipy is imported when first used: about a second of CPU that every process
    # naming the engines (the server, each engine host at its start) would pay.
    from scipy import fft as sfft

    frames = x.shape[0]
    # The deepest filter reaches (dec_len - 1) * (2^fb - 1) < frames samples each side
    # (fb is capped by dwt_max_level), so padding by `frames` keeps the wrap-around of
    # the circular convolution entirely inside the padding.
    pad = frames
    total = sfft.next_fast_len(frames + 2 * pad, real=True)
    np_mode, kwargs = _SWT_PADDING[boundary]
    padded = np.pad(x, ((pad, total - frames - pad), (0, 0)), mode=np_mode, **kwargs)  # type: ignore[call-overload]
    spectrum = sfft.rfft(padded, axis=0)
    omega = 2.0 * np.pi * np.fft.rfftfreq(total)
    h = np.asarray(w.dec_lo, dtype=np.float64) / np.sqrt(2.0)
    taps = np.arange(len(h))
    response = np.ones_like(omega)
    out = np.empty((fb, frames, x.shape[1]))
    for j in range(fb):
        hj = np.exp(-1j * np.outer(omega * 2**j, taps)) @ h
        response = response * (hj.real**2 + hj.imag**2)
        band = sfft.irfft(spectrum * response[:, None], n=total, axis=0)
        out[j] = band[pad : pad + frames]
    return out
