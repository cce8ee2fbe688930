//! Point-to-plane ICP (Gauss-Newton, small-angle linearisation) and Open3D's measures of a
//! registration: fitness, inlier RMSE and the information matrix.

use nalgebra::{Matrix4, Matrix6, Rotation3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::error::{RegisterError, at_least, positive, same_len};
use crate::geometry::SiteTree;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IcpOptions {
    /// Pairs farther apart than this (m) are not correspondences.
    pub max_correspondence_distance: f64,
    pub max_iterations: usize,
    /// Stop when the update's rotation (rad) and translation (m) norms both fall below this.
    pub min_update: f64,
    /// Or when fitness and inlier RMSE both change by less than this fraction in an iteration
    /// (Open3D's `relative_fitness` and `relative_rmse`, 1e-6 there too).
    pub relative_change: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            max_correspondence_distance: 1.0,
            max_iterations: 30,
            min_update: 1e-6,
            relative_change: 1e-6,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    /// Source into target.
    pub transform: Matrix4<f64>,
    /// Fraction of source points with a target point within the distance (Open3D's).
    pub fitness: f64,
    /// RMS point-to-point distance over those correspondences.
    pub inlier_rmse: f64,
    pub iterations: usize,
    /// Open3D's information matrix at the final pose, from the final correspondences (as
    /// [`information_matrix`] gives it, without a second search).
    pub information: Matrix6<f64>,
}

fn transformed(t: &Matrix4<f64>, p: &[f32; 3]) -> Vector3<f64> {
    let h = t * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
    h.xyz()
}

fn f32x3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn f64x3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// (source index, target index, squared distance) of each source point's nearest target
/// point within `max_distance` after `transform`, as Open3D's `SearchHybrid(d, 1)`: the
/// tree's block search (kiddo's one query at a time was most of ICP's time), cut exactly in f64.
/// `hints` (a target index a source point, `u32::MAX` for none) start each search from the
/// last iteration's correspondence; the answers are the same.
fn correspondences(
    source: &[[f32; 3]],
    tree: &SiteTree,
    target: &[[f32; 3]],
    transform: &Matrix4<f64>,
    max_distance: f64,
    hints: Option<&[u32]>,
) -> Vec<(usize, usize, f64)> {
    use rayon::prelude::*;
    let moved: Vec<Vector3<f64>> = source
        .par_iter()
        .map(|p| transformed(transform, p))
        .collect();
    let queries: Vec<[f32; 3]> = moved.iter().map(f32x3).collect();
    // f32 search with a slightly loose bound, then the exact cut on the f64 distance
    let loose = (max_distance * (1.0 + 1e-5) + 1e-6) as f32;
    let r2 = max_distance * max_distance;
    let found = match hints {
        Some(h) => tree.nearest_within_hinted(&queries, loose * loose, h),
        None => tree.nearest_within(&queries, loose * loose),
    };
    found
        .into_iter()
        .enumerate()
        .filter_map(|(i, found)| {
            let j = found?.0 as usize;
            let d = (moved[i] - f64x3(&target[j])).norm_squared();
            (d < r2).then_some((i, j, d))
        })
        .collect()
}

/// Each source point's target index in `corr`, `u32::MAX` where it has none.
fn hints_of(corr: &[(usize, usize, f64)], n: usize) -> Vec<u32> {
    let mut hints = vec![u32::MAX; n];
    for &(i, j, _) in corr {
        hints[i] = j as u32;
    }
    hints
}

/// Fitness and inlier RMSE of `transform`, as Open3D's `evaluate_registration`.
pub fn evaluate(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    transform: &Matrix4<f64>,
    max_distance: f64,
) -> (f64, f64) {
    let tree = SiteTree::new(target);
    let corr = correspondences(source, &tree, target, transform, max_distance, None);
    fitness_rmse(source.len(), &corr)
}

fn fitness_rmse(n: usize, corr: &[(usize, usize, f64)]) -> (f64, f64) {
    if corr.is_empty() {
        return (0.0, 0.0);
    }
    let e2: f64 = corr.iter().map(|c| c.2).sum();
    (
        corr.len() as f64 / n as f64,
        (e2 / corr.len() as f64).sqrt(),
    )
}

/// Open3D's `TransformVector6dToMatrix4d`: (rx, ry, rz, tx, ty, tz), R = Rz Ry Rx.
fn twist_to_matrix(x: &Vector6<f64>) -> Matrix4<f64> {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), x[2])
        * Rotation3::from_axis_angle(&Vector3::y_axis(), x[1])
        * Rotation3::from_axis_angle(&Vector3::x_axis(), x[0]);
    let mut m = r.to_homogeneous();
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(x[3], x[4], x[5]));
    m
}

/// Point-to-plane ICP of `source` onto `target` (with `target_normals`) from `init`.
pub fn icp_point_to_plane(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    target_normals: &[[f32; 3]],
    init: &Matrix4<f64>,
    options: &IcpOptions,
) -> Result<IcpResult, RegisterError> {
    same_len(
        "target_normals",
        target_normals.len(),
        target.len(),
        "target point",
    )?;
    at_least("source", "points", source.len(), 6)?;
    at_least("target", "points", target.len(), 3)?;
    positive(
        "max_correspondence_distance",
        options.max_correspondence_distance,
    )?;
    let tree = SiteTree::new(target);
    // Nearby source points in turn: each block of the search then shares one short descent.
    let source: Vec<[f32; 3]> = crate::geometry::spatial_order(source)
        .into_iter()
        .map(|i| source[i as usize])
        .collect();
    let source = source.as_slice();
    let mut t = *init;
    let mut iterations = 0;
    let mut corr = correspondences(
        source,
        &tree,
        target,
        &t,
        options.max_correspondence_distance,
        None,
    );
    let mut last = fitness_rmse(source.len(), &corr);
    while iterations < options.max_iterations {
        iterations += 1;
        // residual r = (T s - q)·n; Jacobian [(T s) × n, n], rotation first as Open3D
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for &(i, j, _) in &corr {
            let p = transformed(&t, &source[i]);
            let n = f64x3(&target_normals[j]);
            let r = (p - f64x3(&target[j])).dot(&n);
            let c = p.cross(&n);
            let jac = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
            jtj += jac * jac.transpose();
            jtr += jac * r;
        }
        // too few or rank-deficient correspondences (a single plane) leave x undetermined
        let Some(x) = jtj.cholesky().map(|c| c.solve(&-jtr)) else {
            break;
        };
        t = twist_to_matrix(&x) * t;
        let hints = hints_of(&corr, source.len());
        corr = correspondences(
            source,
            &tree,
            target,
            &t,
            options.max_correspondence_distance,
            Some(&hints),
        );
        let now = fitness_rmse(source.len(), &corr);
        let small = x.fixed_rows::<3>(0).norm() < options.min_update
            && x.fixed_rows::<3>(3).norm() < options.min_update;
        let relative = |a: f64, b: f64| (a - b).abs() <= options.relative_change * b.abs();
        let settled = relative(now.0, last.0) && relative(now.1, last.1);
        last = now;
        if small || settled {
            break;
        }
    }
    let (fitness, inlier_rmse) = last;
    Ok(IcpResult {
        transform: t,
        fitness,
        inlier_rmse,
        iterations,
        information: information_at(corr.iter().map(|c| &target[c.1])),
    })
}

/// Open3D's `get_information_matrix_from_point_clouds`: Σ GᵀG over correspondences within
/// `max_distance` after `transform`, G = [-[q]ₓ | I] at each target point q, rotation first.
pub fn information_matrix(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    transform: &Matrix4<f64>,
    max_distance: f64,
) -> Matrix6<f64> {
    let tree = SiteTree::new(target);
    let corr = correspondences(source, &tree, target, transform, max_distance, None);
    information_at(corr.iter().map(|c| &target[c.1]))
}

/// Σ GᵀG at the given target points (the three rows of G as Open3D writes them).
pub fn information_at<'a>(points: impl Iterator<Item = &'a [f32; 3]>) -> Matrix6<f64> {
    let mut gtg = Matrix6::<f64>::zeros();
    for p in points {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        for g in [
            Vector6::new(0.0, z, -y, 1.0, 0.0, 0.0),
            Vector6::new(-z, 0.0, x, 0.0, 1.0, 0.0),
            Vector6::new(y, -x, 0.0, 0.0, 0.0, 1.0),
        ] {
            gtg += g * g.transpose();
        }
    }
    gtg
}

#[cfg(test)]
mod tests {
    use super::super::open3d_bridge as o3d;
    use super::super::synthetic::{apply, pose, pose_error, scene, voxel};
    use super::*;

    #[test]
    fn recovers_a_small_motion_between_two_samplings() {
        let target = voxel(&scene(1, 40.0, 0), 0.2);
        let other = voxel(&scene(2, 40.0, 0), 0.2);
        let t = pose(0.01, -0.015, 0.05, [0.3, -0.2, 0.05]);
        let inv = t.try_inverse().unwrap();
        // source is the other sampling seen from the moved sensor: t maps it back
        let source: Vec<_> = other.points.iter().map(|p| apply(&inv, p)).collect();
        let o = IcpOptions {
            max_correspondence_distance: 0.5,
            ..Default::default()
        };
        let r = icp_point_to_plane(
            &source,
            &target.points,
            &target.normals,
            &Matrix4::identity(),
            &o,
        )
        .unwrap();
        let (deg, m) = pose_error(&r.transform, &t);
        assert!(
            deg < 0.1 && m < 0.01,
            "error {deg} deg {m} m after {} iterations",
            r.iterations
        );
        assert!(
            r.iterations < o.max_iterations,
            "did not stop on a small update"
        );
        assert!(r.fitness > 0.95, "{}", r.fitness);
    }

    #[test]
    fn identical_clouds_have_fitness_one() {
        let s = voxel(&scene(3, 20.0, 0), 0.25);
        let r = icp_point_to_plane(
            &s.points,
            &s.points,
            &s.normals,
            &Matrix4::identity(),
            &IcpOptions::default(),
        )
        .unwrap();
        assert_eq!(r.fitness, 1.0);
        assert!(r.inlier_rmse < 1e-6, "{}", r.inlier_rmse);
        assert!(pose_error(&r.transform, &Matrix4::identity()).1 < 1e-6);
        // half the source moved 10 m away: fitness one half, as Open3D counts it
        let mut far = s.points.clone();
        let n = far.len();
        for p in &mut far[..n / 2] {
            p[2] += 10.0;
        }
        let (f, _) = evaluate(&far, &s.points, &Matrix4::identity(), 1.0);
        assert!((f - (n - n / 2) as f64 / n as f64).abs() < 1e-12, "{f}");
    }

    #[test]
    fn information_of_one_point_by_hand() {
        // q = (1, 2, 3): rows (0, z, -y, 1, 0, 0), (-z, 0, x, 0, 1, 0), (y, -x, 0, 0, 0, 1)
        let m = information_at([[1.0f32, 2.0, 3.0]].iter());
        assert_eq!(m[(0, 0)], 13.0); // z² + y²
        assert_eq!(m[(1, 1)], 10.0); // z² + x²
        assert_eq!(m[(0, 1)], -2.0); // -x y
        assert_eq!(m[(0, 4)], -3.0); // -z
        assert_eq!(m[(1, 3)], 3.0); // z
        assert_eq!(m[(3, 3)], 1.0);
        assert_eq!(m[(3, 4)], 0.0);
    }

    #[test]
    fn information_is_symmetric_positive_semidefinite() {
        let s = voxel(&scene(4, 20.0, 0), 0.25);
        let t = pose(0.0, 0.0, 0.02, [0.1, 0.0, 0.0]);
        let m = information_matrix(&s.points, &s.points, &t, 0.5);
        assert!((m - m.transpose()).abs().max() == 0.0);
        let eig = m.symmetric_eigen().eigenvalues;
        assert!(eig.min() > -1e-9 * eig.max(), "{eig}");
        // translation block is the correspondence count times I
        let (f, _) = evaluate(&s.points, &s.points, &t, 0.5);
        assert!((m[(3, 3)] - f * s.points.len() as f64).abs() < 1e-9);
    }

    #[test]
    fn information_agrees_with_open3d() {
        let Some(py) = o3d::python() else { return };
        let src = voxel(&scene(5, 20.0, 0), 0.3);
        let tgt = voxel(&scene(6, 20.0, 0), 0.3);
        let t = pose(0.01, 0.0, 0.03, [0.2, -0.1, 0.0]);
        let (a, b, out) = (
            o3d::temp("info-src.txt"),
            o3d::temp("info-tgt.txt"),
            o3d::temp("info-out.txt"),
        );
        o3d::write_rows(&a, src.points.iter().map(|p| p.to_vec()));
        o3d::write_rows(&b, tgt.points.iter().map(|p| p.to_vec()));
        let ts: Vec<String> = (0..16)
            .map(|k| format!("{:e}", t[(k / 4, k % 4)]))
            .collect();
        o3d::run(
            &py,
            &[
                "info".into(),
                a.display().to_string(),
                b.display().to_string(),
                "0.4".into(),
                ts.join(","),
                out.display().to_string(),
            ],
        );
        let want = o3d::read_rows(&out);
        let got = information_matrix(&src.points, &tgt.points, &t, 0.4);
        let mut worst = 0.0f64;
        for r in 0..6 {
            for c in 0..6 {
                worst = worst.max((want[r][c] - got[(r, c)]).abs() / want[r][c].abs().max(1.0));
            }
        }
        eprintln!(
            "open3d information matrix: max relative difference {worst:e} (count {})",
            got[(3, 3)]
        );
        // Rust finds neighbours of f32-rounded transformed points; a pair right at 0.4 m may differ
        assert!(worst < 1e-3, "{worst}");
        let _ = (
            std::fs::remove_file(a),
            std::fs::remove_file(b),
            std::fs::remove_file(out),
        );
    }
}
