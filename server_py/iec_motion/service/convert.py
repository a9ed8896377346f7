"""numpy / engine values <-> protobuf messages. No maths here: positions come from
ops.wire_positions (metres, Y-up, float32), everything else is copying fields."""

from __future__ import annotations

import threading
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf.message import Message

from .. import ops
from ..engines.base import Candidate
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


@dataclass(frozen=True)
class WireMotion:
    """A motion as it goes on the wire: skeleton once, then float32 LE position bytes."""

    skeleton: pb.Skeleton
    frame_time: float
    num_frames: int
    num_joints: int
    positions: bytes  # float32 LE [frame][joint][xyz]


def _le32(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype="<f4").tobytes()


# Library motions are shown again and again (retrieve results, StreamMotion previews)
# as the very same Motion objects: convert each once. Weak keys: a generated or edited
# candidate's entry goes away with the candidate.
_WIRE_CACHE: weakref.WeakKeyDictionary[Motion, WireMotion] = weakref.WeakKeyDictionary()
_WIRE_LOCK = threading.Lock()


def wire_motion(motion: Motion) -> WireMotion:
    with _WIRE_LOCK:
        cached = _WIRE_CACHE.get(motion)
    if cached is not None:
        return cached
    wire = _convert(motion)
    with _WIRE_LOCK:
        _WIRE_CACHE[motion] = wire
    return wire


def _convert(motion: Motion) -> WireMotion:
    positions = ops.wire_positions(motion)
    # The rest pose in wire space is the wire positions of a single frame with every
    # channel at zero (no rotation, root at the origin); offsets are differences along
    # the tree, so units and up axis come from ops exactly as for the frames.
    rest_motion = motion.with_values(np.zeros((1, motion.num_channels)))
    rest = ops.wire_positions(rest_motion)[0]
    parents = np.asarray(motion.parents, dtype=np.int64)
    offsets = rest - np.where(parents[:, None] >= 0, rest[np.maximum(parents, 0)], 0.0)
    skeleton = pb.Skeleton(
        joint_names=list(motion.joint_names),
        parents=[int(p) for p in parents],
        is_end_site=[bool(e) for e in motion.is_end_site],
        rest_offsets=_le32(offsets),
    )
    return WireMotion(
        skeleton=skeleton,
        frame_time=float(motion.frame_time),
        num_frames=int(positions.shape[0]),
        num_joints=int(positions.shape[1]),
        positions=_le32(positions),
    )


def frames_per_chunk(num_joints: int, requested: int) -> int:
    cap = max(1, CHUNK_BYTES // max(1, num_joints * 12))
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
    yield pb.MotionChunk(
        header=header, candidate_index=index, candidate_count=count, generation_id=generation_id
    )
    step = frames_per_chunk(wire.num_joints, max_frames)
    frame_bytes = wire.num_joints * 12
    for first in range(0, wire.num_frames, step):
        n = min(step, wire.num_frames - first)
        yield pb.MotionChunk(
            frames=pb.FrameChunk(
                first_frame=first,
                num_frames=n,
                num_joints=wire.num_joints,
                positions=wire.positions[first * frame_bytes : (first + n) * frame_bytes],
            ),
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
        data = b"".join(p.positions for p in parts)
        arrays.append(np.frombuffer(data, dtype="<f4").reshape(-1, joints, 3))
    return arrays


# ------------------------------------------------------------------ library


def motion_info(entry: Entry) -> pb.MotionInfo:
    source = entry.provenance or str(entry.path.name)
    return pb.MotionInfo(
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


def message_to_dict(message: Message) -> dict[str, Any]:
    """Only the fields a client set (proto3: non-zero, or present for `optional`), so
    that an absent field means "the engine's / preset's default"."""
    out: dict[str, Any] = {}
    for field, value in message.ListFields():
        if field.is_repeated:
            out[field.name] = list(value)
        else:
            out[field.name] = value
    return out


def fill_message(message: Message, values: Mapping[str, Any]) -> Message:
    """Copy the entries of `values` whose names are fields of `message` (resolved options
    back to the client); other keys are engine internals the API does not expose."""
    fields = message.DESCRIPTOR.fields_by_name
    for key, value in values.items():
        field = fields.get(key)
        if field is None or value is None:
            continue
        if field.is_repeated:
            getattr(message, key).extend(value)
        elif field.type == field.TYPE_BOOL:
            setattr(message, key, bool(value))
        elif field.type in (field.TYPE_DOUBLE, field.TYPE_FLOAT):
            setattr(message, key, float(value))
        elif field.type == field.TYPE_STRING:
            setattr(message, key, str(value))
        elif field.type == field.TYPE_MESSAGE:
            continue
        else:
            setattr(message, key, int(value))
    return message


def ga_overrides(ga: pb.GaOptions) -> dict[str, Any]:
    values = message_to_dict(ga)
    if values.get("preset") == "":
        values.pop("preset")
    return values


def engine_options(request: pb.CreateSessionRequest, kind: str) -> dict[str, Any]:
    which = request.WhichOneof("options")
    if which is not None and which != kind:
        raise ValueError(f"options for {which!r} given to a {kind!r} session")
    if which is None:
        return {}
    message: Message = getattr(request, which)
    return message_to_dict(message)


def ratings(kind: str, rating_kind: str, request: pb.RateRequest) -> list[Any]:
    if rating_kind == "levels":
        if request.scores:
            raise ValueError(f"a {kind} session takes levels (bad / normal / good), not scores")
        names = []
        for i, level in enumerate(request.levels):
            if level not in LEVEL_NAMES:
                raise ValueError(f"level {i} is {level}, not one of LEVEL_BAD/NORMAL/GOOD")
            names.append(LEVEL_NAMES[level])
        return names
    if request.levels:
        raise ValueError(f"a {kind} session takes scores 1..5, not levels")
    return [int(s) for s in request.scores]
