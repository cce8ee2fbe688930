use burn::nn::{BatchNorm, Linear};
use burn::tensor::Tensor;

use std::sync::Arc;

use super::dense::{Dense, DenseChain, Form};
use super::int8::InputRange;
use crate::model::{Fpn, FpnConfig, Mlp};

/// The FPN's weights laid out for the CPU inference path: batch norm folded into each linear
/// layer (exact at inference, where BN is an affine map of its running statistics), and the
/// layers whose input is a concatenation split so that the per-node half runs once per node.
#[derive(Debug, Clone, PartialEq)]
pub struct FoldedFpn {
    pub config: FpnConfig,
    pub pointnet1: DenseChain,
    /// First layer of the second PointNet, rows multiplying the point's own features, no bias.
    pub pointnet2_point: Dense,
    /// Same layer, rows multiplying its cluster's pooled features, with the bias (once a cluster).
    pub pointnet2_pool: Dense,
    pub pointnet2_relu: bool,
    pub pointnet2_rest: DenseChain,
    /// First kNN layer, rows multiplying the neighbour offset (3 wide), no bias.
    pub knn1_offset: Dense,
    /// First kNN layer, rows multiplying the node's pooled features, with the bias (no ReLU yet).
    pub knn1_feature: Dense,
    /// Whether the first kNN layer ends in ReLU.
    pub knn1_relu: bool,
    pub knn1_rest: DenseChain,
    /// First layer after the max: rows multiplying the max over neighbours, with the bias.
    pub knn2_max: Dense,
    /// Same layer, rows multiplying each neighbour's own features, no bias.
    pub knn2_own: Dense,
    pub knn2_relu: bool,
    pub knn2_rest: DenseChain,
    pub head: DenseChain,
    /// Layers whose products run on AMX tiles (0: all in f32).
    pub tiled_layers: usize,
    /// Layers that run in int8 (0: none).
    pub int8_layers: usize,
    /// Layers that run in 16-bit integers (0: none).
    pub int16_layers: usize,
}

impl FoldedFpn {
    /// Reads the weights (and BN running statistics) of a burn FPN.
    pub fn from_fpn(fpn: &Fpn, config: &FpnConfig) -> Self {
        let pointnet2 = fold_mlp(&fpn.pointnet2);
        let p1 = pointnet2[0].d_in / 2;
        let mut pointnet2_pool = pointnet2[0].slice_inputs(p1..2 * p1);
        pointnet2_pool.bias = pointnet2[0].bias.clone();
        let knn1 = fold_mlp(&fpn.knn1);
        let knn2 = fold_mlp(&fpn.knn2);
        let p2 = knn1[0].d_in - 3;
        let c1 = knn2[0].d_in / 2;
        let mut knn1_feature = knn1[0].slice_inputs(3..3 + p2);
        knn1_feature.bias = knn1[0].bias.clone();
        let mut knn2_max = knn2[0].slice_inputs(0..c1);
        knn2_max.bias = knn2[0].bias.clone();
        Self {
            config: config.clone(),
            pointnet1: DenseChain {
                layers: fold_mlp(&fpn.pointnet1),
            },
            pointnet2_point: pointnet2[0].slice_inputs(0..p1),
            pointnet2_pool,
            pointnet2_relu: pointnet2[0].relu,
            pointnet2_rest: DenseChain {
                layers: pointnet2[1..].to_vec(),
            },
            knn1_offset: knn1[0].slice_inputs(0..3),
            knn1_feature,
            knn1_relu: knn1[0].relu,
            knn1_rest: DenseChain {
                layers: knn1[1..].to_vec(),
            },
            knn2_max,
            knn2_own: knn2[0].slice_inputs(c1..2 * c1),
            knn2_relu: knn2[0].relu,
            knn2_rest: DenseChain {
                layers: knn2[1..].to_vec(),
            },
            head: DenseChain {
                layers: fold_mlp(&fpn.head),
            },
            tiled_layers: 0,
            int8_layers: 0,
            int16_layers: 0,
        }
    }

    /// Every layer, in a fixed order (the chains, then the split layers).
    fn layers_mut(&mut self) -> impl Iterator<Item = &mut Dense> {
        let chains = [
            &mut self.pointnet1,
            &mut self.pointnet2_rest,
            &mut self.knn1_rest,
            &mut self.knn2_rest,
            &mut self.head,
        ];
        let singles = [
            &mut self.pointnet2_point,
            &mut self.pointnet2_pool,
            &mut self.knn1_offset,
            &mut self.knn1_feature,
            &mut self.knn2_max,
            &mut self.knn2_own,
        ];
        chains
            .into_iter()
            .flat_map(|c| c.layers.iter_mut())
            .chain(singles)
    }

    /// Runs every layer it can on AMX tiles, or every layer in f32 (see [`Dense::set_tiles`]).
    pub fn set_tiles(&mut self, tiles: bool) {
        self.layers_mut().for_each(|layer| layer.set_tiles(tiles));
        self.recount();
    }

    /// Each layer's input range over the forwards `run` makes on this network (in f32), in
    /// [`Self::layers_mut`]'s order: what int8 quantises the inputs to.
    pub fn calibrate_int8(&self, run: impl FnOnce(&FoldedFpn)) -> Vec<Option<(f32, f32)>> {
        let mut probe = self.clone();
        probe.set_tiles(false);
        let ranges: Vec<Arc<InputRange>> = probe
            .layers_mut()
            .map(|layer| {
                let r = Arc::new(InputRange::default());
                layer.calibrating = Some(r.clone());
                r
            })
            .collect();
        run(&probe);
        ranges.iter().map(|r| r.range()).collect()
    }

    /// Runs the layers in int8 on inputs of the calibrated `ranges` ([`Self::calibrate_int8`]),
    /// the rest in f32 without tiles; `None` goes back to f32 throughout.
    pub fn set_int8(&mut self, ranges: Option<&[Option<(f32, f32)>]>) -> Result<(), String> {
        let layers = self.layers_mut().count();
        if let Some(r) = ranges.filter(|r| r.len() != layers) {
            return Err(format!(
                "{} layer ranges for a network of {layers} layers",
                r.len()
            ));
        }
        let mut ranges = ranges.map(|r| r.iter());
        for layer in self.layers_mut() {
            layer.set_int8(ranges.as_mut().and_then(|r| r.next().copied().flatten()));
        }
        self.recount();
        Ok(())
    }

    /// Runs every layer of at least [`super::dense::MIN_QUANT_D_IN`] inputs in 16-bit integers,
    /// the rest in f32 without tiles (`true`), or goes back to f32 throughout (`false`). Needs
    /// no calibration: each row is quantised on its own step as it comes.
    pub fn set_int16(&mut self, on: bool) {
        self.layers_mut().for_each(|layer| layer.set_int16(on));
        self.recount();
    }

    /// The layer counts of each form, after a `set_*` changed the forms.
    fn recount(&mut self) {
        let mut counts = [0usize; 3];
        for layer in self.layers_mut() {
            match layer.form {
                Form::Tiles(_) => counts[0] += 1,
                Form::Int8(_) => counts[1] += 1,
                Form::Int16(_) => counts[2] += 1,
                Form::F32 => {}
            }
        }
        [self.tiled_layers, self.int8_layers, self.int16_layers] = counts;
    }
}

/// Each layer of an MLP with its BN (if any) folded: `W' = W s`, `b' = (b - mean) s + beta`,
/// where `s = gamma / sqrt(var + eps)` per output channel.
fn fold_mlp(mlp: &Mlp) -> Vec<Dense> {
    mlp.linears
        .iter()
        .enumerate()
        .map(|(i, linear)| fold_layer(linear, mlp.norms.get(i)))
        .collect()
}

pub(crate) fn fold_layer(linear: &Linear, norm: Option<&BatchNorm>) -> Dense {
    let [d_in, d_out] = linear.weight.dims();
    let mut weight = values(linear.weight.val());
    let mut bias = match &linear.bias {
        Some(b) => values(b.val()),
        None => vec![0.0; d_out],
    };
    if let Some(bn) = norm {
        let gamma = values(bn.gamma.val());
        let beta = values(bn.beta.val());
        let mean = values(bn.running_mean.value());
        let var = values(bn.running_var.value());
        let scale: Vec<f32> = gamma
            .iter()
            .zip(&var)
            .map(|(g, v)| g / (v + bn.epsilon as f32).sqrt())
            .collect();
        for row in weight.chunks_exact_mut(d_out) {
            row.iter_mut().zip(&scale).for_each(|(w, s)| *w *= s);
        }
        for c in 0..d_out {
            bias[c] = (bias[c] - mean[c]) * scale[c] + beta[c];
        }
    }
    Dense::new(d_in, d_out, weight, bias, norm.is_some())
}

pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 weights")
}
