//! Surface normals: the smallest-eigenvalue eigenvector of the neighbours' covariance,
//! flipped to face the sensor.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::error::{RegisterError, positive};
use super::neighbours::CloudTree;

/// The sensor origin: lidar clouds are in the sensor frame.
pub const DEFAULT_VIEWPOINT: [f64; 3] = [0.0, 0.0, 0.0];

/// Fewer neighbours than this leave the plane undetermined.
const MIN_NEIGHBOURS: usize = 3;

/// Which neighbours a cloud point's normal is fitted to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NormalSearch {
    /// The k nearest points (the point itself included).
    Knn(usize),
    /// Open3D's `KDTreeSearchParamHybrid`: the `max_nn` nearest within `radius`.
    Hybrid { radius: f64, max_nn: usize },
}

/// Normal of the points `neighbours` facing `viewpoint` from `at`; zero when they are fewer
/// than three or degenerate (a zero normal makes FPFH pair features zero rather than NaN).
pub fn fit_normal(
    cloud: &[[f32; 3]],
    neighbours: impl Iterator<Item = usize> + Clone,
    at: &[f32; 3],
    viewpoint: [f64; 3],
) -> [f32; 3] {
    let n = neighbours.clone().count();
    if n < MIN_NEIGHBOURS {
        return [0.0; 3];
    }
    let v = |i: usize| Vector3::new(cloud[i][0] as f64, cloud[i][1] as f64, cloud[i][2] as f64);
    let mean = neighbours.clone().map(v).sum::<Vector3<f64>>() / n as f64;
    // covariance in f64 around the mean: f32 loses the small eigenvalue on far lidar points
    let cov = neighbours.map(|i| {
        let d = v(i) - mean;
        d * d.transpose()
    });
    let cov: Matrix3<f64> = cov.sum::<Matrix3<f64>>() / n as f64;
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imin();
    let mut normal: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
    let norm = normal.norm();
    if !norm.is_finite() || norm == 0.0 {
        return [0.0; 3];
    }
    normal /= norm;
    let to_view = Vector3::from(viewpoint) - Vector3::new(at[0] as f64, at[1] as f64, at[2] as f64);
    if normal.dot(&to_view) < 0.0 {
        normal = -normal;
    }
    [normal.x as f32, normal.y as f32, normal.z as f32]
}

/// Normals at arbitrary positions (keypoints are not cloud points) from the cloud's points
/// within `radius` of each query, facing `viewpoint`.
pub fn normals_at(
    cloud: &[[f32; 3]],
    queries: &[[f32; 3]],
    radius: f64,
    viewpoint: [f64; 3],
) -> Result<Vec<[f32; 3]>, RegisterError> {
    normals_at_tree(&CloudTree::new(cloud), queries, radius, viewpoint)
}

/// [`normals_at`] on a tree the caller already built over the cloud.
pub fn normals_at_tree(
    tree: &CloudTree,
    queries: &[[f32; 3]],
    radius: f64,
    viewpoint: [f64; 3],
) -> Result<Vec<[f32; 3]>, RegisterError> {
    positive("radius", radius)?;
    let cloud = tree.points();
    Ok(queries
        .par_iter()
        .map(|q| {
            let nb = tree.hybrid(q, radius, usize::MAX);
            fit_normal(cloud, nb.iter().map(|&(i, _)| i), q, viewpoint)
        })
        .collect())
}

/// A normal for every cloud point, facing `viewpoint`.
pub fn estimate_normals(
    cloud: &[[f32; 3]],
    search: NormalSearch,
    viewpoint: [f64; 3],
) -> Result<Vec<[f32; 3]>, RegisterError> {
    if let NormalSearch::Hybrid { radius, .. } = search {
        positive("radius", radius)?;
    }
    let tree = CloudTree::new(cloud);
    Ok(cloud
        .par_iter()
        .map(|p| {
            let nb = match search {
                NormalSearch::Knn(k) => tree.knn(p, k),
                NormalSearch::Hybrid { radius, max_nn } => tree.hybrid(p, radius, max_nn),
            };
            fit_normal(cloud, nb.iter().map(|&(i, _)| i), p, viewpoint)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::super::synthetic::scene;
    use super::*;

    #[test]
    fn plane_normal_faces_the_viewpoint() {
        // points on z = -1.7 around a query that is not one of them
        let pts: Vec<[f32; 3]> = (0..100)
            .map(|i| [(i % 10) as f32 * 0.1, (i / 10) as f32 * 0.1, -1.7])
            .collect();
        let n = normals_at(&pts, &[[0.45, 0.45, -1.6]], 0.5, DEFAULT_VIEWPOINT).unwrap();
        assert!((n[0][2] - 1.0).abs() < 1e-6, "{:?}", n[0]);
        // seen from below the plane, it flips
        let n = normals_at(&pts, &[[0.45, 0.45, -1.6]], 0.5, [0.0, 0.0, -5.0]).unwrap();
        assert!((n[0][2] + 1.0).abs() < 1e-6, "{:?}", n[0]);
        // too few neighbours: zero
        let n = normals_at(&pts, &[[50.0, 0.0, 0.0]], 0.5, DEFAULT_VIEWPOINT).unwrap();
        assert_eq!(n[0], [0.0; 3]);
    }

    #[test]
    fn cloud_normals_match_the_analytic_ones() {
        let s = scene(1, 30.0, 0);
        for search in [
            NormalSearch::Knn(12),
            NormalSearch::Hybrid {
                radius: 0.5,
                max_nn: 30,
            },
        ] {
            let est = estimate_normals(&s.points, search, DEFAULT_VIEWPOINT).unwrap();
            // edges and corners blur normals: most, not all, within ~8°; sign aside, as the
            // viewpoint rightly flips the outward normals of faces turned away from the sensor
            let good = est
                .iter()
                .zip(&s.normals)
                .filter(|(a, b)| (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs() > 0.99)
                .count();
            assert!(
                good as f64 > 0.85 * est.len() as f64,
                "{search:?}: {good} of {}",
                est.len()
            );
        }
    }
}
