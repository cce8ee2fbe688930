//! The check that decides whether a model may run on AMX tiles: their proposals against the f32
//! path's, on a fixed street-like scene.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::Keypoint;
use crate::cloud::PointCloud;

/// Largest difference [`crate::inference::Matmul::Auto`] accepts between the tiled and the f32
/// proposals on the calibration scene: a tenth of the 1e-4 the equivalence tests allow against
/// burn's forward, since a trained network can amplify the tiles' rounding (about 1e-5 a product)
/// well past it.
pub const TILE_TOLERANCE: f32 = 1e-5;

/// The largest difference between two sets of proposals, relative to the value where it
/// exceeds 1 (positions far out are compared in relative terms, sigmas near 0 absolutely).
pub fn proposal_difference(a: &[Vec<Keypoint>], b: &[Vec<Keypoint>]) -> f32 {
    assert_eq!(a.len(), b.len());
    let mut worst = 0.0f32;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.len(), y.len());
        for (p, q) in x.iter().zip(y) {
            let values = p
                .position
                .iter()
                .zip(&q.position)
                .chain([(&p.sigma, &q.sigma)]);
            for (u, v) in values {
                let d = (u - v).abs() / v.abs().max(1.0);
                // `max` would drop a NaN, and a NaN proposal must fail every comparison.
                if d.is_nan() {
                    return f32::NAN;
                }
                worst = worst.max(d);
            }
        }
    }
    worst
}

/// A fixed scene of `n` points like a street scan: a ground plane, two facades, poles and a
/// car-sized box, within 30 m.
pub fn calibration_scene(n: usize) -> PointCloud {
    let mut rng = Pcg64Mcg::seed_from_u64(0x05_1b);
    let points = (0..n)
        .map(|i| match i % 8 {
            0..=3 => [
                rng.random_range(-30.0..30.0),
                rng.random_range(-10.0..10.0),
                -1.7,
            ],
            4 => [
                rng.random_range(-30.0..30.0),
                10.0,
                rng.random_range(-1.7..6.0),
            ],
            5 => [
                rng.random_range(-30.0..30.0),
                -10.0,
                rng.random_range(-1.7..6.0),
            ],
            6 => {
                let pole = [-20.0f32, -5.0, 12.0][i % 3];
                let a = rng.random_range(0.0..std::f32::consts::TAU);
                [
                    pole + 0.2 * a.cos(),
                    6.0 + 0.2 * a.sin(),
                    rng.random_range(-1.7..4.0),
                ]
            }
            _ => [
                rng.random_range(4.0..8.5),
                rng.random_range(-3.0..-1.2),
                rng.random_range(-1.7..-0.2),
            ],
        })
        .collect();
    PointCloud::new(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f32, sigma: f32) -> Keypoint {
        Keypoint {
            position: [x, 0.0, 0.0],
            sigma,
        }
    }

    #[test]
    fn differences_are_relative_beyond_one_and_nan_is_never_within_tolerance() {
        let reference = vec![vec![at(20.0, 0.5), at(0.1, 0.2)]];
        // 20.01 against 20: 5e-4 relative; sigma 0.5004 against 0.5: 4e-4 absolute.
        let d = proposal_difference(&[vec![at(20.01, 0.5004), at(0.1, 0.2)]], &reference);
        assert!((d - 5e-4).abs() < 1e-6, "{d}");
        let d = proposal_difference(&[vec![at(20.0, 0.5), at(0.1, f32::NAN)]], &reference);
        assert!(d.is_nan());
        assert_eq!(proposal_difference(&reference, &reference), 0.0);
    }
}
