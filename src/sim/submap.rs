//! 3DFeat-Net's processing of accumulated pushbroom points into one cloud: recentre on the
//! centroid, crop around it, average on a grid. Normals (9 neighbours, towards the centroid,
//! which becomes the origin) are left to the pipeline, which computes them at load.

use nalgebra::{Matrix3, Vector3};

use crate::cloud::PointCloud;
use crate::geometry::Rigid;
use crate::preprocess::voxel_downsample;

/// How line scans become submaps (3DFeat-Net's Oxford RobotCar processing).
#[derive(Debug, Clone, PartialEq)]
pub struct SubmapSpec {
    /// Travel each submap accumulates, metres (60).
    pub length: f64,
    /// Travel between consecutive submaps, metres (10).
    pub spacing: f64,
    /// Radius kept around the centroid, metres (30).
    pub crop: f32,
    /// Averaging grid, metres (0.2).
    pub voxel: f32,
}

impl SubmapSpec {
    pub fn three_dfeat_net() -> Self {
        Self {
            length: 60.0,
            spacing: 10.0,
            crop: 30.0,
            voxel: 0.2,
        }
    }

    /// Travel a drive needs for `submaps` submaps.
    pub fn travel_for(&self, submaps: usize) -> f64 {
        self.spacing * submaps.saturating_sub(1) as f64 + self.length
    }
}

/// One submap: the cloud in its own frame and that frame's pose in the world (the ground truth).
#[derive(Debug, Clone, PartialEq)]
pub struct Submap {
    pub cloud: PointCloud,
    /// Submap frame to world: origin at the centroid of the accumulated points, axes the
    /// vehicle's at the middle line scan.
    pub pose: Rigid,
    /// Points accumulated before the crop and the grid.
    pub raw_points: usize,
}

/// Recentres world points on their centroid in a frame turned by `rotation`, keeps those within
/// `crop` of it and averages them on a `voxel` grid (intensity too). With no points the frame
/// sits at `fallback`.
pub fn build_submap(
    points: &[[f64; 3]],
    intensity: &[f32],
    rotation: &Matrix3<f64>,
    fallback: &Vector3<f64>,
    crop: f32,
    voxel: f32,
) -> Submap {
    let n = points.len();
    let centroid = if n == 0 {
        *fallback
    } else {
        points
            .iter()
            .fold(Vector3::zeros(), |a, p| a + Vector3::from(*p))
            / n as f64
    };
    let pose = Rigid::new(*rotation, centroid);
    let rt = rotation.transpose();
    let crop2 = (crop as f64) * (crop as f64);
    let mut kept = Vec::new();
    let mut kept_i = Vec::new();
    for (p, &i) in points.iter().zip(intensity) {
        let l = rt * (Vector3::from(*p) - centroid);
        if l.norm_squared() <= crop2 {
            kept.push([l.x as f32, l.y as f32, l.z as f32]);
            kept_i.push(i);
        }
    }
    let cloud = voxel_downsample(
        &PointCloud {
            points: kept,
            intensity: Some(kept_i),
        },
        voxel,
    );
    Submap {
        cloud,
        pose,
        raw_points: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recentred_cropped_and_averaged_by_hand() {
        // Yaw 90 degrees: world +y is the submap's +x.
        let rot = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        // Centroid (100, 200, 10): two points 0.01 m apart share a 0.2 m cell, one is 40 m out.
        let pts = [
            [100.0, 190.0, 10.0],
            [100.0, 190.01, 10.0],
            [100.0, 210.0, 10.0],
            [100.0, 210.0, 10.0],
            [100.0, 200.0, 10.0],
            [100.0, 199.99, 10.0],
        ];
        let mut all = pts.to_vec();
        all.push([140.0, 200.0, 10.0]);
        all.push([60.0, 200.0, 10.0]);
        let i = vec![0.2, 0.4, 0.5, 0.5, 0.1, 0.3, 0.9, 0.9];
        let s = build_submap(&all, &i, &rot, &Vector3::zeros(), 30.0, 0.2);
        assert_eq!(s.raw_points, 8);
        assert!((s.pose.translation - Vector3::new(100.0, 200.0, 10.0)).norm() < 1e-9);
        // The +-40 m points are cropped; the rest fall in four cells (x = -10, 10, 0, -0.01).
        let c = &s.cloud;
        assert_eq!(c.len(), 4, "{:?}", c.points);
        let near = |p: [f32; 3], q: [f32; 3]| (0..3).all(|k| (p[k] - q[k]).abs() < 1e-4);
        assert!(near(c.points[0], [-9.995, 0.0, 0.0]));
        assert!(near(c.points[1], [10.0, 0.0, 0.0]));
        assert!(near(c.points[2], [0.0, 0.0, 0.0]));
        assert!(near(c.points[3], [-0.01, 0.0, 0.0]));
        let iv = c.intensity.as_ref().unwrap();
        assert!((iv[0] - 0.3).abs() < 1e-6 && (iv[1] - 0.5).abs() < 1e-6);
        // Mapping back with the pose gives the world points.
        let w = s.pose.apply(&c.points[1]);
        assert!((w[0] - 100.0).abs() < 1e-3 && (w[1] - 210.0).abs() < 1e-3);
    }

    #[test]
    fn an_empty_window_sits_at_the_fallback() {
        let s = build_submap(
            &[],
            &[],
            &Matrix3::identity(),
            &Vector3::new(1.0, 2.0, 3.0),
            30.0,
            0.2,
        );
        assert!(s.cloud.is_empty());
        assert_eq!(s.pose.translation, Vector3::new(1.0, 2.0, 3.0));
    }
}
