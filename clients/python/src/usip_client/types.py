"""What the client returns: numpy arrays in plain dataclasses."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Iterator, List, Optional

import numpy as np

if TYPE_CHECKING:
    from .errors import UsipError


@dataclass(eq=False)
class DetectResult:
    """Keypoints of one cloud, most stable (smallest sigma) first."""

    #: (K, 3) float32 keypoint positions in metres.
    positions: np.ndarray
    #: (K,) float32 uncertainties; smaller is more stable.
    sigmas: np.ndarray
    #: (K, D) float32 descriptors when the request asked for one (D = 33 FPFH, 352 SHOT), else None.
    descriptors: Optional[np.ndarray]
    #: Candidates before the sigma threshold, NMS and the count cut.
    proposals: int
    #: Seconds in each stage: queue, preprocess, normals, sampling, grouping, network, select, describe.
    timings: dict[str, float]
    model_version: str
    #: The request's id, as echoed by the server.
    id: str = ""
    #: "fpfh" or "shot" when descriptors are present.
    descriptor_kind: Optional[str] = None
    #: The descriptors' support radius in metres, when present.
    descriptor_radius: Optional[float] = None

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    @property
    def keypoints(self) -> np.ndarray:
        """(K, 4) float32: x, y, z, sigma."""
        return np.hstack([self.positions, self.sigmas[:, None]]).astype(np.float32)

    def features(self) -> "Features":
        """The keypoints and their descriptors, to store and register later (`register_features`)."""
        if self.descriptors is None or self.descriptor_kind is None:
            raise ValueError("this detection carries no descriptors: detect with "
                             "descriptor='fpfh' or 'shot'")
        return Features(positions=self.positions, descriptors=self.descriptors,
                        kind=self.descriptor_kind,
                        radius=1.5 if self.descriptor_radius is None else self.descriptor_radius,
                        sigmas=self.sigmas)


@dataclass(eq=False)
class Features:
    """A stored detection: keypoints with one descriptor each (`DetectResult.features()`, or
    arrays kept from one), what `register_features` registers without the clouds."""

    #: (K, 3) keypoint positions in metres.
    positions: np.ndarray
    #: (K, D) descriptors, D = 33 for "fpfh", 352 for "shot".
    descriptors: np.ndarray
    #: "fpfh" or "shot".
    kind: str
    #: The descriptors' support radius in metres.
    radius: float = 1.5
    #: (K,) sigmas; None sends zeros (registration does not read them).
    sigmas: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return int(np.asarray(self.positions).shape[0])


@dataclass(eq=False)
class Registration:
    """The pose of the source cloud in the target's frame."""

    #: (4, 4) float64 rigid transform mapping source points into the target frame.
    transform: np.ndarray
    #: RANSAC inliers after the least-squares refit.
    inliers: int
    inlier_ratio: float
    correspondences: int
    iterations: int
    #: After ICP: share of source voxel points with a target point within 1 m, and their RMSE; None without ICP.
    fitness: Optional[float]
    rmse: Optional[float]
    #: (6, 6) float64 information matrix of the pose (rotation first, as Open3D).
    information: np.ndarray
    #: Whether the pose is trusted, and why.
    converged: bool
    reason: str
    #: Seconds: detect (both clouds, one pass), matching, ransac, refine (and describe over gRPC).
    timings: dict[str, float]
    model_version: str
    source_keypoints: int
    target_keypoints: int
    id: str = ""
    #: (M, 2) int (source keypoint, target keypoint) of each inlier: over HTTP only, None over gRPC.
    inlier_pairs: Optional[np.ndarray] = None


@dataclass(frozen=True)
class Limits:
    """What the server accepts."""

    max_points: int
    min_points: int
    max_keypoints: int
    max_batch: int
    max_batch_clouds: int
    max_batch_points: int
    max_body_bytes: int
    max_concurrent: int
    max_stream_in_flight: int


@dataclass(eq=False)
class ModelInfo:
    """The served model and the server's limits."""

    name: str
    version: str
    #: The model configuration (its manifest's JSON object).
    config: dict[str, Any]
    #: SHA-256 of the weights, hex.
    sha256: str
    limits: Limits
    #: The descriptors it serves by name: "fpfh", "shot", and "learned" when it ships one.
    descriptors: List[str] = field(default_factory=list)


@dataclass(eq=False)
class CandidateResult:
    """The source registered onto one candidate of `register_candidates`."""

    #: None when `error` is set.
    registration: Optional[Registration]
    #: This candidate was refused or could not be registered (the others went on).
    error: Optional["UsipError"]
    #: RANSAC inliers of a converged registration, 0 otherwise: how candidates rank.
    score: float
    #: Its position among the candidates.
    index: int


@dataclass(eq=False)
class Candidates:
    """`register_candidates`: one result per candidate, in order, and the best."""

    results: List[CandidateResult]
    #: Index of the converged candidate with the highest score; None when none converged.
    best: Optional[int]
    id: str = ""

    def __len__(self) -> int:
        return len(self.results)

    def __getitem__(self, i: int) -> CandidateResult:
        return self.results[i]

    def __iter__(self) -> Iterator[CandidateResult]:
        return iter(self.results)

    @property
    def scores(self) -> np.ndarray:
        """(N,) float64 scores, in candidate order."""
        return np.array([r.score for r in self.results], dtype=np.float64)

    @property
    def best_registration(self) -> Optional[Registration]:
        return None if self.best is None else self.results[self.best].registration


@dataclass(eq=False)
class OdometryStep:
    """One cloud's answer of `register_stream`."""

    #: (4, 4) float64: this cloud's pose in the first cloud's frame (the chain of the links).
    pose: np.ndarray
    #: This cloud (source) registered onto the previous good one (target); None for the first.
    registration: Optional[Registration]
    #: The chain took the last converged motion for this link (constant velocity).
    extrapolated: bool
    #: The cloud's id, as echoed by the server.
    id: str
    #: The cloud's position in the stream.
    index: int
