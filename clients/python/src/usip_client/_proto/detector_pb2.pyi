from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Layout(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LAYOUT_UNSPECIFIED: _ClassVar[Layout]
    LAYOUT_XYZ: _ClassVar[Layout]
    LAYOUT_XYZI: _ClassVar[Layout]

class CloudFormat(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CLOUD_FORMAT_RECORDS: _ClassVar[CloudFormat]
    CLOUD_FORMAT_KITTI_BIN: _ClassVar[CloudFormat]
    CLOUD_FORMAT_PCD: _ClassVar[CloudFormat]
    CLOUD_FORMAT_PLY: _ClassVar[CloudFormat]
    CLOUD_FORMAT_POINTCLOUD2: _ClassVar[CloudFormat]

class Descriptor(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DESCRIPTOR_NONE: _ClassVar[Descriptor]
    DESCRIPTOR_FPFH: _ClassVar[Descriptor]
    DESCRIPTOR_SHOT: _ClassVar[Descriptor]
    DESCRIPTOR_LEARNED: _ClassVar[Descriptor]

class Refine(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    REFINE_DEFAULT: _ClassVar[Refine]
    REFINE_NONE: _ClassVar[Refine]
    REFINE_ICP: _ClassVar[Refine]
LAYOUT_UNSPECIFIED: Layout
LAYOUT_XYZ: Layout
LAYOUT_XYZI: Layout
CLOUD_FORMAT_RECORDS: CloudFormat
CLOUD_FORMAT_KITTI_BIN: CloudFormat
CLOUD_FORMAT_PCD: CloudFormat
CLOUD_FORMAT_PLY: CloudFormat
CLOUD_FORMAT_POINTCLOUD2: CloudFormat
DESCRIPTOR_NONE: Descriptor
DESCRIPTOR_FPFH: Descriptor
DESCRIPTOR_SHOT: Descriptor
DESCRIPTOR_LEARNED: Descriptor
REFINE_DEFAULT: Refine
REFINE_NONE: Refine
REFINE_ICP: Refine

class Cloud(_message.Message):
    __slots__ = ("layout", "data", "format", "pointcloud2")
    LAYOUT_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    POINTCLOUD2_FIELD_NUMBER: _ClassVar[int]
    layout: Layout
    data: bytes
    format: CloudFormat
    pointcloud2: PointCloud2
    def __init__(self, layout: _Optional[_Union[Layout, str]] = ..., data: _Optional[bytes] = ..., format: _Optional[_Union[CloudFormat, str]] = ..., pointcloud2: _Optional[_Union[PointCloud2, _Mapping]] = ...) -> None: ...

class PointField(_message.Message):
    __slots__ = ("name", "offset", "datatype", "count")
    NAME_FIELD_NUMBER: _ClassVar[int]
    OFFSET_FIELD_NUMBER: _ClassVar[int]
    DATATYPE_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    name: str
    offset: int
    datatype: int
    count: int
    def __init__(self, name: _Optional[str] = ..., offset: _Optional[int] = ..., datatype: _Optional[int] = ..., count: _Optional[int] = ...) -> None: ...

class PointCloud2(_message.Message):
    __slots__ = ("height", "width", "fields", "is_bigendian", "point_step", "row_step", "data", "is_dense")
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    FIELDS_FIELD_NUMBER: _ClassVar[int]
    IS_BIGENDIAN_FIELD_NUMBER: _ClassVar[int]
    POINT_STEP_FIELD_NUMBER: _ClassVar[int]
    ROW_STEP_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    IS_DENSE_FIELD_NUMBER: _ClassVar[int]
    height: int
    width: int
    fields: _containers.RepeatedCompositeFieldContainer[PointField]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool
    def __init__(self, height: _Optional[int] = ..., width: _Optional[int] = ..., fields: _Optional[_Iterable[_Union[PointField, _Mapping]]] = ..., is_bigendian: _Optional[bool] = ..., point_step: _Optional[int] = ..., row_step: _Optional[int] = ..., data: _Optional[bytes] = ..., is_dense: _Optional[bool] = ...) -> None: ...

class DetectOptions(_message.Message):
    __slots__ = ("keypoint_count", "sigma_threshold", "nms_radius", "seed", "descriptor", "descriptor_radius", "viewpoint")
    KEYPOINT_COUNT_FIELD_NUMBER: _ClassVar[int]
    SIGMA_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    NMS_RADIUS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTOR_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTOR_RADIUS_FIELD_NUMBER: _ClassVar[int]
    VIEWPOINT_FIELD_NUMBER: _ClassVar[int]
    keypoint_count: int
    sigma_threshold: float
    nms_radius: float
    seed: int
    descriptor: Descriptor
    descriptor_radius: float
    viewpoint: Viewpoint
    def __init__(self, keypoint_count: _Optional[int] = ..., sigma_threshold: _Optional[float] = ..., nms_radius: _Optional[float] = ..., seed: _Optional[int] = ..., descriptor: _Optional[_Union[Descriptor, str]] = ..., descriptor_radius: _Optional[float] = ..., viewpoint: _Optional[_Union[Viewpoint, _Mapping]] = ...) -> None: ...

class Viewpoint(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Descriptors(_message.Message):
    __slots__ = ("kind", "dim", "radius", "data")
    KIND_FIELD_NUMBER: _ClassVar[int]
    DIM_FIELD_NUMBER: _ClassVar[int]
    RADIUS_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    kind: Descriptor
    dim: int
    radius: float
    data: bytes
    def __init__(self, kind: _Optional[_Union[Descriptor, str]] = ..., dim: _Optional[int] = ..., radius: _Optional[float] = ..., data: _Optional[bytes] = ...) -> None: ...

class DetectRequest(_message.Message):
    __slots__ = ("id", "cloud", "options", "model")
    ID_FIELD_NUMBER: _ClassVar[int]
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    id: str
    cloud: Cloud
    options: DetectOptions
    model: str
    def __init__(self, id: _Optional[str] = ..., cloud: _Optional[_Union[Cloud, _Mapping]] = ..., options: _Optional[_Union[DetectOptions, _Mapping]] = ..., model: _Optional[str] = ...) -> None: ...

class Keypoint(_message.Message):
    __slots__ = ("x", "y", "z", "sigma")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    SIGMA_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    sigma: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., sigma: _Optional[float] = ...) -> None: ...

class Timings(_message.Message):
    __slots__ = ("queue", "preprocess", "normals", "sampling", "grouping", "network", "select", "describe")
    QUEUE_FIELD_NUMBER: _ClassVar[int]
    PREPROCESS_FIELD_NUMBER: _ClassVar[int]
    NORMALS_FIELD_NUMBER: _ClassVar[int]
    SAMPLING_FIELD_NUMBER: _ClassVar[int]
    GROUPING_FIELD_NUMBER: _ClassVar[int]
    NETWORK_FIELD_NUMBER: _ClassVar[int]
    SELECT_FIELD_NUMBER: _ClassVar[int]
    DESCRIBE_FIELD_NUMBER: _ClassVar[int]
    queue: float
    preprocess: float
    normals: float
    sampling: float
    grouping: float
    network: float
    select: float
    describe: float
    def __init__(self, queue: _Optional[float] = ..., preprocess: _Optional[float] = ..., normals: _Optional[float] = ..., sampling: _Optional[float] = ..., grouping: _Optional[float] = ..., network: _Optional[float] = ..., select: _Optional[float] = ..., describe: _Optional[float] = ...) -> None: ...

class Error(_message.Message):
    __slots__ = ("code", "message", "reason")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    reason: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ..., reason: _Optional[str] = ...) -> None: ...

class DetectResponse(_message.Message):
    __slots__ = ("id", "keypoints", "proposals", "timings", "model_version", "error", "descriptors")
    ID_FIELD_NUMBER: _ClassVar[int]
    KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    PROPOSALS_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTORS_FIELD_NUMBER: _ClassVar[int]
    id: str
    keypoints: _containers.RepeatedCompositeFieldContainer[Keypoint]
    proposals: int
    timings: Timings
    model_version: str
    error: Error
    descriptors: Descriptors
    def __init__(self, id: _Optional[str] = ..., keypoints: _Optional[_Iterable[_Union[Keypoint, _Mapping]]] = ..., proposals: _Optional[int] = ..., timings: _Optional[_Union[Timings, _Mapping]] = ..., model_version: _Optional[str] = ..., error: _Optional[_Union[Error, _Mapping]] = ..., descriptors: _Optional[_Union[Descriptors, _Mapping]] = ...) -> None: ...

class DetectBatchRequest(_message.Message):
    __slots__ = ("requests", "model")
    REQUESTS_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    requests: _containers.RepeatedCompositeFieldContainer[DetectRequest]
    model: str
    def __init__(self, requests: _Optional[_Iterable[_Union[DetectRequest, _Mapping]]] = ..., model: _Optional[str] = ...) -> None: ...

class DetectBatchResponse(_message.Message):
    __slots__ = ("results",)
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    results: _containers.RepeatedCompositeFieldContainer[DetectResponse]
    def __init__(self, results: _Optional[_Iterable[_Union[DetectResponse, _Mapping]]] = ...) -> None: ...

class GetModelRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class ListModelsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListModelsResponse(_message.Message):
    __slots__ = ("models",)
    MODELS_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ServedModel]
    def __init__(self, models: _Optional[_Iterable[_Union[ServedModel, _Mapping]]] = ...) -> None: ...

class ServedModel(_message.Message):
    __slots__ = ("info", "default", "memory_bytes")
    INFO_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_FIELD_NUMBER: _ClassVar[int]
    MEMORY_BYTES_FIELD_NUMBER: _ClassVar[int]
    info: ModelInfo
    default: bool
    memory_bytes: int
    def __init__(self, info: _Optional[_Union[ModelInfo, _Mapping]] = ..., default: _Optional[bool] = ..., memory_bytes: _Optional[int] = ...) -> None: ...

class Limits(_message.Message):
    __slots__ = ("max_points", "min_points", "max_keypoints", "max_batch", "max_batch_clouds", "max_batch_points", "max_body_bytes", "max_concurrent", "max_stream_in_flight")
    MAX_POINTS_FIELD_NUMBER: _ClassVar[int]
    MIN_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_CLOUDS_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_BODY_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_CONCURRENT_FIELD_NUMBER: _ClassVar[int]
    MAX_STREAM_IN_FLIGHT_FIELD_NUMBER: _ClassVar[int]
    max_points: int
    min_points: int
    max_keypoints: int
    max_batch: int
    max_batch_clouds: int
    max_batch_points: int
    max_body_bytes: int
    max_concurrent: int
    max_stream_in_flight: int
    def __init__(self, max_points: _Optional[int] = ..., min_points: _Optional[int] = ..., max_keypoints: _Optional[int] = ..., max_batch: _Optional[int] = ..., max_batch_clouds: _Optional[int] = ..., max_batch_points: _Optional[int] = ..., max_body_bytes: _Optional[int] = ..., max_concurrent: _Optional[int] = ..., max_stream_in_flight: _Optional[int] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "config", "sha256", "limits", "descriptors")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    CONFIG_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTORS_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    config: str
    sha256: str
    limits: Limits
    descriptors: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., config: _Optional[str] = ..., sha256: _Optional[str] = ..., limits: _Optional[_Union[Limits, _Mapping]] = ..., descriptors: _Optional[_Iterable[str]] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("matrix",)
    MATRIX_FIELD_NUMBER: _ClassVar[int]
    matrix: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, matrix: _Optional[_Iterable[float]] = ...) -> None: ...

class RegisterOptions(_message.Message):
    __slots__ = ("detect", "inlier_threshold", "max_iterations", "confidence", "mutual", "ratio", "refine", "yaw_only", "prior", "prior_max_translation", "prior_max_rotation_deg")
    DETECT_FIELD_NUMBER: _ClassVar[int]
    INLIER_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    MAX_ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    MUTUAL_FIELD_NUMBER: _ClassVar[int]
    RATIO_FIELD_NUMBER: _ClassVar[int]
    REFINE_FIELD_NUMBER: _ClassVar[int]
    YAW_ONLY_FIELD_NUMBER: _ClassVar[int]
    PRIOR_FIELD_NUMBER: _ClassVar[int]
    PRIOR_MAX_TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    PRIOR_MAX_ROTATION_DEG_FIELD_NUMBER: _ClassVar[int]
    detect: DetectOptions
    inlier_threshold: float
    max_iterations: int
    confidence: float
    mutual: bool
    ratio: float
    refine: Refine
    yaw_only: bool
    prior: Pose
    prior_max_translation: float
    prior_max_rotation_deg: float
    def __init__(self, detect: _Optional[_Union[DetectOptions, _Mapping]] = ..., inlier_threshold: _Optional[float] = ..., max_iterations: _Optional[int] = ..., confidence: _Optional[float] = ..., mutual: _Optional[bool] = ..., ratio: _Optional[float] = ..., refine: _Optional[_Union[Refine, str]] = ..., yaw_only: _Optional[bool] = ..., prior: _Optional[_Union[Pose, _Mapping]] = ..., prior_max_translation: _Optional[float] = ..., prior_max_rotation_deg: _Optional[float] = ...) -> None: ...

class RegisterRequest(_message.Message):
    __slots__ = ("id", "source", "target", "options", "model")
    ID_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    id: str
    source: Cloud
    target: Cloud
    options: RegisterOptions
    model: str
    def __init__(self, id: _Optional[str] = ..., source: _Optional[_Union[Cloud, _Mapping]] = ..., target: _Optional[_Union[Cloud, _Mapping]] = ..., options: _Optional[_Union[RegisterOptions, _Mapping]] = ..., model: _Optional[str] = ...) -> None: ...

class Features(_message.Message):
    __slots__ = ("keypoints", "descriptors")
    KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTORS_FIELD_NUMBER: _ClassVar[int]
    keypoints: _containers.RepeatedCompositeFieldContainer[Keypoint]
    descriptors: Descriptors
    def __init__(self, keypoints: _Optional[_Iterable[_Union[Keypoint, _Mapping]]] = ..., descriptors: _Optional[_Union[Descriptors, _Mapping]] = ...) -> None: ...

class RegisterFeaturesRequest(_message.Message):
    __slots__ = ("id", "source", "target", "options")
    ID_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    id: str
    source: Features
    target: Features
    options: RegisterOptions
    def __init__(self, id: _Optional[str] = ..., source: _Optional[_Union[Features, _Mapping]] = ..., target: _Optional[_Union[Features, _Mapping]] = ..., options: _Optional[_Union[RegisterOptions, _Mapping]] = ...) -> None: ...

class RegisterTimings(_message.Message):
    __slots__ = ("detect", "describe", "matching", "ransac", "refine")
    DETECT_FIELD_NUMBER: _ClassVar[int]
    DESCRIBE_FIELD_NUMBER: _ClassVar[int]
    MATCHING_FIELD_NUMBER: _ClassVar[int]
    RANSAC_FIELD_NUMBER: _ClassVar[int]
    REFINE_FIELD_NUMBER: _ClassVar[int]
    detect: float
    describe: float
    matching: float
    ransac: float
    refine: float
    def __init__(self, detect: _Optional[float] = ..., describe: _Optional[float] = ..., matching: _Optional[float] = ..., ransac: _Optional[float] = ..., refine: _Optional[float] = ...) -> None: ...

class RegisterResponse(_message.Message):
    __slots__ = ("id", "transform", "inliers", "inlier_ratio", "correspondences", "iterations", "fitness", "rmse", "information", "converged", "reason", "timings", "model_version", "source_keypoints", "target_keypoints")
    ID_FIELD_NUMBER: _ClassVar[int]
    TRANSFORM_FIELD_NUMBER: _ClassVar[int]
    INLIERS_FIELD_NUMBER: _ClassVar[int]
    INLIER_RATIO_FIELD_NUMBER: _ClassVar[int]
    CORRESPONDENCES_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    FITNESS_FIELD_NUMBER: _ClassVar[int]
    RMSE_FIELD_NUMBER: _ClassVar[int]
    INFORMATION_FIELD_NUMBER: _ClassVar[int]
    CONVERGED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    TARGET_KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    id: str
    transform: _containers.RepeatedScalarFieldContainer[float]
    inliers: int
    inlier_ratio: float
    correspondences: int
    iterations: int
    fitness: float
    rmse: float
    information: _containers.RepeatedScalarFieldContainer[float]
    converged: bool
    reason: str
    timings: RegisterTimings
    model_version: str
    source_keypoints: int
    target_keypoints: int
    def __init__(self, id: _Optional[str] = ..., transform: _Optional[_Iterable[float]] = ..., inliers: _Optional[int] = ..., inlier_ratio: _Optional[float] = ..., correspondences: _Optional[int] = ..., iterations: _Optional[int] = ..., fitness: _Optional[float] = ..., rmse: _Optional[float] = ..., information: _Optional[_Iterable[float]] = ..., converged: _Optional[bool] = ..., reason: _Optional[str] = ..., timings: _Optional[_Union[RegisterTimings, _Mapping]] = ..., model_version: _Optional[str] = ..., source_keypoints: _Optional[int] = ..., target_keypoints: _Optional[int] = ...) -> None: ...

class RegisterCandidatesRequest(_message.Message):
    __slots__ = ("id", "source", "candidates", "options", "model")
    ID_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    id: str
    source: Cloud
    candidates: _containers.RepeatedCompositeFieldContainer[Cloud]
    options: RegisterOptions
    model: str
    def __init__(self, id: _Optional[str] = ..., source: _Optional[_Union[Cloud, _Mapping]] = ..., candidates: _Optional[_Iterable[_Union[Cloud, _Mapping]]] = ..., options: _Optional[_Union[RegisterOptions, _Mapping]] = ..., model: _Optional[str] = ...) -> None: ...

class CandidateResult(_message.Message):
    __slots__ = ("registration", "error", "score")
    REGISTRATION_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    registration: RegisterResponse
    error: Error
    score: float
    def __init__(self, registration: _Optional[_Union[RegisterResponse, _Mapping]] = ..., error: _Optional[_Union[Error, _Mapping]] = ..., score: _Optional[float] = ...) -> None: ...

class RegisterCandidatesResponse(_message.Message):
    __slots__ = ("id", "results", "best")
    ID_FIELD_NUMBER: _ClassVar[int]
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    BEST_FIELD_NUMBER: _ClassVar[int]
    id: str
    results: _containers.RepeatedCompositeFieldContainer[CandidateResult]
    best: int
    def __init__(self, id: _Optional[str] = ..., results: _Optional[_Iterable[_Union[CandidateResult, _Mapping]]] = ..., best: _Optional[int] = ...) -> None: ...

class RegisterStreamRequest(_message.Message):
    __slots__ = ("id", "cloud", "options", "model")
    ID_FIELD_NUMBER: _ClassVar[int]
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    id: str
    cloud: Cloud
    options: RegisterOptions
    model: str
    def __init__(self, id: _Optional[str] = ..., cloud: _Optional[_Union[Cloud, _Mapping]] = ..., options: _Optional[_Union[RegisterOptions, _Mapping]] = ..., model: _Optional[str] = ...) -> None: ...

class RegisterStreamResponse(_message.Message):
    __slots__ = ("id", "registration", "pose", "extrapolated", "error")
    ID_FIELD_NUMBER: _ClassVar[int]
    REGISTRATION_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    EXTRAPOLATED_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    id: str
    registration: RegisterResponse
    pose: _containers.RepeatedScalarFieldContainer[float]
    extrapolated: bool
    error: Error
    def __init__(self, id: _Optional[str] = ..., registration: _Optional[_Union[RegisterResponse, _Mapping]] = ..., pose: _Optional[_Iterable[float]] = ..., extrapolated: _Optional[bool] = ..., error: _Optional[_Union[Error, _Mapping]] = ...) -> None: ...
