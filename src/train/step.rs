use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use crate::model::{Fpn, FpnBatch, PreparedCloud};

use super::TrainPair;
use super::loss::{Proposals, usip_loss};

/// Loss terms and sigma of one step, read back.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepStats {
    pub loss: f64,
    pub chamfer: f64,
    pub point_to_point: f64,
    pub mean_sigma: f64,
}

/// One optimisation step on a batch of pairs: both clouds of every pair go through the network
/// in one forward, the second's keypoints are mapped into the first's frame by the known
/// transform, and Adam updates the weights.
pub fn train_step(
    fpn: Fpn,
    optim: &mut ModuleOptimizer,
    pairs: &[TrainPair],
    lr: f64,
    lambda: f32,
    device: &Device,
) -> (Fpn, StepStats) {
    let b = pairs.len();
    let clouds: Vec<&PreparedCloud> = pairs
        .iter()
        .map(|p| &p.first)
        .chain(pairs.iter().map(|p| &p.second))
        .collect();
    let m = clouds[0].nodes();
    let out = fpn.forward(&FpnBatch::new(&clouds, device));
    let q = out.keypoints.reshape([2 * b, m, 3]);
    let s = out.sigmas.reshape([2 * b, m]);

    // Nearest input points, found on the CPU from the detached keypoints.
    let q_host: Vec<f32> = q
        .clone()
        .detach()
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 keypoints");
    let mut near = Vec::with_capacity(2 * b * m * 3);
    for (c, cloud) in clouds.iter().enumerate() {
        let pair = &pairs[c % b];
        let tree = if c < b {
            &pair.first_tree
        } else {
            &pair.second_tree
        };
        let kps: Vec<[f32; 3]> = (0..m)
            .map(|j| {
                let r = (c * m + j) * 3;
                [q_host[r], q_host[r + 1], q_host[r + 2]]
            })
            .collect();
        near.extend(
            TrainPair::nearest_inputs(cloud, tree, &kps)
                .into_iter()
                .flatten(),
        );
    }
    let near = Tensor::<3>::from_data(TensorData::new(near, [2 * b, m, 3]), device);

    // Second -> first frame: p1 = R^T (p2 - t); as rows, (p2 - t) R.
    let mut rot = Vec::with_capacity(b * 9);
    let mut trans = Vec::with_capacity(b * 3);
    for p in pairs {
        let r = p.first_to_second.rotation;
        for i in 0..3 {
            for j in 0..3 {
                rot.push(r[(i, j)] as f32);
            }
        }
        trans.extend(p.first_to_second.translation.iter().map(|&v| v as f32));
    }
    let rot = Tensor::<3>::from_data(TensorData::new(rot, [b, 3, 3]), device);
    let trans = Tensor::<3>::from_data(TensorData::new(trans, [b, 1, 3]), device);

    let first = Proposals {
        keypoints: q.clone().narrow(0, 0, b),
        sigmas: s.clone().narrow(0, 0, b),
        nearest_inputs: near.clone().narrow(0, 0, b),
    };
    let second = Proposals {
        keypoints: q.narrow(0, b, b),
        sigmas: s.clone().narrow(0, b, b),
        nearest_inputs: near.narrow(0, b, b),
    };
    let second_in_first = (second.keypoints.clone() - trans).matmul(rot);
    let terms = usip_loss(&first, &second, second_in_first, lambda);
    let read = |t: Tensor<1>| {
        t.into_data()
            .convert::<f64>()
            .try_into_vec::<f64>()
            .expect("scalar")[0]
    };
    let stats = StepStats {
        loss: read(terms.total.clone().detach()),
        chamfer: read(terms.chamfer.detach()),
        point_to_point: read(terms.point_to_point.detach()),
        mean_sigma: read(s.detach().mean()),
    };
    let grads = GradientsParams::from_grads(terms.total.backward(), &fpn);
    let fpn = optim.step(lr, fpn, grads);
    (fpn, stats)
}
