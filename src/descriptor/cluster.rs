//! A keypoint's neighbourhood as the network's input, in a frame that turns with the scan's yaw.
//!
//! The frame: z is the scan's up axis (a ground vehicle's lidar stays level to a few degrees), x
//! the principal horizontal direction of the neighbourhood (the major eigenvector of its xy
//! covariance, each point weighted by radius - distance as SHOT does), its sign towards the
//! weighted majority of the points, y = z × x. A yaw of the whole cloud turns the offsets and
//! this frame alike, so the features do not change.

use crate::register::neighbours::CloudTree;

/// Floats a point of the input: its offset from the keypoint over the radius, and its normal,
/// both in the local frame.
pub const POINT_FEATURES: usize = 6;
/// Points a neighbourhood (3DFeat-Net's cluster size).
pub const CLUSTER_POINTS: usize = 64;

/// The features of every keypoint's neighbourhood, `[keypoints, CLUSTER_POINTS, POINT_FEATURES]`
/// row-major, appended to `out`.
pub fn cluster_features(
    tree: &CloudTree,
    normals: &[[f32; 3]],
    keypoints: &[[f32; 3]],
    radius: f32,
    out: &mut Vec<f32>,
) {
    out.reserve(keypoints.len() * CLUSTER_POINTS * POINT_FEATURES);
    for at in keypoints {
        let ball = Cluster::find(tree, at, radius);
        ball.features(tree, normals, out);
    }
}

/// A keypoint's ball: all of it, nearest first (ties by index, an order a yaw cannot change),
/// as (index, squared distance), and the keypoint.
pub struct Cluster {
    at: [f32; 3],
    radius: f32,
    found: Vec<(usize, f64)>,
}

impl Cluster {
    pub fn find(tree: &CloudTree, at: &[f32; 3], radius: f32) -> Self {
        Self {
            at: *at,
            radius,
            found: tree.hybrid(at, radius as f64, usize::MAX),
        }
    }

    /// The cloud points the features take, one a slot: spread over the whole ball (every
    /// (n / P)-th of the distance order), or all of it repeated when it holds fewer.
    pub fn members(&self) -> impl Iterator<Item = usize> + '_ {
        let n = self.found.len();
        (0..if n == 0 { 0 } else { CLUSTER_POINTS }).map(move |slot| {
            if n > CLUSTER_POINTS {
                self.found[slot * n / CLUSTER_POINTS].0
            } else {
                self.found[slot % n].0
            }
        })
    }

    /// The ball's features (zeros for an empty ball), appended to `out`; `normals` must be
    /// exact at [`Self::members`].
    pub fn features(&self, tree: &CloudTree, normals: &[[f32; 3]], out: &mut Vec<f32>) {
        if self.found.is_empty() {
            out.extend(std::iter::repeat_n(0.0, CLUSTER_POINTS * POINT_FEATURES));
            return;
        }
        let (at, radius) = (self.at, self.radius);
        let points = tree.points();
        let offset = |i: usize| {
            let p = points[i];
            [p[0] - at[0], p[1] - at[1], p[2] - at[2]]
        };
        let (x, y) = horizontal_axes(self.found.iter().map(|&(i, d2)| (offset(i), d2)), radius);
        for i in self.members() {
            let o = offset(i);
            let nr = normals[i];
            out.extend_from_slice(&[
                (o[0] * x[0] + o[1] * x[1]) / radius,
                (o[0] * y[0] + o[1] * y[1]) / radius,
                o[2] / radius,
                nr[0] * x[0] + nr[1] * x[1],
                nr[0] * y[0] + nr[1] * y[1],
                nr[2],
            ]);
        }
    }
}

/// The local frame's x and y axes in the xy plane, from weighted offsets (offset, squared
/// distance).
pub fn horizontal_axes(
    offsets: impl Iterator<Item = ([f32; 3], f64)> + Clone,
    radius: f32,
) -> ([f32; 2], [f32; 2]) {
    let (mut cxx, mut cxy, mut cyy) = (0.0f64, 0.0f64, 0.0f64);
    for (o, d2) in offsets.clone() {
        let w = (radius as f64 - d2.sqrt()).max(0.0);
        let (dx, dy) = (o[0] as f64, o[1] as f64);
        cxx += w * dx * dx;
        cxy += w * dx * dy;
        cyy += w * dy * dy;
    }
    // major eigenvector of [[cxx, cxy], [cxy, cyy]] at angle atan2(2 cxy, cxx - cyy) / 2
    let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let (mut ax, mut ay) = (theta.cos(), theta.sin());
    let side: f64 = offsets
        .map(|(o, d2)| (radius as f64 - d2.sqrt()).max(0.0) * (o[0] as f64 * ax + o[1] as f64 * ay))
        .sum();
    if side < 0.0 {
        ax = -ax;
        ay = -ay;
    }
    ([ax as f32, ay as f32], [-ay as f32, ax as f32])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Rigid;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn scene(rng: &mut Pcg64Mcg) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for _ in 0..4000 {
            pts.push([
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                -1.7,
            ]);
            nrm.push([0.0, 0.0, 1.0]);
        }
        // an L-shaped wall and a post, so neighbourhoods have a dominant direction
        for _ in 0..1500 {
            pts.push([
                3.0,
                rng.random_range(-4.0..4.0),
                rng.random_range(-1.7..1.0),
            ]);
            nrm.push([-1.0, 0.0, 0.0]);
            pts.push([
                rng.random_range(3.0..8.0),
                -4.0,
                rng.random_range(-1.7..1.0),
            ]);
            nrm.push([0.0, 1.0, 0.0]);
        }
        (pts, nrm)
    }

    #[test]
    fn features_do_not_change_under_a_yaw_of_the_whole_cloud() {
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let (pts, nrm) = scene(&mut rng);
        let at = [[3.0, -3.5, -1.0], [2.5, 1.0, -1.5], [6.0, -3.8, 0.0]];
        let yaw = Rigid::from_yaw(1.234, [0.0; 3]);
        let turned: Vec<[f32; 3]> = pts.iter().map(|p| yaw.apply(p)).collect();
        let turned_n: Vec<[f32; 3]> = nrm.iter().map(|n| yaw.rotate(n)).collect();
        let turned_at: Vec<[f32; 3]> = at.iter().map(|p| yaw.apply(p)).collect();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        cluster_features(&CloudTree::new(&pts), &nrm, &at, 2.0, &mut a);
        cluster_features(&CloudTree::new(&turned), &turned_n, &turned_at, 2.0, &mut b);
        assert_eq!(a.len(), 3 * CLUSTER_POINTS * POINT_FEATURES);
        // f32 rounding of the turned coordinates may swap two points at nearly one distance in
        // the distance order, so a slot or two may take the other of the two
        let rows = a.len() / POINT_FEATURES;
        let same = a
            .chunks(POINT_FEATURES)
            .zip(b.chunks(POINT_FEATURES))
            .filter(|(x, y)| x.iter().zip(*y).all(|(u, v)| (u - v).abs() < 1e-4))
            .count();
        assert!(same * 100 >= rows * 97, "{same} of {rows} rows unchanged");
    }

    /// Hand-computed frame: points spread along the line y = x, more of them on the +x side.
    #[test]
    fn the_frame_follows_the_principal_direction_and_the_majority() {
        let offsets: Vec<([f32; 3], f64)> = [-0.5f32, 0.3, 0.6, 0.9]
            .iter()
            .map(|&t| ([t, t, 0.0], 2.0 * (t * t) as f64))
            .collect();
        let (x, y) = horizontal_axes(offsets.iter().copied(), 2.0);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!((x[0] - h).abs() < 1e-6 && (x[1] - h).abs() < 1e-6, "{x:?}");
        assert!((y[0] + h).abs() < 1e-6 && (y[1] - h).abs() < 1e-6, "{y:?}");
    }

    #[test]
    fn a_sparse_ball_repeats_its_points_and_an_empty_one_is_zero() {
        let pts = vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [9.0, 9.0, 9.0]];
        let nrm = vec![[0.0, 0.0, 1.0]; 3];
        let mut out = Vec::new();
        cluster_features(
            &CloudTree::new(&pts),
            &nrm,
            &[[0.0; 3], [-50.0, 0.0, 0.0]],
            2.0,
            &mut out,
        );
        let rows: Vec<&[f32]> = out.chunks(POINT_FEATURES).collect();
        // two neighbours, alternating, every offset at most the radius (1 after scaling)
        assert_eq!(rows[0], rows[2]);
        assert_eq!(rows[1], rows[3]);
        assert_ne!(rows[0], rows[1]);
        assert!(
            rows[..CLUSTER_POINTS]
                .iter()
                .all(|r| r[..3].iter().all(|v| v.abs() <= 1.0))
        );
        assert!(
            rows[CLUSTER_POINTS..]
                .iter()
                .all(|r| r.iter().all(|&v| v == 0.0))
        );
    }
}
