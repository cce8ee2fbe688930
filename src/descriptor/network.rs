//! The descriptor network in burn (training and the reference forward).
//!
//! A PointNet over each keypoint's cluster, 3DFeat-Net's shape at a smaller width: per point
//! 6 -> 32 -> 64, max over the cluster; each point's 64 beside that max (128) -> 64 -> 64, max
//! over the cluster; 64 -> 32, L2-normalised. No batch norm: a keypoint's descriptor must not
//! depend on the other keypoints of its batch, and the CPU path then has nothing to fold.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::DESCRIPTOR_DIM;
use super::cluster::{CLUSTER_POINTS, POINT_FEATURES};

/// Widths of the layers, fixed by this build (the file records them to be checked at load).
pub const POINT_WIDTHS: [usize; 2] = [32, 64];
pub const MIX_WIDTHS: [usize; 2] = [64, 64];

/// The learned descriptor's network.
#[derive(Module, Debug)]
pub struct DescriptorNet {
    pub point1: Linear,
    pub point2: Linear,
    pub mix1: Linear,
    pub mix2: Linear,
    pub out: Linear,
}

impl DescriptorNet {
    pub fn new(device: &Device) -> Self {
        let [p1, p2] = POINT_WIDTHS;
        let [m1, m2] = MIX_WIDTHS;
        Self {
            point1: LinearConfig::new(POINT_FEATURES, p1).init(device),
            point2: LinearConfig::new(p1, p2).init(device),
            mix1: LinearConfig::new(2 * p2, m1).init(device),
            mix2: LinearConfig::new(m1, m2).init(device),
            out: LinearConfig::new(m2, DESCRIPTOR_DIM).init(device),
        }
    }

    /// `[K * CLUSTER_POINTS, POINT_FEATURES]` cluster rows to `[K, DESCRIPTOR_DIM]` unit rows.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let rows = x.dims()[0];
        let k = rows / CLUSTER_POINTS;
        let h = relu(self.point2.forward(relu(self.point1.forward(x))));
        let c = h.dims()[1];
        let pooled = max_over_cluster(h.clone(), k, c);
        let spread = pooled
            .unsqueeze_dim::<3>(1)
            .expand([k, CLUSTER_POINTS, c])
            .reshape([rows, c]);
        let h = relu(self.mix1.forward(Tensor::cat(vec![h, spread], 1)));
        let h = relu(self.mix2.forward(h));
        let c = h.dims()[1];
        let f = self.out.forward(max_over_cluster(h, k, c));
        let norm = f.clone().powi_scalar(2).sum_dim(1).add_scalar(1e-12).sqrt();
        f / norm
    }
}

/// `[K * P, C]` -> `[K, C]`, the max over each cluster's P rows.
fn max_over_cluster(x: Tensor<2>, k: usize, c: usize) -> Tensor<2> {
    x.reshape([k, CLUSTER_POINTS, c]).max_dim(1).reshape([k, c])
}
