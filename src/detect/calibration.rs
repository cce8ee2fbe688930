//! The check that decides whether a model may run on AMX tiles: their proposals against the f32
//! path's, in metres, on a fixed street-like scene.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::Keypoint;
use crate::cloud::PointCloud;

/// Metres: the farthest [`crate::inference::Matmul::Auto`] lets any tiled proposal of the
/// calibration scene lie from its f32 position, a tenth of the 2 cm that int8 must keep 95% of
/// them within (and a hundredth of the voxel). A trained network amplifies the tiles' rounding
/// (about 1e-5 a product), so it is measured, not assumed.
pub const TILE_MOVE: f32 = 2e-3;
/// The largest change in a proposal's sigma `Auto` accepts on the tiles.
pub const TILE_SIGMA: f32 = 1e-3;

/// How far one set of proposals lies from another, proposal by proposal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProposalShift {
    /// The largest distance between a proposal's two positions, in metres.
    pub moved: f32,
    /// The largest absolute change of a sigma.
    pub sigma: f32,
}

impl ProposalShift {
    /// `a` against `b`, matched by proposal (the same node's in both); NaN where any value is.
    pub fn between(a: &[Keypoint], b: &[Keypoint]) -> Self {
        assert_eq!(a.len(), b.len());
        let mut shift = Self {
            moved: 0.0,
            sigma: 0.0,
        };
        for (p, q) in a.iter().zip(b) {
            let d2: f32 = (0..3)
                .map(|k| (p.position[k] - q.position[k]).powi(2))
                .sum();
            let ds = (p.sigma - q.sigma).abs();
            // `max` would drop a NaN, and a NaN proposal must fail every check.
            if d2.is_nan() || ds.is_nan() {
                return Self {
                    moved: f32::NAN,
                    sigma: f32::NAN,
                };
            }
            shift.moved = shift.moved.max(d2.sqrt());
            shift.sigma = shift.sigma.max(ds);
        }
        shift
    }

    /// Within [`TILE_MOVE`] and [`TILE_SIGMA`] (never where NaN).
    pub fn within_tile_tolerance(&self) -> bool {
        self.moved <= TILE_MOVE && self.sigma <= TILE_SIGMA
    }
}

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

    #[test]
    fn a_shift_is_the_farthest_move_and_the_largest_sigma_change() {
        let b = vec![at(20.0, 0.5), at(0.1, 0.2)];
        // 3-4-5: the second proposal moves 5 mm; the first one's sigma changes by 4e-4.
        let mut a = vec![at(20.0, 0.5004), at(0.103, 0.2)];
        a[1].position[1] = 0.004;
        let shift = ProposalShift::between(&a, &b);
        assert!((shift.moved - 5e-3).abs() < 1e-6, "{shift:?}");
        assert!((shift.sigma - 4e-4).abs() < 1e-6, "{shift:?}");
        assert!(!shift.within_tile_tolerance(), "5 mm is over 2 mm");
        a[1].position = [0.1 + 1.5e-3, 0.0, 0.0];
        assert!(ProposalShift::between(&a, &b).within_tile_tolerance());
        a[0].sigma = 0.5 + 1.5e-3;
        assert!(!ProposalShift::between(&a, &b).within_tile_tolerance());
        a[0].sigma = f32::NAN;
        assert!(!ProposalShift::between(&a, &b).within_tile_tolerance());
        assert!(
            ProposalShift::between(&b, &b)
                == ProposalShift {
                    moved: 0.0,
                    sigma: 0.0
                }
        );
    }
}
