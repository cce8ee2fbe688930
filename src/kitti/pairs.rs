//! Evaluation pairs: the 3DFeat-Net protocol from poses, and explicit pairs files.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::ScanPair;
use super::error::{KittiError, parse_floats, read_text};
use crate::geometry::Rigid;

/// Indices of the kept scans: walking the trajectory, a scan is kept when the next scan would
/// bring the travel since the last kept scan to `spacing` or more, so kept neighbours are
/// always less than `spacing` apart along the path. The first scan is kept.
pub fn keep_every(poses: &[Rigid], spacing: f64) -> Vec<usize> {
    if poses.is_empty() {
        return Vec::new();
    }
    let mut kept = vec![0];
    let mut travel = 0.0;
    for k in 1..poses.len() {
        let step = (poses[k].translation - poses[k - 1].translation).norm();
        if travel + step >= spacing && k - 1 != *kept.last().unwrap() {
            kept.push(k - 1);
            travel = step;
        } else {
            travel += step;
        }
    }
    kept
}

/// 3DFeat-Net test pairs: one scan kept every `spacing` metres of travel (10 in the paper), and
/// every pair of kept scans whose sensors are less than `max_distance` apart (10). Each pair
/// gets a yaw in [0, 2 pi) from one seeded stream, in pair order.
pub fn protocol_pairs(
    scans: &[PathBuf],
    poses: &[Rigid],
    spacing: f64,
    max_distance: f64,
    seed: u64,
) -> Vec<ScanPair> {
    let n = scans.len().min(poses.len());
    let kept = keep_every(&poses[..n], spacing);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut out = Vec::new();
    for (a, &i) in kept.iter().enumerate() {
        for &j in &kept[a + 1..] {
            let d = (poses[i].translation - poses[j].translation).norm();
            if d < max_distance {
                out.push(ScanPair {
                    first: scans[i].clone(),
                    second: scans[j].clone(),
                    // p_j = V_j^-1 V_i p_i.
                    first_to_second: poses[j].inverse().compose(&poses[i]),
                    yaw: rng.random_range(0.0..std::f64::consts::TAU),
                });
            }
        }
    }
    out
}

/// Reads a pairs file (`i j fitness rmse` then a 3x4 row-major T with p_j = T p_i; `#`
/// comments), resolving scan names relative to the file's folder; yaws are seeded as above.
pub fn read_pairs_file(path: &Path, seed: u64) -> Result<Vec<ScanPair>, KittiError> {
    let text = read_text(path)?;
    let name = path.display().to_string();
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 16 {
            return Err(KittiError::Parse {
                path: name,
                line: n + 1,
                detail: format!(
                    "{} fields, expected 16 (i j fitness rmse + 12)",
                    fields.len()
                ),
            });
        }
        let v = parse_floats(&fields[4..], &name, n + 1)?;
        let m: [f64; 12] = v.try_into().expect("12 numbers checked above");
        out.push(ScanPair {
            first: dir.join(fields[0]),
            second: dir.join(fields[1]),
            first_to_second: Rigid::from_3x4(&m),
            yaw: rng.random_range(0.0..std::f64::consts::TAU),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(n: usize, step: f64) -> Vec<Rigid> {
        (0..n)
            .map(|k| Rigid::from_yaw(0.0, [k as f64 * step, 0.0, 0.0]))
            .collect()
    }

    #[test]
    fn kept_scans_and_pairs_obey_the_ten_metre_rules() {
        let poses = straight(100, 0.9);
        let kept = keep_every(&poses, 10.0);
        // 0.9 m steps: kept every 11 frames (9.9 m), the 12th would reach 10.8 m.
        assert_eq!(&kept[..4], &[0, 11, 22, 33]);
        for w in kept.windows(2) {
            let d = (poses[w[1]].translation - poses[w[0]].translation).norm();
            assert!(d < 10.0);
            let next = (poses[w[1] + 1].translation - poses[w[0]].translation).norm();
            assert!(next >= 10.0);
        }
        let scans: Vec<PathBuf> = (0..100)
            .map(|k| PathBuf::from(format!("{k:06}.bin")))
            .collect();
        let pairs = protocol_pairs(&scans, &poses, 10.0, 10.0, 5);
        assert_eq!(pairs.len(), kept.len() - 1);
        for p in &pairs {
            let (_, t) = p.first_to_second.magnitude();
            assert!(t < 10.0 && (0.0..std::f64::consts::TAU).contains(&p.yaw));
        }
        // The transform maps the first scan's points into the second's frame.
        let p = &pairs[0];
        let q = p.first_to_second.apply(&[0.0, 0.0, 0.0]);
        assert!((q[0] + 9.9).abs() < 1e-4);
        let again = protocol_pairs(&scans, &poses, 10.0, 10.0, 5);
        assert_eq!(pairs, again);
    }

    #[test]
    fn reads_the_real_pairs_file() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real");
        let path = dir.join("relative_poses_icp.txt");
        if !path.is_file() {
            return crate::require::skip("kitti-real", &format!("{} is absent", path.display()));
        }
        let pairs = read_pairs_file(&path, 1).unwrap();
        assert_eq!(pairs.len(), 15);
        assert_eq!(pairs[0].first, dir.join("000000.bin"));
        assert_eq!(pairs[0].second, dir.join("000001.bin"));
        assert!((pairs[0].first_to_second.translation.x + 0.683839).abs() < 1e-9);
        assert!(
            pairs
                .iter()
                .all(|p| p.first.is_file() && p.second.is_file())
        );
        // About 0.7 m a frame: the (0, 5) pair is about 3.5 m apart.
        let far = pairs
            .iter()
            .find(|p| p.first.ends_with("000000.bin") && p.second.ends_with("000005.bin"))
            .unwrap();
        let (_, t) = far.first_to_second.magnitude();
        assert!((3.0..4.0).contains(&t));
    }
}
