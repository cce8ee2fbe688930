//! SHOT (Tombari, Salti, Di Stefano 2010), 352 bins, the same arithmetic as PCL's
//! `SHOTEstimation<PointXYZ, Normal, SHOT352>` with its default
//! `SHOTLocalReferenceFrameEstimation` (PCL 1.13, `shot.hpp` / `shot_lrf.hpp`).
//!
//! Support: the cloud points whose squared distance to the centre, computed in f32 as
//! FLANN does, is strictly below `(radius²) as f32`. A cloud point equal to the centre (the
//! point itself in `shot_at_points`) is in the support but contributes nothing, as in PCL.
//!
//! Local reference frame: covariance of the support around the centre (not the mean),
//! weighted by `radius - d`, over the points that differ from the centre; x is the
//! largest-eigenvalue eigenvector, z the smallest, each flipped so that most support points
//! lie on its non-negative side (a tie goes to the five points around the median distance),
//! and y = z × x. Fewer than five such points leave no frame.
//!
//! Histogram: 32 volumes (8 azimuth sectors × 2 elevations × 2 radial shells split at
//! radius/2), each with 11 slots of `(1 + cos) · 10 / 2` for the cosine between the
//! neighbour's normal and the frame's z, rounded to the nearest slot. Each neighbour votes
//! into its slot and, as PCL's `interpolateSingleChannel` does, linearly into the adjacent
//! cosine slot and into the same slot of the adjacent volume in radius, elevation and azimuth
//! (the four weights are added, not multiplied). The 352 values are then divided by their L2
//! norm.
//!
//! Where PCL writes NaN (no frame: fewer than five support points besides the centre, or a
//! non-finite eigen-decomposition) this writes zeros, which matching treats as far from every
//! unit descriptor instead of poisoning the distance comparisons.
//!
//! The LRF's z sign is decided by which side of the tangent plane most support points lie
//! on: on an exactly flat patch (every projection zero or rounding noise) it is arbitrary, in
//! PCL as here, and the two may differ there; on real (noisy) surfaces it is a data decision.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::error::{RegisterError, positive, same_len};
use super::neighbours::CloudTree;

pub const SHOT_DIM: usize = 352;
/// Cosine bins; each volume holds one more slot, for cosines rounding to the top bin.
const SHAPE_BINS: usize = 10;
const SLOTS: usize = SHAPE_BINS + 1;
const VOLUMES: usize = 32;
/// PCL's minimum support (besides the centre) for a frame.
const MIN_SUPPORT: usize = 5;

// PCL's PST_RAD_* constants (decimal literals rounded to f64; 3π/4 and 7π/8 computed in f64
// give the same doubles)
const RAD_45: f64 = std::f64::consts::FRAC_PI_4;
const RAD_90: f64 = std::f64::consts::FRAC_PI_2;
const RAD_135: f64 = 2.356_194_490_192_345;
const RAD_PI_7_8: f64 = 2.748_893_571_891_069;

/// A support point: cloud index and squared distance to the centre in f32.
type Support = Vec<(usize, f32)>;

/// A local reference frame, rows x, y, z (PCL stores it in f32).
type Frame = [[f32; 3]; 3];

fn sub(a: &[f32; 3], b: &[f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// FLANN's `L2_Simple<float>`: squares summed in f32, x then y then z.
fn sq_dist_f32(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d = sub(a, b);
    let mut s = 0.0f32;
    for c in d {
        s += c * c;
    }
    s
}

/// Eigen's SSE `Vector4f::dot` with a zero fourth lane: (a0·b0 + a2·b2) + a1·b1.
fn dot4f(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]
}

fn cross_f32(a: &[f32; 3], b: &[f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The support of `at`, nearest first (ties by index), as PCL's sorted radius search.
fn support(tree: &CloudTree, at: &[f32; 3], radius: f64) -> Support {
    let r2 = (radius * radius) as f32;
    let points = tree.points();
    // the f64 search, a little wider, then FLANN's f32 cut
    let mut s: Support = tree
        .hybrid(at, radius * (1.0 + 1e-5) + 1e-6, usize::MAX)
        .into_iter()
        .map(|(i, _)| (i, sq_dist_f32(&points[i], at)))
        .filter(|&(_, d2)| d2 < r2)
        .collect();
    s.sort_unstable_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    s
}

/// Flips `axis` unless most of `vij` lie on its non-negative side; on a tie the five
/// vectors around the median (by distance) decide, by strictly positive projections.
fn disambiguate(axis: &mut Vector3<f64>, vij: &[Vector3<f64>]) {
    let n = vij.len() as i64;
    let plus = vij.iter().filter(|v| v.dot(axis) >= 0.0).count() as i64;
    let balance = 2 * plus - n;
    let flip = if balance == 0 {
        let median = (n / 2) as usize;
        let positive = (median - 2..=median + 2)
            .filter(|&k| vij[k].dot(axis) > 0.0)
            .count();
        positive < 3
    } else {
        balance < 0
    };
    if flip {
        *axis = -*axis;
    }
}

/// SHOT's local reference frame at `centre` from its `support` (see the module comment).
fn local_frame(
    points: &[[f32; 3]],
    centre: &[f32; 3],
    support: &[(usize, f32)],
    radius: f64,
) -> Option<Frame> {
    let mut vij: Vec<Vector3<f64>> = Vec::with_capacity(support.len());
    let mut cov = Matrix3::<f64>::zeros();
    let mut sum = 0.0f64;
    for &(j, d2) in support {
        let p = &points[j];
        if p == centre {
            continue;
        }
        let d = sub(p, centre);
        let v = Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
        let w = radius - (d2 as f64).sqrt();
        cov += (v * v.transpose()) * w;
        sum += w;
        vij.push(v);
    }
    if vij.len() < MIN_SUPPORT {
        return None;
    }
    cov /= sum;
    let eig = SymmetricEigen::new(cov);
    if !eig.eigenvalues.iter().all(|e| e.is_finite()) {
        return None;
    }
    let mut x: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
    let mut z: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    disambiguate(&mut x, &vij);
    disambiguate(&mut z, &vij);
    let x = [x.x as f32, x.y as f32, x.z as f32];
    let z = [z.x as f32, z.y as f32, z.z as f32];
    Some([x, cross_f32(&z, &x), z])
}

/// Which of the 32 volumes a neighbour at frame coordinates (x, y, z) and distance `d` falls
/// in: 4 × azimuth sector (sector 0 centred at -7π/8, counter-clockwise) + 2 × outer shell
/// + upper half.
fn volume(x: f64, y: f64, z: f64, d: f64, radius: f64) -> usize {
    // PCL's sector from the signs and the larger of |x|, |y|; a zero coordinate goes to the
    // sector counter-clockwise of it
    let y_side = y > 0.0 || (y == 0.0 && x < 0.0);
    let x_side = x > 0.0 || (x == 0.0 && y > 0.0);
    let bit3 = if x_side { !y_side } else { y_side };
    let mut v = ((y_side as usize) << 4) + ((bit3 as usize) << 3);
    let past_diagonal = if x * y > 0.0 || x == 0.0 {
        x.abs() < y.abs()
    } else {
        x.abs() > y.abs()
    };
    v += 4 * past_diagonal as usize;
    v += (z > 0.0) as usize;
    v += 2 * (d > radius / 2.0) as usize;
    v
}

/// The raw (unnormalised) histogram of `support` around `centre` in `frame`.
fn histogram(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    centre: &[f32; 3],
    support: &[(usize, f32)],
    frame: &Frame,
    radius: f64,
) -> [f32; SHOT_DIM] {
    let (r1_4, r1_2, r3_4) = (radius / 4.0, radius / 2.0, radius * 3.0 / 4.0);
    let mut shot = [0.0f32; SHOT_DIM];
    let at = |vol: usize, slot: usize| vol * SLOTS + slot;
    for &(j, d2) in support {
        let n = &normals[j];
        if !n.iter().all(|c| c.is_finite()) {
            continue;
        }
        let d = (d2 as f64).sqrt();
        if d < 1e-15 {
            continue;
        }
        let cos = (dot4f(n, &frame[2]) as f64).clamp(-1.0, 1.0);
        let mut bin = (1.0 + cos) * SHAPE_BINS as f64 / 2.0;

        let delta = sub(&points[j], centre);
        let tiny = |c: f64| if c.abs() < 1e-30 { 0.0 } else { c };
        let x = tiny(dot4f(&delta, &frame[0]) as f64);
        let y = tiny(dot4f(&delta, &frame[1]) as f64);
        let z = tiny(dot4f(&delta, &frame[2]) as f64);
        let vol = volume(x, y, z, d, radius);

        // cosine: nearest slot, the remainder to the adjacent one (PCL wraps modulo 10)
        let step = (bin + 0.5).floor() as i64;
        bin -= step as f64;
        let step = step as usize;
        let mut w = 1.0 - bin.abs();
        if bin > 0.0 {
            shot[at(vol, (step + 1) % SHAPE_BINS)] += bin as f32;
        } else {
            shot[at(vol, (step + SHAPE_BINS - 1) % SHAPE_BINS)] += (-bin) as f32;
        }

        // radius: shells split at r/2; linear between the shells' middles r/4 and 3r/4
        if d > r1_2 {
            let rd = (d - r3_4) / r1_2;
            if d > r3_4 {
                w += 1.0 - rd;
            } else {
                w += 1.0 + rd;
                shot[at(vol - 2, step)] -= rd as f32;
            }
        } else {
            let rd = (d - r1_4) / r1_2;
            if d < r1_4 {
                w += 1.0 + rd;
            } else {
                w += 1.0 - rd;
                shot[at(vol + 2, step)] += rd as f32;
            }
        }

        // elevation: halves split at 90°; linear between their middles 45° and 135°
        let incl = (z / d).clamp(-1.0, 1.0).acos();
        if incl > RAD_90 || ((incl - RAD_90).abs() < 1e-30 && z <= 0.0) {
            let id = (incl - RAD_135) / RAD_90;
            if incl > RAD_135 {
                w += 1.0 - id;
            } else {
                w += 1.0 + id;
                shot[at(vol + 1, step)] -= id as f32;
            }
        } else {
            let id = (incl - RAD_45) / RAD_90;
            if incl < RAD_45 {
                w += 1.0 + id;
            } else {
                w += 1.0 - id;
                shot[at(vol - 1, step)] += id as f32;
            }
        }

        // azimuth: linear to the next sector either way from the sector's centre
        if x != 0.0 || y != 0.0 {
            let sector = (vol >> 2) as f64;
            let ad = ((y.atan2(x) - (-RAD_PI_7_8 + RAD_45 * sector)) / RAD_45).clamp(-0.5, 0.5);
            if ad > 0.0 {
                w += 1.0 - ad;
                shot[at((vol + 4) % VOLUMES, step)] += ad as f32;
            } else {
                w += 1.0 + ad;
                shot[at((vol + VOLUMES - 4) % VOLUMES, step)] -= ad as f32;
            }
        }

        shot[at(vol, step)] += w as f32;
    }
    shot
}

/// PCL's `normalizeHistogram`: f32 squares summed in f64, each bin divided by the f32 norm.
fn normalise(shot: &mut [f32; SHOT_DIM]) {
    let norm = shot.iter().map(|&v| (v * v) as f64).sum::<f64>().sqrt() as f32;
    if norm > 0.0 && norm.is_finite() {
        for v in shot.iter_mut() {
            *v /= norm;
        }
    } else {
        *shot = [0.0; SHOT_DIM];
    }
}

/// The descriptor at `centre`; zeros where PCL gives NaN.
fn shot_at(
    tree: &CloudTree,
    normals: &[[f32; 3]],
    centre: &[f32; 3],
    radius: f64,
) -> [f32; SHOT_DIM] {
    let points = tree.points();
    let s = support(tree, centre, radius);
    let Some(frame) = local_frame(points, centre, &s, radius) else {
        return [0.0; SHOT_DIM];
    };
    let mut shot = histogram(points, normals, centre, &s, &frame, radius);
    normalise(&mut shot);
    shot
}

/// SHOT at positions that need not be cloud points (keypoints): frame and histogram from the
/// cloud points within `radius` of each query. Unit L2 norm, or all zero where the query has
/// fewer than five cloud points within `radius` (besides one at the query itself).
pub fn shot_at_queries(
    cloud_points: &[[f32; 3]],
    cloud_normals: &[[f32; 3]],
    queries: &[[f32; 3]],
    radius: f64,
) -> Result<Vec<[f32; SHOT_DIM]>, RegisterError> {
    same_len("normals", cloud_normals.len(), cloud_points.len(), "point")?;
    positive("radius", radius)?;
    let tree = CloudTree::new(cloud_points);
    Ok(queries
        .par_iter()
        .map(|q| shot_at(&tree, cloud_normals, q, radius))
        .collect())
}

/// SHOT at every cloud point, as PCL's `SHOTEstimation` with `setRadiusSearch(radius)` and
/// the cloud as its own search surface (NaN descriptors there are zeros here).
pub fn shot_at_points(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    radius: f64,
) -> Result<Vec<[f32; SHOT_DIM]>, RegisterError> {
    shot_at_queries(points, normals, points, radius)
}

#[cfg(test)]
mod tests {
    use super::super::synthetic::{apply, jitter, pose, rotate, scene, voxel};
    use super::*;

    #[test]
    fn one_neighbour_by_hand() {
        // frame = identity, r = 1; one neighbour at distance 0.375, inclination 3π/8,
        // azimuth -5π/16 (sector 2, a quarter sector past its centre -3π/8), normal with
        // cos 0.25 to z: cosine slot 6.25 → slot 6, 0.25 to slot 7; shell weight
        // 1 - (0.375 - 0.25)/0.5 = 0.75, 0.25 to the outer shell; elevation weight
        // 1 - (3π/8 - π/4)/(π/2) = 0.75, 0.25 to the lower half; azimuth 0.75, 0.25 to sector 3.
        // Volume 4·2 + 0 (inner) + 1 (upper) = 9; its slot 6 gets 0.75 · 4 = 3.
        let (d, incl, az) = (
            0.375f64,
            3.0 * std::f64::consts::PI / 8.0,
            -5.0 * RAD_45 / 4.0,
        );
        let p = [
            (d * incl.sin() * az.cos()) as f32,
            (d * incl.sin() * az.sin()) as f32,
            (d * incl.cos()) as f32,
        ];
        let c = 0.25f32;
        let normals = [[(1.0 - c * c).sqrt(), 0.0, c]];
        let frame = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let d2 = sq_dist_f32(&p, &[0.0; 3]);
        let h = histogram(&[p], &normals, &[0.0; 3], &[(0, d2)], &frame, 1.0);
        let mut want = [0.0f32; SHOT_DIM];
        want[9 * 11 + 6] = 3.0; // own volume, own slot
        want[9 * 11 + 7] = 0.25; // next cosine slot
        want[11 * 11 + 6] = 0.25; // outer shell
        want[8 * 11 + 6] = 0.25; // lower half
        want[13 * 11 + 6] = 0.25; // next sector
        for (k, (a, b)) in h.iter().zip(&want).enumerate() {
            assert!((a - b).abs() < 1e-5, "bin {k}: {a} vs {b}");
        }
    }

    #[test]
    fn neighbours_in_the_middle_of_one_volume_fill_one_bin() {
        // at a sector's centre (azimuth -7π/8 + 3·π/4 = -π/8), inclination < 45°,
        // distance < r/4 and normals along z (cosine slot exactly 10) nothing spills: only
        // volume 4·3 + 1 = 13, slot 10 is non-zero, so after normalisation it is 1
        let az = -RAD_PI_7_8 + 3.0 * RAD_45;
        let pts: Vec<[f32; 3]> = [0.1f64, 0.15, 0.2]
            .iter()
            .map(|&d| {
                let incl = 0.3f64;
                [
                    (d * incl.sin() * az.cos()) as f32,
                    (d * incl.sin() * az.sin()) as f32,
                    (d * incl.cos()) as f32,
                ]
            })
            .collect();
        let normals = vec![[0.0, 0.0, 1.0]; pts.len()];
        let s: Support = (0..pts.len())
            .map(|i| (i, sq_dist_f32(&pts[i], &[0.0; 3])))
            .collect();
        let frame = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut h = histogram(&pts, &normals, &[0.0; 3], &s, &frame, 1.0);
        normalise(&mut h);
        let hot = 13 * 11 + 10;
        for (k, v) in h.iter().enumerate() {
            if k == hot {
                assert!((v - 1.0).abs() < 1e-6, "{v}");
            } else {
                // azimuth -π/8 is the sector centre to f64 rounding: spill below 1e-6
                assert!(v.abs() < 1e-6, "bin {k}: {v}");
            }
        }
    }

    #[test]
    fn frame_of_an_elongated_tilted_patch() {
        // a 2 × 0.6 m patch in the plane z = 0.1·x, more of it at +x and above the plane on
        // one side: x follows the long axis towards +x, z the plane normal towards +z
        let mut pts = vec![[0.0f32; 3]];
        for i in -10..=14 {
            for k in -3..=3 {
                let (x, y) = (i as f32 * 0.08, k as f32 * 0.1);
                // a slight upward bow decides the normal's side
                let bow = 0.01 * (1.0 - (y / 0.3).powi(2));
                pts.push([x, y, 0.1 * x + bow]);
            }
        }
        let tree = CloudTree::new(&pts);
        let s = support(&tree, &pts[0], 1.5);
        let f = local_frame(&pts, &pts[0], &s, 1.5).unwrap();
        let n = 1.0f32 / 1.01f32.sqrt();
        assert!(f[0][0] > 0.99 && f[0][2] > 0.0, "x {:?}", f[0]);
        assert!((f[2][2] - n).abs() < 0.02 && f[2][0] < 0.0, "z {:?}", f[2]);
        // y = z × x, right-handed
        let y = cross_f32(&f[2], &f[0]);
        assert_eq!(f[1], y);
        // fewer than five points besides the centre: no frame, zero descriptor
        let few = &pts[..5];
        let normals = vec![[0.0, 0.0, 1.0]; few.len()];
        let d = shot_at_points(few, &normals, 1.5).unwrap();
        assert!(d.iter().all(|h| h.iter().all(|&v| v == 0.0)));
    }

    /// A noisy voxel scene (exactly flat planes would leave the frames' z sign to rounding).
    fn noisy_scene(seed: u64, density: f32) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let s = voxel(&scene(seed, density, 0), 0.1);
        (jitter(&s.points, 0.01, seed + 100), s.normals)
    }

    #[test]
    fn descriptors_have_unit_norm() {
        let (p, n) = noisy_scene(6, 20.0);
        let d = shot_at_points(&p, &n, 1.2).unwrap();
        for h in &d {
            let norm: f32 = h.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "{norm}");
            // PCL's interpolation only ever adds: no negative bins
            assert!(h.iter().all(|&v| v >= 0.0));
        }
        // a query far from the cloud has no support: zeros
        let far = shot_at_queries(&p, &n, &[[100.0, 0.0, 0.0]], 1.2).unwrap();
        assert_eq!(far[0], [0.0; SHOT_DIM]);
    }

    #[test]
    fn a_query_on_a_cloud_point_is_that_point() {
        let (p, n) = noisy_scene(7, 20.0);
        let all = shot_at_points(&p, &n, 1.2).unwrap();
        let idx = [0usize, 100, 2000, p.len() - 1];
        let q: Vec<_> = idx.iter().map(|&i| p[i]).collect();
        let at = shot_at_queries(&p, &n, &q, 1.2).unwrap();
        for (k, &i) in idx.iter().enumerate() {
            assert_eq!(at[k], all[i]);
        }
    }

    /// Max abs bin difference per point between the descriptors of a cloud and of its
    /// rigidly moved copy.
    fn moved_differences(p: &[[f32; 3]], n: &[[f32; 3]]) -> Vec<f32> {
        let t = pose(0.3, -0.2, 1.1, [5.0, -7.0, 2.0]);
        let moved: Vec<_> = p.iter().map(|x| apply(&t, x)).collect();
        let turned: Vec<_> = n.iter().map(|x| rotate(&t, x)).collect();
        let a = shot_at_points(p, n, 1.2).unwrap();
        let b = shot_at_points(&moved, &turned, 1.2).unwrap();
        a.iter()
            .zip(&b)
            .map(|(x, y)| {
                x.iter()
                    .zip(y)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f32::max)
            })
            .collect()
    }

    fn report(label: &str, diffs: &[f32]) -> usize {
        let close = diffs.iter().filter(|&&d| d < 1e-3).count();
        let mut sorted = diffs.to_vec();
        sorted.sort_by(f32::total_cmp);
        eprintln!(
            "rigid transform, {label}: {close} of {} within 1e-3, median {:e}, 99th pct {:e}, \
             max {:e}",
            diffs.len(),
            sorted[sorted.len() / 2],
            sorted[sorted.len() * 99 / 100],
            sorted[sorted.len() - 1]
        );
        close
    }

    #[test]
    fn invariant_to_a_rigid_transform() {
        let (p, n) = noisy_scene(8, 20.0);
        let diffs = moved_differences(&p, &n);
        let close = report("noisy scene", &diffs);
        // rounding of the moved f32 points flips a frame axis only where the sign vote is
        // a near tie, or moves a neighbour across the support's edge
        assert!(
            close as f64 >= 0.99 * diffs.len() as f64,
            "{close} of {}",
            diffs.len()
        );
        // exactly flat planes: the moved copy is no longer exactly flat, the frames' z sign
        // there follows rounding noise; reported, not required
        let s = voxel(&scene(8, 20.0, 0), 0.1);
        report(
            "exactly flat planes",
            &moved_differences(&s.points, &s.normals),
        );
    }

    /// PCL's `SHOTEstimation` through `tests/cpp/pcl_shot.cpp`, compiled once per test process;
    /// `None` (with the reason printed) without g++ or PCL's pkg-config files.
    mod pcl {
        use std::io::Write;
        use std::path::PathBuf;
        use std::process::Command;
        use std::sync::OnceLock;

        use super::super::super::open3d_bridge::temp;
        use super::SHOT_DIM;

        /// Rows of the reference output: the LRF (x, y, z rows) and the descriptor.
        pub struct Reference {
            pub frame: [[f32; 3]; 3],
            pub shot: [f32; SHOT_DIM],
        }

        fn compile() -> Result<PathBuf, String> {
            let gxx = Command::new("g++").arg("--version").output();
            if !gxx.is_ok_and(|o| o.status.success()) {
                return Err("g++ not found".into());
            }
            // Debian names them pcl_features; upstream installs pcl_features-1.13
            let libs = ["pcl_features", "pcl_common", "pcl_kdtree", "pcl_search"];
            let names = ["", "-1.13", "-1.14", "-1.12"]
                .iter()
                .map(|v| libs.map(|l| format!("{l}{v}")))
                .find(|names| {
                    Command::new("pkg-config")
                        .arg("--exists")
                        .args(names)
                        .status()
                        .is_ok_and(|s| s.success())
                })
                .ok_or("no pkg-config files for PCL (apt-get install libpcl-dev)")?;
            let flags = Command::new("pkg-config")
                .args(["--cflags", "--libs"])
                .args(&names)
                .output()
                .map_err(|e| format!("pkg-config: {e}"))?;
            let flags = String::from_utf8_lossy(&flags.stdout).to_string();
            let exe = temp("pcl_shot");
            let src = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/cpp/pcl_shot.cpp");
            let o = Command::new("g++")
                .args(["-O2", "-std=c++17", src, "-o"])
                .arg(&exe)
                .args(flags.split_whitespace())
                .output()
                .map_err(|e| format!("g++: {e}"))?;
            if !o.status.success() {
                // PCL is there but the program does not build: a real failure, not a skip
                panic!(
                    "tests/cpp/pcl_shot.cpp does not compile: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
            }
            Ok(exe)
        }

        pub fn program() -> Option<PathBuf> {
            static EXE: OnceLock<Result<PathBuf, String>> = OnceLock::new();
            match EXE.get_or_init(compile) {
                Ok(p) => Some(p.clone()),
                Err(why) => {
                    crate::require::skip("pcl", why);
                    None
                }
            }
        }

        /// PCL's descriptors of `queries` (or of every cloud point when `queries` is empty).
        pub fn shot(
            exe: &PathBuf,
            points: &[[f32; 3]],
            normals: &[[f32; 3]],
            queries: &[[f32; 3]],
            radius: f64,
            tag: &str,
        ) -> Vec<Reference> {
            let (inp, out) = (
                temp(&format!("{tag}-in.bin")),
                temp(&format!("{tag}-out.bin")),
            );
            let mut f = std::io::BufWriter::new(std::fs::File::create(&inp).expect("temp"));
            f.write_all(&(points.len() as u64).to_le_bytes()).unwrap();
            f.write_all(&(queries.len() as u64).to_le_bytes()).unwrap();
            let floats = points
                .iter()
                .zip(normals)
                .flat_map(|(p, n)| p.iter().chain(n))
                .chain(queries.iter().flatten());
            for v in floats {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
            drop(f);
            let o = Command::new(exe)
                .arg(&inp)
                .arg(&out)
                .arg(format!("{radius:?}"))
                .output()
                .expect("run pcl_shot");
            assert!(
                o.status.success(),
                "pcl_shot failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let bytes = std::fs::read(&out).expect("pcl_shot output");
            let _ = (std::fs::remove_file(inp), std::fs::remove_file(out));
            let floats: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            floats
                .chunks_exact(9 + SHOT_DIM)
                .map(|r| Reference {
                    frame: std::array::from_fn(|a| std::array::from_fn(|c| r[3 * a + c])),
                    shot: std::array::from_fn(|k| r[9 + k]),
                })
                .collect()
        }
    }

    /// Agreement of our descriptors with PCL's: (max abs bin difference, cosine, whether
    /// PCL's frame is the one our descriptor was built in) per point, PCL's NaN rows required
    /// to be our zero rows (and left out of the statistics). Our frame is recomputed here.
    fn compare(
        points: &[[f32; 3]],
        centres: &[[f32; 3]],
        radius: f64,
        ours: &[[f32; SHOT_DIM]],
        theirs: &[pcl::Reference],
    ) -> Vec<(f32, f32, bool)> {
        let tree = CloudTree::new(points);
        assert_eq!(ours.len(), theirs.len());
        let mut stats = Vec::new();
        for (k, (a, r)) in ours.iter().zip(theirs).enumerate() {
            if r.shot.iter().any(|v| v.is_nan()) {
                assert!(
                    a.iter().all(|&v| v == 0.0),
                    "point {k}: PCL NaN, ours not zero"
                );
                continue;
            }
            assert!(
                a.iter().any(|&v| v != 0.0),
                "point {k}: PCL described it, we did not"
            );
            let max = a
                .iter()
                .zip(&r.shot)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            let cos: f32 = a.iter().zip(&r.shot).map(|(x, y)| x * y).sum();
            let s = support(&tree, &centres[k], radius);
            let f = local_frame(points, &centres[k], &s, radius).expect("a frame");
            let same = (0..3).all(|ax| dot4f(&f[ax], &r.frame[ax]) > 1.0 - 1e-5);
            stats.push((max, cos, same));
        }
        stats
    }

    fn summary(label: &str, stats: &[(f32, f32, bool)], total: usize) -> (f64, f64) {
        let n = stats.len() as f64;
        let frames = stats.iter().filter(|s| s.2).count() as f64 / n;
        let tight = stats.iter().filter(|s| s.0 < 1e-4).count() as f64 / n;
        let close = stats.iter().filter(|s| s.0 < 1e-3).count() as f64 / n;
        let cos = stats.iter().filter(|s| s.1 > 0.999).count() as f64 / n;
        let mut max: Vec<f32> = stats.iter().map(|s| s.0).collect();
        max.sort_by(f32::total_cmp);
        let worst_cos = stats.iter().map(|s| s.1).fold(1.0, f32::min);
        eprintln!(
            "pcl {label}: {} of {total} described; same frame: {:.2}%; max abs bin diff \
             < 1e-4: {:.2}%, < 1e-3: {:.2}%, median {:e}, max {:e}; cosine > 0.999: {:.2}%, \
             min cosine {worst_cos:.4}",
            stats.len(),
            100.0 * frames,
            100.0 * tight,
            100.0 * close,
            max[max.len() / 2],
            max[max.len() - 1],
            100.0 * cos
        );
        (tight, cos)
    }

    #[test]
    fn agrees_with_pcl_at_cloud_points() {
        let Some(exe) = pcl::program() else { return };
        let (p, n) = noisy_scene(5, 20.0);
        let radius = 1.2;
        let theirs = pcl::shot(&exe, &p, &n, &[], radius, "shot-points");
        let ours = shot_at_points(&p, &n, radius).unwrap();
        let tree = CloudTree::new(&p);
        let mut sizes: Vec<usize> = p.iter().map(|c| support(&tree, c, radius).len()).collect();
        sizes.sort_unstable();
        eprintln!(
            "pcl scene: {} points, r = {radius}: support p5 {} median {} p95 {}",
            p.len(),
            sizes[sizes.len() / 20],
            sizes[sizes.len() / 2],
            sizes[sizes.len() * 19 / 20]
        );
        let stats = compare(&p, &p, radius, &ours, &theirs);
        let (tight, cos) = summary("cloud points", &stats, p.len());
        // measured: every point within 1.5e-7 (f32 rounding); slack for other PCL builds
        assert!(tight >= 0.995 && cos >= 0.995, "{tight} {cos}");

        // noise-free: the ground and walls are exactly flat, so the frames' z sign there is
        // left to rounding, in PCL as here; reported, not required
        let s = voxel(&scene(5, 20.0, 0), 0.1);
        let theirs = pcl::shot(&exe, &s.points, &s.normals, &[], radius, "shot-flat");
        let ours = shot_at_points(&s.points, &s.normals, radius).unwrap();
        let stats = compare(&s.points, &s.points, radius, &ours, &theirs);
        summary("cloud points, exactly flat planes", &stats, s.points.len());
        // ... and the descriptors differ only where the frames do
        assert!(stats.iter().all(|s| !s.2 || s.0 < 1e-4));
    }

    #[test]
    fn agrees_with_pcl_at_queries() {
        let Some(exe) = pcl::program() else { return };
        let (p, n) = noisy_scene(9, 20.0);
        let radius = 1.2;
        // 400 keypoints near, not on, cloud points; and one far away (PCL: NaN, ours: zero)
        let mut q = jitter(
            &p.iter().step_by(p.len() / 400).copied().collect::<Vec<_>>(),
            0.05,
            77,
        );
        q.push([100.0, 0.0, 0.0]);
        let theirs = pcl::shot(&exe, &p, &n, &q, radius, "shot-queries");
        let ours = shot_at_queries(&p, &n, &q, radius).unwrap();
        let stats = compare(&p, &q, radius, &ours, &theirs);
        let (tight, cos) = summary("queries", &stats, q.len());
        assert!(tight >= 0.99 && cos >= 0.99, "{tight} {cos}");
    }

    #[test]
    fn mismatched_normals_are_refused() {
        let e = shot_at_points(&[[0.0; 3]; 4], &[[0.0; 3]; 3], 1.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "normals: 3 entries, expected 4 (one per point)"
        );
        assert!(shot_at_points(&[[0.0; 3]; 4], &[[0.0; 3]; 4], 0.0).is_err());
    }
}

#[cfg(test)]
mod timing {
    use super::super::synthetic::{jitter, scene, voxel};
    use super::*;
    use std::time::Instant;

    /// Four synthetic scenes side by side, voxelised at 0.2 m like the service's clouds
    /// (surfaces saturate at about 25 points/m²), 2 cm noise: about 20,000 points.
    fn voxel_cloud() -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let (mut p, mut n) = (Vec::new(), Vec::new());
        for (k, (dx, dy)) in [(0.0, 0.0), (12.5, 0.0), (0.0, 12.5), (12.5, 12.5)]
            .into_iter()
            .enumerate()
        {
            let s = voxel(&scene(50 + k as u64, 100.0, k as u32 % 2), 0.2);
            p.extend(s.points.iter().map(|q| [q[0] + dx, q[1] + dy, q[2]]));
            n.extend(s.normals);
        }
        (jitter(&p, 0.02, 60), n)
    }

    /// `cargo test --release -- --ignored --nocapture shot_timing`
    #[test]
    #[ignore = "timing, not a check"]
    fn shot_timing() {
        let (p, n) = voxel_cloud();
        let q: Vec<[f32; 3]> = jitter(
            &p.iter()
                .step_by(p.len() / 256)
                .take(256)
                .copied()
                .collect::<Vec<_>>(),
            0.05,
            61,
        );
        let t0 = Instant::now();
        let tree = CloudTree::new(&p);
        eprintln!("kd-tree build {:.1} ms", t0.elapsed().as_secs_f64() * 1e3);
        for radius in [1.0, 1.5, 2.0] {
            // support sizes at every 10th cloud point
            let mut sizes: Vec<usize> = p
                .iter()
                .step_by(10)
                .map(|c| support(&tree, c, radius).len())
                .collect();
            sizes.sort_unstable();
            let pct = |f: f64| sizes[((sizes.len() - 1) as f64 * f) as usize];
            let reps = 5;
            std::hint::black_box(shot_at_queries(&p, &n, &q, radius).unwrap());
            let t0 = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(shot_at_queries(&p, &n, &q, radius).unwrap());
            }
            let dt = t0.elapsed().as_secs_f64() / reps as f64;
            eprintln!(
                "{} points, r = {radius}: support p5 {} p25 {} median {} p75 {} p95 {}; \
                 shot_at_queries(256) {:.1} ms on {} rayon threads (tree build included)",
                p.len(),
                pct(0.05),
                pct(0.25),
                pct(0.5),
                pct(0.75),
                pct(0.95),
                dt * 1e3,
                rayon::current_num_threads()
            );
        }
    }
}
