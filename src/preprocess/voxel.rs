use std::collections::HashMap;

use ahash::RandomState;

use crate::cloud::PointCloud;

/// Replaces the points of each occupied `voxel`-metre cell by their mean (intensity too).
/// The output is ordered by first occurrence, so it is deterministic for a given input.
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> PointCloud {
    if voxel <= 0.0 || cloud.is_empty() {
        return cloud.clone();
    }
    let inv = 1.0 / voxel;
    let mut cells: HashMap<[i32; 3], usize, RandomState> =
        HashMap::with_capacity_and_hasher(cloud.len() / 2, RandomState::new());
    // Per cell: sum x, y, z, intensity and count, in f64 so large clouds do not lose precision.
    let mut sums: Vec<[f64; 5]> = Vec::new();
    for (i, p) in cloud.points.iter().enumerate() {
        let key = [
            (p[0] * inv).floor() as i32,
            (p[1] * inv).floor() as i32,
            (p[2] * inv).floor() as i32,
        ];
        let slot = *cells.entry(key).or_insert_with(|| {
            sums.push([0.0; 5]);
            sums.len() - 1
        });
        let s = &mut sums[slot];
        s[0] += p[0] as f64;
        s[1] += p[1] as f64;
        s[2] += p[2] as f64;
        s[3] += cloud.intensity.as_ref().map_or(0.0, |v| v[i] as f64);
        s[4] += 1.0;
    }
    let points = sums
        .iter()
        .map(|s| {
            [
                (s[0] / s[4]) as f32,
                (s[1] / s[4]) as f32,
                (s[2] / s[4]) as f32,
            ]
        })
        .collect();
    let intensity = cloud
        .intensity
        .as_ref()
        .map(|_| sums.iter().map(|s| (s[3] / s[4]) as f32).collect());
    PointCloud { points, intensity }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_each_cell() {
        let cloud = PointCloud::with_intensity(
            vec![[0.05, 0.05, 0.05], [0.15, 0.15, 0.15], [1.05, 0.0, 0.0]],
            vec![1.0, 3.0, 5.0],
        )
        .unwrap();
        let out = voxel_downsample(&cloud, 0.2);
        assert_eq!(out.len(), 2);
        assert!((out.points[0][0] - 0.1).abs() < 1e-6);
        assert_eq!(out.intensity.as_ref().unwrap()[0], 2.0);
        assert_eq!(out.points[1], [1.05, 0.0, 0.0]);
    }
}
