use burn::module::Module;
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Tensor};

use super::config::FpnConfig;
use super::input::FpnBatch;
use super::mlp::Mlp;
use super::segment::segment_max;

/// Lower bound added to softplus so sigma stays positive.
pub const SIGMA_FLOOR: f32 = 0.001;

/// The Feature Proposal Network of USIP (Li and Lee, ICCV 2019).
#[derive(Module, Debug)]
pub struct Fpn {
    pub pointnet1: Mlp,
    pub pointnet2: Mlp,
    pub knn1: Mlp,
    pub knn2: Mlp,
    pub head: Mlp,
}

/// Proposals for a batch: rows are clouds x nodes, in batch order.
#[derive(Debug, Clone)]
pub struct FpnOutput {
    /// [B*M, 3] keypoint proposals (offset + cluster mean).
    pub keypoints: Tensor<2>,
    /// [B*M, 1] saliency uncertainty.
    pub sigmas: Tensor<2>,
}

impl Fpn {
    pub fn new(config: &FpnConfig, device: &Device) -> Self {
        let p1 = *config.pointnet1.last().unwrap();
        let p2 = *config.pointnet2.last().unwrap();
        let k1 = *config.knn1.last().unwrap();
        let k2 = *config.knn2.last().unwrap();
        let mut head = config.head.clone();
        head.push(4);
        Self {
            pointnet1: Mlp::new(7, &config.pointnet1, true, device),
            pointnet2: Mlp::new(2 * p1, &config.pointnet2, true, device),
            knn1: Mlp::new(3 + p2, &config.knn1, false, device),
            knn2: Mlp::new(2 * k1, &config.knn2, false, device),
            head: Mlp::new(p2 + k2, &head, true, device).with_small_last_layer(1e-4, device),
        }
    }

    pub fn forward(&self, batch: &FpnBatch) -> FpnOutput {
        let rows = batch.clouds * batch.nodes;
        let k = batch.knn;

        // Per-point PointNets with per-cluster max pooling (SO-Net style).
        let h1 = self.pointnet1.forward(batch.features.clone());
        let pooled1 = segment_max(h1.clone(), &batch.segment, rows);
        let h2 = self.pointnet2.forward(Tensor::cat(
            vec![h1, pooled1.select(0, batch.segment.clone())],
            1,
        ));
        let g = segment_max(h2, &batch.segment, rows);

        // kNN stage, first layer factored: W [offset; G_n] = W_o offset + (W_g G)_n, so the
        // feature product runs once per node instead of once per neighbour.
        let offsets = batch.means.clone().select(0, batch.neighbors.clone())
            - repeat_rows(batch.means.clone(), k);
        let first = &self.knn1.linears[0];
        let w = first.weight.val();
        let [w_in, _] = w.dims();
        let w_offset = w.clone().narrow(0, 0, 3);
        let w_feat = w.narrow(0, 3, w_in - 3);
        let mut node_part = g.clone().matmul(w_feat);
        if let Some(b) = &first.bias {
            node_part = node_part + b.val().unsqueeze_dim(0);
        }
        let f = node_part.select(0, batch.neighbors.clone()) + offsets.matmul(w_offset);
        let f = self.knn1.forward_after_linear(f);
        let c1 = f.dims()[1];
        let fmax = max_over_k(f.clone(), rows, k, c1);

        // Second part, first layer factored the same way: the max half once per node.
        let second = &self.knn2.linears[0];
        let w2 = second.weight.val();
        let w2_max = w2.clone().narrow(0, 0, c1);
        let w2_own = w2.narrow(0, c1, c1);
        let mut max_part = fmax.matmul(w2_max);
        if let Some(b) = &second.bias {
            max_part = max_part + b.val().unsqueeze_dim(0);
        }
        let f2 = repeat_rows(max_part, k) + f.matmul(w2_own);
        let f2 = self.knn2.forward_after_linear(f2);
        let c2 = f2.dims()[1];
        let h = max_over_k(f2, rows, k, c2);

        let out = self.head.forward(Tensor::cat(vec![g, h], 1));
        let offset = out.clone().narrow(1, 0, 3);
        let sigma = softplus(out.narrow(1, 3, 1), 1.0).add_scalar(SIGMA_FLOOR);
        FpnOutput {
            keypoints: offset + batch.means.clone(),
            sigmas: sigma,
        }
    }
}

/// [R, C] -> [R*k, C], each row repeated k times in place.
fn repeat_rows(x: Tensor<2>, k: usize) -> Tensor<2> {
    let [r, c] = x.dims();
    x.unsqueeze_dim::<3>(1)
        .expand([r, k, c])
        .reshape([r * k, c])
}

/// [R*k, C] -> [R, C], max over each row's k neighbours.
fn max_over_k(x: Tensor<2>, rows: usize, k: usize, c: usize) -> Tensor<2> {
    x.reshape([rows, k, c]).max_dim(1).reshape([rows, c])
}
