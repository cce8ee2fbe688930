#!/usr/bin/env python3
"""Open3D's ISS keypoints (compute_iss_keypoints) on an xyz file, with the paper's parameters.

Usage: iss_open3d.py POINTS.xyz  (one "x y z" line per point)
Prints one "x y z" line per keypoint on stdout and "seconds S" (detection only) on stderr.
"""
import sys
import time

import numpy as np
import open3d as o3d


def iss(cloud):
    """Open3D's ISS with the paper's parameters (also used by iss_open3d_timing.py)."""
    return o3d.geometry.keypoint.compute_iss_keypoints(
        cloud,
        salient_radius=2.0,
        non_max_radius=2.0,
        gamma_21=0.975,
        gamma_32=0.975,
        min_neighbors=5,
    )


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    points = np.loadtxt(sys.argv[1], dtype=np.float64, ndmin=2)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    start = time.perf_counter()
    keypoints = iss(cloud)
    seconds = time.perf_counter() - start
    for p in np.asarray(keypoints.points):
        print(f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
    print(f"seconds {seconds:.4f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
