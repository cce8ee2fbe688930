//! Registration of two clouds from keypoint descriptors: match, RANSAC, optional
//! point-to-plane ICP, information matrix and a convergence verdict.
//!

pub mod describe;
pub mod error;
pub mod fpfh;
pub mod icp;
pub mod matching;
pub mod neighbours;
pub mod normals;
pub mod pair;
pub mod pair_bins;
pub mod ransac;
pub mod shot;
pub mod umeyama;
pub mod verdict;

use nalgebra::{Matrix4, Matrix6};
use serde::{Deserialize, Serialize};

pub use describe::{DescriptorKind, Descriptors, SupportCloud};
pub use error::RegisterError;
pub use icp::{IcpOptions, IcpResult};
pub use matching::{Correspondence, MatchOptions};
pub use pair::{PairSettings, Side, register_pair};
pub use ransac::{PosePrior, RansacOptions, RansacResult};
pub use verdict::{ConvergenceRule, Verdict};

/// Voxel clouds for the ICP refinement; target normals for point-to-plane.
#[derive(Debug, Clone, Copy)]
pub struct RefineClouds<'a> {
    pub source: &'a [[f32; 3]],
    pub target: &'a [[f32; 3]],
    pub target_normals: &'a [[f32; 3]],
    pub icp: IcpOptions,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct RegisterOptions<'a> {
    pub matching: MatchOptions,
    pub ransac: RansacOptions,
    /// ICP runs only when the clouds are given.
    pub refine: Option<RefineClouds<'a>>,
    pub rule: ConvergenceRule,
}

/// The outcome of `register_features`, ready for JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Registration {
    /// Source into target, row-major.
    pub transform: [[f64; 4]; 4],
    /// RANSAC inliers (after refit).
    pub inliers: usize,
    /// (source keypoint, target keypoint) of each inlier.
    pub inlier_pairs: Vec<[usize; 2]>,
    pub correspondences: usize,
    pub inlier_ratio: f64,
    pub iterations: usize,
    /// ICP fitness and inlier RMSE; `None` without refinement.
    pub fitness: Option<f64>,
    pub rmse: Option<f64>,
    /// Open3D's information matrix, rotation first, row-major.
    pub information: [[f64; 6]; 6],
    pub converged: bool,
    pub reason: String,
    /// Seconds in each stage.
    #[serde(default)]
    pub timings: RegisterTimings,
}

/// Seconds spent in each stage of one registration.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RegisterTimings {
    pub matching: f64,
    pub ransac: f64,
    pub refine: f64,
}

fn rows4(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

fn rows6(m: &Matrix6<f64>) -> [[f64; 6]; 6] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// Registers source keypoints into the target frame from their descriptors.
pub fn register_features<const D: usize>(
    source_kp: &[[f32; 3]],
    source_desc: &[[f32; D]],
    target_kp: &[[f32; 3]],
    target_desc: &[[f32; D]],
    options: &RegisterOptions,
) -> Result<Registration, RegisterError> {
    error::same_len(
        "source_desc",
        source_desc.len(),
        source_kp.len(),
        "keypoint",
    )?;
    error::same_len(
        "target_desc",
        target_desc.len(),
        target_kp.len(),
        "keypoint",
    )?;
    let s = if options.ransac.yaw_only { 2 } else { 3 };
    error::at_least("source", "keypoints", source_kp.len(), s)?;
    error::at_least("target", "keypoints", target_kp.len(), s)?;

    let t = std::time::Instant::now();
    let matches = matching::match_descriptors(source_desc, target_desc, &options.matching);
    let pairs: Vec<(usize, usize)> = matches.iter().map(|c| (c.source, c.target)).collect();
    let mut timings = RegisterTimings {
        matching: t.elapsed().as_secs_f64(),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let found = ransac::ransac(source_kp, target_kp, &pairs, &options.ransac)?;
    timings.ransac = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let inlier_pairs: Vec<[usize; 2]> = found
        .inliers
        .iter()
        .map(|&i| [pairs[i].0, pairs[i].1])
        .collect();

    let (transform, fitness, rmse, information) = match &options.refine {
        Some(r) => {
            let icp = icp::icp_point_to_plane(
                r.source,
                r.target,
                r.target_normals,
                &found.transform,
                &r.icp,
            )?;
            (
                icp.transform,
                Some(icp.fitness),
                Some(icp.inlier_rmse),
                icp.information,
            )
        }
        // without clouds the inlier keypoints' target positions stand in for the cloud
        None => (
            found.transform,
            None,
            None,
            icp::information_at(inlier_pairs.iter().map(|p| &target_kp[p[1]])),
        ),
    };
    timings.refine = t.elapsed().as_secs_f64();
    let constraint = options
        .refine
        .as_ref()
        .map(|r| verdict::constraint(r.target_normals));
    let verdict = verdict::judge_with(
        &options.rule,
        found.inliers.len(),
        found.inlier_ratio,
        fitness,
        constraint,
    );
    Ok(Registration {
        transform: rows4(&transform),
        inliers: found.inliers.len(),
        inlier_pairs,
        correspondences: pairs.len(),
        inlier_ratio: found.inlier_ratio,
        iterations: found.iterations,
        fitness,
        rmse,
        information: rows6(&information),
        converged: verdict.converged,
        reason: verdict.reason,
        timings,
    })
}

#[cfg(test)]
mod open3d_bridge;
#[cfg(test)]
mod synthetic;

#[cfg(test)]
mod tests {
    use super::synthetic::{Scene, apply, jitter, pose, pose_error, scene, voxel};
    use super::*;
    use rand::SeedableRng;
    use rand::seq::index::sample;

    const FPFH_RADIUS: f64 = 1.0;
    const FPFH_NN: usize = 60;

    /// A voxel cloud with estimated normals, 256 keypoints near cloud points and their FPFH.
    struct Side {
        cloud: Vec<[f32; 3]>,
        normals: Vec<[f32; 3]>,
        kp: Vec<[f32; 3]>,
        desc: Vec<[f32; 33]>,
    }

    fn side(cloud: Vec<[f32; 3]>, kp: Vec<[f32; 3]>, viewpoint: [f64; 3]) -> Side {
        let search = normals::NormalSearch::Hybrid {
            radius: 0.5,
            max_nn: 30,
        };
        let normals = normals::estimate_normals(&cloud, search, viewpoint).unwrap();
        let kn = normals::normals_at(&cloud, &kp, 0.5, viewpoint).unwrap();
        let desc = fpfh::fpfh_at_queries(&cloud, &normals, &kp, &kn, FPFH_RADIUS, FPFH_NN).unwrap();
        Side {
            cloud,
            normals,
            kp,
            desc,
        }
    }

    fn keypoints(s: &Scene, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let idx = sample(&mut rng, s.points.len(), 256);
        // keypoints sit near, not on, cloud points
        jitter(
            &idx.iter().map(|i| s.points[i]).collect::<Vec<_>>(),
            0.02,
            seed + 1,
        )
    }

    /// One rule for both pipeline tests, calibrated on these scenes: the true pair gives a
    /// ratio near 0.3, the unrelated one near 0.11 (shared ground and similar objects), which
    /// the default 0.05 would accept.
    const RULE: ConvergenceRule = ConvergenceRule {
        min_inliers: 10,
        min_inlier_ratio: 0.2,
        min_fitness: 0.3,
        min_constraint: 0.01,
    };

    fn register(a: &Side, b: &Side, refine: bool) -> Registration {
        let options = RegisterOptions {
            rule: RULE,
            refine: refine.then_some(RefineClouds {
                source: &a.cloud,
                target: &b.cloud,
                target_normals: &b.normals,
                icp: IcpOptions {
                    max_correspondence_distance: 0.5,
                    ..Default::default()
                },
            }),
            ..Default::default()
        };
        register_features(&a.kp, &a.desc, &b.kp, &b.desc, &options).unwrap()
    }

    fn matrix(r: &Registration) -> Matrix4<f64> {
        Matrix4::from_fn(|i, j| r.transform[i][j])
    }

    #[test]
    fn registers_a_moved_noisy_copy() {
        let s = voxel(&scene(10, 30.0, 0), 0.1);
        let t = pose(0.01, -0.02, 0.35, [1.2, -0.8, 0.1]);
        let skp = keypoints(&s, 20);
        let a = side(s.points.clone(), skp.clone(), normals::DEFAULT_VIEWPOINT);
        let moved: Vec<_> = s.points.iter().map(|p| apply(&t, p)).collect();
        let tkp: Vec<_> = skp.iter().map(|p| apply(&t, p)).collect();
        let origin = apply(&t, &[0.0; 3]);
        let view = [origin[0] as f64, origin[1] as f64, origin[2] as f64];
        let b = side(jitter(&moved, 0.01, 30), jitter(&tkp, 0.02, 31), view);

        let coarse = register(&a, &b, false);
        let (deg, m) = pose_error(&matrix(&coarse), &t);
        eprintln!(
            "coarse: {} inliers of {}, {deg:.3} deg {m:.3} m, {}",
            coarse.inliers, coarse.correspondences, coarse.reason
        );
        assert!(coarse.converged, "{}", coarse.reason);
        // RANSAC alone is good to about its 1 m inlier distance: plane points matched to
        // other plane points within 1 m count as inliers and pull the refit
        assert!(deg < 3.0 && m < 1.0, "coarse error {deg} deg {m} m");

        let fine = register(&a, &b, true);
        let (deg, m) = pose_error(&matrix(&fine), &t);
        eprintln!(
            "refined: fitness {:?} rmse {:?}, {deg:.4} deg {m:.4} m",
            fine.fitness, fine.rmse
        );
        assert!(fine.converged, "{}", fine.reason);
        assert!(deg < 0.1 && m < 0.02, "refined error {deg} deg {m} m");
        assert!(fine.fitness.unwrap() > 0.9);
        let info = Matrix6::from_fn(|i, j| fine.information[i][j]);
        assert!((info - info.transpose()).abs().max() == 0.0);

        // serialisable, row-major (serde_json's default float parsing may move the last bit)
        let json = serde_json::to_string(&fine).unwrap();
        let back: Registration = serde_json::from_str(&json).unwrap();
        assert_eq!(
            (back.inlier_pairs.clone(), back.converged),
            (fine.inlier_pairs.clone(), true)
        );
        assert!((matrix(&back) - matrix(&fine)).abs().max() < 1e-12);
        assert!((back.transform[0][3] - t[(0, 3)]).abs() < 0.02);
    }

    #[test]
    fn unrelated_scenes_do_not_converge() {
        let s = voxel(&scene(11, 30.0, 0), 0.1);
        let u = voxel(&scene(12, 30.0, 1), 0.1);
        let a = side(
            s.points.clone(),
            keypoints(&s, 40),
            normals::DEFAULT_VIEWPOINT,
        );
        let b = side(
            u.points.clone(),
            keypoints(&u, 41),
            normals::DEFAULT_VIEWPOINT,
        );
        let r = register(&a, &b, false);
        eprintln!(
            "unrelated: {} inliers of {}, ratio {:.3}, {}",
            r.inliers, r.correspondences, r.inlier_ratio, r.reason
        );
        assert!(!r.converged, "{}", r.reason);
        let fine = register(&a, &b, true);
        eprintln!(
            "unrelated refined: fitness {:?} rmse {:?}, {}",
            fine.fitness, fine.rmse, fine.reason
        );
        assert!(!fine.converged, "{}", fine.reason);
    }

    #[test]
    fn too_few_keypoints_is_an_error() {
        let e = register_features(
            &[[0.0; 3]; 2],
            &[[0.0f32; 33]; 2],
            &[[0.0; 3]; 5],
            &[[0.0; 33]; 5],
            &RegisterOptions::default(),
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "source: 2 keypoints, at least 3 needed");
    }
}
