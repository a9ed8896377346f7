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
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .. import ops
from .. import rotations as rot
from ..motion import Motion
from .base import Candidate, ScoredSession
from .ga import GeneOps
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

DEFAULTS: dict[str, Any] = {
    "motion_id": None,
    "weight_min": 0.0,
    "weight_max": 2.0,
    "wavelet": DEFAULT_WAVELET,
    "boundary": DEFAULT_BOUNDARY,
    "transform": DEFAULT_TRANSFORM,
    "representation": "rotvec",
    "edit_root_translation": False,
    "crossover": "blend",
    "blend_alpha": 0.5,
    "mutation_scale": 0.15,
}

# A track step counts as a jump when it is far beyond the rotation's true change.
_JUMP_FACTOR = 3.0
_JUMP_SLACK = 0.2  # radians


class EditOptionError(ValueError):
    """An Edit engine option that cannot be used; the message says what to change."""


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
            raise ValueError(f"a gene needs {self.length} weights, got {len(values)}")
        return values


# ------------------------------------------------------ motion <-> band signal


@dataclass(frozen=True)
class EditLayout:
    """Which columns of the filtered signal hold what, and how to turn them back."""

    root_joints: np.ndarray  # joints whose rotation is heading + swing
    root_cols: np.ndarray  # (n, 4): heading, swing x, y, z
    rotvec_joints: np.ndarray  # other joints with three rotation channels
    rotvec_cols: np.ndarray  # (m, 3)
    references: np.ndarray  # (m, 4) each rotvec joint's reference rotation
    euler_value_cols: np.ndarray  # motion value columns filtered as (unwrapped) angles
    euler_cols: np.ndarray  # their signal columns
    position_value_cols: np.ndarray  # root position value columns, if edited
    position_cols: np.ndarray
    # Contiguous runs of rotation-edited joints sharing an Euler order (see RotationBlock).
    blocks: tuple[RotationBlock, ...] = ()


@dataclass(frozen=True)
class RotationBlock:
    """Joints of one kind and one Euler order whose signal columns are contiguous."""

    heading: bool  # True: (heading, swing x, y, z) per joint; False: a rotation vector
    order: str
    start: int  # first signal column
    width: int  # columns per joint, 4 or 3
    references: np.ndarray | None  # (n, 4) for rotation vectors relative to a reference
    value_cols: np.ndarray  # (n, 3) the joints' Euler value columns


@dataclass(frozen=True)
class Prepared:
    signal: np.ndarray  # (F, S) the filtered representation of the motion
    layout: EditLayout
    decomposition: Decomposition


def mean_rotation(q: np.ndarray) -> np.ndarray:
    """(F, J, 4) -> (J, 4): the chordal mean, the principal eigenvector of sum q q^T,
    which does not care about the quaternions' signs."""
    scatter = np.einsum("fji,fjk->jik", q, q)
    _, vectors = np.linalg.eigh(scatter)
    return np.asarray(vectors[..., -1])


def count_jumps(track: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(F, J, 3) rotation-vector tracks of rotations q (F, J, 4): per joint, the frames
    whose step in the track is far larger than the rotation's own change."""
    if len(track) < 2:
        return np.zeros(track.shape[1], dtype=np.int64)
    true = np.linalg.norm(rot.quat_log(rot.quat_mul(rot.quat_inv(q[:-1]), q[1:])), axis=-1)
    step = np.linalg.norm(np.diff(track, axis=0), axis=-1)
    return np.sum(step > _JUMP_FACTOR * true + _JUMP_SLACK, axis=0)


def heading_swing(q: np.ndarray, up: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(F, n, 4) -> heading angle (F, n) in radians, unwrapped, and swing quaternions,
    with q = yaw(heading) * swing and the swing's axis perpendicular to up."""
    qc = rot.make_continuous(q, axis=0)
    heading = np.unwrap(2.0 * np.arctan2(qc[..., up], qc[..., 3]), axis=0)
    swing = rot.quat_mul(rot.quat_inv(rot.yaw_quat(heading, up)), qc)
    return heading, swing


def build_signal(
    motion: Motion, representation: str, edit_root_translation: bool
) -> tuple[np.ndarray, EditLayout]:
    """The motion's channels in the representation to filter, and how to undo it."""
    full = [j for j in range(motion.num_joints) if len(motion.rotation_order(j)) == 3]
    partial = [j for j in range(motion.num_joints) if len(motion.rotation_order(j)) in (1, 2)]
    # Sorted by Euler order, so that each order's signal columns are one contiguous block.
    roots = sorted((j for j in full if motion.parents[j] < 0), key=motion.rotation_order)
    others = sorted((j for j in full if motion.parents[j] >= 0), key=motion.rotation_order)
    columns: list[np.ndarray] = []
    width = 0

    def add(block: np.ndarray) -> np.ndarray:
        nonlocal width
        block = block.reshape(len(block), -1)
        cols = np.arange(width, width + block.shape[1])
        columns.append(block)
        width += block.shape[1]
        return cols

    def add_components(block: np.ndarray, joints: list[int]) -> np.ndarray:
        """(F, n, k) stored per Euler order and component-major within (all x, then all
        y, ...), so that the conversion back reads each component as one contiguous run
        per frame; returns the (n, k) signal columns."""
        out = []
        for run in _order_runs(motion, joints):
            n, k = run.stop - run.start, block.shape[2]
            cols = add(np.moveaxis(block[:, run], -1, 1))
            out.append(cols.reshape(k, n).T)
        return np.concatenate(out)

    empty4 = np.zeros((0, 4), dtype=np.int64)
    empty3 = np.zeros((0, 3), dtype=np.int64)
    root_cols, rotvec_cols, references = empty4, empty3, np.zeros((0, 4))
    if representation == "rotvec":
        euler_joints = partial
        q = motion.local_rotations()
        if roots:
            heading, swing = heading_swing(q[:, roots])
            swing_rv = rot.continuous_rotvec(swing)
            block = np.concatenate([heading[..., None], swing_rv], axis=-1)
            root_cols = add_components(block, roots)
        if others:
            qo = q[:, others]
            references = mean_rotation(rot.make_continuous(qo, axis=0))
            relative = rot.quat_mul(rot.quat_inv(references)[None], qo)
            track = rot.continuous_rotvec(relative)
            absolute = rot.continuous_rotvec(qo)
            worse = count_jumps(track, relative) > count_jumps(absolute, qo)
            if worse.any():
                track[:, worse] = absolute[:, worse]
                references[worse] = np.array([0.0, 0.0, 0.0, 1.0])
            rotvec_cols = add_components(track, others)
    else:
        euler_joints = [j for j in range(motion.num_joints) if motion.rotation_order(j)]
        roots, others = [], []
    euler_value_cols = np.array(
        [c for j in euler_joints for c in motion.rotation_columns(j)], dtype=np.int64
    )
    euler_cols = np.zeros(0, dtype=np.int64)
    if len(euler_value_cols):
        angles = motion.values[:, euler_value_cols]
        if representation != "euler":
            angles = rot.unwrap_degrees(angles, axis=0)
        euler_cols = add(angles)
    position_value_cols = np.zeros(0, dtype=np.int64)
    position_cols = np.zeros(0, dtype=np.int64)
    if edit_root_translation:
        position_value_cols = np.array(
            [
                c
                for j in range(motion.num_joints)
                if motion.parents[j] < 0
                for c, _ in motion.position_columns(j)
            ],
            dtype=np.int64,
        )
        if len(position_value_cols):
            position_cols = add(motion.values[:, position_value_cols])
    signal = np.concatenate(columns, axis=1) if columns else np.zeros((motion.num_frames, 0))
    layout = EditLayout(
        root_joints=np.array(roots, dtype=np.int64),
        root_cols=root_cols,
        rotvec_joints=np.array(others, dtype=np.int64),
        rotvec_cols=rotvec_cols,
        references=references,
        euler_value_cols=euler_value_cols,
        euler_cols=euler_cols,
        position_value_cols=position_value_cols,
        position_cols=position_cols,
        blocks=_blocks(motion, roots, root_cols, others, rotvec_cols, references),
    )
    return signal, layout


def signal_to_values(
    motion: Motion, layout: EditLayout, signal: np.ndarray, step: int = 1
) -> np.ndarray:
    """Channel values (F, C) from a (filtered) signal: the inverse of build_signal; of
    every step-th frame only when step > 1 (what a stream at a lower rate shows)."""
    values = motion.values[::step].copy()
    signal = signal[::step]
    for block in layout.blocks:
        n = len(block.value_cols)
        comp = [
            signal[:, block.start + i * n : block.start + (i + 1) * n] for i in range(block.width)
        ]
        if block.heading:
            half = 0.5 * comp[0]
            yaw = (0.0, np.sin(half), 0.0, np.cos(half))
            q = rot.quat_mul_c(yaw, rot.rotvec_to_quat_c(*comp[1:]))
        else:
            q = rot.rotvec_to_quat_c(*comp)
            if block.references is not None:
                q = rot.quat_mul_c(tuple(block.references.T), q)
        for axis, angle in enumerate(rot.quat_to_euler_c(*q, block.order)):
            values[:, block.value_cols[:, axis]] = rot.unwrap_degrees(np.rad2deg(angle))
    if len(layout.euler_cols):
        values[:, layout.euler_value_cols] = signal[:, layout.euler_cols]
    if len(layout.position_cols):
        values[:, layout.position_value_cols] = signal[:, layout.position_cols]
    return values


def _blocks(
    motion: Motion,
    roots: list[int],
    root_cols: np.ndarray,
    others: list[int],
    rotvec_cols: np.ndarray,
    references: np.ndarray,
) -> tuple[RotationBlock, ...]:
    out = []
    for heading, joints, cols in ((True, roots, root_cols), (False, others, rotvec_cols)):
        for run in _order_runs(motion, joints):
            start, stop = run.start, run.stop
            order = motion.rotation_order(joints[start])
            refs = None if heading else references[start:stop]
            if refs is not None and np.all(refs == np.array([0.0, 0.0, 0.0, 1.0])):
                refs = None
            out.append(
                RotationBlock(
                    heading=heading,
                    order=order,
                    start=int(cols[start, 0]),
                    width=cols.shape[1],
                    references=refs,
                    value_cols=np.array(
                        [motion.rotation_columns(j) for j in joints[start:stop]], dtype=np.int64
                    ),
                )
            )
    return tuple(out)


def _order_runs(motion: Motion, joints: list[int]) -> list[slice]:
    """Runs of consecutive joints (sorted by order) that share an Euler order."""
    runs = []
    start = 0
    while start < len(joints):
        stop = start + 1
        order = motion.rotation_order(joints[start])
        while stop < len(joints) and motion.rotation_order(joints[stop]) == order:
            stop += 1
        runs.append(slice(start, stop))
        start = stop
    return runs


# A few sessions on the same motion (one per user, or a restore) share one decomposition.
_CACHE: OrderedDict[tuple[Any, ...], Prepared] = OrderedDict()
_CACHE_SIZE = 4


def prepare_motion(motion: Motion, options: Mapping[str, Any], key: Any = None) -> Prepared:
    """Signal and decomposition for a motion under the given (resolved) options."""
    cache_key = None
    if key is not None:
        cache_key = (
            key,
            options["representation"],
            options["edit_root_translation"],
            options["wavelet"],
            options["boundary"],
            options["transform"],
        )
        hit = _CACHE.get(cache_key)
        if hit is not None:
            _CACHE.move_to_end(cache_key)
            return hit
    signal, layout = build_signal(
        motion, options["representation"], bool(options["edit_root_translation"])
    )
    if signal.shape[1] == 0:
        raise EditOptionError(f"motion {motion.name!r} has no channels the Edit engine can edit")
    decomposition = decompose(signal, options["wavelet"], options["boundary"], options["transform"])
    prepared = Prepared(signal, layout, decomposition)
    if cache_key is not None:
        _CACHE[cache_key] = prepared
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return prepared


# ------------------------------------------------------------------ the engine


def _number(options: Mapping[str, Any], name: str) -> float:
    value = options[name]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise EditOptionError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise EditOptionError(f"{name} must be finite, got {value}")
    return value


def _choice(options: Mapping[str, Any], name: str, allowed: Sequence[str]) -> str:
    value = options[name]
    if value not in allowed:
        raise EditOptionError(f"{name} must be one of {tuple(allowed)}, got {value!r}")
    return str(value)


def format_weights(weights: Sequence[float] | np.ndarray) -> str:
    return "w=[" + " ".join(f"{w:.2f}" for w in weights) + "]"


class EditSession(ScoredSession):
    """Edit one library motion by evolving the weights of its wavelet bands."""

    kind: ClassVar[str] = "edit"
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

    @classmethod
    def unusable(cls, motion: Motion) -> str:
        has_rotations = any(motion.rotation_order(j) for j in range(motion.num_joints))
        if has_rotations and motion.num_frames >= 2:
            return ""
        return "Edit needs rotation channels and at least two frames"

    def resolve(self, options: Mapping[str, Any]) -> dict[str, Any]:
        # None or "" mean "the default" (how the wire's optional / empty fields arrive).
        given = {k: v for k, v in dict(options or {}).items() if v is not None and v != ""}
        unknown = sorted(set(given) - set(DEFAULTS))
        if unknown:
            raise EditOptionError(
                f"unknown Edit engine options {unknown}; known: {sorted(DEFAULTS)}"
            )
        out = {**DEFAULTS, **given}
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
        low, high = _number(out, "weight_min"), _number(out, "weight_max")
        if not low < high:
            raise EditOptionError(f"weight_min ({low}) must be smaller than weight_max ({high})")
        out["weight_min"], out["weight_max"] = low, high
        out["representation"] = _choice(out, "representation", REPRESENTATIONS)
        out["crossover"] = _choice(out, "crossover", CROSSOVERS)
        out["transform"] = _choice(out, "transform", TRANSFORMS)
        try:
            check_wavelet(out["wavelet"], out["transform"])
            check_boundary(out["boundary"], out["transform"])
        except WaveletOptionError as exc:
            raise EditOptionError(str(exc)) from None
        if not isinstance(out["edit_root_translation"], (bool, np.bool_)):
            raise EditOptionError(
                f"edit_root_translation must be true or false, got {out['edit_root_translation']!r}"
            )
        out["edit_root_translation"] = bool(out["edit_root_translation"])
        alpha = _number(out, "blend_alpha")
        if not 0.0 <= alpha <= 2.0:
            raise EditOptionError(f"blend_alpha must be within 0..2, got {alpha}")
        scale = _number(out, "mutation_scale")
        if not 0.0 < scale <= 1.0:
            raise EditOptionError(
                f"mutation_scale (the mutation's standard deviation as a fraction of the "
                f"weight range) must be within (0, 1], got {scale}"
            )
        out["blend_alpha"], out["mutation_scale"] = alpha, scale
        return out

    # ------------------------------------------------------- precomputation

    def prepare(self) -> None:
        entry = self.library.get(self.options["motion_id"])
        self.motion: Motion = entry.motion
        try:
            self.prepared = prepare_motion(
                self.motion, self.options, key=(entry.id, entry.content_hash)
            )
        except WaveletOptionError as exc:
            raise EditOptionError(f"motion {entry.id!r}: {exc}") from None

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
