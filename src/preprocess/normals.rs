use nalgebra::Vector3;

#[cfg(test)]
use super::eigen3::smallest_eigen;
use super::eigen3::{LANES, SmallestEigen, smallest_eigen_lanes};
use crate::geometry::map_knn_leaves;

/// A unit surface normal and the surface variation lambda_min / (l0 + l1 + l2) in 0..=1/3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceNormal {
    pub normal: [f32; 3],
    pub curvature: f32,
}

/// PCA normals over the `k` nearest neighbours (the point itself included), oriented towards
/// `viewpoint` (the sensor). Runs on the rayon pool.
pub fn estimate_normals(points: &[[f32; 3]], k: usize, viewpoint: [f32; 3]) -> Vec<SurfaceNormal> {
    if points.is_empty() {
        return Vec::new();
    }
    let k = k.clamp(1, points.len());
    map_knn_leaves(points, k, |near, out| pca_normals(near, k, viewpoint, out))
}

/// [`estimate_normals`] of the points of `leaves` only (leaf indices of `tree`, the tree over
/// the same points), written at their input indices in `out`: the same values as the whole
/// cloud's, since each point's normal depends on its own neighbours alone.
pub fn estimate_normals_of_leaves(
    tree: &crate::geometry::KnnLeaves,
    k: usize,
    viewpoint: [f32; 3],
    leaves: &[usize],
    out: &mut [SurfaceNormal],
) {
    if out.is_empty() {
        return;
    }
    let k = k.clamp(1, out.len());
    tree.map_leaves(k, leaves, |near, o| pca_normals(near, k, viewpoint, o), out);
}

/// [`pca_normal`] of each row of `k` in `near` (one a slot of `out`), the eigen-decompositions
/// [`LANES`] at a time in vector lanes; the same bits as one at a time.
fn pca_normals(near: &[[f32; 3]], k: usize, viewpoint: [f32; 3], out: &mut [SurfaceNormal]) {
    for (rows, out) in near.chunks(k * LANES).zip(out.chunks_mut(LANES)) {
        let mut upper = [[0.0f64; LANES]; 6];
        for (l, row) in rows.chunks_exact(k).enumerate() {
            for (entry, v) in upper.iter_mut().zip(covariance(row)) {
                entry[l] = v;
            }
        }
        let eig = smallest_eigen_lanes(&upper, out.len());
        for ((o, row), e) in out.iter_mut().zip(rows.chunks_exact(k)).zip(&eig) {
            *o = oriented(e, row[0], viewpoint);
        }
    }
}

impl Default for SurfaceNormal {
    fn default() -> Self {
        Self {
            normal: [0.0, 0.0, 1.0],
            curvature: 0.0,
        }
    }
}

/// The normal of `near`, a point's neighbours with the point itself first, one point at a time:
/// the definition that [`pca_normals`] is tested against.
#[cfg(test)]
fn pca_normal(near: &[[f32; 3]], viewpoint: [f32; 3]) -> SurfaceNormal {
    let [xx, xy, xz, yy, yz, zz] = covariance(near);
    let cov = nalgebra::Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz);
    oriented(&smallest_eigen(&cov), near[0], viewpoint)
}

/// The covariance of `near` as its upper triangle (xx, xy, xz, yy, yz, zz). Offsets from the
/// point `near[0]` are exact in f32 (close floats subtract exactly); mean and covariance are
/// then taken in f64, in two passes (mean, then spread), so a flat patch's tiny smallest
/// eigenvalue keeps its precision however far the patch is from the sensor.
fn covariance(near: &[[f32; 3]]) -> [f64; 6] {
    let at = near[0];
    let offset = |q: &[f32; 3]| {
        [
            f64::from(q[0] - at[0]),
            f64::from(q[1] - at[1]),
            f64::from(q[2] - at[2]),
        ]
    };
    let n = near.len() as f64;
    let mut mean = [0.0f64; 3];
    for q in near {
        let d = offset(q);
        for a in 0..3 {
            mean[a] += d[a];
        }
    }
    mean = mean.map(|m| m / n);
    let [mut xx, mut xy, mut xz, mut yy, mut yz, mut zz] = [0.0f64; 6];
    for q in near {
        let d = offset(q);
        let (x, y, z) = (d[0] - mean[0], d[1] - mean[1], d[2] - mean[2]);
        xx += x * x;
        xy += x * y;
        xz += x * z;
        yy += y * y;
        yz += y * z;
        zz += z * z;
    }
    [xx, xy, xz, yy, yz, zz].map(|v| v / n)
}

/// The surface normal of point `at` from its covariance's decomposition: the smallest
/// eigenvector turned towards `viewpoint`, and the surface variation.
fn oriented(eig: &SmallestEigen, at: [f32; 3], viewpoint: [f32; 3]) -> SurfaceNormal {
    let sum: f64 = eig.values.iter().map(|v| v.max(0.0)).sum();
    let curvature = if sum > 0.0 {
        (eig.values[0].max(0.0) / sum) as f32
    } else {
        0.0
    };
    let mut normal = Vector3::from(eig.vector);
    if normal.norm() == 0.0 || !normal.iter().all(|c| c.is_finite()) {
        normal = Vector3::z();
    }
    let to_view = Vector3::new(
        f64::from(viewpoint[0] - at[0]),
        f64::from(viewpoint[1] - at[1]),
        f64::from(viewpoint[2] - at[2]),
    );
    if normal.dot(&to_view) < 0.0 {
        normal = -normal;
    }
    let normal = normal.normalize();
    SurfaceNormal {
        normal: [normal.x as f32, normal.y as f32, normal.z as f32],
        curvature,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_normals_point_to_the_sensor() {
        let mut pts = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                pts.push([i as f32 * 0.1, j as f32 * 0.1, -1.73]);
            }
        }
        let normals = estimate_normals(&pts, 9, [0.0, 0.0, 0.0]);
        for n in &normals {
            assert!((n.normal[2] - 1.0).abs() < 1e-4, "{:?}", n.normal);
            assert!(n.curvature < 1e-6);
        }
    }

    #[test]
    fn covariance_about_the_point_matches_an_f64_reference_far_from_the_sensor() {
        use nalgebra::{Matrix3, SymmetricEigen};
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        // Noisy, tilted planar patches 40-70 m out, where f32 coordinates have ~4 um steps.
        for _ in 0..500 {
            let centre = [
                rng.random_range(40.0..70.0f32),
                rng.random_range(-20.0..20.0),
                rng.random_range(-2.0..2.0),
            ];
            let tilt = rng.random_range(-0.5..0.5f32);
            let near: Vec<[f32; 3]> = (0..9)
                .map(|_| {
                    let (u, v) = (
                        rng.random_range(-0.3..0.3f32),
                        rng.random_range(-0.3..0.3f32),
                    );
                    let noise = rng.random_range(-0.01..0.01f32);
                    [centre[0] + u, centre[1] + v, centre[2] + tilt * u + noise]
                })
                .collect();
            let got = pca_normal(&near, [0.0; 3]);
            let q: Vec<Vector3<f64>> = near
                .iter()
                .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                .collect();
            let mean = q.iter().sum::<Vector3<f64>>() / 9.0;
            let cov = q
                .iter()
                .map(|p| (p - mean) * (p - mean).transpose())
                .sum::<Matrix3<f64>>()
                / 9.0;
            let eig = SymmetricEigen::new(cov);
            let i = eig.eigenvalues.imin();
            let want = eig.eigenvectors.column(i);
            let dot: f64 = (0..3).map(|a| got.normal[a] as f64 * want[a]).sum();
            assert!(
                dot.abs() > 1.0 - 1e-6,
                "normal {:?} vs {want:?}",
                got.normal
            );
            let curvature = eig.eigenvalues[i] / eig.eigenvalues.sum();
            assert!(
                (got.curvature as f64 - curvature).abs() <= 1e-4 * curvature + 1e-9,
                "curvature {} vs {curvature}",
                got.curvature
            );
        }
    }

    #[test]
    fn estimated_normals_are_each_points_own_pca_bit_for_bit() {
        use crate::geometry::map_knn;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(6);
        // A ground plane, a pole (line-like neighbourhoods) and a scattered cloud (corners).
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|i| match i % 3 {
                0 => [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    -1.7 + rng.random_range(-0.01..0.01),
                ],
                1 => [
                    4.0 + rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-1.7..2.0),
                ],
                _ => [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-2.0..2.0),
                ],
            })
            .collect();
        for k in [3, 9, 20] {
            let batched = estimate_normals(&pts, k, [0.0; 3]);
            let single = map_knn(&pts, k, |near| pca_normal(near, [0.0; 3]));
            assert_eq!(batched, single, "k = {k}");
        }
    }

    #[test]
    fn curvature_is_high_on_a_corner() {
        // three orthogonal planes meeting at the origin
        let mut pts = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                let (a, b) = (i as f32 * 0.1, j as f32 * 0.1);
                pts.extend([[a, b, 0.0], [a, 0.0, b], [0.0, a, b]]);
            }
        }
        let normals = estimate_normals(&pts, 30, [5.0, 5.0, 5.0]);
        let corner = normals[0];
        assert!(corner.curvature > 0.1, "{}", corner.curvature);
    }
}
