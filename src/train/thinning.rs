//! Density and beam-dropout augmentation: one model learns scans of lidars with fewer lasers or
//! fewer firings than the one that made the training data.

use std::borrow::Cow;

use rand::Rng;

use crate::cloud::PointCloud;

/// Width of the elevation bands a scan is cut into; finer than any profile's laser spacing
/// (OS1-128: 0.35 degrees), so a band holds at most about one laser's ring.
pub const BAND_DEGREES: f32 = 0.3;

/// How a training scan is thinned before each of the pair's two preparations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Thinning {
    /// Each view keeps a fraction of the scan's points drawn uniformly from [min_keep, 1].
    pub min_keep: f32,
    /// Each view drops every elevation band with a probability drawn uniformly from
    /// [0, beam_dropout]: whole rings vanish, as on a sensor with fewer lasers.
    pub beam_dropout: f32,
}

impl Default for Thinning {
    fn default() -> Self {
        Self {
            min_keep: 1.0,
            beam_dropout: 0.0,
        }
    }
}

impl Thinning {
    pub fn is_off(&self) -> bool {
        self.min_keep >= 1.0 && self.beam_dropout <= 0.0
    }

    /// The scan with bands and points dropped; the scan itself when thinning is off (no draws
    /// are taken then, so runs without it see the batches they always did).
    pub fn apply<'a>(&self, scan: &'a PointCloud, rng: &mut impl Rng) -> Cow<'a, PointCloud> {
        if self.is_off() {
            return Cow::Borrowed(scan);
        }
        let keep = if self.min_keep < 1.0 {
            rng.random_range(self.min_keep..=1.0)
        } else {
            1.0
        };
        let drop = if self.beam_dropout > 0.0 {
            rng.random_range(0.0..=self.beam_dropout)
        } else {
            0.0
        };
        // elevations span -90..90 degrees: 600 bands of 0.3 degrees
        let bands = (180.0 / BAND_DEGREES).ceil() as usize + 1;
        let dropped: Vec<bool> = (0..bands).map(|_| rng.random::<f32>() < drop).collect();
        let mut points = Vec::with_capacity(scan.points.len());
        let mut intensity = scan.intensity.as_ref().map(|_| Vec::new());
        for (i, p) in scan.points.iter().enumerate() {
            if dropped[band(p)] || (keep < 1.0 && rng.random::<f32>() >= keep) {
                continue;
            }
            points.push(*p);
            if let (Some(out), Some(src)) = (intensity.as_mut(), scan.intensity.as_ref()) {
                out.push(src[i]);
            }
        }
        // never hand the pipeline an empty cloud: keep one point
        if points.is_empty() && !scan.points.is_empty() {
            points.push(scan.points[0]);
            if let (Some(out), Some(src)) = (intensity.as_mut(), scan.intensity.as_ref()) {
                out.push(src[0]);
            }
        }
        Cow::Owned(PointCloud { points, intensity })
    }
}

/// The elevation band of a point seen from the sensor at the origin.
pub fn band(p: &[f32; 3]) -> usize {
    let elevation = p[2].atan2(p[0].hypot(p[1])).to_degrees();
    ((elevation + 90.0) / BAND_DEGREES).floor().max(0.0) as usize
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    /// 64 rings 0.5 degrees apart, 1,000 points each, at 10 m.
    fn rings() -> PointCloud {
        let mut points = Vec::new();
        for ring in 0..64 {
            // off the 0.3-degree band edges, so no ring straddles two bands
            let el = (-24.07 + 0.5 * ring as f32).to_radians();
            for a in 0..1000 {
                let az = (a as f32 / 1000.0) * std::f32::consts::TAU;
                points.push([
                    10.0 * el.cos() * az.cos(),
                    10.0 * el.cos() * az.sin(),
                    10.0 * el.sin(),
                ]);
            }
        }
        PointCloud::new(points)
    }

    #[test]
    fn off_returns_the_scan_and_draws_nothing() {
        let scan = rings();
        let mut a = Pcg64Mcg::seed_from_u64(1);
        let out = Thinning::default().apply(&scan, &mut a);
        assert_eq!(out.points, scan.points);
        assert_eq!(
            a.random::<u64>(),
            Pcg64Mcg::seed_from_u64(1).random::<u64>()
        );
    }

    /// Beam dropout removes whole rings: every ring is either all there or all gone.
    #[test]
    fn beam_dropout_drops_whole_rings() {
        let scan = rings();
        let t = Thinning {
            min_keep: 1.0,
            beam_dropout: 0.6,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mut dropped_any = false;
        for _ in 0..5 {
            let out = t.apply(&scan, &mut rng);
            let mut per_ring = [0usize; 64];
            for p in &out.points {
                let el = p[2].atan2(p[0].hypot(p[1])).to_degrees();
                per_ring[((el + 24.07) / 0.5).round() as usize] += 1;
            }
            for n in per_ring {
                assert!(n == 0 || n == 1000, "a ring kept {n} of 1000 points");
                dropped_any |= n == 0;
            }
        }
        assert!(dropped_any);
    }

    /// Density thinning keeps about the drawn fraction and never less than min_keep of it.
    #[test]
    fn density_keeps_at_least_min_keep() {
        let scan = rings();
        let t = Thinning {
            min_keep: 0.5,
            beam_dropout: 0.0,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let kept: Vec<f32> = (0..20)
            .map(|_| t.apply(&scan, &mut rng).points.len() as f32 / 64_000.0)
            .collect();
        assert!(kept.iter().all(|k| (0.47..=1.0).contains(k)), "{kept:?}");
        let mean = kept.iter().sum::<f32>() / kept.len() as f32;
        assert!((0.65..0.85).contains(&mean), "mean kept fraction {mean}");
    }
}
