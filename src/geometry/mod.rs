//! Geometry on point sets: sampling, grouping, neighbours, rigid transforms and NMS.

mod all_knn;
mod fps;
mod grouping;
mod kdtree;
mod knn;
mod nearest_site;
mod nms;
mod transform;

pub use all_knn::{KnnLeaves, all_knn, map_knn, map_knn_leaves};
pub use fps::farthest_point_sampling;
pub use grouping::{Grouping, group_points};
pub use knn::knn_indices;
pub use nearest_site::{SiteTree, spatial_order};
pub use nms::greedy_nms;
pub use transform::Rigid;

/// Squared Euclidean distance.
#[inline]
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}
