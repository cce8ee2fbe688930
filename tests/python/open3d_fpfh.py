"""Open3D reference values for the Rust tests.

fpfh IN RADIUS MAX_NN OUT: IN has rows "x y z nx ny nz"; OUT gets N rows of 33 FPFH bins.
info SRC TGT MAX_DIST T OUT: SRC/TGT rows "x y z"; T is 16 row-major values; OUT a 6x6 matrix.
Coordinates are read as float32 then widened, so Open3D sees exactly the Rust f32 values.
"""
import sys

import numpy as np
import open3d as o3d


def cloud(path, with_normals):
    a = np.loadtxt(path, dtype=np.float32, ndmin=2).astype(np.float64)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(a[:, 0:3])
    if with_normals:
        pcd.normals = o3d.utility.Vector3dVector(a[:, 3:6])
    return pcd


def main():
    mode = sys.argv[1]
    if mode == "fpfh":
        pcd = cloud(sys.argv[2], True)
        param = o3d.geometry.KDTreeSearchParamHybrid(radius=float(sys.argv[3]), max_nn=int(sys.argv[4]))
        f = o3d.pipelines.registration.compute_fpfh_feature(pcd, param)
        np.savetxt(sys.argv[5], np.asarray(f.data).T, fmt="%.9g")
    elif mode == "info":
        src, tgt = cloud(sys.argv[2], False), cloud(sys.argv[3], False)
        t = np.array([float(x) for x in sys.argv[5].split(",")]).reshape(4, 4)
        info = o3d.pipelines.registration.get_information_matrix_from_point_clouds(src, tgt, float(sys.argv[4]), t)
        np.savetxt(sys.argv[6], info, fmt="%.17g")
    else:
        sys.exit("unknown mode " + mode)


if __name__ == "__main__":
    main()
