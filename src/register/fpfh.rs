//! FPFH (Rusu 2009), 33 bins, the same arithmetic as Open3D's `compute_fpfh_feature`.
//!
//! On cloud points (`fpfh_at_points`) this follows Open3D exactly: neighbours are the
//! `max_nn` nearest within `radius` with the point itself as neighbour 0 (skipped); SPFH adds
//! 100/(nn-1) per pair to each of three 11-bin sub-histograms; FPFH is the 1/d²-weighted sum
//! of the neighbours' SPFHs, each sub-histogram rescaled to 100, plus the point's own SPFH.
//!
//! At keypoints that are not cloud points (`fpfh_at_queries`) the query stands in for
//! neighbour 0: it takes the `max_nn - 1` nearest cloud points within `radius` (a cloud point
//! at distance 0 is taken to be the query itself and dropped), its SPFH is built from pairs
//! (query, neighbour) with its own normal, and the neighbours' SPFHs are those computed on the
//! cloud. A query placed on a cloud point therefore gets exactly that point's descriptor.

use std::f64::consts::PI;

use nalgebra::Vector3;
use rayon::prelude::*;

use super::error::{RegisterError, at_least, positive, same_len};
use super::neighbours::{CloudTree, drop_farthest, nearer, take_nearest};
use super::pair_bins::{LANES, Lanes, pair_bins};

pub const FPFH_BINS: usize = 33;
const SUB_BINS: usize = 11;

fn v3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Open3D's `ComputePairFeatures` up to theta's atan2: (w·b, a·b, alpha, phi) of the Darboux
/// frame from the point whose normal is closer to the connecting line; `None` when the pair is
/// degenerate (Open3D's zeros).
fn darboux(
    p1: &Vector3<f64>,
    n1: &Vector3<f64>,
    p2: &Vector3<f64>,
    n2: &Vector3<f64>,
) -> Option<[f64; 4]> {
    let mut dp = p2 - p1;
    let d = dp.norm();
    if d == 0.0 {
        return None;
    }
    let (mut a, mut b) = (n1, n2);
    let angle1 = n1.dot(&dp) / d;
    let angle2 = n2.dot(&dp) / d;
    let phi = if angle1.abs() < angle2.abs() {
        a = n2;
        b = n1;
        dp = -dp;
        -angle2
    } else {
        angle1
    };
    let v = dp.cross(a);
    let vn = v.norm();
    if vn == 0.0 {
        return None;
    }
    let v = v / vn;
    let w = a.cross(&v);
    Some([w.dot(b), a.dot(b), v.dot(b), phi])
}

/// (theta, alpha, phi) as Open3D's `ComputePairFeatures`; zeros when the pair is degenerate.
#[cfg(test)]
fn pair_features(
    p1: &Vector3<f64>,
    n1: &Vector3<f64>,
    p2: &Vector3<f64>,
    n2: &Vector3<f64>,
) -> [f64; 3] {
    match darboux(p1, n1, p2, n2) {
        Some([y, x, alpha, phi]) => [y.atan2(x), alpha, phi],
        None => [0.0; 3],
    }
}

/// Bin index clamped to 0..11, as Open3D's `floor` then clamp: truncation gives the same
/// index after the clamp (below 0 either way is bin 0; NaN casts to 0), without libm's floor.
fn bin(x: f64) -> usize {
    (x as i64).clamp(0, SUB_BINS as i64 - 1) as usize
}

/// SPFH of point `p` (normal `n`) over `neighbours` (its own index excluded by the caller),
/// the pairs binned [`LANES`] at a time.
fn spfh_of(
    p: &Vector3<f64>,
    n: &Vector3<f64>,
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    neighbours: &[(usize, f64)],
) -> [f64; FPFH_BINS] {
    let mut h = [0.0; FPFH_BINS];
    if neighbours.is_empty() {
        return h;
    }
    let incr = 100.0 / neighbours.len() as f64;
    let mut lanes = Lanes::default();
    let mut bins = [[0.0; LANES]; 3];
    for chunk in neighbours.chunks(LANES) {
        for (l, &(j, _)) in chunk.iter().enumerate() {
            for k in 0..3 {
                lanes.p[k][l] = points[j][k] as f64;
                lanes.n[k][l] = normals[j][k] as f64;
            }
        }
        pair_bins([p.x, p.y, p.z], [n.x, n.y, n.z], &lanes, &mut bins);
        for (l, &(j, _)) in chunk.iter().enumerate() {
            let theta = if bins[0][l] < 0.0 {
                // atan2's signed zeros decide the side
                let [y, x, _, _] = darboux(p, n, &v3(&points[j]), &v3(&normals[j]))
                    .unwrap_or([0.0, 1.0, 0.0, 0.0]);
                bin(11.0 * (y.atan2(x) + PI) / (2.0 * PI))
            } else {
                bins[0][l] as usize
            };
            h[theta] += incr;
            h[SUB_BINS + bins[1][l] as usize] += incr;
            h[2 * SUB_BINS + bins[2][l] as usize] += incr;
        }
    }
    h
}

/// Open3D's neighbour list of cloud point `i` minus neighbour 0 (the point itself), unordered:
/// a histogram only counts its neighbours.
fn cloud_neighbours(tree: &CloudTree, i: usize, radius: f64, max_nn: usize) -> Vec<(usize, f64)> {
    let mut nb = tree.ball(&tree.points()[i], radius, max_nn);
    take_nearest(&mut nb);
    nb
}

/// SPFH of cloud point `i`, as Open3D's `ComputeSPFHFeature`.
fn cloud_spfh(
    tree: &CloudTree,
    normals: &[[f32; 3]],
    i: usize,
    radius: f64,
    max_nn: usize,
) -> [f64; FPFH_BINS] {
    let points = tree.points();
    let nb = cloud_neighbours(tree, i, radius, max_nn);
    spfh_of(&v3(&points[i]), &v3(&normals[i]), points, normals, &nb)
}

/// SPFH at every cloud point (each non-empty 11-bin sub-histogram sums to 100).
pub fn spfh_at_points(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    radius: f64,
    max_nn: usize,
) -> Result<Vec<[f64; FPFH_BINS]>, RegisterError> {
    check(points, normals, radius, max_nn)?;
    let tree = CloudTree::new(points);
    Ok((0..points.len())
        .into_par_iter()
        .map(|i| cloud_spfh(&tree, normals, i, radius, max_nn))
        .collect())
}

/// Weighted neighbour SPFHs normalised per sub-histogram to 100, plus the centre's SPFH.
fn combine(
    own: &[f64; FPFH_BINS],
    neighbours: &[(usize, f64)],
    spfh: impl Fn(usize) -> [f64; FPFH_BINS],
) -> [f32; FPFH_BINS] {
    // Open3D leaves the whole descriptor zero when a point has no neighbour
    if neighbours.is_empty() {
        return [0.0; FPFH_BINS];
    }
    let mut acc = [0.0f64; FPFH_BINS];
    let mut sum = [0.0f64; 3];
    for &(j, d2) in neighbours {
        if d2 == 0.0 {
            continue;
        }
        let h = spfh(j);
        for b in 0..FPFH_BINS {
            let val = h[b] / d2;
            sum[b / SUB_BINS] += val;
            acc[b] += val;
        }
    }
    for s in &mut sum {
        if *s != 0.0 {
            *s = 100.0 / *s;
        }
    }
    let mut out = [0.0f32; FPFH_BINS];
    for b in 0..FPFH_BINS {
        out[b] = (acc[b] * sum[b / SUB_BINS] + own[b]) as f32;
    }
    out
}

fn check(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    radius: f64,
    max_nn: usize,
) -> Result<(), RegisterError> {
    same_len("normals", normals.len(), points.len(), "point")?;
    positive("radius", radius)?;
    // the point itself is neighbour 0, so fewer than 2 leaves no pair
    at_least("max_nn", "neighbours", max_nn, 2)
}

/// FPFH at every cloud point, identical in semantics to Open3D's `compute_fpfh_feature` with
/// `KDTreeSearchParamHybrid(radius, max_nn)`.
pub fn fpfh_at_points(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    radius: f64,
    max_nn: usize,
) -> Result<Vec<[f32; FPFH_BINS]>, RegisterError> {
    let spfh = spfh_at_points(points, normals, radius, max_nn)?;
    let tree = CloudTree::new(points);
    Ok((0..points.len())
        .into_par_iter()
        .map(|i| {
            let nb = cloud_neighbours(&tree, i, radius, max_nn);
            combine(&spfh[i], &nb, |j| spfh[j])
        })
        .collect())
}

/// FPFH at positions that are not cloud points (keypoints), with the query in the role of
/// the centre point; see the module comment.
pub fn fpfh_at_queries(
    cloud_points: &[[f32; 3]],
    cloud_normals: &[[f32; 3]],
    queries: &[[f32; 3]],
    query_normals: &[[f32; 3]],
    radius: f64,
    max_nn: usize,
) -> Result<Vec<[f32; FPFH_BINS]>, RegisterError> {
    fpfh_at_queries_tree(
        &CloudTree::new(cloud_points),
        cloud_normals,
        queries,
        query_normals,
        radius,
        max_nn,
    )
}

/// [`fpfh_at_queries`] on a tree the caller already built over the cloud.
pub fn fpfh_at_queries_tree(
    tree: &CloudTree,
    cloud_normals: &[[f32; 3]],
    queries: &[[f32; 3]],
    query_normals: &[[f32; 3]],
    radius: f64,
    max_nn: usize,
) -> Result<Vec<[f32; FPFH_BINS]>, RegisterError> {
    let cloud_points = tree.points();
    check(cloud_points, cloud_normals, radius, max_nn)?;
    same_len("query_normals", query_normals.len(), queries.len(), "query")?;
    let neighbours: Vec<Vec<(usize, f64)>> = queries
        .par_iter()
        .map(|q| {
            let mut nb = tree.ball(q, radius, max_nn);
            match take_nearest(&mut nb) {
                // the query sits on a cloud point: that point is neighbour 0
                Some((_, 0.0)) => {}
                Some(nearest) => {
                    nb.push(nearest);
                    if nb.len() == max_nn {
                        drop_farthest(&mut nb);
                    }
                }
                None => {}
            }
            nb
        })
        .collect();
    let spfh = needed_spfh(tree, cloud_normals, queries, &neighbours, radius, max_nn);
    Ok(queries
        .par_iter()
        .zip(query_normals.par_iter())
        .zip(neighbours.par_iter())
        .map(|((q, n), nb)| {
            let own = spfh_of(&v3(q), &v3(n), cloud_points, cloud_normals, nb);
            combine(&own, nb, |j| spfh.of(j))
        })
        .collect())
}

/// Squared distances from `p` to the points with coordinates `xyz`, as [`super::neighbours::dist2`].
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn squared_distances(p: [f64; 3], xyz: [&[f64]; 3], out: &mut [f64]) {
    let [xs, ys, zs] = xyz;
    for (k, o) in out.iter_mut().enumerate() {
        // the point minus the candidate, as dist2(point, candidate) orders the subtraction
        let (dx, dy, dz) = (p[0] - xs[k], p[1] - ys[k], p[2] - zs[k]);
        *o = dx * dx + dy * dy + dz * dz;
    }
}

/// SPFHs of the cloud points some query touches (256 keypoints need about 10,000), found by
/// slot; each point's own neighbours come from a brute-force scan of the ball of twice the
/// radius around the first query that touched it, which holds them all (6x cheaper than a
/// tree search a point, and the same neighbour set).
struct NeededSpfh {
    slot: Vec<u32>,
    histograms: Vec<[f64; FPFH_BINS]>,
}

impl NeededSpfh {
    fn of(&self, j: usize) -> [f64; FPFH_BINS] {
        self.histograms[self.slot[j] as usize]
    }
}

fn needed_spfh(
    tree: &CloudTree,
    normals: &[[f32; 3]],
    queries: &[[f32; 3]],
    neighbours: &[Vec<(usize, f64)>],
    radius: f64,
    max_nn: usize,
) -> NeededSpfh {
    let points = tree.points();
    // each needed point joins the group of the first query that touched it
    let mut slot = vec![u32::MAX; points.len()];
    let mut groups: Vec<Vec<usize>> = vec![Vec::new(); queries.len()];
    let mut count = 0u32;
    for (g, nb) in neighbours.iter().enumerate() {
        for &(j, _) in nb {
            if slot[j] == u32::MAX {
                slot[j] = count;
                count += 1;
                groups[g].push(j);
            }
        }
    }
    let r2 = radius * radius;
    let per_group: Vec<Vec<[f64; FPFH_BINS]>> = groups
        .par_iter()
        .enumerate()
        .map(|(g, members)| {
            if members.is_empty() {
                return Vec::new();
            }
            // |c - j| < r and |j - q| < r give |c - q| < 2r; the margin covers rounding
            let ball = tree.ball(&queries[g], 2.0 * radius * (1.0 + 1e-9), usize::MAX);
            let (xs, ys, zs): (Vec<f64>, Vec<f64>, Vec<f64>) = ball
                .iter()
                .map(|&(c, _)| {
                    let p = points[c];
                    (p[0] as f64, p[1] as f64, p[2] as f64)
                })
                .collect();
            let mut nb = Vec::with_capacity(ball.len());
            let mut d2 = vec![0.0; ball.len()];
            members
                .iter()
                .map(|&j| {
                    let p = points[j];
                    // distances in one pass that vectorises, then the few within the radius
                    squared_distances(
                        [p[0] as f64, p[1] as f64, p[2] as f64],
                        [&xs, &ys, &zs],
                        &mut d2,
                    );
                    // branch-free compaction: write every candidate, keep those within
                    nb.resize(ball.len() + 1, (0, 0.0));
                    let mut kept = 0;
                    for (&(c, _), &d) in ball.iter().zip(&d2) {
                        nb[kept] = (c, d);
                        kept += (d < r2) as usize;
                    }
                    nb.truncate(kept);
                    if nb.len() > max_nn {
                        nb.select_nth_unstable_by(max_nn - 1, nearer);
                        nb.truncate(max_nn);
                    }
                    // neighbour 0, the point itself, is not its own pair
                    take_nearest(&mut nb);
                    spfh_of(&v3(&p), &v3(&normals[j]), points, normals, &nb)
                })
                .collect()
        })
        .collect();
    // slots were handed out group by group, in member order
    let histograms = per_group.into_iter().flatten().collect();
    NeededSpfh { slot, histograms }
}

#[cfg(test)]
mod tests {
    use super::super::open3d_bridge as o3d;
    use super::super::synthetic::{apply, pose, rotate, scene};
    use super::*;

    const RADIUS: f64 = 0.8;
    const MAX_NN: usize = 30;

    #[test]
    fn pair_features_of_a_hand_made_pair() {
        // p2 one unit along x; n1 = z, n2 = (0, -0.6, 0.8): angle1 = angle2 = 0, so no swap;
        // v = x × z = -y, w = z × -y = x; alpha = v·n2 = 0.6, theta = atan2(0, 0.8) = 0
        let f = pair_features(
            &Vector3::zeros(),
            &Vector3::z(),
            &Vector3::x(),
            &Vector3::new(0.0, -0.6, 0.8),
        );
        assert!(
            (f[0]).abs() < 1e-12 && (f[1] - 0.6).abs() < 1e-12 && f[2].abs() < 1e-12,
            "{f:?}"
        );
        // n2 = (0, -0.6, -0.8) turns theta to atan2(0, -0.8) = π
        let f = pair_features(
            &Vector3::zeros(),
            &Vector3::z(),
            &Vector3::x(),
            &Vector3::new(0.0, -0.6, -0.8),
        );
        assert!((f[0] - PI).abs() < 1e-12, "{f:?}");
        // swap when n2 is closer to the line: phi = -n2·d
        let f = pair_features(
            &Vector3::zeros(),
            &Vector3::z(),
            &Vector3::x(),
            &Vector3::new(0.6, 0.0, 0.8),
        );
        assert!((f[2] + 0.6).abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn spfh_sub_histograms_sum_to_100() {
        let s = scene(1, 20.0, 0);
        let spfh = spfh_at_points(&s.points, &s.normals, RADIUS, MAX_NN).unwrap();
        for h in &spfh {
            for sub in 0..3 {
                let sum: f64 = h[sub * 11..(sub + 1) * 11].iter().sum();
                assert!((sum - 100.0).abs() < 1e-9, "{sum}");
            }
        }
        // FPFH: 100 from the neighbours plus the point's own 100 in each sub-histogram
        let f = fpfh_at_points(&s.points, &s.normals, RADIUS, MAX_NN).unwrap();
        let sum: f32 = f[0][..11].iter().sum();
        assert!((sum - 200.0).abs() < 1e-3, "{sum}");
    }

    #[test]
    fn invariant_to_a_rigid_transform() {
        let s = scene(2, 20.0, 0);
        let t = pose(0.3, -0.2, 1.1, [5.0, -7.0, 2.0]);
        let moved: Vec<_> = s.points.iter().map(|p| apply(&t, p)).collect();
        let turned: Vec<_> = s.normals.iter().map(|n| rotate(&t, n)).collect();
        let a = fpfh_at_points(&s.points, &s.normals, RADIUS, MAX_NN).unwrap();
        let b = fpfh_at_points(&moved, &turned, RADIUS, MAX_NN).unwrap();
        // f32 rounding of moved points can reorder near-equal neighbours or tip a pair over a
        // bin edge (theta = atan2(±0, -1) jumps between bins 0 and 10 for coplanar pairs with
        // opposite normals): require nearly all descriptors equal and the rest close on average
        let diffs: Vec<f32> = a
            .iter()
            .zip(&b)
            .map(|(x, y)| {
                x.iter()
                    .zip(y)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f32::max)
            })
            .collect();
        let close = diffs.iter().filter(|&&d| d < 1e-2).count();
        assert!(
            close as f64 > 0.995 * diffs.len() as f64,
            "{close} of {}",
            diffs.len()
        );
        let mean: f32 = diffs.iter().sum::<f32>() / diffs.len() as f32;
        assert!(mean < 0.5, "mean max-bin difference {mean}");
    }

    #[test]
    fn query_on_a_cloud_point_equals_the_cloud_descriptor() {
        let s = scene(3, 20.0, 0);
        let idx = [0usize, 17, 500, 1234, s.points.len() - 1];
        let q: Vec<_> = idx.iter().map(|&i| s.points[i]).collect();
        let qn: Vec<_> = idx.iter().map(|&i| s.normals[i]).collect();
        let all = fpfh_at_points(&s.points, &s.normals, RADIUS, MAX_NN).unwrap();
        let at = fpfh_at_queries(&s.points, &s.normals, &q, &qn, RADIUS, MAX_NN).unwrap();
        for (k, &i) in idx.iter().enumerate() {
            assert_eq!(at[k], all[i]);
        }
    }

    #[test]
    fn query_off_the_cloud_is_a_valid_descriptor() {
        let s = scene(4, 20.0, 0);
        // 5 cm above the ground: every neighbour lies below, none at distance 0
        let q = [[0.3f32, 0.2, -1.65]];
        let f = fpfh_at_queries(
            &s.points,
            &s.normals,
            &q,
            &[[0.0, 0.0, 1.0]],
            RADIUS,
            MAX_NN,
        )
        .unwrap();
        for sub in 0..3 {
            let sum: f32 = f[0][sub * 11..(sub + 1) * 11].iter().sum();
            assert!((sum - 200.0).abs() < 1e-3, "{sum}");
        }
        // far from everything: no neighbour, all zero, as Open3D leaves such points
        let far = fpfh_at_queries(
            &s.points,
            &s.normals,
            &[[100.0, 0.0, 0.0]],
            &[[0.0, 0.0, 1.0]],
            RADIUS,
            MAX_NN,
        )
        .unwrap();
        assert_eq!(far[0], [0.0; 33]);
    }

    #[test]
    fn mismatched_normals_are_refused() {
        let e = fpfh_at_points(&[[0.0; 3]; 4], &[[0.0; 3]; 3], 1.0, 10).unwrap_err();
        assert_eq!(
            e.to_string(),
            "normals: 3 entries, expected 4 (one per point)"
        );
    }

    #[test]
    fn agrees_with_open3d() {
        let Some(py) = o3d::python() else { return };
        let s = scene(5, 20.0, 0);
        let (inp, out) = (o3d::temp("fpfh-in.txt"), o3d::temp("fpfh-out.txt"));
        o3d::write_rows(
            &inp,
            s.points
                .iter()
                .zip(&s.normals)
                .map(|(p, n)| [p.as_slice(), n].concat()),
        );
        o3d::run(
            &py,
            &[
                "fpfh".into(),
                inp.display().to_string(),
                RADIUS.to_string(),
                MAX_NN.to_string(),
                out.display().to_string(),
            ],
        );
        let want = o3d::read_rows(&out);
        let got = fpfh_at_points(&s.points, &s.normals, RADIUS, MAX_NN).unwrap();
        assert_eq!(want.len(), got.len());
        let mut worst = 0.0f64;
        for (w, g) in want.iter().zip(&got) {
            for (a, b) in w.iter().zip(g) {
                worst = worst.max((a - *b as f64).abs());
            }
        }
        eprintln!(
            "open3d fpfh: {} points, max abs bin difference {worst:e}",
            got.len()
        );
        // f32 output of 0..200 values carries ~1e-5 rounding
        assert!(worst < 1e-2, "max abs bin difference {worst}");
        let _ = (std::fs::remove_file(inp), std::fs::remove_file(out));
    }
}
