use serde::{Deserialize, Serialize};

/// Shape of a Feature Proposal Network and the preprocessing that feeds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FpnConfig {
    /// Configuration name (`paper`, `small`, ...).
    pub name: String,
    /// N: points fed to the network per cloud.
    pub points: usize,
    /// M: FPS nodes, hence keypoint proposals, per cloud.
    pub nodes: usize,
    /// K: nodes aggregated around each node (itself included).
    pub knn: usize,
    /// Neighbours used for PCA normals.
    pub normal_neighbors: usize,
    /// Voxel-grid size in metres applied before subsampling (0 = off).
    pub voxel: f32,
    /// FPS runs on a random 1/`fps_subset` of the N points (the reference uses 4 at test time).
    pub fps_subset: usize,
    /// Widths of the first PointNet (input 7).
    pub pointnet1: Vec<usize>,
    /// Widths of the second PointNet (input 2 x last of pointnet1).
    pub pointnet2: Vec<usize>,
    /// Widths of the kNN stage before its first max over K (input 3 + last of pointnet2).
    pub knn1: Vec<usize>,
    /// Widths after concatenating the max back (input 2 x last of knn1).
    pub knn2: Vec<usize>,
    /// Hidden widths of the head (input last of pointnet2 + last of knn2; output 4).
    pub head: Vec<usize>,
}

/// A network shape that cannot be built, naming the field and the limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigShapeError {
    #[error("{stage} widths must be non-empty and positive")]
    Widths { stage: &'static str },
    #[error("head widths must be positive")]
    HeadWidths,
    #[error("need 1 <= knn ({knn}) <= nodes ({nodes})")]
    Knn { knn: usize, nodes: usize },
    #[error("points / fps_subset ({points} / {fps_subset}) must be at least nodes ({nodes})")]
    Points {
        points: usize,
        fps_subset: usize,
        nodes: usize,
    },
}

impl FpnConfig {
    /// The outdoor lidar configuration of the paper and its reference code.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            points: 16384,
            nodes: 512,
            knn: 16,
            normal_neighbors: 9,
            voxel: 0.2,
            fps_subset: 4,
            pointnet1: vec![64, 64, 64],
            pointnet2: vec![128, 128, 128],
            knn1: vec![256, 256, 256],
            knn2: vec![512],
            head: vec![512, 256],
        }
    }

    /// A reduced configuration that trains on two CPU cores in about an hour.
    pub fn small() -> Self {
        Self {
            name: "small".into(),
            points: 8192,
            nodes: 256,
            knn: 9,
            normal_neighbors: 9,
            voxel: 0.2,
            fps_subset: 4,
            pointnet1: vec![32, 32, 64],
            pointnet2: vec![64, 64, 128],
            knn1: vec![128, 128, 128],
            knn2: vec![256],
            head: vec![256, 128],
        }
    }

    /// A toy configuration for fast tests.
    pub fn tiny() -> Self {
        Self {
            name: "tiny".into(),
            points: 1024,
            nodes: 64,
            knn: 8,
            normal_neighbors: 9,
            voxel: 0.0,
            fps_subset: 2,
            pointnet1: vec![16, 16, 16],
            pointnet2: vec![32, 32, 32],
            knn1: vec![32, 32, 32],
            knn2: vec![64],
            head: vec![64, 32],
        }
    }

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            "tiny" => Some(Self::tiny()),
            _ => None,
        }
    }

    /// Checks the shape is buildable.
    pub fn validate(&self) -> Result<(), ConfigShapeError> {
        let stages = [
            ("pointnet1", &self.pointnet1),
            ("pointnet2", &self.pointnet2),
            ("knn1", &self.knn1),
            ("knn2", &self.knn2),
        ];
        for (stage, widths) in stages {
            if widths.is_empty() || widths.contains(&0) {
                return Err(ConfigShapeError::Widths { stage });
            }
        }
        if self.head.contains(&0) {
            return Err(ConfigShapeError::HeadWidths);
        }
        if self.nodes == 0 || self.knn == 0 || self.knn > self.nodes {
            return Err(ConfigShapeError::Knn {
                knn: self.knn,
                nodes: self.nodes,
            });
        }
        if self.points < self.nodes
            || self.fps_subset == 0
            || self.points / self.fps_subset < self.nodes
        {
            return Err(ConfigShapeError::Points {
                points: self.points,
                fps_subset: self.fps_subset,
                nodes: self.nodes,
            });
        }
        Ok(())
    }

    /// Multiply-adds of the network as the paper defines it, every kNN-stage layer applied to
    /// each of the K neighbours: the work before the exact per-node factoring of [`Self::macs`].
    pub fn dense_macs(&self) -> u64 {
        let (n, m, k) = (self.points as u64, self.nodes as u64, self.knn as u64);
        let p1 = *self.pointnet1.last().unwrap();
        let p2 = *self.pointnet2.last().unwrap();
        let k1 = *self.knn1.last().unwrap();
        let k2 = *self.knn2.last().unwrap();
        let mut head_widths = self.head.clone();
        head_widths.push(4);
        n * chain_macs(7, &self.pointnet1)
            + n * chain_macs(2 * p1, &self.pointnet2)
            + m * k * chain_macs(3 + p2, &self.knn1)
            + m * k * chain_macs(2 * k1, &self.knn2)
            + m * chain_macs(p2 + k2, &head_widths)
    }

    /// Multiply-adds of one forward pass for one cloud (the factored kNN stage counted as run).
    pub fn macs(&self) -> u64 {
        let (n, m, k) = (self.points as u64, self.nodes as u64, self.knn as u64);
        let p1 = *self.pointnet1.last().unwrap();
        let p2 = *self.pointnet2.last().unwrap();
        let k1 = *self.knn1.last().unwrap();
        let k2 = *self.knn2.last().unwrap();
        let pn1 = n * chain_macs(7, &self.pointnet1);
        // Second PointNet's first layer: the point half per point, the pooled half per cluster.
        let pn2 = n * chain_macs(p1, &self.pointnet2) + m * (p1 * self.pointnet2[0]) as u64;
        // First kNN layer: the feature part once per node, the 3 offsets once per neighbour.
        let knn1_first = m * (p2 as u64) * self.knn1[0] as u64 + m * k * 3 * self.knn1[0] as u64;
        let knn1_rest = m * k * chain_macs(self.knn1[0], &self.knn1[1..]);
        // First layer after the max: the max half once per node.
        let knn2_first =
            m * (k1 as u64) * self.knn2[0] as u64 + m * k * (k1 as u64) * self.knn2[0] as u64;
        let knn2_rest = m * k * chain_macs(self.knn2[0], &self.knn2[1..]);
        let mut head_widths = self.head.clone();
        head_widths.push(4);
        let head = m * chain_macs(p2 + k2, &head_widths);
        pn1 + pn2 + knn1_first + knn1_rest + knn2_first + knn2_rest + head
    }
}

/// Multiply-adds a row costs through layers of `widths` starting from `input` channels.
fn chain_macs(input: usize, widths: &[usize]) -> u64 {
    let mut c = input as u64;
    widths
        .iter()
        .map(|&w| {
            let cost = c * w as u64;
            c = w as u64;
            cost
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_configs_validate_and_paper_cost_matches_reference() {
        for c in [FpnConfig::paper(), FpnConfig::small(), FpnConfig::tiny()] {
            c.validate().unwrap();
        }
        // By hand: 141.6 M (pointnet1) + 671.1 M + 4.2 M (pointnet2, pooled half of the first
        // layer once per cluster) + 23.1 M + 1073.7 M (kNN, factored first layer) + 67.1 M +
        // 1073.7 M (512 layer, max half once per node) + 235.4 M (head).
        assert_eq!(FpnConfig::paper().macs(), 3_289_907_200);
        // Unfactored: the kNN stage's 1,348.5 M and the 512 layer's 2,147.5 M are per neighbour.
        assert_eq!(
            FpnConfig::paper().dense_macs(),
            141_557_760 + 805_306_368 + 1_348_468_736 + 2_147_483_648 + 235_405_312
        );
    }
}
