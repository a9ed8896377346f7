"""numpy / engine values <-> protobuf messages. No maths here: positions come from
ops.wire_positions (metres, Y-up, float32), everything else is copying fields."""

from __future__ import annotations

import dataclasses
import threading
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf.message import Message

from .. import ops
from .. import skeleton as sk
from ..engines import options_class, proto_field, specs
from ..engines.base import Candidate
from ..engines.ga import GaOptions
from ..errors import InvalidArgument
from ..library import Entry
from ..motion import Motion
from ..proto import iec_motion_pb2 as pb

#: Upper bound on one FrameChunk's positions payload: far below the message size limit,
#: large enough that a 38-joint skeleton sends ~2,300 frames a chunk.
CHUNK_BYTES = 1 << 20

ENGINE_KINDS = {
    pb.ENGINE_GENERATE: "generate",
    pb.ENGINE_EDIT: "edit",
    pb.ENGINE_RETRIEVE: "retrieve",
}
ENGINE_ENUMS = {v: k for k, v in ENGINE_KINDS.items()}
OPTION_FIELDS = {"generate": "generate", "edit": "edit", "retrieve": "retrieve"}
LEVEL_NAMES = {pb.LEVEL_BAD: "bad", pb.LEVEL_NORMAL: "normal", pb.LEVEL_GOOD: "good"}
LEVEL_ENUMS = {v: k for k, v in LEVEL_NAMES.items()}


# ------------------------------------------------------------------ motion data


FLOAT32 = pb.POSITION_ENCODING_FLOAT32
INT16 = pb.POSITION_ENCODING_INT16
#: Bytes per joint per frame, by position encoding.
POINT_BYTES: dict[int, int] = {FLOAT32: 12, INT16: 6}


@dataclass(frozen=True)
class StreamForm:
    """What a stream asks for: at most this many frames a second (0 = every frame), and
    how positions are written (a PositionEncoding)."""

    max_frame_rate: float = 0.0
    encoding: int = FLOAT32


#: The default form: every frame, exact positions.
EVERY_FRAME = StreamForm()


@dataclass(frozen=True)
class WireMotion:
    """A motion as it goes on the wire: skeleton once, then position bytes."""

    skeleton: pb.Skeleton
    frame_time: float
    num_frames: int
    num_joints: int
    positions: bytes  # [frame][joint][xyz] LE, float32 or (encoding INT16) int16
    frame_step: int = 1  # source frames per streamed frame (max_frame_rate)
    encoding: int = FLOAT32
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # INT16: metres = origin + v * scale
    scale: float = 0.0

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Engine hosts send these across processes; protobuf messages do not pickle.
        return _wire_from, (
            self.skeleton.SerializeToString(),
            self.frame_time,
            self.num_frames,
            self.num_joints,
            self.positions,
            self.frame_step,
            self.encoding,
            self.origin,
            self.scale,
        )


def encoded(wire: WireMotion, encoding: int) -> WireMotion:
    """The wire form with its positions in `encoding` (from float32)."""
    if encoding == wire.encoding:
        return wire
    if wire.encoding != FLOAT32 or encoding != INT16:
        raise RuntimeError(f"cannot re-encode positions from {wire.encoding} to {encoding}")
    points = np.frombuffer(wire.positions, dtype="<f4").reshape(-1, 3)
    if len(points):
        # Column by column: numpy reduces a (N, 3) array along its long axis 10x slower.
        lo = np.array([points[:, i].min() for i in range(3)], dtype=np.float64)
        hi = np.array([points[:, i].max() for i in range(3)], dtype=np.float64)
        # An origin a float32 holds exactly, so the float32 arithmetic below subtracts
        # the very origin the client adds back.
        origin = ((lo + hi) / 2.0).astype(np.float32).astype(np.float64)
        # One scale for all axes (the error is the same in every direction); a still
        # point still gets a usable scale.
        scale = max(float((hi - lo).max()) / 2.0 / 32767.0, 1e-9)
    else:
        origin, scale = np.zeros(3), 1e-9
    # float32 throughout (4x faster than float64): off by at most ~0.002 units more.
    units = (points - origin.astype(np.float32)) * np.float32(1.0 / scale)
    np.rint(units, out=units)
    np.clip(units, -32767, 32767, out=units)
    values = units.astype("<i2")
    return dataclasses.replace(
        wire,
        positions=values.tobytes(),
        encoding=INT16,
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        scale=scale,
    )


def _wire_from(skeleton: bytes, *rest: Any) -> WireMotion:
    return WireMotion(pb.Skeleton.FromString(skeleton), *rest)


def _le32(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype="<f4").tobytes()


# Library motions are shown again and again (retrieve results, StreamMotion previews)
# as the very same Motion objects, and a candidate whose gene survives into the next
# generation is the same Motion too: convert each once per frame step. Weak keys: a
# candidate's entry goes away with the candidate.
_WIRE_CACHE: weakref.WeakKeyDictionary[Motion, dict[int, WireMotion]] = weakref.WeakKeyDictionary()
_WIRE_LOCK = threading.Lock()
WIRE_STEPS_KEPT = 3
# Skeletons (names, parents, End Sites, rest offsets in wire space) by their layout: the
# library has a handful, and every candidate of a session shares one.
_SKELETONS: dict[tuple[Any, ...], pb.Skeleton] = {}
# The same for candidates that give their positions without a motion (Generate's).
_CANDIDATE_WIRES: weakref.WeakKeyDictionary[Candidate, dict[int, WireMotion]] = (
    weakref.WeakKeyDictionary()
)


def frame_step(frame_time: float, max_frame_rate: float) -> int:
    """Source frames per streamed frame so the stream is at most `max_frame_rate` frames a
    second (0 or less = every frame). Whole steps only: frames are sent, never resampled,
    so a 120 fps clip asked for at 50 fps comes at 40 fps."""
    if not max_frame_rate > 0:
        return 1
    rate = 1.0 / float(frame_time)
    # Files round their frame time (CMU: 0.0083333 s, 120.0005 fps): a rate within 10 ppm
    # of the limit counts as at it, so 120 fps asked for at 60 is step 2, not 3.
    return max(1, int(np.ceil(rate / float(max_frame_rate) * (1.0 - 1e-5))))


def wire_motion(motion: Motion, step: int = 1) -> WireMotion:
    return _kept(_WIRE_CACHE, motion, step, lambda: _convert(motion, step))


def candidate_wire(candidate: Candidate, step: int = 1) -> WireMotion:
    """A candidate's wire form: from the positions it gives (kept with it, for the
    generations it is shown again), else from its motion."""
    if candidate.positions is None:
        return wire_motion(candidate.motion, step)
    give = candidate.positions
    layout = candidate.layout
    return _kept(
        _CANDIDATE_WIRES,
        candidate,
        step,
        lambda: _wire_of(layout, ops.to_wire(layout, give(step)).astype(np.float32), step),
    )


def _kept(
    cache: weakref.WeakKeyDictionary[Any, dict[int, WireMotion]],
    owner: Any,
    step: int,
    make: Callable[[], WireMotion],
) -> WireMotion:
    """owner's wire form at `step` from `cache`, made and kept if missing."""
    with _WIRE_LOCK:
        cached = cache.get(owner, {}).get(step)
    if cached is not None:
        return cached
    wire = make()
    with _WIRE_LOCK:
        steps = cache.setdefault(owner, {})
        steps[step] = wire
        # Every distinct max_frame_rate a client asks for is another frame step: keep
        # the latest few per motion, not one copy per rate ever asked (memory bound).
        while len(steps) > WIRE_STEPS_KEPT:
            steps.pop(next(iter(steps)))
    return wire


def skeleton(motion: Motion) -> pb.Skeleton:
    key = (
        tuple(motion.joint_names),
        motion.parents.tobytes(),
        motion.offsets.tobytes(),
        motion.is_end_site.tobytes(),
        tuple(motion.channels),
        motion.meta.get("iec.facts", "") if motion.meta else "",
    )
    with _WIRE_LOCK:
        found = _SKELETONS.get(key)
    if found is not None:
        return found
    # The bone vectors the server uses (skeleton.bones: from the animation where position
    # channels carry them, zero for a root whose OFFSET position channels replace),
    # turned and scaled into wire space by ops exactly as the frames are. Only the
    # bones' lengths and the layout are shared by every frame; the first frame's
    # position-channel bones stand for all (they never change).
    offsets = ops.to_wire(motion, sk.bones(motion).vectors)
    parents = np.asarray(motion.parents, dtype=np.int64)
    found = pb.Skeleton(
        joint_names=list(motion.joint_names),
        parents=[int(p) for p in parents],
        is_end_site=[bool(e) for e in motion.is_end_site],
        rest_offsets=_le32(offsets),
    )
    with _WIRE_LOCK:
        if len(_SKELETONS) > 256:  # uploads can add skeletons; never grow unbounded
            _SKELETONS.clear()
        _SKELETONS[key] = found
    return found


def _convert(motion: Motion, step: int) -> WireMotion:
    sent = motion if step == 1 else motion.with_values(motion.values[::step])
    return _wire_of(motion, ops.wire_positions(sent), step)


def _wire_of(layout: Motion, positions: np.ndarray, step: int) -> WireMotion:
    """The wire form of (F, J, 3) wire-space positions of every step-th frame of a motion
    with `layout`'s skeleton, frame time and facts. The still reference joints above the
    body (a static root at the origin while the actor walks away) are sent where the
    body's root is, so that no client draws a bone from the origin to the hips."""
    above = sk.reference_joints(layout)
    if above and positions.shape[0]:
        positions = positions.copy()
        positions[:, above] = positions[:, sk.bones(layout).root, None]
    return WireMotion(
        skeleton=skeleton(layout),
        frame_time=float(layout.frame_time) * step,
        num_frames=int(positions.shape[0]),
        num_joints=int(positions.shape[1]),
        positions=_le32(positions),
        frame_step=step,
    )


def frames_per_chunk(num_joints: int, requested: int, encoding: int = FLOAT32) -> int:
    cap = max(1, CHUNK_BYTES // max(1, num_joints * POINT_BYTES[encoding]))
    return cap if requested <= 0 else min(int(requested), cap)


def motion_chunks(
    wire: WireMotion,
    header: pb.CandidateHeader,
    *,
    index: int,
    count: int,
    generation_id: int,
    max_frames: int,
) -> Iterator[pb.MotionChunk]:
    """The header (skeleton included) then FrameChunks of at most max_frames frames."""
    header.skeleton.CopyFrom(wire.skeleton)
    header.frame_time = wire.frame_time
    header.num_frames = wire.num_frames
    header.frame_step = wire.frame_step
    yield pb.MotionChunk(
        header=header, candidate_index=index, candidate_count=count, generation_id=generation_id
    )
    step = frames_per_chunk(wire.num_joints, max_frames, wire.encoding)
    frame_bytes = wire.num_joints * POINT_BYTES[wire.encoding]
    for first in range(0, wire.num_frames, step):
        n = min(step, wire.num_frames - first)
        part = wire.positions[first * frame_bytes : (first + n) * frame_bytes]
        if wire.encoding == INT16:
            frames = pb.FrameChunk(
                first_frame=first,
                num_frames=n,
                num_joints=wire.num_joints,
                positions_int16=part,
                origin=wire.origin,
                scale=wire.scale,
            )
        else:
            frames = pb.FrameChunk(
                first_frame=first, num_frames=n, num_joints=wire.num_joints, positions=part
            )
        yield pb.MotionChunk(
            frames=frames,
            candidate_index=index,
            candidate_count=count,
            generation_id=generation_id,
        )


def candidate_header(candidate: Candidate) -> pb.CandidateHeader:
    return pb.CandidateHeader(
        label=candidate.label,
        motion_id=candidate.motion_id,
        start_time=float(candidate.start_time),
        end_time=float(candidate.end_time),
    )


def positions_from_chunks(chunks: Sequence[pb.MotionChunk]) -> list[np.ndarray]:
    """Client side: (F, J, 3) float32 arrays, one per candidate, from a stream."""
    out: dict[int, list[pb.FrameChunk]] = {}
    heads: dict[int, pb.CandidateHeader] = {}
    for c in chunks:
        if c.HasField("header"):
            heads[c.candidate_index] = c.header
            out.setdefault(c.candidate_index, [])
        else:
            out.setdefault(c.candidate_index, []).append(c.frames)
    arrays = []
    for index in sorted(out):
        parts = sorted(out[index], key=lambda f: f.first_frame)
        joints = len(heads[index].skeleton.joint_names) if index in heads else 0
        points = [frame_positions(p) for p in parts]
        flat = np.concatenate(points) if points else np.zeros((0, 3), np.float32)
        arrays.append(flat.reshape(-1, joints, 3))
    return arrays


def frame_positions(chunk: pb.FrameChunk) -> np.ndarray:
    """Client side: a chunk's positions as (N, 3) float32 metres, either encoding."""
    if chunk.positions_int16:
        values = np.frombuffer(chunk.positions_int16, dtype="<i2").reshape(-1, 3)
        origin = np.asarray(chunk.origin, dtype=np.float64)
        return (origin + values * chunk.scale).astype(np.float32)
    return np.frombuffer(chunk.positions, dtype="<f4").reshape(-1, 3)


# ------------------------------------------------------------------ library


def motion_info(entry: Entry) -> pb.MotionInfo:
    source = entry.provenance or str(entry.path.name)
    facts = entry.facts
    engines = [
        pb.EngineSupport(engine=ENGINE_ENUMS[kind], usable=not why, reason=why)
        for kind, why in entry.engines.items()
        if kind in ENGINE_ENUMS
    ]
    return pb.MotionInfo(
        standing_height=facts.standing_height_m if facts else 0.0,
        up_axis=facts.up_axis if facts else "",
        unit=facts.unit if facts else "",
        metres_per_unit=facts.metres_per_unit if facts else 0.0,
        units_stated=facts.units_stated if facts else False,
        units_reason=facts.reason if facts else "",
        skeleton_group=entry.skeleton_group,
        engines=engines,
        id=entry.id,
        name=entry.name,
        num_frames=entry.frames,
        frame_time=float(entry.frame_time),
        frame_rate=1.0 / float(entry.frame_time),
        duration=float(entry.duration),
        num_joints=entry.joints,
        source=source,
        licence=entry.licence,
        uploaded=entry.source == "upload",
        description=entry.description,
    )


# ------------------------------------------------------------------ options


def message_to_dict(message: Message, declaration: type) -> dict[str, Any]:
    """The options a client set (proto3: non-zero, or present for `optional`), by the
    declaration's proto fields (engines/options.py), so that an absent field means "the
    engine's / preset's default"."""
    by_field = {proto_field(declaration, n): n for n in specs(declaration)}
    out: dict[str, Any] = {}
    for field, value in message.ListFields():
        name = by_field.get(field.name)
        if name is None:  # a field no option declares (a test keeps there being none)
            continue
        out[name] = list(value) if field.is_repeated else value
    return out


def fill_message(message: Message, declaration: type, values: Mapping[str, Any]) -> Message:
    """Resolved options back to the client: every declared option into its proto field."""
    fields = message.DESCRIPTOR.fields_by_name
    for name in specs(declaration):
        value = values.get(name)
        key = proto_field(declaration, name)
        field = fields[key]
        if value is None:
            continue
        if field.is_repeated:
            getattr(message, key).extend(value)
        elif field.type == field.TYPE_BOOL:
            setattr(message, key, bool(value))
        elif field.type in (field.TYPE_DOUBLE, field.TYPE_FLOAT):
            setattr(message, key, float(value))
        elif field.type == field.TYPE_STRING:
            setattr(message, key, str(value))
        else:
            setattr(message, key, int(value))
    return message


def ga_overrides(ga: pb.GaOptions) -> dict[str, Any]:
    values = message_to_dict(ga, GaOptions)
    if values.get("preset") == "":
        values.pop("preset")
    return values


def engine_options(request: pb.CreateSessionRequest, kind: str) -> dict[str, Any]:
    which = request.WhichOneof("options")
    if which is not None and which != kind:
        raise InvalidArgument(f"options for {which!r} given to a {kind!r} session")
    if which is None:
        return {}
    message: Message = getattr(request, which)
    return message_to_dict(message, options_class(kind))


def ratings(kind: str, rating_kind: str, request: pb.RateRequest) -> list[Any]:
    if rating_kind == "levels":
        if request.scores:
            raise InvalidArgument(
                f"a {kind} session takes levels (bad / normal / good), not scores"
            )
        names = []
        for i, level in enumerate(request.levels):
            if level not in LEVEL_NAMES:
                raise InvalidArgument(f"level {i} is {level}, not one of LEVEL_BAD/NORMAL/GOOD")
            names.append(LEVEL_NAMES[level])
        return names
    if request.levels:
        raise InvalidArgument(f"a {kind} session takes scores 1..5, not levels")
    return [int(s) for s in request.scores]
