//! RANSAC over keypoint correspondences, after 3DFeat-Net's `ransac.m`: minimal samples,
//! a fixed inlier distance, the adaptive trial count N = log(1-p)/log(1-wˢ), then refits.

use nalgebra::{Isometry3, Matrix4, Vector3};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_pcg::Pcg64;

use super::error::{RegisterError, at_least, positive};
use super::umeyama::{rigid_transform, rigid_transform_yaw};

/// Restricts hypotheses to poses near a prior (odometry, GNSS).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosePrior {
    /// Source into target.
    pub pose: Matrix4<f64>,
    /// Largest distance between a hypothesis's translation and the prior's (m).
    pub max_translation: f64,
    /// Largest angle of the rotation between a hypothesis and the prior (rad).
    pub max_rotation: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacOptions {
    /// A correspondence is an inlier when the transformed source lies this close (m).
    pub inlier_threshold: f64,
    pub max_iterations: usize,
    /// Probability of drawing at least one all-inlier sample before stopping early.
    pub confidence: f64,
    pub seed: u64,
    /// Rotation about z only, 2-point samples.
    pub yaw_only: bool,
    /// Most least-squares refit rounds on the inliers.
    pub refine_rounds: usize,
    pub prior: Option<PosePrior>,
}

impl Default for RansacOptions {
    /// 3DFeat-Net's settings: 1 m, 10,000 trials, p = 0.99.
    fn default() -> Self {
        Self {
            inlier_threshold: 1.0,
            max_iterations: 10_000,
            confidence: 0.99,
            seed: 0,
            yaw_only: false,
            refine_rounds: 5,
            prior: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RansacResult {
    /// Source into target.
    pub transform: Matrix4<f64>,
    /// Indices into the correspondence list.
    pub inliers: Vec<usize>,
    pub inlier_ratio: f64,
    /// Samples drawn, degenerate ones included.
    pub iterations: usize,
}

fn v(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Samples whose points nearly coincide or lie on a line do not fix a rotation.
fn degenerate(p: &[Vector3<f64>], yaw_only: bool) -> bool {
    const MIN_SEPARATION: f64 = 1e-3;
    // sine of the angle at p[0] below this reads as collinear
    const MIN_SINE: f64 = 1e-2;
    let (a, b) = (p[1] - p[0], p.get(2).map(|c| c - p[0]));
    if a.norm() < MIN_SEPARATION {
        return true;
    }
    if yaw_only {
        // two points fix yaw only when they are apart in the xy plane
        return a.xy().norm() < MIN_SEPARATION;
    }
    let b = b.expect("3-point sample");
    let (na, nb) = (a.norm(), b.norm());
    nb < MIN_SEPARATION
        || (p[2] - p[1]).norm() < MIN_SEPARATION
        || a.cross(&b).norm() < MIN_SINE * na * nb
}

fn within_prior(t: &Isometry3<f64>, prior: &Option<PosePrior>) -> bool {
    let Some(prior) = prior else { return true };
    let m = t.to_homogeneous();
    let dt = (m.fixed_view::<3, 1>(0, 3) - prior.pose.fixed_view::<3, 1>(0, 3)).norm();
    let dr = m.fixed_view::<3, 3>(0, 0).transpose() * prior.pose.fixed_view::<3, 3>(0, 0);
    // rotation angle from the trace, clamped against rounding past ±1
    let angle = ((dr.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
    dt <= prior.max_translation && angle <= prior.max_rotation
}

fn count_inliers(
    t: &Isometry3<f64>,
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    threshold: f64,
) -> Vec<usize> {
    (0..src.len())
        .filter(|&i| (t.transform_point(&src[i].into()).coords - dst[i]).norm() < threshold)
        .collect()
}

/// The transform taking `source[c.0]` onto `target[c.1]` for most correspondences `c`.
pub fn ransac(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    correspondences: &[(usize, usize)],
    options: &RansacOptions,
) -> Result<RansacResult, RegisterError> {
    let s = if options.yaw_only { 2 } else { 3 };
    at_least("correspondences", "pairs", correspondences.len(), s)?;
    positive("inlier_threshold", options.inlier_threshold)?;
    if !(options.confidence > 0.0 && options.confidence < 1.0) {
        return Err(RegisterError::OutOfRange {
            field: "confidence",
            value: options.confidence,
            limit: "in (0, 1)",
        });
    }
    let src: Vec<Vector3<f64>> = correspondences.iter().map(|c| v(&source[c.0])).collect();
    let dst: Vec<Vector3<f64>> = correspondences.iter().map(|c| v(&target[c.1])).collect();
    let n = src.len();
    let fit = |a: &[Vector3<f64>], b: &[Vector3<f64>]| {
        if options.yaw_only {
            rigid_transform_yaw(a, b)
        } else {
            rigid_transform(a, b)
        }
    };

    let mut rng = Pcg64::seed_from_u64(options.seed);
    let mut best: Option<(Isometry3<f64>, Vec<usize>)> = None;
    let mut needed = options.max_iterations;
    let mut iterations = 0;
    while iterations < needed.min(options.max_iterations) {
        iterations += 1;
        let idx = sample(&mut rng, n, s).into_vec();
        let a: Vec<_> = idx.iter().map(|&i| src[i]).collect();
        let b: Vec<_> = idx.iter().map(|&i| dst[i]).collect();
        if degenerate(&a, options.yaw_only) || degenerate(&b, options.yaw_only) {
            continue;
        }
        let t = fit(&a, &b)?;
        if !within_prior(&t, &options.prior) {
            continue;
        }
        let inl = count_inliers(&t, &src, &dst, options.inlier_threshold);
        if best.as_ref().is_none_or(|(_, bi)| inl.len() > bi.len()) {
            let w = inl.len() as f64 / n as f64;
            // w = 1 makes log(1-wˢ) infinite: one more sample is enough
            let denom = (1.0 - w.powi(s as i32)).ln();
            needed = if denom < 0.0 {
                ((1.0 - options.confidence).ln() / denom).ceil().max(1.0) as usize
            } else {
                options.max_iterations
            };
            best = Some((t, inl));
        }
    }

    let Some((mut t, mut inl)) = best else {
        // every sample was degenerate or outside the prior
        return Ok(RansacResult {
            transform: options.prior.map_or(Matrix4::identity(), |p| p.pose),
            inliers: Vec::new(),
            inlier_ratio: 0.0,
            iterations,
        });
    };
    // refit on the inliers until their number stops growing
    for _ in 0..options.refine_rounds {
        let a: Vec<_> = inl.iter().map(|&i| src[i]).collect();
        let b: Vec<_> = inl.iter().map(|&i| dst[i]).collect();
        let Ok(r) = fit(&a, &b) else { break };
        if !within_prior(&r, &options.prior) {
            break;
        }
        let r_inl = count_inliers(&r, &src, &dst, options.inlier_threshold);
        if r_inl.len() < inl.len() {
            break;
        }
        let grew = r_inl.len() > inl.len();
        t = r;
        inl = r_inl;
        if !grew {
            break;
        }
    }
    Ok(RansacResult {
        transform: t.to_homogeneous(),
        inlier_ratio: inl.len() as f64 / n as f64,
        inliers: inl,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::super::synthetic::{apply, pose, pose_error};
    use super::*;
    use rand::Rng;

    type Problem = (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<(usize, usize)>);

    /// `n` random keypoints in a 40 m square, their images under `t`, and correspondences of
    /// which the fraction `outliers` point at a random wrong target.
    fn problem(n: usize, outliers: f64, t: &Matrix4<f64>, seed: u64) -> Problem {
        let mut rng = Pcg64::seed_from_u64(seed);
        let src: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-2.0..3.0),
                ]
            })
            .collect();
        let dst: Vec<[f32; 3]> = src.iter().map(|p| apply(t, p)).collect();
        let bad = (n as f64 * outliers).round() as usize;
        let corr = (0..n)
            .map(|i| {
                if i < bad {
                    (i, (i + 1 + rng.random_range(0..n - 1)) % n)
                } else {
                    (i, i)
                }
            })
            .collect();
        (src, dst, corr)
    }

    #[test]
    fn recovers_transform_with_80_percent_outliers() {
        let t = pose(0.02, -0.01, 0.6, [4.0, -3.0, 0.2]);
        let (src, dst, corr) = problem(256, 0.8, &t, 7);
        let r = ransac(
            &src,
            &dst,
            &corr,
            &RansacOptions {
                seed: 11,
                ..Default::default()
            },
        )
        .unwrap();
        let (deg, m) = pose_error(&r.transform, &t);
        assert!(deg < 0.01 && m < 0.005, "error {deg} deg {m} m");
        // all 51 true pairs, and a wrong pair only when it happens to land within 1 m
        let true_in = r
            .inliers
            .iter()
            .filter(|&&i| corr[i].0 == corr[i].1)
            .count();
        assert_eq!(true_in, 51);
        assert!(
            r.inliers.len() - true_in <= 3,
            "{} inliers",
            r.inliers.len()
        );
        assert!((r.inlier_ratio - r.inliers.len() as f64 / 256.0).abs() < 1e-12);
    }

    #[test]
    fn same_seed_same_answer() {
        let t = pose(0.0, 0.0, -1.0, [1.0, 2.0, 0.0]);
        let (src, dst, corr) = problem(100, 0.7, &t, 8);
        let o = RansacOptions {
            seed: 3,
            ..Default::default()
        };
        assert_eq!(
            ransac(&src, &dst, &corr, &o).unwrap(),
            ransac(&src, &dst, &corr, &o).unwrap()
        );
    }

    #[test]
    fn early_exit_at_high_inlier_ratio() {
        // w = 0.9, s = 3: N = log(0.01)/log(1-0.729) ≈ 3.5, so a handful of trials
        let t = pose(0.0, 0.0, 0.3, [0.5, 0.5, 0.0]);
        let (src, dst, corr) = problem(200, 0.1, &t, 9);
        let r = ransac(&src, &dst, &corr, &RansacOptions::default()).unwrap();
        assert!(r.iterations < 50, "{} iterations", r.iterations);
        // at 80% outliers N ≈ 573 (w = 0.2): still far below the cap, but above the easy case
        let (src, dst, corr) = problem(256, 0.8, &t, 9);
        let hard = ransac(&src, &dst, &corr, &RansacOptions::default()).unwrap();
        assert!(
            hard.iterations > r.iterations && hard.iterations < 10_000,
            "{}",
            hard.iterations
        );
    }

    #[test]
    fn yaw_only_mode_recovers_yaw() {
        let t = pose(0.0, 0.0, 1.2, [-5.0, 2.0, 0.1]);
        let (src, dst, corr) = problem(150, 0.6, &t, 10);
        let o = RansacOptions {
            yaw_only: true,
            ..Default::default()
        };
        let r = ransac(&src, &dst, &corr, &o).unwrap();
        let (deg, m) = pose_error(&r.transform, &t);
        assert!(deg < 0.01 && m < 0.005, "error {deg} deg {m} m");
    }

    #[test]
    fn prior_excludes_far_hypotheses() {
        // two consistent groups: 40 pairs under t_a, 60 under t_b; the prior near t_a wins
        let t_a = pose(0.0, 0.0, 0.2, [1.0, 0.0, 0.0]);
        let t_b = pose(0.0, 0.0, -0.8, [-6.0, 4.0, 0.0]);
        let (src, mut dst, corr) = problem(100, 0.0, &t_a, 12);
        for i in 40..100 {
            dst[i] = apply(&t_b, &src[i]);
        }
        let free = ransac(&src, &dst, &corr, &RansacOptions::default()).unwrap();
        assert!(pose_error(&free.transform, &t_b).1 < 0.01);
        let prior = PosePrior {
            pose: pose(0.0, 0.0, 0.25, [1.5, 0.0, 0.0]),
            max_translation: 2.0,
            max_rotation: 0.2,
        };
        let o = RansacOptions {
            prior: Some(prior),
            ..Default::default()
        };
        let r = ransac(&src, &dst, &corr, &o).unwrap();
        assert!(pose_error(&r.transform, &t_a).1 < 0.01);
        assert_eq!(r.inliers.len(), 40);
    }

    #[test]
    fn collinear_samples_are_degenerate() {
        let line = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 1.0),
            Vector3::new(2.0, 2.0, 2.0),
        ];
        assert!(degenerate(&line, false));
        let tri = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
        ];
        assert!(!degenerate(&tri, false));
        // a vertical pair fixes no yaw
        assert!(degenerate(
            &[Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0)],
            true
        ));
        // all points on one line: every sample degenerate, no hypothesis, no inliers
        let pts: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        let corr: Vec<_> = (0..10).map(|i| (i, i)).collect();
        let r = ransac(
            &pts,
            &pts,
            &corr,
            &RansacOptions {
                max_iterations: 100,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(r.inliers.is_empty() && r.iterations == 100);
    }

    #[test]
    fn too_few_correspondences_is_an_error() {
        let e = ransac(
            &[[0.0; 3]; 2],
            &[[0.0; 3]; 2],
            &[(0, 0), (1, 1)],
            &RansacOptions::default(),
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "correspondences: 2 pairs, at least 3 needed");
    }
}
