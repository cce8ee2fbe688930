use std::collections::HashMap;

use ahash::RandomState;

use crate::cloud::PointCloud;

/// One occupied cell: in f64, so large clouds do not lose precision, the sums of x, y, z,
/// intensity and the count.
type Cell = [f64; 5];

/// Replaces the points of each occupied `voxel`-metre cell by their mean (intensity too).
/// The output is ordered by first occurrence, so it is deterministic for a given input. One
/// thread does the whole grid: splitting the cells among threads (each thread reading every
/// point and keeping its own cells) took as long on a raw KITTI scan, 2.24 ms, for twice the
/// CPU, and was slower on the same scan shuffled (5.08 against 4.49 ms).
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> PointCloud {
    if voxel <= 0.0 || cloud.is_empty() {
        return cloud.clone();
    }
    let cells = cells_of(cloud, 1.0 / voxel);
    let points = cells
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
        .map(|_| cells.iter().map(|s| (s[3] / s[4]) as f32).collect());
    PointCloud { points, intensity }
}

/// The occupied cells in first-occurrence order, each summed in point order.
fn cells_of(cloud: &PointCloud, inv: f32) -> Vec<Cell> {
    // One u128 a cell: ahash mixes it in one round, where [i32; 3] hashes as a slice (a length
    // and three words).
    let mut slots: HashMap<u128, usize, RandomState> =
        HashMap::with_capacity_and_hasher(cloud.len() / 2, RandomState::new());
    let mut cells: Vec<Cell> = Vec::new();
    // Scan neighbours mostly share a cell: the last one found skips most hash lookups.
    let mut last: Option<([i32; 3], usize)> = None;
    for (i, p) in cloud.points.iter().enumerate() {
        let key = [cell(p[0], inv), cell(p[1], inv), cell(p[2], inv)];
        let slot = match last {
            Some((k, slot)) if k == key => slot,
            _ => {
                let slot = *slots.entry(packed(key)).or_insert_with(|| {
                    cells.push([0.0; 5]);
                    cells.len() - 1
                });
                last = Some((key, slot));
                slot
            }
        };
        let s = &mut cells[slot];
        s[0] += p[0] as f64;
        s[1] += p[1] as f64;
        s[2] += p[2] as f64;
        s[3] += cloud.intensity.as_ref().map_or(0.0, |v| v[i] as f64);
        s[4] += 1.0;
    }
    cells
}

/// `floor(c * inv) as i32` without a libm call (the baseline x86-64 target has no SSE4.1
/// `roundss`, so `floor` is a function call a coordinate): the same value for every input,
/// non-finite and out-of-range ones included.
#[inline]
fn cell(c: f32, inv: f32) -> i32 {
    let v = c * inv;
    let t = v as i32;
    if (t as f32) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// A cell's three indices in one integer, exactly (no range is lost).
#[inline]
fn packed(key: [i32; 3]) -> u128 {
    (key[0] as u32 as u128) << 64 | (key[1] as u32 as u128) << 32 | key[2] as u32 as u128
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

    #[test]
    fn the_cell_index_is_floor_for_every_float() {
        let special = [
            0.0f32,
            -0.0,
            0.2,
            -0.2,
            0.199_999_99,
            -0.199_999_99,
            1e-30,
            -1e-30,
            4e9,
            -4e9,
            1e20,
            -1e20,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            2_147_483_520.0,
            -2_147_483_648.0,
        ];
        let mut rng = rand_pcg::Pcg64Mcg::new(7);
        let random = (0..100_000).map(|_| {
            use rand::Rng;
            rng.random_range(-500.0f32..500.0)
        });
        for c in special.into_iter().chain(random) {
            for inv in [5.0f32, 1.0, 1.0 / 0.3] {
                assert_eq!(cell(c, inv), (c * inv).floor() as i32, "{c} * {inv}");
            }
        }
    }

    #[test]
    fn a_scan_ordered_cloud_gives_the_plain_per_point_grid() {
        // rings of closely spaced points, so consecutive points mostly share a cell (the
        // shortcut), returning to cells seen before (the hash path), on 1 and 3 threads
        let mut points = Vec::new();
        for ring in 0..24 {
            let (r, z) = (4.0 + ring as f32 * 0.37, -1.7 + ring as f32 * 0.11);
            for j in 0..1500 {
                let a = j as f32 * 0.0042;
                points.push([r * a.cos(), r * a.sin(), z]);
            }
        }
        points.extend_from_within(0..3000);
        let intensity = (0..points.len()).map(|i| (i % 13) as f32).collect();
        let cloud = PointCloud::with_intensity(points, intensity).unwrap();
        // the definition: every point looked up on its own, cells in first-occurrence order
        let mut order: Vec<[i32; 3]> = Vec::new();
        let mut sums: std::collections::HashMap<[i32; 3], [f64; 5]> = Default::default();
        for (p, &v) in cloud.points.iter().zip(cloud.intensity.as_ref().unwrap()) {
            let key = p.map(|c| (c * (1.0 / 0.2f32)).floor() as i32);
            let e = sums.entry(key).or_insert_with(|| {
                order.push(key);
                [0.0; 5]
            });
            for a in 0..3 {
                e[a] += p[a] as f64;
            }
            e[3] += v as f64;
            e[4] += 1.0;
        }
        let want: Vec<[f32; 3]> = order
            .iter()
            .map(|k| {
                let s = sums[k];
                [0, 1, 2].map(|a| (s[a] / s[4]) as f32)
            })
            .collect();
        for threads in [1, 3] {
            let got = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| voxel_downsample(&cloud, 0.2));
            assert_eq!(got.points, want, "{threads} threads");
            assert!(want.len() < cloud.len() / 4, "{} cells", want.len());
        }
    }

    #[test]
    fn the_grid_is_the_same_at_any_thread_count() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
        // Dense enough that most cells hold several points, several times PARALLEL_MIN.
        let points: Vec<[f32; 3]> = (0..80_000)
            .map(|_| {
                [
                    rng.random_range(-8.0..8.0),
                    rng.random_range(-8.0..8.0),
                    rng.random_range(-1.0..1.0),
                ]
            })
            .collect();
        let intensity = (0..points.len()).map(|i| (i % 97) as f32).collect();
        let cloud = PointCloud::with_intensity(points, intensity).unwrap();
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| voxel_downsample(&cloud, 0.2))
        };
        let one = on(1);
        assert!(one.len() > 20_000 && one.len() < 70_000, "{}", one.len());
        for threads in [2, 3, 5] {
            assert_eq!(on(threads), one, "{threads} threads");
        }
        // First-occurrence order: the first point's cell comes first.
        let cell = |p: &[f32; 3]| p.map(|c| (c / 0.2).floor() as i32);
        assert_eq!(cell(&one.points[0]), cell(&cloud.points[0]));
    }
}
