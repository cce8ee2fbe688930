//! The spread of one figure over seeds: mean, sample standard deviation and range.

use serde::{Deserialize, Serialize};

/// Mean, sample standard deviation (n - 1 in the denominator; 0 for a single value) and
/// min-max of a set of per-seed values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    /// How many values (seeds).
    pub n: usize,
}

impl Spread {
    /// The spread of `values`; None when empty.
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
            (ss / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let (min, max) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        Some(Self {
            mean,
            std,
            min,
            max,
            n,
        })
    }

    /// `0.632 ± 0.012`.
    pub fn mean_std(&self) -> String {
        format!("{:.3} ± {:.3}", self.mean, self.std)
    }

    /// `0.632 ± 0.012 (0.610-0.650)`.
    pub fn full(&self) -> String {
        format!("{} ({:.3}-{:.3})", self.mean_std(), self.min, self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn hand_computed_values() {
        // mean 5; squared deviations 9 + 1 + 1 + 9 = 20; sample variance 20 / 3
        let s = Spread::of(&[2.0, 4.0, 6.0, 8.0]).unwrap();
        assert!(close(s.mean, 5.0));
        assert!(close(s.std, (20.0f64 / 3.0).sqrt()), "{s:?}");
        assert_eq!((s.min, s.max, s.n), (2.0, 8.0, 4));
        // order does not matter; min and max are not the first and last
        let t = Spread::of(&[0.61, 0.65, 0.62, 0.64, 0.63]).unwrap();
        assert!(close(t.mean, 0.63));
        // deviations -0.02, 0.02, -0.01, 0.01, 0: sum of squares 0.001, / 4
        assert!(close(t.std, (0.001f64 / 4.0).sqrt()), "{t:?}");
        assert_eq!((t.min, t.max), (0.61, 0.65));
        assert_eq!(t.mean_std(), "0.630 ± 0.016");
        assert_eq!(t.full(), "0.630 ± 0.016 (0.610-0.650)");
    }

    #[test]
    fn one_seed_has_no_spread_and_none_is_none() {
        let s = Spread::of(&[0.4]).unwrap();
        assert_eq!((s.mean, s.std, s.min, s.max, s.n), (0.4, 0.0, 0.4, 0.4, 1));
        assert_eq!(Spread::of(&[]), None);
    }
}
