"""What the client returns: numpy arrays in plain dataclasses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np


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
