"""Request options, checked for type here and for range by the server (which names the limit)."""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import numpy as np

DESCRIPTORS = ("fpfh", "shot", "learned")
REFINES = ("icp", "none")

# RegisterOptions of the JSON API (src/serve/register.rs RegisterOptionsBody), and their kinds.
REGISTER_KEYS = {
    "keypoints": "int", "sigma_threshold": "f32", "nms_radius": "f32", "seed": "int",
    "descriptor": "descriptor", "descriptor_radius": "f32", "inlier_threshold": "f32",
    "max_iterations": "int", "confidence": "f32", "mutual": "bool", "ratio": "f32",
    "refine": "refine", "yaw_only": "bool", "prior": "pose", "prior_max_translation": "f32",
    "prior_max_rotation_deg": "f32", "viewpoint": "vec3",
}


def f32(value: Any, name: str) -> float:
    """A float as the float32 the server reads, so both transports send the same number."""
    try:
        return float(np.float32(float(value)))
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {value!r}") from None


def integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < 0:
        raise ValueError(f"{name} must not be negative, got {value}")
    return int(value)


def descriptor(value: Any) -> Optional[str]:
    if value is None:
        return None
    name = str(value).lower()
    if name == "none":
        return None
    if name not in DESCRIPTORS:
        raise ValueError(f"descriptor must be one of {DESCRIPTORS} or None, got {value!r}")
    return name


def vec3(value: Any, name: str) -> List[float]:
    """Three float32 coordinates (the sensor's position for the normals)."""
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must be three numbers x, y, z, got shape {v.shape}")
    return [f32(c, name) for c in v]


def pose(value: Any, name: str = "prior") -> List[List[float]]:
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {m.shape}")
    return [[float(v) for v in row] for row in m]


def detect_options(keypoints: Optional[int] = None, sigma_threshold: Optional[float] = None,
                   nms_radius: Optional[float] = None, seed: Optional[int] = None,
                   descriptor_: Optional[str] = None,
                   descriptor_radius: Optional[float] = None,
                   viewpoint: Optional[Any] = None) -> Dict[str, Any]:
    """The set options, keyed as the JSON DetectOptions; absent ones take the server's defaults."""
    out: Dict[str, Any] = {}
    if keypoints is not None:
        out["keypoint_count"] = integer(keypoints, "keypoints")
    if sigma_threshold is not None:
        out["sigma_threshold"] = f32(sigma_threshold, "sigma_threshold")
    if nms_radius is not None:
        out["nms_radius"] = f32(nms_radius, "nms_radius")
    if seed is not None:
        out["seed"] = integer(seed, "seed")
    d = descriptor(descriptor_)
    if d is not None:
        out["descriptor"] = d
    if descriptor_radius is not None:
        out["descriptor_radius"] = f32(descriptor_radius, "descriptor_radius")
    if viewpoint is not None:
        out["viewpoint"] = vec3(viewpoint, "viewpoint")
    return out


def register_options(options: Dict[str, Any]) -> Dict[str, Any]:
    """Register keyword options, keyed as the JSON RegisterOptions; None values are dropped."""
    unknown = sorted(set(options) - set(REGISTER_KEYS))
    if unknown:
        raise TypeError(f"unknown register option(s) {unknown}; known: {sorted(REGISTER_KEYS)}")
    out: Dict[str, Any] = {}
    for key, value in options.items():
        if value is None:
            continue
        kind = REGISTER_KEYS[key]
        if kind == "int":
            out[key] = integer(value, key)
        elif kind == "f32":
            out[key] = f32(value, key)
        elif kind == "bool":
            out[key] = bool(value)
        elif kind == "descriptor":
            d = descriptor(value)
            if d is None:
                raise ValueError("a registration needs a descriptor: fpfh or shot")
            out[key] = d
        elif kind == "refine":
            r = str(value).lower()
            if r not in REFINES:
                raise ValueError(f"refine must be one of {REFINES}, got {value!r}")
            out[key] = r
        elif kind == "pose":
            out[key] = pose(value, key)
        elif kind == "vec3":
            out[key] = vec3(value, key)
    return out


#: Register options that shape the detections: stored features were detected already.
DETECTION_KEYS = ("keypoints", "sigma_threshold", "nms_radius", "seed", "descriptor",
                  "descriptor_radius", "viewpoint")


def features_options(options: Dict[str, Any]) -> Dict[str, Any]:
    """`register_features` options: those of `register` but the detection ones."""
    detection = sorted(k for k in options if k in DETECTION_KEYS and options[k] is not None)
    if detection:
        raise TypeError(f"register_features: {detection} shape a detection, and stored features "
                        "are detected already; set them when detecting")
    return register_options(options)


def query(opts: Dict[str, Any], layout: str) -> List[Tuple[str, str]]:
    """`POST /v1/detect` query parameters (octet-stream) for detect options."""
    names = {"keypoint_count": "keypoints"}
    def text(v: Any) -> str:
        if isinstance(v, list):
            return ",".join(repr(c) for c in v)
        return repr(v) if isinstance(v, float) else str(v)
    q = [(names.get(k, k), text(v)) for k, v in opts.items()]
    q.append(("layout", layout))
    return q
