//! Comparisons shared by the tests: keypoints as (x, y, z, sigma), distance to the cloud,
//! repeatability under known motion.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use usip::cloud::PointCloud;
use usip::detect::Keypoint;
use usip::eval::relative_repeatability;
use usip::geometry::Rigid;
use usip::serve::proto as pb;

/// Largest position difference (metres) allowed between two paths to the same keypoints.
pub const POSITION_TOLERANCE: f32 = 1e-4;

/// One keypoint as x, y, z, sigma, whichever path it came by.
pub type Kp = [f32; 4];

pub fn from_pb(k: &[pb::Keypoint]) -> Vec<Kp> {
    k.iter().map(|k| [k.x, k.y, k.z, k.sigma]).collect()
}

pub fn from_detect(k: &[Keypoint]) -> Vec<Kp> {
    k.iter()
        .map(|k| [k.position[0], k.position[1], k.position[2], k.sigma])
        .collect()
}

pub fn from_json(k: &[usip::serve::json::KeypointBody]) -> Vec<Kp> {
    k.iter()
        .map(|k| [k.position[0], k.position[1], k.position[2], k.sigma])
        .collect()
}

pub fn positions(k: &[Kp]) -> Vec<[f32; 3]> {
    k.iter().map(|k| [k[0], k[1], k[2]]).collect()
}

/// Same count, positions within [`POSITION_TOLERANCE`], sigmas within a relative 1e-3, in order.
pub fn assert_same(what: &str, got: &[Kp], want: &[Kp]) {
    assert_eq!(got.len(), want.len(), "{what}: keypoint count");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let d = (0..3).map(|j| (g[j] - w[j]).abs()).fold(0.0f32, f32::max);
        assert!(
            d <= POSITION_TOLERANCE,
            "{what}: keypoint {i} at {g:?}, expected {w:?} ({d:e} m apart)"
        );
        assert!(
            (g[3] - w[3]).abs() <= 1e-3 * w[3].abs().max(1e-3),
            "{what}: keypoint {i} sigma {} vs {}",
            g[3],
            w[3]
        );
    }
}

/// Each point's distance to its nearest raw cloud point.
pub fn distances_to_cloud(points: &[[f32; 3]], cloud: &PointCloud) -> Vec<f32> {
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(&cloud.points).expect("a non-empty cloud");
    points
        .iter()
        .map(|p| {
            tree.query(p)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .distance
                .sqrt()
        })
        .collect()
}

/// Mean repeatability (0.5 m) of frame k's keypoints in frame k+1 under `next[k]`.
pub fn mean_repeatability(frames: &[Vec<[f32; 3]>], next: &[Rigid]) -> f64 {
    let pairs = next.len().min(frames.len().saturating_sub(1));
    assert!(pairs > 0, "no consecutive frames");
    (0..pairs)
        .map(|k| relative_repeatability(&frames[k], &frames[k + 1], &next[k], 0.5))
        .sum::<f64>()
        / pairs as f64
}
