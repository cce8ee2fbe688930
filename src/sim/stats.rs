//! Realism statistics of a scan, computed the same way for real and simulated clouds.

use crate::cloud::PointCloud;

/// Points below this height (sensor frame; the road lies near -1.73 m) count as ground.
pub const GROUND_Z: f32 = -1.4;

/// Summary statistics of one scan (or a mean over scans).
#[derive(Debug, Clone, PartialEq)]
pub struct ScanStats {
    pub points: f64,
    pub median_range: f64,
    pub p90_range: f64,
    pub ground_fraction: f64,
    /// Points per laser ring, top laser first, rings found from the azimuth order.
    pub ring_counts: Vec<f64>,
    /// Fraction of points per reflectance decile [0, 0.1), ..., [0.9, 1].
    pub intensity_hist: [f64; 10],
    pub zero_intensity: f64,
    /// Fraction of points per 10 m range bin, 0-10 .. 110-120.
    pub range_hist: [f64; 12],
}

/// Ring index of each point in a KITTI-ordered scan: a new ring starts where the azimuth
/// crosses from the fourth quadrant back to the first (each ring runs counter-clockwise from
/// straight ahead).
pub fn rings_from_order(points: &[[f32; 3]]) -> Vec<usize> {
    let mut ring = 0;
    let mut prev: Option<f32> = None;
    points
        .iter()
        .map(|p| {
            let az = p[1].atan2(p[0]);
            if let Some(q) = prev
                && q < 0.0
                && az >= 0.0
                && az - q < std::f32::consts::PI
            {
                ring += 1;
            }
            prev = Some(az);
            ring
        })
        .collect()
}

fn quantile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize] as f64
}

/// Statistics of one scan.
pub fn scan_stats(cloud: &PointCloud) -> ScanStats {
    let n = cloud.len();
    let nf = n.max(1) as f64;
    let mut ranges: Vec<f32> = cloud
        .points
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .collect();
    let mut range_hist = [0.0; 12];
    for r in &ranges {
        range_hist[((r / 10.0) as usize).min(11)] += 1.0 / nf;
    }
    ranges.sort_by(f32::total_cmp);
    let ground = cloud.points.iter().filter(|p| p[2] < GROUND_Z).count();
    let rings = rings_from_order(&cloud.points);
    let mut ring_counts = vec![0.0; rings.last().map_or(0, |r| r + 1)];
    for r in rings {
        ring_counts[r] += 1.0;
    }
    let mut intensity_hist = [0.0; 10];
    let mut zero = 0.0;
    if let Some(iv) = &cloud.intensity {
        for &i in iv {
            intensity_hist[((i * 10.0).max(0.0) as usize).min(9)] += 1.0 / nf;
            if i == 0.0 {
                zero += 1.0 / nf;
            }
        }
    }
    ScanStats {
        points: n as f64,
        median_range: quantile(&ranges, 0.5),
        p90_range: quantile(&ranges, 0.9),
        ground_fraction: ground as f64 / nf,
        ring_counts,
        intensity_hist,
        zero_intensity: zero,
        range_hist,
    }
}

/// The mean of several scans' statistics (ring lists padded with zeros).
pub fn mean_stats(all: &[ScanStats]) -> ScanStats {
    let k = all.len().max(1) as f64;
    let rings = all.iter().map(|s| s.ring_counts.len()).max().unwrap_or(0);
    let mut m = ScanStats {
        points: 0.0,
        median_range: 0.0,
        p90_range: 0.0,
        ground_fraction: 0.0,
        ring_counts: vec![0.0; rings],
        intensity_hist: [0.0; 10],
        zero_intensity: 0.0,
        range_hist: [0.0; 12],
    };
    for s in all {
        m.points += s.points / k;
        m.median_range += s.median_range / k;
        m.p90_range += s.p90_range / k;
        m.ground_fraction += s.ground_fraction / k;
        m.zero_intensity += s.zero_intensity / k;
        for (a, b) in m.ring_counts.iter_mut().zip(&s.ring_counts) {
            *a += b / k;
        }
        for (a, b) in m.intensity_hist.iter_mut().zip(&s.intensity_hist) {
            *a += b / k;
        }
        for (a, b) in m.range_hist.iter_mut().zip(&s.range_hist) {
            *a += b / k;
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rings_and_fractions_by_hand() {
        // Two rings of four points each, counter-clockwise from ahead; second ring on the ground.
        let mut pts = Vec::new();
        for (z, r) in [(0.0f32, 10.0f32), (-1.7, 5.0)] {
            for a in [0.1f32, 1.7, 3.0, -1.5] {
                pts.push([r * a.cos(), r * a.sin(), z]);
            }
        }
        assert_eq!(rings_from_order(&pts), vec![0, 0, 0, 0, 1, 1, 1, 1]);
        let intensity = vec![0.0, 0.05, 0.15, 0.95, 1.0, 0.3, 0.3, 0.3];
        let s = scan_stats(&PointCloud::with_intensity(pts, intensity).unwrap());
        assert_eq!(s.points, 8.0);
        assert_eq!(s.ground_fraction, 0.5);
        assert_eq!(s.ring_counts, vec![4.0, 4.0]);
        assert_eq!(s.zero_intensity, 0.125);
        assert_eq!(s.intensity_hist[0], 0.25);
        assert_eq!(s.intensity_hist[9], 0.25);
        assert!(s.median_range > 5.0 && s.median_range < 10.1);
        let m = mean_stats(&[s.clone(), s.clone()]);
        assert_eq!(m.points, 8.0);
    }
}
