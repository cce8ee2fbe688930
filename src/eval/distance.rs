//! Pairs grouped by their distance: the translation norm of the pair's relative pose.

use serde::{Deserialize, Serialize};

use super::EvalError;
use crate::kitti::ScanPair;

/// Default bin edges in metres: the real KITTI pairs are 0.7-3.5 m apart (consecutive scans
/// about 0.7 m), the simulated protocol's pairs less than 10 m.
pub const DEFAULT_EDGES: &[f64] = &[0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0];

/// Half-open distance bins `[edges[i], edges[i + 1])`: a pair exactly on an inner edge counts
/// in the bin above it (the one starting at that edge); a pair below the first edge or at or
/// beyond the last falls outside every bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistanceBins {
    edges: Vec<f64>,
}

impl DistanceBins {
    /// At least two finite, non-negative, strictly increasing edges.
    pub fn new(edges: &[f64]) -> Result<Self, EvalError> {
        let bad = |m: String| Err(EvalError::Config(m));
        if edges.len() < 2 {
            return bad(format!(
                "distance bins need at least two edges, got {}",
                edges.len()
            ));
        }
        if let Some(e) = edges.iter().find(|e| !(e.is_finite() && **e >= 0.0)) {
            return bad(format!(
                "distance bin edges must be finite and >= 0, got {e}"
            ));
        }
        if let Some(w) = edges.windows(2).find(|w| w[1] <= w[0]) {
            return bad(format!(
                "distance bin edges must increase strictly, got {} then {}",
                w[0], w[1]
            ));
        }
        Ok(Self {
            edges: edges.to_vec(),
        })
    }

    pub fn edges(&self) -> &[f64] {
        &self.edges
    }

    /// Number of bins (one fewer than the edges).
    pub fn len(&self) -> usize {
        self.edges.len() - 1
    }

    /// Never true: there are at least two edges.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// `(lo, hi)` of bin `i`.
    pub fn bounds(&self, i: usize) -> (f64, f64) {
        (self.edges[i], self.edges[i + 1])
    }

    /// The bin holding `distance`, or None outside `[first edge, last edge)` (or NaN).
    pub fn bin_of(&self, distance: f64) -> Option<usize> {
        if !(distance >= self.edges[0] && distance < self.edges[self.edges.len() - 1]) {
            return None;
        }
        // the number of edges <= distance, minus one, is the bin
        Some(self.edges.partition_point(|&e| e <= distance) - 1)
    }
}

/// A pair's distance: the translation norm of its relative pose (the evaluation's extra yaw
/// turns about the second scan's origin and so does not change it).
pub fn pair_distance(pair: &ScanPair) -> f64 {
    pair.first_to_second.translation.norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_go_to_the_bin_above_and_the_last_edge_is_outside() {
        let bins = DistanceBins::new(&[0.0, 1.0, 2.0, 4.0, 10.0]).unwrap();
        assert_eq!(bins.len(), 4);
        assert_eq!(bins.bin_of(0.0), Some(0));
        assert_eq!(bins.bin_of(0.7), Some(0));
        assert_eq!(bins.bin_of(0.999_999), Some(0));
        // exactly on an inner edge: the bin starting there
        assert_eq!(bins.bin_of(1.0), Some(1));
        assert_eq!(bins.bin_of(2.0), Some(2));
        assert_eq!(bins.bin_of(3.5), Some(2));
        assert_eq!(bins.bin_of(4.0), Some(3));
        assert_eq!(bins.bin_of(9.99), Some(3));
        // the last edge and beyond, below the first, NaN: outside
        assert_eq!(bins.bin_of(10.0), None);
        assert_eq!(bins.bin_of(12.0), None);
        assert_eq!(bins.bin_of(f64::NAN), None);
        let shifted = DistanceBins::new(&[0.5, 1.0]).unwrap();
        assert_eq!(shifted.bin_of(0.4), None);
        assert_eq!(shifted.bin_of(0.5), Some(0));
        assert_eq!(shifted.bounds(0), (0.5, 1.0));
    }

    #[test]
    fn bad_edges_are_refused() {
        assert!(DistanceBins::new(&[1.0]).is_err());
        assert!(DistanceBins::new(&[0.0, 2.0, 2.0]).is_err());
        assert!(DistanceBins::new(&[0.0, 3.0, 2.0]).is_err());
        assert!(DistanceBins::new(&[-1.0, 2.0]).is_err());
        assert!(DistanceBins::new(&[0.0, f64::INFINITY]).is_err());
        assert!(DistanceBins::new(DEFAULT_EDGES).is_ok());
    }

    #[test]
    fn distance_is_the_translation_norm() {
        let pair = ScanPair {
            first: "a".into(),
            second: "b".into(),
            first_to_second: crate::geometry::Rigid::from_yaw(1.0, [3.0, -4.0, 0.0]),
            yaw: 0.0,
        };
        assert!((pair_distance(&pair) - 5.0).abs() < 1e-12);
    }
}
