from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Engine(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ENGINE_UNSPECIFIED: _ClassVar[Engine]
    ENGINE_GENERATE: _ClassVar[Engine]
    ENGINE_EDIT: _ClassVar[Engine]
    ENGINE_RETRIEVE: _ClassVar[Engine]

class PositionEncoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    POSITION_ENCODING_FLOAT32: _ClassVar[PositionEncoding]
    POSITION_ENCODING_INT16: _ClassVar[PositionEncoding]

class Level(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LEVEL_NORMAL: _ClassVar[Level]
    LEVEL_BAD: _ClassVar[Level]
    LEVEL_GOOD: _ClassVar[Level]
ENGINE_UNSPECIFIED: Engine
ENGINE_GENERATE: Engine
ENGINE_EDIT: Engine
ENGINE_RETRIEVE: Engine
POSITION_ENCODING_FLOAT32: PositionEncoding
POSITION_ENCODING_INT16: PositionEncoding
LEVEL_NORMAL: Level
LEVEL_BAD: Level
LEVEL_GOOD: Level

class MotionInfo(_message.Message):
    __slots__ = ("id", "name", "num_frames", "frame_time", "frame_rate", "duration", "num_joints", "source", "licence", "uploaded", "description", "standing_height", "up_axis", "unit", "metres_per_unit", "units_stated", "units_reason", "skeleton_group", "engines", "owned_by_caller", "content_hash")
    ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    NUM_FRAMES_FIELD_NUMBER: _ClassVar[int]
    FRAME_TIME_FIELD_NUMBER: _ClassVar[int]
    FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    NUM_JOINTS_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    LICENCE_FIELD_NUMBER: _ClassVar[int]
    UPLOADED_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    STANDING_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    UP_AXIS_FIELD_NUMBER: _ClassVar[int]
    UNIT_FIELD_NUMBER: _ClassVar[int]
    METRES_PER_UNIT_FIELD_NUMBER: _ClassVar[int]
    UNITS_STATED_FIELD_NUMBER: _ClassVar[int]
    UNITS_REASON_FIELD_NUMBER: _ClassVar[int]
    SKELETON_GROUP_FIELD_NUMBER: _ClassVar[int]
    ENGINES_FIELD_NUMBER: _ClassVar[int]
    OWNED_BY_CALLER_FIELD_NUMBER: _ClassVar[int]
    CONTENT_HASH_FIELD_NUMBER: _ClassVar[int]
    id: str
    name: str
    num_frames: int
    frame_time: float
    frame_rate: float
    duration: float
    num_joints: int
    source: str
    licence: str
    uploaded: bool
    description: str
    standing_height: float
    up_axis: str
    unit: str
    metres_per_unit: float
    units_stated: bool
    units_reason: str
    skeleton_group: str
    engines: _containers.RepeatedCompositeFieldContainer[EngineSupport]
    owned_by_caller: bool
    content_hash: str
    def __init__(self, id: _Optional[str] = ..., name: _Optional[str] = ..., num_frames: _Optional[int] = ..., frame_time: _Optional[float] = ..., frame_rate: _Optional[float] = ..., duration: _Optional[float] = ..., num_joints: _Optional[int] = ..., source: _Optional[str] = ..., licence: _Optional[str] = ..., uploaded: _Optional[bool] = ..., description: _Optional[str] = ..., standing_height: _Optional[float] = ..., up_axis: _Optional[str] = ..., unit: _Optional[str] = ..., metres_per_unit: _Optional[float] = ..., units_stated: _Optional[bool] = ..., units_reason: _Optional[str] = ..., skeleton_group: _Optional[str] = ..., engines: _Optional[_Iterable[_Union[EngineSupport, _Mapping]]] = ..., owned_by_caller: _Optional[bool] = ..., content_hash: _Optional[str] = ...) -> None: ...

class EngineSupport(_message.Message):
    __slots__ = ("engine", "usable", "reason")
    ENGINE_FIELD_NUMBER: _ClassVar[int]
    USABLE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    engine: Engine
    usable: bool
    reason: str
    def __init__(self, engine: _Optional[_Union[Engine, str]] = ..., usable: _Optional[bool] = ..., reason: _Optional[str] = ...) -> None: ...

class GetLibraryStatusRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class PreparationTask(_message.Message):
    __slots__ = ("name", "done", "total", "ready", "message")
    NAME_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    READY_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    name: str
    done: int
    total: int
    ready: bool
    message: str
    def __init__(self, name: _Optional[str] = ..., done: _Optional[int] = ..., total: _Optional[int] = ..., ready: _Optional[bool] = ..., message: _Optional[str] = ...) -> None: ...

class LibraryStatus(_message.Message):
    __slots__ = ("motion_count", "tasks", "ready", "server_id")
    MOTION_COUNT_FIELD_NUMBER: _ClassVar[int]
    TASKS_FIELD_NUMBER: _ClassVar[int]
    READY_FIELD_NUMBER: _ClassVar[int]
    SERVER_ID_FIELD_NUMBER: _ClassVar[int]
    motion_count: int
    tasks: _containers.RepeatedCompositeFieldContainer[PreparationTask]
    ready: bool
    server_id: str
    def __init__(self, motion_count: _Optional[int] = ..., tasks: _Optional[_Iterable[_Union[PreparationTask, _Mapping]]] = ..., ready: _Optional[bool] = ..., server_id: _Optional[str] = ...) -> None: ...

class ListMotionsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListMotionsResponse(_message.Message):
    __slots__ = ("motions",)
    MOTIONS_FIELD_NUMBER: _ClassVar[int]
    motions: _containers.RepeatedCompositeFieldContainer[MotionInfo]
    def __init__(self, motions: _Optional[_Iterable[_Union[MotionInfo, _Mapping]]] = ...) -> None: ...

class GetMotionRequest(_message.Message):
    __slots__ = ("motion_id",)
    MOTION_ID_FIELD_NUMBER: _ClassVar[int]
    motion_id: str
    def __init__(self, motion_id: _Optional[str] = ...) -> None: ...

class StreamMotionRequest(_message.Message):
    __slots__ = ("motion_id", "max_frames_per_chunk", "max_frame_rate", "position_encoding")
    MOTION_ID_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAMES_PER_CHUNK_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    POSITION_ENCODING_FIELD_NUMBER: _ClassVar[int]
    motion_id: str
    max_frames_per_chunk: int
    max_frame_rate: float
    position_encoding: PositionEncoding
    def __init__(self, motion_id: _Optional[str] = ..., max_frames_per_chunk: _Optional[int] = ..., max_frame_rate: _Optional[float] = ..., position_encoding: _Optional[_Union[PositionEncoding, str]] = ...) -> None: ...

class UploadMotionRequest(_message.Message):
    __slots__ = ("name", "bvh")
    NAME_FIELD_NUMBER: _ClassVar[int]
    BVH_FIELD_NUMBER: _ClassVar[int]
    name: str
    bvh: bytes
    def __init__(self, name: _Optional[str] = ..., bvh: _Optional[bytes] = ...) -> None: ...

class RemoveMotionRequest(_message.Message):
    __slots__ = ("motion_id",)
    MOTION_ID_FIELD_NUMBER: _ClassVar[int]
    motion_id: str
    def __init__(self, motion_id: _Optional[str] = ...) -> None: ...

class RemoveMotionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GaOptions(_message.Message):
    __slots__ = ("preset", "population", "selection", "crossover_rate", "mutation_rate", "elitism", "tournament_size", "unique_children", "immigrants", "mutation_steps", "preference", "offspring", "exploration")
    PRESET_FIELD_NUMBER: _ClassVar[int]
    POPULATION_FIELD_NUMBER: _ClassVar[int]
    SELECTION_FIELD_NUMBER: _ClassVar[int]
    CROSSOVER_RATE_FIELD_NUMBER: _ClassVar[int]
    MUTATION_RATE_FIELD_NUMBER: _ClassVar[int]
    ELITISM_FIELD_NUMBER: _ClassVar[int]
    TOURNAMENT_SIZE_FIELD_NUMBER: _ClassVar[int]
    UNIQUE_CHILDREN_FIELD_NUMBER: _ClassVar[int]
    IMMIGRANTS_FIELD_NUMBER: _ClassVar[int]
    MUTATION_STEPS_FIELD_NUMBER: _ClassVar[int]
    PREFERENCE_FIELD_NUMBER: _ClassVar[int]
    OFFSPRING_FIELD_NUMBER: _ClassVar[int]
    EXPLORATION_FIELD_NUMBER: _ClassVar[int]
    preset: str
    population: int
    selection: str
    crossover_rate: float
    mutation_rate: float
    elitism: int
    tournament_size: int
    unique_children: bool
    immigrants: int
    mutation_steps: int
    preference: bool
    offspring: int
    exploration: float
    def __init__(self, preset: _Optional[str] = ..., population: _Optional[int] = ..., selection: _Optional[str] = ..., crossover_rate: _Optional[float] = ..., mutation_rate: _Optional[float] = ..., elitism: _Optional[int] = ..., tournament_size: _Optional[int] = ..., unique_children: _Optional[bool] = ..., immigrants: _Optional[int] = ..., mutation_steps: _Optional[int] = ..., preference: _Optional[bool] = ..., offspring: _Optional[int] = ..., exploration: _Optional[float] = ...) -> None: ...

class GenerateOptions(_message.Message):
    __slots__ = ("gene_length", "blend_frames", "metric", "blend", "motion_ids", "alignment", "threshold", "seam_limit", "pair_transitions", "pair_threshold", "mutation", "search", "transitions_per_cut")
    GENE_LENGTH_FIELD_NUMBER: _ClassVar[int]
    BLEND_FRAMES_FIELD_NUMBER: _ClassVar[int]
    METRIC_FIELD_NUMBER: _ClassVar[int]
    BLEND_FIELD_NUMBER: _ClassVar[int]
    MOTION_IDS_FIELD_NUMBER: _ClassVar[int]
    ALIGNMENT_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    SEAM_LIMIT_FIELD_NUMBER: _ClassVar[int]
    PAIR_TRANSITIONS_FIELD_NUMBER: _ClassVar[int]
    PAIR_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    MUTATION_FIELD_NUMBER: _ClassVar[int]
    SEARCH_FIELD_NUMBER: _ClassVar[int]
    TRANSITIONS_PER_CUT_FIELD_NUMBER: _ClassVar[int]
    gene_length: int
    blend_frames: int
    metric: str
    blend: str
    motion_ids: _containers.RepeatedScalarFieldContainer[str]
    alignment: str
    threshold: float
    seam_limit: float
    pair_transitions: int
    pair_threshold: float
    mutation: str
    search: str
    transitions_per_cut: int
    def __init__(self, gene_length: _Optional[int] = ..., blend_frames: _Optional[int] = ..., metric: _Optional[str] = ..., blend: _Optional[str] = ..., motion_ids: _Optional[_Iterable[str]] = ..., alignment: _Optional[str] = ..., threshold: _Optional[float] = ..., seam_limit: _Optional[float] = ..., pair_transitions: _Optional[int] = ..., pair_threshold: _Optional[float] = ..., mutation: _Optional[str] = ..., search: _Optional[str] = ..., transitions_per_cut: _Optional[int] = ...) -> None: ...

class EditOptions(_message.Message):
    __slots__ = ("motion_id", "weight_min", "weight_max", "wavelet", "boundary", "representation", "edit_root_translation", "crossover", "transform", "blend_alpha", "mutation_scale")
    MOTION_ID_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_MIN_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_MAX_FIELD_NUMBER: _ClassVar[int]
    WAVELET_FIELD_NUMBER: _ClassVar[int]
    BOUNDARY_FIELD_NUMBER: _ClassVar[int]
    REPRESENTATION_FIELD_NUMBER: _ClassVar[int]
    EDIT_ROOT_TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    CROSSOVER_FIELD_NUMBER: _ClassVar[int]
    TRANSFORM_FIELD_NUMBER: _ClassVar[int]
    BLEND_ALPHA_FIELD_NUMBER: _ClassVar[int]
    MUTATION_SCALE_FIELD_NUMBER: _ClassVar[int]
    motion_id: str
    weight_min: float
    weight_max: float
    wavelet: str
    boundary: str
    representation: str
    edit_root_translation: bool
    crossover: str
    transform: str
    blend_alpha: float
    mutation_scale: float
    def __init__(self, motion_id: _Optional[str] = ..., weight_min: _Optional[float] = ..., weight_max: _Optional[float] = ..., wavelet: _Optional[str] = ..., boundary: _Optional[str] = ..., representation: _Optional[str] = ..., edit_root_translation: _Optional[bool] = ..., crossover: _Optional[str] = ..., transform: _Optional[str] = ..., blend_alpha: _Optional[float] = ..., mutation_scale: _Optional[float] = ...) -> None: ...

class RetrieveOptions(_message.Message):
    __slots__ = ("results", "normalisation", "window_seconds", "smoothing", "shape_frame", "bad_fitness", "normal_fitness", "good_fitness", "entries", "descriptor")
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    NORMALISATION_FIELD_NUMBER: _ClassVar[int]
    WINDOW_SECONDS_FIELD_NUMBER: _ClassVar[int]
    SMOOTHING_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FRAME_FIELD_NUMBER: _ClassVar[int]
    BAD_FITNESS_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FITNESS_FIELD_NUMBER: _ClassVar[int]
    GOOD_FITNESS_FIELD_NUMBER: _ClassVar[int]
    ENTRIES_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTOR_FIELD_NUMBER: _ClassVar[int]
    results: int
    normalisation: str
    window_seconds: float
    smoothing: float
    shape_frame: str
    bad_fitness: float
    normal_fitness: float
    good_fitness: float
    entries: _containers.RepeatedScalarFieldContainer[str]
    descriptor: str
    def __init__(self, results: _Optional[int] = ..., normalisation: _Optional[str] = ..., window_seconds: _Optional[float] = ..., smoothing: _Optional[float] = ..., shape_frame: _Optional[str] = ..., bad_fitness: _Optional[float] = ..., normal_fitness: _Optional[float] = ..., good_fitness: _Optional[float] = ..., entries: _Optional[_Iterable[str]] = ..., descriptor: _Optional[str] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("engine", "ga", "generate", "edit", "retrieve", "seed")
    ENGINE_FIELD_NUMBER: _ClassVar[int]
    GA_FIELD_NUMBER: _ClassVar[int]
    GENERATE_FIELD_NUMBER: _ClassVar[int]
    EDIT_FIELD_NUMBER: _ClassVar[int]
    RETRIEVE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    engine: Engine
    ga: GaOptions
    generate: GenerateOptions
    edit: EditOptions
    retrieve: RetrieveOptions
    seed: int
    def __init__(self, engine: _Optional[_Union[Engine, str]] = ..., ga: _Optional[_Union[GaOptions, _Mapping]] = ..., generate: _Optional[_Union[GenerateOptions, _Mapping]] = ..., edit: _Optional[_Union[EditOptions, _Mapping]] = ..., retrieve: _Optional[_Union[RetrieveOptions, _Mapping]] = ..., seed: _Optional[int] = ...) -> None: ...

class CreateSessionResponse(_message.Message):
    __slots__ = ("session", "secret")
    SESSION_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    session: SessionState
    secret: str
    def __init__(self, session: _Optional[_Union[SessionState, _Mapping]] = ..., secret: _Optional[str] = ...) -> None: ...

class SessionRef(_message.Message):
    __slots__ = ("session_id", "secret")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    secret: str
    def __init__(self, session_id: _Optional[str] = ..., secret: _Optional[str] = ...) -> None: ...

class ListSessionsRequest(_message.Message):
    __slots__ = ("sessions", "page_token")
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    sessions: _containers.RepeatedCompositeFieldContainer[SessionRef]
    page_token: str
    def __init__(self, sessions: _Optional[_Iterable[_Union[SessionRef, _Mapping]]] = ..., page_token: _Optional[str] = ...) -> None: ...

class ListSessionsResponse(_message.Message):
    __slots__ = ("sessions", "next_page_token")
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    NEXT_PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    sessions: _containers.RepeatedCompositeFieldContainer[SessionState]
    next_page_token: str
    def __init__(self, sessions: _Optional[_Iterable[_Union[SessionState, _Mapping]]] = ..., next_page_token: _Optional[str] = ...) -> None: ...

class DeleteSessionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GenerationInfo(_message.Message):
    __slots__ = ("generation_id", "parent_id", "depth", "candidate_count", "rated", "scores", "levels", "labels")
    GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    PARENT_ID_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    CANDIDATE_COUNT_FIELD_NUMBER: _ClassVar[int]
    RATED_FIELD_NUMBER: _ClassVar[int]
    SCORES_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    LABELS_FIELD_NUMBER: _ClassVar[int]
    generation_id: int
    parent_id: int
    depth: int
    candidate_count: int
    rated: bool
    scores: _containers.RepeatedScalarFieldContainer[int]
    levels: _containers.RepeatedScalarFieldContainer[Level]
    labels: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, generation_id: _Optional[int] = ..., parent_id: _Optional[int] = ..., depth: _Optional[int] = ..., candidate_count: _Optional[int] = ..., rated: _Optional[bool] = ..., scores: _Optional[_Iterable[int]] = ..., levels: _Optional[_Iterable[_Union[Level, str]]] = ..., labels: _Optional[_Iterable[str]] = ...) -> None: ...

class SessionState(_message.Message):
    __slots__ = ("session_id", "engine", "seed", "ga", "generate", "edit", "retrieve", "current_generation_id", "generations", "created_at", "band_count", "min_score", "max_score", "engine_info")
    class EngineInfoEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    ENGINE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    GA_FIELD_NUMBER: _ClassVar[int]
    GENERATE_FIELD_NUMBER: _ClassVar[int]
    EDIT_FIELD_NUMBER: _ClassVar[int]
    RETRIEVE_FIELD_NUMBER: _ClassVar[int]
    CURRENT_GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    GENERATIONS_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_FIELD_NUMBER: _ClassVar[int]
    BAND_COUNT_FIELD_NUMBER: _ClassVar[int]
    MIN_SCORE_FIELD_NUMBER: _ClassVar[int]
    MAX_SCORE_FIELD_NUMBER: _ClassVar[int]
    ENGINE_INFO_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    engine: Engine
    seed: int
    ga: GaOptions
    generate: GenerateOptions
    edit: EditOptions
    retrieve: RetrieveOptions
    current_generation_id: int
    generations: _containers.RepeatedCompositeFieldContainer[GenerationInfo]
    created_at: float
    band_count: int
    min_score: int
    max_score: int
    engine_info: _containers.ScalarMap[str, str]
    def __init__(self, session_id: _Optional[str] = ..., engine: _Optional[_Union[Engine, str]] = ..., seed: _Optional[int] = ..., ga: _Optional[_Union[GaOptions, _Mapping]] = ..., generate: _Optional[_Union[GenerateOptions, _Mapping]] = ..., edit: _Optional[_Union[EditOptions, _Mapping]] = ..., retrieve: _Optional[_Union[RetrieveOptions, _Mapping]] = ..., current_generation_id: _Optional[int] = ..., generations: _Optional[_Iterable[_Union[GenerationInfo, _Mapping]]] = ..., created_at: _Optional[float] = ..., band_count: _Optional[int] = ..., min_score: _Optional[int] = ..., max_score: _Optional[int] = ..., engine_info: _Optional[_Mapping[str, str]] = ...) -> None: ...

class StreamGenerationRequest(_message.Message):
    __slots__ = ("session_id", "secret", "generation_id", "max_frames_per_chunk", "max_frame_rate", "position_encoding")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAMES_PER_CHUNK_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAME_RATE_FIELD_NUMBER: _ClassVar[int]
    POSITION_ENCODING_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    secret: str
    generation_id: int
    max_frames_per_chunk: int
    max_frame_rate: float
    position_encoding: PositionEncoding
    def __init__(self, session_id: _Optional[str] = ..., secret: _Optional[str] = ..., generation_id: _Optional[int] = ..., max_frames_per_chunk: _Optional[int] = ..., max_frame_rate: _Optional[float] = ..., position_encoding: _Optional[_Union[PositionEncoding, str]] = ...) -> None: ...

class RateRequest(_message.Message):
    __slots__ = ("session_id", "secret", "generation_id", "scores", "levels", "request_id")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    SCORES_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    secret: str
    generation_id: int
    scores: _containers.RepeatedScalarFieldContainer[int]
    levels: _containers.RepeatedScalarFieldContainer[Level]
    request_id: str
    def __init__(self, session_id: _Optional[str] = ..., secret: _Optional[str] = ..., generation_id: _Optional[int] = ..., scores: _Optional[_Iterable[int]] = ..., levels: _Optional[_Iterable[_Union[Level, str]]] = ..., request_id: _Optional[str] = ...) -> None: ...

class BranchRequest(_message.Message):
    __slots__ = ("session_id", "secret", "generation_id")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    secret: str
    generation_id: int
    def __init__(self, session_id: _Optional[str] = ..., secret: _Optional[str] = ..., generation_id: _Optional[int] = ...) -> None: ...

class CandidateRef(_message.Message):
    __slots__ = ("session_id", "secret", "generation_id", "candidate_index")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SECRET_FIELD_NUMBER: _ClassVar[int]
    GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    CANDIDATE_INDEX_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    secret: str
    generation_id: int
    candidate_index: int
    def __init__(self, session_id: _Optional[str] = ..., secret: _Optional[str] = ..., generation_id: _Optional[int] = ..., candidate_index: _Optional[int] = ...) -> None: ...

class ExportCandidateResponse(_message.Message):
    __slots__ = ("filename", "bvh")
    FILENAME_FIELD_NUMBER: _ClassVar[int]
    BVH_FIELD_NUMBER: _ClassVar[int]
    filename: str
    bvh: str
    def __init__(self, filename: _Optional[str] = ..., bvh: _Optional[str] = ...) -> None: ...

class Skeleton(_message.Message):
    __slots__ = ("joint_names", "parents", "is_end_site", "rest_offsets")
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    PARENTS_FIELD_NUMBER: _ClassVar[int]
    IS_END_SITE_FIELD_NUMBER: _ClassVar[int]
    REST_OFFSETS_FIELD_NUMBER: _ClassVar[int]
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    parents: _containers.RepeatedScalarFieldContainer[int]
    is_end_site: _containers.RepeatedScalarFieldContainer[bool]
    rest_offsets: bytes
    def __init__(self, joint_names: _Optional[_Iterable[str]] = ..., parents: _Optional[_Iterable[int]] = ..., is_end_site: _Optional[_Iterable[bool]] = ..., rest_offsets: _Optional[bytes] = ...) -> None: ...

class CandidateHeader(_message.Message):
    __slots__ = ("skeleton", "frame_time", "num_frames", "label", "motion_id", "start_time", "end_time", "frame_step")
    SKELETON_FIELD_NUMBER: _ClassVar[int]
    FRAME_TIME_FIELD_NUMBER: _ClassVar[int]
    NUM_FRAMES_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    MOTION_ID_FIELD_NUMBER: _ClassVar[int]
    START_TIME_FIELD_NUMBER: _ClassVar[int]
    END_TIME_FIELD_NUMBER: _ClassVar[int]
    FRAME_STEP_FIELD_NUMBER: _ClassVar[int]
    skeleton: Skeleton
    frame_time: float
    num_frames: int
    label: str
    motion_id: str
    start_time: float
    end_time: float
    frame_step: int
    def __init__(self, skeleton: _Optional[_Union[Skeleton, _Mapping]] = ..., frame_time: _Optional[float] = ..., num_frames: _Optional[int] = ..., label: _Optional[str] = ..., motion_id: _Optional[str] = ..., start_time: _Optional[float] = ..., end_time: _Optional[float] = ..., frame_step: _Optional[int] = ...) -> None: ...

class FrameChunk(_message.Message):
    __slots__ = ("first_frame", "num_frames", "num_joints", "positions", "positions_int16", "origin", "scale")
    FIRST_FRAME_FIELD_NUMBER: _ClassVar[int]
    NUM_FRAMES_FIELD_NUMBER: _ClassVar[int]
    NUM_JOINTS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_INT16_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    SCALE_FIELD_NUMBER: _ClassVar[int]
    first_frame: int
    num_frames: int
    num_joints: int
    positions: bytes
    positions_int16: bytes
    origin: _containers.RepeatedScalarFieldContainer[float]
    scale: float
    def __init__(self, first_frame: _Optional[int] = ..., num_frames: _Optional[int] = ..., num_joints: _Optional[int] = ..., positions: _Optional[bytes] = ..., positions_int16: _Optional[bytes] = ..., origin: _Optional[_Iterable[float]] = ..., scale: _Optional[float] = ...) -> None: ...

class MotionChunk(_message.Message):
    __slots__ = ("candidate_index", "candidate_count", "generation_id", "header", "frames")
    CANDIDATE_INDEX_FIELD_NUMBER: _ClassVar[int]
    CANDIDATE_COUNT_FIELD_NUMBER: _ClassVar[int]
    GENERATION_ID_FIELD_NUMBER: _ClassVar[int]
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    candidate_index: int
    candidate_count: int
    generation_id: int
    header: CandidateHeader
    frames: FrameChunk
    def __init__(self, candidate_index: _Optional[int] = ..., candidate_count: _Optional[int] = ..., generation_id: _Optional[int] = ..., header: _Optional[_Union[CandidateHeader, _Mapping]] = ..., frames: _Optional[_Union[FrameChunk, _Mapping]] = ...) -> None: ...
