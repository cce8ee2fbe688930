use super::nearest_site::nearest_sites;

/// Each point assigned to its single nearest node (SO-Net's k = 1 grouping).
#[derive(Debug, Clone, PartialEq)]
pub struct Grouping {
    /// `assignment[i]` = index of the node point i belongs to.
    pub assignment: Vec<usize>,
    /// Mean of each node's cluster; a node whose cluster is empty keeps its own position.
    pub means: Vec<[f32; 3]>,
    /// Number of points in each cluster.
    pub counts: Vec<usize>,
}

impl Grouping {
    /// Member point indices of every cluster, in point order.
    pub fn members(&self) -> Vec<Vec<usize>> {
        let mut out: Vec<Vec<usize>> = self.counts.iter().map(|&c| Vec::with_capacity(c)).collect();
        for (i, &a) in self.assignment.iter().enumerate() {
            out[a].push(i);
        }
        out
    }
}

/// Assigns every point to its nearest node and computes the cluster means.
pub fn group_points(points: &[[f32; 3]], nodes: &[[f32; 3]]) -> Grouping {
    assert!(!nodes.is_empty(), "grouping needs at least one node");
    let assignment = nearest_sites(points, nodes)
        .into_iter()
        .map(|s| s as usize)
        .collect();
    Grouping::from_assignment(points, assignment, nodes)
}

impl Grouping {
    /// Counts and means of a given assignment; an empty cluster keeps its node's position.
    pub fn from_assignment(
        points: &[[f32; 3]],
        assignment: Vec<usize>,
        nodes: &[[f32; 3]],
    ) -> Self {
        let mut sums = vec![[0.0f64; 3]; nodes.len()];
        let mut counts = vec![0usize; nodes.len()];
        for (p, &a) in points.iter().zip(&assignment) {
            for d in 0..3 {
                sums[a][d] += p[d] as f64;
            }
            counts[a] += 1;
        }
        let means = sums
            .iter()
            .zip(&counts)
            .zip(nodes)
            .map(|((s, &c), node)| {
                if c == 0 {
                    *node
                } else {
                    let c = c as f64;
                    [(s[0] / c) as f32, (s[1] / c) as f32, (s[2] / c) as f32]
                }
            })
            .collect();
        Grouping {
            assignment,
            means,
            counts,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::dist2;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn every_point_goes_once_to_its_true_nearest_node() {
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| {
                [
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-2.0..2.0),
                ]
            })
            .collect();
        let nodes: Vec<[f32; 3]> = pts.iter().step_by(37).copied().collect();
        let g = group_points(&pts, &nodes);
        assert_eq!(g.assignment.len(), pts.len());
        assert_eq!(g.counts.iter().sum::<usize>(), pts.len());
        let members = g.members();
        assert_eq!(members.iter().map(Vec::len).sum::<usize>(), pts.len());
        for (p, &a) in pts.iter().zip(&g.assignment) {
            let best = nodes
                .iter()
                .map(|n| dist2(p, n))
                .fold(f32::INFINITY, f32::min);
            assert_eq!(dist2(p, &nodes[a]), best);
        }
        for (m, mean) in members.iter().zip(&g.means) {
            let mx = m.iter().map(|&i| pts[i][0] as f64).sum::<f64>() / m.len() as f64;
            assert!((mx as f32 - mean[0]).abs() < 1e-4);
        }
    }
}
