"""Open3D's own global registration, the peer a user would otherwise pick, on usip's pairs.

Reads lines `source.bin target.bin yaw` (KITTI .bin files; the target is turned by `yaw` about z,
as `usip eval --registration` turns it), and writes per pair the 4x4 source-into-target pose
(row-major) and the seconds of the pipeline: voxel grid, normals, FPFH on every point,
`registration_ransac_based_on_feature_matching`. Usage: open3d_registration.py PAIRS OUT VOXEL
"""
import sys
import time

import numpy as np
import open3d as o3d

reg = o3d.pipelines.registration


def cloud(path, yaw):
    xyz = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(xyz @ rz.T)
    return pc


def features(pc, voxel):
    down = pc.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    fpfh = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    return down, fpfh


def main():
    pairs, out, voxel = sys.argv[1], sys.argv[2], float(sys.argv[3])
    rows = []
    for line in open(pairs):
        src, tgt, yaw = line.split()
        a, b = cloud(src, 0.0), cloud(tgt, float(yaw))
        t = time.perf_counter()
        da, fa = features(a, voxel)
        db, fb = features(b, voxel)
        distance = 1.5 * voxel
        result = reg.registration_ransac_based_on_feature_matching(
            da, db, fa, fb, False, distance,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(distance)],
            reg.RANSACConvergenceCriteria(100000, 0.999))
        seconds = time.perf_counter() - t
        rows.append(" ".join(f"{v:.9e}" for v in np.asarray(result.transformation).ravel()) + f" {seconds:.6f}")
    open(out, "w").write("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
