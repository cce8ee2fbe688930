use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::eigen3::smallest_eigen;
use crate::geometry::all_knn;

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
    let nearest = all_knn(points, k);
    points
        .par_iter()
        .zip(nearest.par_chunks_exact(k))
        .map(|(p, row)| {
            let nbrs = row.iter().map(|&j| points[j as usize]);
            pca_normal(*p, nbrs, viewpoint)
        })
        .collect()
}

fn pca_normal(
    at: [f32; 3],
    nbrs: impl Iterator<Item = [f32; 3]> + Clone,
    viewpoint: [f32; 3],
) -> SurfaceNormal {
    let mut mean = Vector3::<f64>::zeros();
    let mut n = 0.0;
    for q in nbrs.clone() {
        mean += Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64);
        n += 1.0;
    }
    mean /= n;
    let mut cov = Matrix3::<f64>::zeros();
    for q in nbrs {
        let d = Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64) - mean;
        cov += d * d.transpose();
    }
    cov /= n;
    let eig = smallest_eigen(&cov);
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
        (viewpoint[0] - at[0]) as f64,
        (viewpoint[1] - at[1]) as f64,
        (viewpoint[2] - at[2]) as f64,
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
