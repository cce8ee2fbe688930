use rand::Rng;
use rand::seq::index::sample;

use crate::geometry::{Grouping, farthest_point_sampling, group_points, knn_indices};
use crate::model::{FpnConfig, PreparedCloud};

use super::SampledCloud;

/// The nodes of a cloud and the clusters around them, before the per-point features.
#[derive(Debug, Clone)]
pub struct Graph {
    /// Node of each point.
    pub assignment: Vec<usize>,
    /// Mean of each node's cluster.
    pub means: Vec<[f32; 3]>,
    /// The K nearest means of each mean (itself first), as rows of K.
    pub neighbors: Vec<u32>,
}

/// Nodes by FPS over a random 1/`fps_subset` of the points, every point grouped to its nearest
/// node, clusters replaced by their means, and the K nearest means of each mean. Needs only
/// the points, so it can run beside the normals.
/// `node_jitter` perturbs node positions before grouping (training augmentation).
/// Returns the graph and the seconds spent (sampling, grouping).
pub fn build_nodes(
    points: &[[f32; 3]],
    config: &FpnConfig,
    rng: &mut impl Rng,
    mut node_jitter: impl FnMut(&mut [f32; 3]),
) -> (Graph, [f64; 2]) {
    let t0 = std::time::Instant::now();
    let n = points.len();
    let m = config.nodes;
    let subset_len = (n / config.fps_subset.max(1)).max(m.min(n));
    let mut subset = sample(rng, n, subset_len).into_vec();
    subset.sort_unstable();
    let subset_points: Vec<[f32; 3]> = subset.iter().map(|&i| points[i]).collect();
    let start = rng.random_range(0..subset_points.len());
    let node_idx: Vec<usize> = farthest_point_sampling(&subset_points, m, start)
        .into_iter()
        .map(|i| subset[i])
        .collect();
    let mut nodes: Vec<[f32; 3]> = node_idx.iter().map(|&i| points[i]).collect();
    nodes.iter_mut().for_each(&mut node_jitter);
    let t1 = std::time::Instant::now();

    let mut grouping = group_points(points, &nodes);
    if fill_empty_clusters(&mut grouping, &node_idx) {
        grouping = Grouping::from_assignment(points, grouping.assignment, &nodes);
    }
    let neighbors = knn_indices(&grouping.means, config.knn);
    let graph = Graph {
        assignment: grouping.assignment,
        means: grouping.means,
        neighbors,
    };
    (graph, [(t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64()])
}

impl Graph {
    /// The network input: per point its offset from its cluster mean, normal and curvature.
    pub fn into_prepared(self, cloud: &SampledCloud) -> PreparedCloud {
        let n = cloud.points.len();
        let mut features = Vec::with_capacity(n * 7);
        for i in 0..n {
            let (p, c) = (cloud.points[i], self.means[self.assignment[i]]);
            features.extend_from_slice(&[p[0] - c[0], p[1] - c[1], p[2] - c[2]]);
            features.extend_from_slice(&cloud.normals[i]);
            features.push(cloud.curvature[i]);
        }
        PreparedCloud {
            points: cloud.points.clone(),
            features,
            segment: self.assignment.iter().map(|&a| a as u32).collect(),
            knn: self.neighbors.len() / self.means.len(),
            means: self.means,
            neighbors: self.neighbors,
        }
    }
}

/// [`build_nodes`] on a sampled cloud, then its features.
/// Returns the prepared cloud and the seconds spent (sampling, grouping and features).
pub fn build_graph(
    cloud: &SampledCloud,
    config: &FpnConfig,
    rng: &mut impl Rng,
    node_jitter: impl FnMut(&mut [f32; 3]),
) -> (PreparedCloud, [f64; 2]) {
    let (graph, [t_fps, t_group]) = build_nodes(&cloud.points, config, rng, node_jitter);
    let t = std::time::Instant::now();
    let prepared = graph.into_prepared(cloud);
    (prepared, [t_fps, t_group + t.elapsed().as_secs_f64()])
}

/// A node left without points (duplicate nodes, or a jittered node) takes back the point it was
/// sampled from, provided that point's cluster keeps another member, so max pooling never sees
/// an empty cluster. With fewer distinct points than nodes a cluster may stay empty (its
/// pooled features are then zero), so callers require enough distinct points.
/// Returns whether any point moved, so the means need recomputing.
fn fill_empty_clusters(grouping: &mut Grouping, node_idx: &[usize]) -> bool {
    let (assignment, counts) = (&mut grouping.assignment, &mut grouping.counts);
    let mut changed = false;
    for (j, &src) in node_idx.iter().enumerate() {
        if counts[j] == 0 && counts[assignment[src]] > 1 {
            counts[assignment[src]] -= 1;
            assignment[src] = j;
            counts[j] = 1;
            changed = true;
        }
    }
    changed
}
