use rayon::prelude::*;

use super::cell_table::CellTable;
use crate::cloud::{CloudError, PointCloud};

/// One occupied cell: in f64, so large clouds do not lose precision, the sums of x, y, z,
/// intensity and the count.
type Cell = [f64; 5];

/// Replaces the points of each occupied `voxel`-metre cell by their mean (intensity too).
/// The output is ordered by first occurrence, and is the same on any number of threads. Two
/// passes share the cores: the runs of consecutive points in one cell, a chunk of points a task,
/// then the cells, half the grid a task (each thread reading every point instead, an earlier
/// design, took as long as one thread for twice the CPU).
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> PointCloud {
    if voxel <= 0.0 || cloud.is_empty() {
        return cloud.clone();
    }
    grid(&cloud.points, cloud.intensity.as_deref(), voxel).0
}

/// The points of [`voxel_downsample`], the cloud checked for NaN and infinite coordinates in
/// the same pass over its points, as [`PointCloud::check_finite`] checks them (whose error names
/// the first). Intensity is not read: the detector takes points only.
pub fn voxel_downsample_points(
    cloud: &PointCloud,
    voxel: f32,
) -> Result<Vec<[f32; 3]>, CloudError> {
    if voxel <= 0.0 || cloud.is_empty() {
        cloud.check_finite()?;
        return Ok(cloud.points.clone());
    }
    let (grid, finite) = grid(&cloud.points, None, voxel);
    if !finite {
        // Only here is the point named, by the plain search.
        cloud.check_finite()?;
    }
    Ok(grid.points)
}

/// The grid of non-empty `points`, averaging `intensity` where given, and whether all their
/// coordinates are finite.
fn grid(points: &[[f32; 3]], intensity: Option<&[f32]>, voxel: f32) -> (PointCloud, bool) {
    let ([a, b], finite) = cells_of(points, intensity, 1.0 / voxel);
    let n = a.len() + b.len();
    let mut means = Vec::with_capacity(n);
    let mut intensity = intensity.map(|_| Vec::with_capacity(n));
    // The means are written as the shares are merged: a merged array of the sums first was
    // another 40 bytes a cell written and read again.
    merge_by_first_run(&a, &b, |s| {
        means.push([
            (s[0] / s[4]) as f32,
            (s[1] / s[4]) as f32,
            (s[2] / s[4]) as f32,
        ]);
        if let Some(v) = &mut intensity {
            v.push((s[3] / s[4]) as f32);
        }
    });
    let grid = PointCloud {
        points: means,
        intensity,
    };
    (grid, finite)
}

/// Points a thread finds the runs of at a time. Runs never cross a chunk's end, so the sums,
/// and so the grid, are the same on any number of threads. A cloud of one chunk is summed on one
/// thread, in one share: splitting it cost more than it saved on a 16,384-point reduced scan.
const CHUNK: usize = 1 << 15;

/// A run of consecutive points in one cell: its index among its chunk's runs, the cell and the
/// points' sums.
struct Run {
    index: u32,
    key: [i32; 3],
    sum: Cell,
}

/// A chunk's runs, by share of the grid, how many there are, and whether every coordinate of
/// its points is finite.
struct ChunkRuns {
    shares: [Vec<Run>; 2],
    count: u32,
    finite: bool,
}

/// The occupied cells in first-occurrence order, each summed in point order (a run at a time).
/// The runs are found a chunk at a time on the rayon pool, each put in its cell's share of the
/// grid; then two tasks add up the cells of their shares, each with the index of its first
/// run, for [`merge_by_first_run`] (the second share is empty for a cloud of one chunk); and
/// whether every coordinate was finite.
fn cells_of(
    points: &[[f32; 3]],
    intensity: Option<&[f32]>,
    inv: f32,
) -> ([Vec<(u32, Cell)>; 2], bool) {
    let split = points.len() > CHUNK;
    let chunks: Vec<ChunkRuns> = (0..points.len().div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            runs_of(
                points,
                intensity,
                c * CHUNK..points.len().min((c + 1) * CHUNK),
                inv,
                split,
            )
        })
        .collect();
    let finite = chunks.iter().all(|c| c.finite);
    if !split {
        // Room for every point in its own cell (a cloud already reduced), so the table never grows.
        return ([part_cells(&chunks, 0, points.len()), Vec::new()], finite);
    }
    // A KITTI scan has about one cell a four points, half of them in each share; a sixth of the
    // points leaves room for denser clouds before a table grows.
    let expected = points.len() / 6;
    let (a, b) = rayon::join(
        || part_cells(&chunks, 0, expected),
        || part_cells(&chunks, 1, expected),
    );
    ([a, b], finite)
}

/// Which of the two shares of the grid a cell is summed in: neighbouring cells alternate. The
/// share changes nothing in the result, only who computes it.
fn part_of(key: [i32; 3]) -> usize {
    ((key[0] ^ key[1] ^ key[2]) & 1) as usize
}

/// The cells of share `part` in first-occurrence order, each with the index of its first run.
fn part_cells(chunks: &[ChunkRuns], part: usize, expected: usize) -> Vec<(u32, Cell)> {
    let mut table = CellTable::with_capacity(expected);
    let mut cells: Vec<(u32, Cell)> = Vec::with_capacity(expected);
    let mut first = 0u32;
    for chunk in chunks {
        for run in &chunk.shares[part] {
            let r = first + run.index;
            let slot = table.slot_or_insert(run.key, || {
                cells.push((r, [0.0; 5]));
                (cells.len() - 1) as u32
            });
            for (c, s) in cells[slot as usize].1.iter_mut().zip(run.sum) {
                *c += s;
            }
        }
        first += chunk.count;
    }
    cells
}

/// `emit` of the two shares' cells in the order of their first runs (each share is already in
/// that order).
fn merge_by_first_run(a: &[(u32, Cell)], b: &[(u32, Cell)], mut emit: impl FnMut(&Cell)) {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if a[i].0 < b[j].0 {
            emit(&a[i].1);
            i += 1;
        } else {
            emit(&b[j].1);
            j += 1;
        }
    }
    a[i..].iter().chain(&b[j..]).for_each(|c| emit(&c.1));
}

/// The runs of the points in `range` (two in three points of a KITTI scan continue a run), each
/// summed in point order, in their cells' shares (all in the first unless `split`).
fn runs_of(
    points: &[[f32; 3]],
    intensity: Option<&[f32]>,
    range: std::ops::Range<usize>,
    inv: f32,
    split: bool,
) -> ChunkRuns {
    match intensity {
        Some(v) => runs_with(points, range, inv, split, |i| f64::from(v[i])),
        None => runs_with(points, range, inv, split, |_| 0.0),
    }
}

fn runs_with(
    points: &[[f32; 3]],
    range: std::ops::Range<usize>,
    inv: f32,
    split: bool,
    intensity: impl Fn(usize) -> f64,
) -> ChunkRuns {
    let capacity = range.len() / if split { 4 } else { 2 };
    let mut out = ChunkRuns {
        shares: [Vec::with_capacity(capacity), Vec::with_capacity(capacity)],
        count: 0,
        finite: true,
    };
    let finite = |p: [f32; 3]| p[0].is_finite() & p[1].is_finite() & p[2].is_finite();
    let of = |i: usize| {
        let p = points[i];
        let key = [cell(p[0], inv), cell(p[1], inv), cell(p[2], inv)];
        let sum = [
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
            intensity(i),
            1.0,
        ];
        (key, sum)
    };
    let mut push = |key: [i32; 3], sum: Cell| {
        let share = if split { part_of(key) } else { 0 };
        out.shares[share].push(Run {
            index: out.count,
            key,
            sum,
        });
        out.count += 1;
    };
    let Some((mut key, mut sum)) = range.clone().next().map(of) else {
        return out;
    };
    // Checked here, where the points are read anyway: a pass of its own before the grid was
    // the first to fetch the scan, on one thread (0.23 ms of a detection).
    let mut all_finite = finite(points[range.start]);
    // The open run stays in registers: only a finished one is written out.
    for i in range.skip(1) {
        all_finite &= finite(points[i]);
        let (k, point) = of(i);
        if k == key {
            for (s, v) in sum.iter_mut().zip(point) {
                *s += v;
            }
        } else {
            push(key, sum);
            (key, sum) = (k, point);
        }
    }
    push(key, sum);
    out.finite = all_finite;
    out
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
    #[test]
    fn the_checked_grid_names_the_first_non_finite_point_in_any_chunk() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
        // Three chunks and a part, so the check runs in every chunk's task and in the split path.
        let points: Vec<[f32; 3]> = (0..3 * CHUNK + 1000)
            .map(|_| {
                [
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-30.0..30.0),
                    0.5,
                ]
            })
            .collect();
        let cloud = PointCloud::new(points);
        // Intensity is not read, and changes none of the points.
        let with =
            PointCloud::with_intensity(cloud.points.clone(), vec![0.25; cloud.len()]).unwrap();
        assert_eq!(
            voxel_downsample_points(&with, 0.2),
            Ok(voxel_downsample(&cloud, 0.2).points)
        );
        let last = cloud.len() - 1;
        for (at, axis, value) in [
            (0, 0, f32::NAN),
            (CHUNK - 1, 2, f32::INFINITY),
            (CHUNK, 1, f32::NEG_INFINITY),
            (2 * CHUNK + 17, 0, f32::NAN),
            (last, 2, f32::NAN),
        ] {
            let mut bad = cloud.clone();
            bad.points[at][axis] = value;
            // A second bad point further on: the first is the one named.
            bad.points[last.min(at + 5)][0] = f32::NAN;
            assert_eq!(
                voxel_downsample_points(&bad, 0.2),
                Err(CloudError::NonFinite { index: at }),
                "point {at}"
            );
            // One chunk's worth, and no grid at all, take the other paths.
            let small = PointCloud::new(bad.points[at.saturating_sub(100)..=at].to_vec());
            let index = at - at.saturating_sub(100);
            for voxel in [0.2, 0.0] {
                assert_eq!(
                    voxel_downsample_points(&small, voxel),
                    Err(CloudError::NonFinite { index }),
                    "point {at}, voxel {voxel}"
                );
            }
        }
    }
}
