//! The ground's height field: a few long, low waves giving gentle slopes of up to a few percent.

use rand::Rng;

/// z = sum of plane waves a_i sin(k_i . p + phi_i) plus a tilt.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    waves: Vec<([f64; 2], f64, f64)>,
    tilt: [f64; 2],
}

impl Terrain {
    pub fn flat() -> Self {
        Self {
            waves: Vec::new(),
            tilt: [0.0, 0.0],
        }
    }

    /// Waves of 150-450 m wavelength, each sloping at most `max_slope` (e.g. 0.03).
    pub fn random(rng: &mut impl Rng, max_slope: f64) -> Self {
        let waves = (0..3)
            .map(|_| {
                let lambda: f64 = rng.random_range(150.0..450.0);
                let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let k = std::f64::consts::TAU / lambda;
                let slope = rng.random_range(0.2..1.0) * max_slope / 2.0;
                (
                    [k * dir.cos(), k * dir.sin()],
                    slope / k,
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        let t = max_slope * 0.3;
        Self {
            waves,
            tilt: [rng.random_range(-t..t), rng.random_range(-t..t)],
        }
    }

    pub fn height(&self, x: f64, y: f64) -> f64 {
        self.tilt[0] * x
            + self.tilt[1] * y
            + self
                .waves
                .iter()
                .map(|(k, a, phi)| a * (k[0] * x + k[1] * y + phi).sin())
                .sum::<f64>()
    }

    /// Gradient (dz/dx, dz/dy).
    pub fn gradient(&self, x: f64, y: f64) -> [f64; 2] {
        let mut g = self.tilt;
        for (k, a, phi) in &self.waves {
            let c = a * (k[0] * x + k[1] * y + phi).cos();
            g[0] += c * k[0];
            g[1] += c * k[1];
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gradient_matches_finite_difference_and_slopes_stay_gentle() {
        let t = Terrain::random(&mut rand_pcg::Pcg64Mcg::seed_from_u64(3), 0.04);
        for (x, y) in [(0.0, 0.0), (120.0, -40.0), (-300.0, 250.0)] {
            let g = t.gradient(x, y);
            let h = 1e-4;
            let gx = (t.height(x + h, y) - t.height(x - h, y)) / (2.0 * h);
            let gy = (t.height(x, y + h) - t.height(x, y - h)) / (2.0 * h);
            assert!((g[0] - gx).abs() < 1e-6 && (g[1] - gy).abs() < 1e-6);
            assert!((g[0] * g[0] + g[1] * g[1]).sqrt() < 0.04 * 2.0);
        }
    }
}
