"""The Edit engine (the paper's section 5): evolve the weights of a motion's wavelet bands.

The user picks one library motion. Its channels are split once per session into the
smoothest band G_fb and detail bands L_1 (finest) .. L_fb (eq. 5.1). A gene is the vector
of weights (a_1 .. a_fb) within [weight_min, weight_max]; a candidate is
G_fb + sum_k a_k L_k (eq. 5.4, 5.5) turned back into channel values. So a candidate costs
one matrix-vector product plus the conversion back to Euler angles.

What is filtered (option `representation`):

- "rotvec" (default): rotations as continuous rotation vectors, which have none of the
  20-80 degree jumps the shared clips' Euler channels show near gimbal lock:
  * a root joint's rotation is split into its heading about the up axis (Y; the library
    turns every clip Y-up), an unwrapped angle that can turn any number of times, and
    the remaining tilt (a swing, a rotation vector near zero). Rotation vectors of the
    whole root rotation jump wherever a clip that has turned a full circle passes close
    to its starting orientation (four of the shared clips do);
  * other joints: the rotation vector of the rotation relative to the joint's mean
    rotation (closer to zero, so the filtering is closer to linear on the rotations),
    kept continuous by rotations.continuous_rotvec; where a joint's relative track
    still has discontinuities and the absolute one has fewer, the absolute one is used;
  * joints with only one or two rotation channels keep their unwrapped angles.
- "unwrapped_euler": each Euler channel with its 360 degree wraps removed.
- "euler": the paper's direct filtering of the Euler channels as the file stores them.

Root translation is kept by default (edit_root_translation=False) so the character still
goes where it went; set it to filter the root's position channels as well. Bone lengths
never change: offsets are untouched and no other position channel is edited.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from .. import ops
from ..errors import FailedPrecondition, InvalidArgument
from ..lru import Lru
from ..motion import Motion
from .base import Candidate, ScoredSession
from .edit_signal import EditLayout, build_signal, signal_to_values
from .ga import GeneOps
from .options import option, resolve, specs
from .wavelets import (
    DEFAULT_BOUNDARY,
    DEFAULT_TRANSFORM,
    DEFAULT_WAVELET,
    TRANSFORMS,
    Decomposition,
    WaveletOptionError,
    check_boundary,
    check_wavelet,
    decompose,
)

REPRESENTATIONS = ("rotvec", "unwrapped_euler", "euler")
CROSSOVERS = ("blend", "one_point")


@dataclass(frozen=True)
class EditOptions:
    """The Edit engine's options (engines/options.py: validation, proto, docs)."""

    motion_id: str | None = option(None, "the library id of the motion to edit (required)")
    weight_min: float = option(
        0.0, "the smallest band weight (< weight_max)", low=-100.0, high=100.0
    )
    weight_max: float = option(2.0, "the largest band weight", low=-100.0, high=100.0)
    wavelet: str = option(DEFAULT_WAVELET, "PyWavelets wavelet name")
    boundary: str = option(DEFAULT_BOUNDARY, "PyWavelets signal extension mode")
    transform: str = option(
        DEFAULT_TRANSFORM,
        'stationary (`"swt"`) or decimated (`"dwt"`) wavelet transform',
        choices=TRANSFORMS,
    )
    representation: str = option(
        "rotvec",
        "what is filtered: rotation vectors, unwrapped Euler angles or the file's Euler "
        'channels (`"euler"`: the paper)',
        choices=REPRESENTATIONS,
    )
    edit_root_translation: bool = option(
        False, "filter the root's position too (false: the character goes where it went)"
    )
    crossover: str = option(
        "blend", 'BLX-alpha blend or one-point (`"one_point"`: the paper)', choices=CROSSOVERS
    )
    blend_alpha: float = option(0.5, "blend crossover spread beyond the parents", low=0.0, high=2.0)
    mutation_scale: float = option(
        0.15, "mutation sd as a fraction of the weight range (> 0)", low=0.0, high=1.0
    )


DEFAULTS: dict[str, Any] = {name: spec.default for name, (spec, _) in specs(EditOptions).items()}


class EditOptionError(InvalidArgument):
    """An Edit engine option that cannot be used; the message says what to change."""


class EditMotionError(FailedPrecondition):
    """The chosen library motion cannot be edited (as it is, or with these options): a
    fact of the library, not of the request alone, so FAILED_PRECONDITION."""


# ------------------------------------------------------------------ the genes


Weights = tuple[float, ...]


@dataclass(frozen=True)
class WeightOps:
    """GeneOps for vectors of band weights within [low, high]."""

    length: int
    low: float
    high: float
    crossover_kind: str = "blend"
    alpha: float = 0.5  # BLX-alpha: children range alpha * |a - b| beyond the parents
    sigma: float = 0.15  # mutation standard deviation, as a fraction of the range

    def _clip(self, values: np.ndarray) -> Weights:
        return tuple(float(v) for v in np.clip(values, self.low, self.high))

    def random(self, rng: np.random.Generator) -> Weights:
        return self._clip(rng.uniform(self.low, self.high, self.length))

    def crossover(
        self, a: Weights, b: Weights, rng: np.random.Generator
    ) -> tuple[Weights, Weights]:
        if self.crossover_kind == "one_point":
            if self.length < 2:
                return b, a  # one weight: nothing to cut, the parents swap
            cut = int(rng.integers(1, self.length))
            return a[:cut] + b[cut:], b[:cut] + a[cut:]
        pa, pb = np.asarray(a), np.asarray(b)
        spread = np.abs(pa - pb)
        lo = np.minimum(pa, pb) - self.alpha * spread
        hi = np.maximum(pa, pb) + self.alpha * spread
        first = rng.uniform(lo, hi)
        second = rng.uniform(lo, hi)
        return self._clip(first), self._clip(second)

    def mutate(self, gene: Weights, rng: np.random.Generator) -> Weights:
        # Change part of the gene (the paper): each weight with probability 1/fb, and at
        # least one.
        values = np.asarray(gene, dtype=np.float64)
        mask = rng.random(self.length) < 1.0 / self.length
        if not mask.any():
            mask[rng.integers(self.length)] = True
        span = self.high - self.low
        noise = rng.normal(0.0, self.sigma * span, self.length)
        moved = np.where(mask, values + noise, values)
        # Reflect at the bounds rather than clip: a weight already at a bound still moves.
        folded = np.mod(moved - self.low, 2.0 * span)
        return self._clip(self.low + span - np.abs(folded - span))

    def encode(self, gene: Weights) -> list[float]:
        return [float(v) for v in gene]

    def decode(self, data: Any) -> Weights:
        values = tuple(float(v) for v in data)
        if len(values) != self.length:
            raise InvalidArgument(f"a gene needs {self.length} weights, got {len(values)}")
        return values


# ------------------------------------------------------ the prepared motion


@dataclass(frozen=True)
class Prepared:
    signal: np.ndarray  # (F, S) the filtered representation of the motion
    layout: EditLayout
    decomposition: Decomposition


# A few sessions on the same motion (one per user, or a restore) share one decomposition.
_CACHE: Lru[tuple[Any, ...], Prepared] = Lru(4)


#: What preparing one joint-frame (its signal and decomposition) costs, in built
#: joint-frames (EngineSession.work's unit): 1.65 s of CPU for cmu/mb/01_03's 171,000
#: (4,511 frames x 38 joints), against ~0.19 us a built one (load 10; docs/service.md).
PREPARE_COST = 50


def _cache_key(key: Any, options: Mapping[str, Any]) -> tuple[Any, ...]:
    return (
        key,
        options["representation"],
        options["edit_root_translation"],
        options["wavelet"],
        options["boundary"],
        options["transform"],
    )


def prepare_motion(motion: Motion, options: Mapping[str, Any], key: Any = None) -> Prepared:
    """Signal and decomposition for a motion under the given (resolved) options."""
    cache_key = None
    if key is not None:
        cache_key = _cache_key(key, options)
        hit = _CACHE.get(cache_key)
        if hit is not None:
            return hit
    signal, layout = build_signal(
        motion, options["representation"], bool(options["edit_root_translation"])
    )
    if signal.shape[1] == 0:
        raise EditOptionError(f"motion {motion.name!r} has no channels the Edit engine can edit")
    decomposition = decompose(signal, options["wavelet"], options["boundary"], options["transform"])
    prepared = Prepared(signal, layout, decomposition)
    if cache_key is not None:
        _CACHE.put(cache_key, prepared)
    return prepared


# ------------------------------------------------------------------ the engine


def format_weights(weights: Sequence[float] | np.ndarray) -> str:
    return "w=[" + " ".join(f"{w:.2f}" for w in weights) + "]"


class EditSession(ScoredSession):
    """Edit one library motion by evolving the weights of its wavelet bands."""

    kind: ClassVar[str] = "edit"
    options_class = EditOptions
    default_population: ClassVar[int] = 4
    engine_presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {
        "paper": {"population": 4},
        # Four candidates: the model's optimism pays more than with eight (exploration 2
        # against 1: 15.4 against 23.6 ratings on 2,000 clips, noise 0.2; docs/iec-core.md).
        "default": {"population": 4, "exploration": 2.0},
    }

    # ------------------------------------------------------------- options

    @classmethod
    def named_motions(cls, options: Mapping[str, Any]) -> list[str]:
        return [str(options["motion_id"])] if "motion_id" in options else []

    def work(self, population: int) -> int:
        # Every candidate is the whole motion, reshaped.
        motion = self.library.get(self.options["motion_id"]).motion
        return population * motion.num_frames * motion.num_joints

    def setup_work(self) -> int:
        # The motion's signal and its wavelet decomposition, once per motion and process.
        entry = self.library.get(self.options["motion_id"])
        if _cache_key((entry.id, entry.content_hash), self.options) in _CACHE:
            return 0
        return PREPARE_COST * entry.motion.num_frames * entry.motion.num_joints

    @classmethod
    def unusable(cls, motion: Motion) -> str:
        has_rotations = any(motion.rotation_order(j) for j in range(motion.num_joints))
        if has_rotations and motion.num_frames >= 2:
            return ""
        return "Edit needs rotation channels and at least two frames"

    def resolve(self, options: Mapping[str, Any]) -> dict[str, Any]:
        # None or "" mean "the default" (how the wire's optional / empty fields arrive).
        given = {k: v for k, v in dict(options or {}).items() if v is not None and v != ""}
        try:
            out = asdict(resolve(EditOptions, given, label="Edit engine"))
        except ValueError as exc:
            raise EditOptionError(str(exc)) from None
        motion_id = out["motion_id"]
        if not isinstance(motion_id, str) or not motion_id:
            raise EditOptionError(
                "the Edit engine needs motion_id, the library id of the motion to edit "
                "(such as 'cmu/mb/02_01')"
            )
        if motion_id not in self.library:
            some = ", ".join(self.library.ids[:5])
            raise EditOptionError(
                f"motion_id {motion_id!r} is not in the library (it has {len(self.library)} "
                f"motions, e.g. {some})"
            )
        low, high = out["weight_min"], out["weight_max"]
        if not low < high:
            raise EditOptionError(f"weight_min ({low}) must be smaller than weight_max ({high})")
        try:
            check_wavelet(out["wavelet"], out["transform"])
            check_boundary(out["boundary"], out["transform"])
        except WaveletOptionError as exc:
            raise EditOptionError(str(exc)) from None
        scale = out["mutation_scale"]
        if not 0.0 < scale <= 1.0:
            raise EditOptionError(
                f"mutation_scale (the mutation's standard deviation as a fraction of the "
                f"weight range) must be within (0, 1], got {scale}"
            )
        return out

    # ------------------------------------------------------- precomputation

    def prepare(self) -> None:
        entry = self.library.get(self.options["motion_id"])
        self.motion: Motion = entry.motion
        # The same reason the library lists for the entry (MotionInfo.engines).
        why = self.unusable(self.motion)
        if why:
            raise EditMotionError(f"motion {entry.id!r} cannot be edited: {why}")
        try:
            self.prepared = prepare_motion(
                self.motion, self.options, key=(entry.id, entry.content_hash)
            )
        except WaveletOptionError as exc:
            raise EditMotionError(f"motion {entry.id!r}: {exc}") from None

    @property
    def decomposition(self) -> Decomposition:
        return self.prepared.decomposition

    @property
    def band_count(self) -> int:
        return self.decomposition.levels

    def gene_ops(self) -> GeneOps[Any]:
        o = self.options
        return WeightOps(
            self.band_count,
            o["weight_min"],
            o["weight_max"],
            o["crossover"],
            o["blend_alpha"],
            o["mutation_scale"],
        )

    def info(self) -> dict[str, Any]:
        return {"band_count": self.band_count}

    # ------------------------------------------------------------ candidates

    def _weights(self, weights: Sequence[float]) -> np.ndarray:
        a = np.asarray(weights, dtype=np.float64).reshape(-1)
        if a.shape != (self.band_count,):
            raise EditOptionError(f"expected {self.band_count} band weights, got {a.shape[0]}")
        if not np.all(np.isfinite(a)):
            raise EditOptionError("band weights must be finite")
        return a

    def apply(self, weights: Sequence[float]) -> Motion:
        """The motion with its bands weighted (eq. 5.4, 5.5); weights a_1 (finest) first."""
        a = self._weights(weights)
        signal = self.decomposition.reconstruct(a)
        values = signal_to_values(self.motion, self.prepared.layout, signal)
        label = format_weights(a)
        return self.motion.with_values(
            values, name=f"{self.motion.name} {label}", meta={**self.motion.meta, "edit": label}
        )

    def positions(self, weights: Sequence[float], step: int = 1) -> np.ndarray:
        """File-space world positions of every step-th frame of `apply(weights)`: the
        bands are filtered at the full rate, the channels and their forward kinematics
        only for the frames shown (float32 rotations, as ops.wire_positions)."""
        signal = self.decomposition.reconstruct(self._weights(weights))
        values = signal_to_values(self.motion, self.prepared.layout, signal, step)
        return ops.posed_for_wire(self.motion, values)

    def describe_genes(self, genes: Sequence[Any], shown: bool) -> np.ndarray:
        """Each band's weight times the band's RMS in the motion: how much of the motion
        each band adds, so distances follow how much two edits differ on screen."""
        rms = getattr(self, "_band_rms", None)
        if rms is None:  # once a session: the bands' RMS is 16 ms of a long motion
            d = self.decomposition
            rms = np.sqrt((d.details**2).mean(axis=(1, 2)))
            rms = rms / max(float(np.sqrt((rms**2).sum())), 1e-12)
            self._band_rms = rms
        return np.asarray(genes, dtype=np.float64).reshape(len(genes), -1) * rms

    def build_candidates(self, genes: list[Any]) -> list[Candidate]:
        # Built on demand (an export): the stream needs only the frames it sends.
        return [
            Candidate(
                functools.partial(self.apply, g),
                format_weights(g),
                self.options["motion_id"],
                0.0,
                self.motion.duration,
                positions=functools.partial(self.positions, g),
                layout=self.motion,
            )
            for g in genes
        ]
