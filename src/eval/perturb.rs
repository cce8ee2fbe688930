use rand::Rng;
use rand::seq::index::sample;
use rand_distr::{Distribution, Normal};

/// Adds independent N(0, sigma) noise to every coordinate (the paper's noise robustness test).
/// A sigma of 0 (or below, or not finite) leaves the points unchanged.
pub fn add_gaussian_noise(points: &[[f32; 3]], sigma: f32, rng: &mut impl Rng) -> Vec<[f32; 3]> {
    if !(sigma.is_finite() && sigma > 0.0) {
        return points.to_vec();
    }
    let Ok(normal) = Normal::new(0.0f32, sigma) else {
        return points.to_vec();
    };
    points
        .iter()
        .map(|p| {
            [
                p[0] + normal.sample(rng),
                p[1] + normal.sample(rng),
                p[2] + normal.sample(rng),
            ]
        })
        .collect()
}

/// Keeps a random `len / alpha` of the points (at least one), the paper's downsampling test.
pub fn downsample_by(points: &[[f32; 3]], alpha: usize, rng: &mut impl Rng) -> Vec<[f32; 3]> {
    if alpha <= 1 || points.is_empty() {
        return points.to_vec();
    }
    let keep = (points.len() / alpha).max(1);
    let mut idx = sample(rng, points.len(), keep).into_vec();
    idx.sort_unstable();
    idx.into_iter().map(|i| points[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn noise_has_the_requested_spread() {
        let pts = vec![[1.0f32, 2.0, 3.0]; 20_000];
        let noisy = add_gaussian_noise(&pts, 0.3, &mut Pcg64Mcg::seed_from_u64(4));
        let dx: Vec<f64> = noisy.iter().map(|p| (p[0] - 1.0) as f64).collect();
        let mean = dx.iter().sum::<f64>() / dx.len() as f64;
        let sd = (dx.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / dx.len() as f64).sqrt();
        assert!(mean.abs() < 0.01 && (sd - 0.3).abs() < 0.01, "{mean} {sd}");
        assert_eq!(
            add_gaussian_noise(&pts, 0.0, &mut Pcg64Mcg::seed_from_u64(4)),
            pts
        );
    }

    #[test]
    fn downsampling_keeps_distinct_input_points() {
        let pts: Vec<[f32; 3]> = (0..1000).map(|i| [i as f32, 0.0, 0.0]).collect();
        let d = downsample_by(&pts, 4, &mut Pcg64Mcg::seed_from_u64(1));
        assert_eq!(d.len(), 250);
        assert!(d.windows(2).all(|w| w[0][0] < w[1][0]));
        assert_eq!(
            downsample_by(&pts, 1, &mut Pcg64Mcg::seed_from_u64(1)).len(),
            1000
        );
    }
}
