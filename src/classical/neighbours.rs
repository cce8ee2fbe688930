use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A kd-tree over a point slice answering the radius and k-nearest queries the detectors need.
pub(crate) struct PointTree {
    tree: Option<ImmutableKdTree<f32, 3>>,
    len: usize,
}

impl PointTree {
    pub fn new(points: &[[f32; 3]]) -> Self {
        Self {
            tree: if points.is_empty() {
                None
            } else {
                ImmutableKdTree::new_from_slice(points).ok()
            },
            len: points.len(),
        }
    }

    /// Indices and squared distances of the points within `radius` of `at` (inclusive),
    /// nearest first.
    pub fn within(&self, at: &[f32; 3], radius: f32) -> Vec<(usize, f32)> {
        match &self.tree {
            Some(t) => t
                .query(at)
                .within::<SquaredEuclidean<f32>>(radius * radius)
                .execute()
                .iter()
                .map(|r| (r.item as usize, r.distance))
                .collect(),
            None => Vec::new(),
        }
    }

    /// Indices of the `k` nearest points to `at` (fewer when the tree is smaller), nearest first.
    pub fn nearest(&self, at: &[f32; 3], k: usize) -> Vec<usize> {
        match (&self.tree, NonZero::new(k.min(self.len))) {
            (Some(t), Some(k)) => t
                .query(at)
                .nearest_n::<SquaredEuclidean<f32>>(k)
                .execute()
                .iter()
                .map(|r| r.item as usize)
                .collect(),
            _ => Vec::new(),
        }
    }
}
