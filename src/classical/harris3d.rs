use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

use super::neighbours::PointTree;
use super::{CandidateFinder, ClassicalConfig, response_to_sigma};
use crate::detect::{Keypoint, StageTimings};

/// Harris-3D parameters (PCL HarrisKeypoint3D, method HARRIS); defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HarrisParams {
    /// One radius for the normals, the response, non-maximum suppression and refinement, as
    /// PCL's `setRadius` sets them all.
    pub radius: f32,
    /// Smallest response a keypoint may have.
    pub threshold: f32,
    pub non_max_suppression: bool,
    pub refine: bool,
}

impl Default for HarrisParams {
    fn default() -> Self {
        Self {
            radius: 1.0,
            threshold: 0.001,
            non_max_suppression: true,
            refine: true,
        }
    }
}

/// Most refinement steps per corner and the squared move (m^2) that ends refinement, as PCL.
const REFINE_ITERATIONS: usize = 10;
const REFINE_TOLERANCE2: f32 = 1e-6;

/// PCA normal of the points within `radius` (PCL NormalEstimation); None below 3 neighbours.
fn radius_normal(
    points: &[[f32; 3]],
    tree: &PointTree,
    at: &[f32; 3],
    radius: f32,
) -> Option<Vector3<f32>> {
    let nbrs = tree.within(at, radius);
    if nbrs.len() < 3 {
        return None;
    }
    let v = |j: usize| {
        Vector3::new(
            points[j][0] as f64,
            points[j][1] as f64,
            points[j][2] as f64,
        )
    };
    let n = nbrs.len() as f64;
    let mean = nbrs.iter().fold(Vector3::zeros(), |m, &(j, _)| m + v(j)) / n;
    let cov = nbrs.iter().fold(Matrix3::zeros(), |c, &(j, _)| {
        let d = v(j) - mean;
        c + d * d.transpose()
    }) / n;
    let eig = SymmetricEigen::new(cov);
    let imin = eig.eigenvalues.imin();
    let normal = eig.eigenvectors.column(imin).into_owned();
    let norm = normal.norm();
    (norm > 0.0 && normal.iter().all(|c| c.is_finite())).then(|| (normal / norm).cast::<f32>())
}

/// PCL's HARRIS response: with M the mean of n n^T over the neighbours' normals,
/// 0.04 + det(M) - 0.04 trace(M)^2 (= det(M) for unit normals), 0 without normals.
fn harris_response(normals: &[Option<Vector3<f32>>], nbrs: &[(usize, f32)]) -> f32 {
    let mut m = Matrix3::<f32>::zeros();
    let mut count = 0usize;
    for n in nbrs.iter().filter_map(|&(j, _)| normals[j].as_ref()) {
        m += n * n.transpose();
        count += 1;
    }
    if count == 0 {
        return 0.0;
    }
    m /= count as f32;
    let trace = m.trace();
    if trace == 0.0 {
        return 0.0;
    }
    0.04 + m.determinant() - 0.04 * trace * trace
}

/// Moves a corner to the least-squares intersection of the tangent planes of its neighbours,
/// argmin_c sum (n . (c - p))^2, repeated as PCL does until it stops moving.
fn refine_corner(
    points: &[[f32; 3]],
    normals: &[Option<Vector3<f32>>],
    tree: &PointTree,
    start: [f32; 3],
    radius: f32,
) -> [f32; 3] {
    let mut corner = Vector3::from(start);
    for _ in 0..REFINE_ITERATIONS {
        let mut nnt = Matrix3::<f32>::zeros();
        let mut nntp = Vector3::<f32>::zeros();
        for (j, _) in tree.within(&[corner.x, corner.y, corner.z], radius) {
            if let Some(n) = &normals[j] {
                let outer = n * n.transpose();
                nnt += outer;
                nntp += outer * Vector3::from(points[j]);
            }
        }
        let previous = corner;
        if let Some(inv) = nnt.try_inverse() {
            let next = inv * nntp;
            if next.iter().all(|c| c.is_finite()) {
                corner = next;
            }
        }
        if (corner - previous).norm_squared() <= REFINE_TOLERANCE2 {
            break;
        }
    }
    [corner.x, corner.y, corner.z]
}

/// Harris-3D keypoints with their responses. Normals come from PCA over `radius`; the
/// response of every point from the normals within `radius`; a keypoint has response >=
/// threshold and (with NMS) no neighbour within `radius` of larger response; refinement moves
/// it to the tangent-plane intersection. Returns `(position, response)`.
pub fn harris_keypoints(points: &[[f32; 3]], params: &HarrisParams) -> (Vec<([f32; 3], f32)>, f64) {
    let tree = PointTree::new(points);
    let t = Instant::now();
    let normals: Vec<Option<Vector3<f32>>> = points
        .par_iter()
        .map(|p| radius_normal(points, &tree, p, params.radius))
        .collect();
    let normal_seconds = t.elapsed().as_secs_f64();
    let response: Vec<f32> = points
        .par_iter()
        .map(|p| harris_response(&normals, &tree.within(p, params.radius)))
        .collect();
    let kept: Vec<([f32; 3], f32)> = (0..points.len())
        .into_par_iter()
        .filter(|&i| response[i] >= params.threshold)
        .filter(|&i| {
            !params.non_max_suppression
                || tree
                    .within(&points[i], params.radius)
                    .iter()
                    .all(|&(j, _)| response[j] <= response[i])
        })
        .map(|i| {
            let at = if params.refine {
                refine_corner(points, &normals, &tree, points[i], params.radius)
            } else {
                points[i]
            };
            (at, response[i])
        })
        .collect();
    (kept, normal_seconds)
}

/// The Harris-3D baseline detector (`harris3d`).
#[derive(Debug, Clone, Default)]
pub struct Harris3d {
    pub config: ClassicalConfig,
    pub params: HarrisParams,
}

impl Harris3d {
    /// Every Harris keypoint of an already prepared cloud, with its sigma, before selecting k.
    pub fn candidates(&self, points: &[[f32; 3]]) -> Vec<Keypoint> {
        self.candidates_timed(points).0
    }

    fn candidates_timed(&self, points: &[[f32; 3]]) -> (Vec<Keypoint>, f64) {
        let (kps, normal_seconds) = harris_keypoints(points, &self.params);
        let kps = kps
            .into_iter()
            .map(|(position, r)| Keypoint {
                position,
                sigma: response_to_sigma(r as f64),
            })
            .collect();
        (kps, normal_seconds)
    }
}

impl CandidateFinder for Harris3d {
    const NAME: &'static str = "harris3d";

    fn config(&self) -> &ClassicalConfig {
        &self.config
    }

    fn find(&self, points: &[[f32; 3]], timings: &mut StageTimings) -> Vec<Keypoint> {
        let (kps, normal_seconds) = self.candidates_timed(points);
        timings.normals = normal_seconds;
        kps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn response_is_det_of_mean_normal_outer_product() {
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let normals: Vec<Option<Vector3<f32>>> = axes.iter().map(|a| Some(*a)).collect();
        let all: Vec<(usize, f32)> = (0..3).map(|j| (j, 0.0)).collect();
        // three orthogonal normals: M = I/3, det = 1/27
        assert!((harris_response(&normals, &all) - 1.0 / 27.0).abs() < 1e-6);
        // one plane: rank 1, det 0
        assert!(harris_response(&normals, &all[..1]).abs() < 1e-6);
        assert_eq!(harris_response(&[None], &[(0, 0.0)]), 0.0);
    }

    #[test]
    fn refinement_lands_on_the_plane_intersection() {
        // Points on the planes x = 1, y = 2, z = 3 near their common corner (1, 2, 3).
        let mut pts = Vec::new();
        let mut normals = Vec::new();
        for a in 0..5 {
            for b in 0..5 {
                let (u, v) = (a as f32 * 0.1, b as f32 * 0.1);
                pts.extend([
                    [1.0, 2.0 + u, 3.0 + v],
                    [1.0 + u, 2.0, 3.0 + v],
                    [1.0 + u, 2.0 + v, 3.0],
                ]);
                normals.extend([Some(Vector3::x()), Some(Vector3::y()), Some(Vector3::z())]);
            }
        }
        let tree = PointTree::new(&pts);
        let c = refine_corner(&pts, &normals, &tree, [1.2, 2.2, 3.2], 1.0);
        for (got, want) in c.iter().zip([1.0, 2.0, 3.0]) {
            assert!((got - want).abs() < 1e-4, "{c:?}");
        }
    }
}
