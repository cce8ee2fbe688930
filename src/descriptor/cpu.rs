//! The descriptor's CPU inference path: the network's layers as blocked f32 products (the
//! detector's `Dense`, gemm), the concatenation's layer split so its pooled half runs once a
//! cluster, keypoints in blocks over the compute pool.

use std::borrow::Cow;

use burn::nn::Linear;
use rayon::prelude::*;

use super::DESCRIPTOR_DIM;
use super::cluster::{CLUSTER_POINTS, Cluster, POINT_FEATURES};
use super::network::DescriptorNet;
use crate::inference::{Dense, bias_act, fold_layer, max_over_groups};
use crate::register::neighbours::CloudTree;

/// Keypoints a block: 16 clusters are 1,024 rows, whose activations stay in L2.
const BLOCK: usize = 16;

/// The learned descriptor, ready to run on the CPU.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedDescriptor {
    pub radius: f32,
    point1: Dense,
    point2: Dense,
    /// mix1's rows that multiply each point's own features (no bias).
    mix1_own: Dense,
    /// mix1's rows that multiply the cluster's pooled features, with the bias.
    mix1_pool: Dense,
    mix2: Dense,
    out: Dense,
}

impl LearnedDescriptor {
    pub fn from_net(net: &DescriptorNet, radius: f32) -> Self {
        let mix1 = dense(&net.mix1, true);
        let half = mix1.d_in / 2;
        let mut mix1_pool = mix1.slice_inputs(half..2 * half);
        mix1_pool.bias = mix1.bias.clone();
        Self {
            radius,
            point1: dense(&net.point1, true),
            point2: dense(&net.point2, true),
            mix1_own: mix1.slice_inputs(0..half),
            mix1_pool,
            mix2: dense(&net.mix2, true),
            out: dense(&net.out, false),
        }
    }

    /// Descriptors at `keypoints` from the voxel cloud's points and normals, one unit row of
    /// `DESCRIPTOR_DIM` a keypoint.
    pub fn describe(
        &self,
        tree: &CloudTree,
        normals: &[[f32; 3]],
        keypoints: &[[f32; 3]],
    ) -> Vec<f32> {
        self.describe_with(tree, |_| Cow::Borrowed(normals), keypoints)
    }

    /// [`Self::describe`] with the normals computed where the clusters read them:
    /// `normals_covering` gets the member points and gives normals exact at those (the
    /// support cloud's lazily computed ones).
    pub fn describe_with<'n>(
        &self,
        tree: &CloudTree,
        normals_covering: impl FnOnce(&mut dyn Iterator<Item = usize>) -> Cow<'n, [[f32; 3]]>,
        keypoints: &[[f32; 3]],
    ) -> Vec<f32> {
        let balls: Vec<Cluster> = keypoints
            .par_iter()
            .map(|at| Cluster::find(tree, at, self.radius))
            .collect();
        let normals = normals_covering(&mut balls.iter().flat_map(Cluster::members));
        let mut out = vec![0.0f32; keypoints.len() * DESCRIPTOR_DIM];
        out.par_chunks_mut(BLOCK * DESCRIPTOR_DIM)
            .zip(balls.par_chunks(BLOCK))
            .for_each_init(Scratch::default, |s, (rows, block)| {
                s.input.clear();
                s.input
                    .reserve(block.len() * CLUSTER_POINTS * POINT_FEATURES);
                for ball in block {
                    ball.features(tree, &normals, &mut s.input);
                }
                self.forward(s, block.len(), rows);
            });
        out
    }

    /// The network on `k` clusters already in `s.input`, into `out` (`k` rows).
    pub fn forward_features(&self, input: &[f32], k: usize) -> Vec<f32> {
        let mut s = Scratch {
            input: input.to_vec(),
            ..Default::default()
        };
        let mut out = vec![0.0; k * DESCRIPTOR_DIM];
        self.forward(&mut s, k, &mut out);
        out
    }

    fn forward(&self, s: &mut Scratch, k: usize, out: &mut [f32]) {
        let rows = k * CLUSTER_POINTS;
        debug_assert_eq!(s.input.len(), rows * POINT_FEATURES);
        self.point1.apply(&s.input, rows, &mut s.a);
        self.point2.apply(&s.a, rows, &mut s.b);
        let c = self.point2.d_out;
        max_over_groups(&s.b[..rows * c], CLUSTER_POINTS, c, &mut s.pooled);
        self.mix1_pool.apply(&s.pooled, k, &mut s.shared);
        let m = self.mix1_own.d_out;
        self.mix1_own
            .product(&s.b, rows, crate::inference::grown(&mut s.a, rows * m));
        for (cluster, shared) in s.a[..rows * m]
            .chunks_exact_mut(CLUSTER_POINTS * m)
            .zip(s.shared.chunks_exact(m))
        {
            bias_act(cluster, shared, true);
        }
        self.mix2.apply(&s.a, rows, &mut s.b);
        let c = self.mix2.d_out;
        max_over_groups(&s.b[..rows * c], CLUSTER_POINTS, c, &mut s.pooled);
        self.out.apply(&s.pooled, k, &mut s.shared);
        for (row, f) in out
            .chunks_exact_mut(DESCRIPTOR_DIM)
            .zip(s.shared.chunks_exact(DESCRIPTOR_DIM))
        {
            let norm = (f.iter().map(|v| v * v).sum::<f32>() + 1e-12).sqrt();
            row.iter_mut().zip(f).for_each(|(o, v)| *o = v / norm);
        }
    }
}

/// Buffers reused across blocks so the hot path does not allocate.
#[derive(Default)]
struct Scratch {
    input: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    pooled: Vec<f32>,
    shared: Vec<f32>,
}

/// A linear layer as the CPU path runs it (nothing to fold: the network has no batch norm).
fn dense(linear: &Linear, relu: bool) -> Dense {
    Dense {
        relu,
        ..fold_layer(linear, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inference::values;
    use burn::tensor::{Device, Tensor, TensorData};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    /// The CPU path gives the burn network's descriptors on the same clusters.
    #[test]
    fn the_cpu_path_matches_the_burn_network() {
        let device = Device::default();
        device.seed(3);
        let net = DescriptorNet::new(&device);
        let cpu = LearnedDescriptor::from_net(&net, 2.0);
        let k = 37;
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let input: Vec<f32> = (0..k * CLUSTER_POINTS * POINT_FEATURES)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let x = Tensor::<2>::from_data(
            TensorData::new(input.clone(), [k * CLUSTER_POINTS, POINT_FEATURES]),
            &device,
        );
        let reference = values(net.forward(x));
        let got = cpu.forward_features(&input, k);
        assert_eq!(got.len(), reference.len());
        let worst = got
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "largest difference {worst}");
        for row in got.chunks(DESCRIPTOR_DIM) {
            let n: f32 = row.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-5);
        }
    }
}
