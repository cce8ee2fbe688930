#!/usr/bin/env python3
"""Times Open3D's ISS (compute_iss_keypoints, the paper's parameters) on xyz files, on request.

Usage: iss_open3d_timing.py FILE.xyz...  (one "x y z" line per point)
Loads and warms up every file, prints "ready", then for each line read from stdin (a file's
index) times one detection of that file (detection only, on all cores Open3D uses by default)
and prints its seconds, until stdin closes: `usip bench` alternates its own detector with
Open3D's scan by scan, so both see the same machine.
"""
import sys
import time

import numpy as np
import open3d as o3d

from iss_open3d import iss


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    clouds = []
    for path in sys.argv[1:]:
        points = np.loadtxt(path, dtype=np.float64, ndmin=2)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        iss(cloud)
        clouds.append(cloud)
    print("ready", flush=True)
    for line in sys.stdin:
        cloud = clouds[int(line)]
        start = time.perf_counter()
        iss(cloud)
        print(f"{time.perf_counter() - start:.6f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
