"""Python client of usip, the lidar keypoint detection and registration service.

    from usip_client import Client
    with Client("localhost:50051") as c:            # or Client("localhost:8080", transport="http")
        r = c.detect("000000.bin", keypoints=64, seed=0)
        r.positions, r.sigmas                        # (64, 3), (64,) float32
"""

from ._cloud import load_cloud
from .client import AsyncClient, Client
from .errors import UsipError
from .types import (CandidateResult, Candidates, DetectResult, Features, Limits, ModelInfo,
                    OdometryStep, Registration)

__version__ = "0.1.0"

__all__ = ["AsyncClient", "CandidateResult", "Candidates", "Client", "DetectResult", "Features",
           "Limits", "ModelInfo", "OdometryStep", "Registration", "UsipError", "load_cloud",
           "__version__"]
