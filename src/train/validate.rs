use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

use crate::cloud::PointCloud;
use crate::detect::{DetectOptions, Detector};
use crate::eval::relative_repeatability;
use crate::geometry::Rigid;

/// Two clouds of the same place and the transform from the first into the second.
#[derive(Debug, Clone)]
pub struct ValidationPair {
    pub first: PointCloud,
    pub second: PointCloud,
    pub first_to_second: Rigid,
}

/// Pairs from held-out scans: each scan against a copy of itself under a seeded yaw and shift,
/// each side subsampled on its own by the detector (so the pair differs in points and nodes).
pub fn validation_pairs(scans: &[PointCloud], seed: u64) -> Vec<ValidationPair> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    scans
        .iter()
        .map(|scan| {
            use rand::Rng;
            let t = Rigid::from_yaw(
                rng.random_range(0.0..std::f64::consts::TAU),
                [
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    0.0,
                ],
            );
            ValidationPair {
                first: scan.clone(),
                second: PointCloud {
                    points: t.apply_all(&scan.points),
                    intensity: scan.intensity.clone(),
                },
                first_to_second: t,
            }
        })
        .collect()
}

/// Mean relative repeatability of `detector` over the pairs at k keypoints and epsilon metres;
/// the two sides get different seeds so their subsampling and FPS differ.
pub fn validation_repeatability(
    detector: &dyn Detector,
    pairs: &[ValidationPair],
    k: usize,
    epsilon: f32,
) -> f64 {
    let scores: Vec<f64> = pairs
        .par_iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let o = |seed| DetectOptions {
                keypoint_count: k,
                seed,
                ..Default::default()
            };
            let a = detector.detect(&p.first, &o(2 * i as u64)).ok()?;
            let b = detector.detect(&p.second, &o(2 * i as u64 + 1)).ok()?;
            let qa: Vec<[f32; 3]> = a.points.iter().map(|k| k.position).collect();
            let qb: Vec<[f32; 3]> = b.points.iter().map(|k| k.position).collect();
            Some(relative_repeatability(
                &qa,
                &qb,
                &p.first_to_second,
                epsilon,
            ))
        })
        .collect();
    if scores.is_empty() {
        0.0
    } else {
        scores.iter().sum::<f64>() / scores.len() as f64
    }
}
