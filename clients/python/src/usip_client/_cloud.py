"""Clouds as the server takes them: packed little-endian float32 records, XYZ or XYZI."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Tuple, Union

import numpy as np

#: An (N, 3) / (N, 4) float array, a path to a KITTI `.bin` (float32 x, y, z, intensity), or
#: the raw bytes of one.
CloudLike = Union[np.ndarray, "os.PathLike[str]", str, bytes, bytearray, memoryview]

XYZ, XYZI = "xyz", "xyzi"


def load_cloud(path: Union[str, "os.PathLike[str]"]) -> np.ndarray:
    """A KITTI Velodyne `.bin` as an (N, 4) float32 array: x, y, z, intensity."""
    data = Path(path).read_bytes()
    return _xyzi(data, str(path))


def _xyzi(data: bytes, what: str) -> np.ndarray:
    if len(data) % 16:
        raise ValueError(f"{what}: {len(data)} bytes is not a whole number of 16-byte "
                         "x, y, z, intensity float32 records")
    return np.frombuffer(data, dtype="<f4").reshape(-1, 4)


def encode(cloud: CloudLike) -> Tuple[str, bytes]:
    """(layout, bytes) of a cloud: a `.bin` path or bytes go as they are (XYZI); an array as
    float32 XYZ (N, 3) or XYZI (N, 4)."""
    if isinstance(cloud, (str, os.PathLike)):
        data = Path(cloud).read_bytes()
        _xyzi(data, str(cloud))
        return XYZI, data
    if isinstance(cloud, (bytes, bytearray, memoryview)):
        data = bytes(cloud)
        _xyzi(data, "cloud bytes")
        return XYZI, data
    arr = np.asarray(cloud)
    if arr.ndim != 2 or arr.shape[1] not in (3, 4):
        raise ValueError(f"a cloud must be an (N, 3) or (N, 4) array, got shape {arr.shape}")
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"a cloud must hold numbers, got dtype {arr.dtype}")
    data = np.ascontiguousarray(arr, dtype="<f4").tobytes()
    return (XYZ if arr.shape[1] == 3 else XYZI), data


def xyz(layout: str, data: bytes) -> np.ndarray:
    """The (N, 3) float32 positions of encoded records (for the JSON API, which takes x, y, z)."""
    width = 3 if layout == XYZ else 4
    return np.frombuffer(data, dtype="<f4").reshape(-1, width)[:, :3]


def to_xyz(layout: str, data: bytes) -> bytes:
    """Encoded records as XYZ (intensity dropped; the model reads x, y, z only)."""
    if layout == XYZ:
        return data
    return np.ascontiguousarray(xyz(layout, data)).tobytes()
