use burn::tensor::{Device, Int, Tensor, TensorData};

/// One cloud made ready for the network on the CPU: sampled points, their features and the
/// node graph. Indices are local to the cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct PreparedCloud {
    /// The N points fed to the network (sensor frame).
    pub points: Vec<[f32; 3]>,
    /// N x 7 row-major: xyz minus its cluster mean, normal, curvature.
    pub features: Vec<f32>,
    /// Cluster of each point, 0..M.
    pub segment: Vec<u32>,
    /// M cluster means.
    pub means: Vec<[f32; 3]>,
    /// M x K row-major node neighbours, each row starting with the node itself.
    pub neighbors: Vec<u32>,
    pub knn: usize,
}

impl PreparedCloud {
    pub fn nodes(&self) -> usize {
        self.means.len()
    }
}

/// Several prepared clouds as device tensors, indices made global to the batch.
#[derive(Debug, Clone)]
pub struct FpnBatch {
    pub clouds: usize,
    pub nodes: usize,
    pub knn: usize,
    /// [B*N, 7]
    pub features: Tensor<2>,
    /// [B*N] cluster row in 0..B*M
    pub segment: Tensor<1, Int>,
    /// [B*M, 3]
    pub means: Tensor<2>,
    /// [B*M*K] node row in 0..B*M
    pub neighbors: Tensor<1, Int>,
}

impl FpnBatch {
    /// Stacks clouds that share N, M and K (one configuration).
    pub fn new(clouds: &[&PreparedCloud], device: &Device) -> Self {
        assert!(!clouds.is_empty(), "a batch needs at least one cloud");
        let (m, k) = (clouds[0].nodes(), clouds[0].knn);
        let n_total: usize = clouds.iter().map(|c| c.points.len()).sum();
        let mut features = Vec::with_capacity(n_total * 7);
        let mut segment = Vec::with_capacity(n_total);
        let mut means: Vec<f32> = Vec::with_capacity(clouds.len() * m * 3);
        let mut neighbors = Vec::with_capacity(clouds.len() * m * k);
        for (b, c) in clouds.iter().enumerate() {
            assert!(
                c.nodes() == m && c.knn == k,
                "clouds of one batch share M and K"
            );
            let base = (b * m) as i32;
            features.extend_from_slice(&c.features);
            segment.extend(c.segment.iter().map(|&s| base + s as i32));
            means.extend(c.means.iter().flatten());
            neighbors.extend(c.neighbors.iter().map(|&s| base + s as i32));
        }
        let rows = clouds.len() * m;
        Self {
            clouds: clouds.len(),
            nodes: m,
            knn: k,
            features: Tensor::from_data(TensorData::new(features, [n_total, 7]), device),
            segment: Tensor::from_data(TensorData::new(segment, [n_total]), device),
            means: Tensor::from_data(TensorData::new(means, [rows, 3]), device),
            neighbors: Tensor::from_data(TensorData::new(neighbors, [rows * k]), device),
        }
    }
}
