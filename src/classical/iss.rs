use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::neighbours::PointTree;
use super::{CandidateFinder, ClassicalConfig, response_to_sigma};
use crate::detect::{Keypoint, StageTimings};

/// Intrinsic Shape Signatures parameters (Zhong 2009); defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IssParams {
    /// Radius of the neighbourhood whose scatter matrix is analysed, metres.
    pub salient_radius: f32,
    /// Radius over which a keypoint's third eigenvalue must be the largest, metres.
    pub non_max_radius: f32,
    /// Upper bound on lambda2 / lambda1.
    pub gamma21: f64,
    /// Upper bound on lambda3 / lambda2.
    pub gamma32: f64,
    /// Fewest neighbours (the point included) for a point to be considered.
    pub min_neighbours: usize,
}

impl Default for IssParams {
    fn default() -> Self {
        Self {
            salient_radius: 2.0,
            non_max_radius: 2.0,
            gamma21: 0.975,
            gamma32: 0.975,
            min_neighbours: 5,
        }
    }
}

/// ISS keypoints as Open3D's `compute_iss_keypoints`: the covariance (about the neighbourhood
/// mean, divided by the count) of the points within the salient radius; a point whose
/// eigenvalues l1 >= l2 >= l3 satisfy l2/l1 < gamma21 and l3/l2 < gamma32 gets saliency l3,
/// and it is a keypoint when no point within the non-max radius has a larger saliency.
/// Points sharing a neighbourhood have equal saliency; of such a tie only the lowest index is
/// kept (Open3D keeps whichever rounding favours, or all).
/// (PCL's ISSKeypoint3D instead sums the scatter about the query point without dividing.)
/// Returns `(point index, l3)` in point order.
pub fn iss_keypoints(points: &[[f32; 3]], params: &IssParams) -> Vec<(usize, f64)> {
    let tree = PointTree::new(points);
    let saliency: Vec<f64> = points
        .par_iter()
        .map(|p| {
            let mut nbrs = tree.within(p, params.salient_radius);
            if nbrs.len() < params.min_neighbours {
                return 0.0;
            }
            // Sum in index order: nearby points often share a neighbourhood, and must then get
            // bitwise equal saliencies for the tie rule below to apply.
            nbrs.sort_unstable_by_key(|&(j, _)| j);
            third_eigenvalue(points, &nbrs, params)
        })
        .collect();
    (0..points.len())
        .into_par_iter()
        .filter(|&i| saliency[i] > 0.0)
        .filter(|&i| {
            let nbrs = tree.within(&points[i], params.non_max_radius);
            nbrs.len() >= params.min_neighbours
                && nbrs.iter().all(|&(j, _)| {
                    saliency[j] < saliency[i] || (saliency[j] == saliency[i] && j >= i)
                })
        })
        .map(|i| (i, saliency[i]))
        .collect()
}

/// l3 of the neighbourhood covariance when the eigenvalue ratios pass, else 0.
fn third_eigenvalue(points: &[[f32; 3]], nbrs: &[(usize, f32)], params: &IssParams) -> f64 {
    let n = nbrs.len() as f64;
    let v = |j: usize| {
        Vector3::new(
            points[j][0] as f64,
            points[j][1] as f64,
            points[j][2] as f64,
        )
    };
    let mean = nbrs.iter().fold(Vector3::zeros(), |m, &(j, _)| m + v(j)) / n;
    let cov = nbrs.iter().fold(Matrix3::zeros(), |c, &(j, _)| {
        let d = v(j) - mean;
        c + d * d.transpose()
    }) / n;
    if cov.iter().all(|&c| c == 0.0) {
        return 0.0;
    }
    let mut e: Vec<f64> = SymmetricEigen::new(cov)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    e.sort_by(|a, b| b.total_cmp(a));
    let (e1, e2, e3) = (e[0], e[1], e[2]);
    if e2 / e1 < params.gamma21 && e3 / e2 < params.gamma32 && e3 > 0.0 {
        e3
    } else {
        0.0
    }
}

/// The ISS baseline detector (`iss`).
#[derive(Debug, Clone, Default)]
pub struct Iss {
    pub config: ClassicalConfig,
    pub params: IssParams,
}

impl Iss {
    /// Every ISS keypoint of an already prepared cloud, with its sigma, before selecting k.
    pub fn candidates(&self, points: &[[f32; 3]]) -> Vec<Keypoint> {
        iss_keypoints(points, &self.params)
            .into_iter()
            .map(|(i, l3)| Keypoint {
                position: points[i],
                sigma: response_to_sigma(l3),
            })
            .collect()
    }
}

impl CandidateFinder for Iss {
    const NAME: &'static str = "iss";

    fn config(&self) -> &ClassicalConfig {
        &self.config
    }

    fn find(&self, points: &[[f32; 3]], _: &mut StageTimings) -> Vec<Keypoint> {
        self.candidates(points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_plane_has_no_saliency_and_a_lone_bump_wins() {
        // A plane strip has l3 = 0 everywhere; one raised point makes only its neighbourhood
        // salient. The strip is narrow so l1 > l2 and the gamma21 test can pass.
        let mut pts = Vec::new();
        for i in 0..30 {
            for j in 0..10 {
                pts.push([i as f32 * 0.3, j as f32 * 0.3, 0.0]);
            }
        }
        assert!(iss_keypoints(&pts, &IssParams::default()).is_empty());
        pts.push([4.5, 1.35, 1.0]);
        let kps = iss_keypoints(&pts, &IssParams::default());
        assert!(!kps.is_empty());
        for (i, _) in &kps {
            let p = pts[*i];
            assert!(
                (p[0] - 4.5).hypot(p[1] - 1.35) <= 2.0 + 1e-4 || p[2] == 1.0,
                "{p:?}"
            );
        }
    }
}
