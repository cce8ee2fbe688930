use std::sync::Arc;

use super::amx::{self, PackedWeight};
use super::int8::{ActQuant, InputRange, Int8Layer, QuantWeight, dense_int8};
use super::int16::{QuantWeight16, dense_int16};
use super::rows::{bias_act, grown};

/// How the CPU inference path computes its matrix products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Matmul {
    /// AMX tiles where the CPU has them and, checked when the model loads, they keep every
    /// proposal of a calibration scene within 2 mm of f32's (sigma within 1e-3); f32 FMA otherwise.
    #[default]
    Auto,
    /// f32 FMA throughout.
    F32,
    /// AMX tiles wherever the CPU has them, unchecked, for every layer at least 32 inputs deep
    /// and 16 outputs wide: three bf16 products per f32 product, a relative error of at most
    /// 4.6e-5 a product (about 1e-5 typically), which a trained network may amplify.
    Tiles,
}

/// One linear layer of the CPU inference path, batch norm already folded in: `act(x W + b)`.
/// The weight is row-major `[d_in, d_out]`, as burn's `Linear` stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub relu: bool,
    /// How the products run: f32 FMA unless a `set_*` chose another form.
    pub form: Form,
    /// Where a calibration forward records this layer's inputs.
    pub calibrating: Option<Arc<InputRange>>,
}

/// The one kernel a layer's products run on, with the weight laid out for it.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Form {
    /// f32 FMA on the weight itself.
    #[default]
    F32,
    /// AMX tiles ([`Dense::set_tiles`]).
    Tiles(PackedWeight),
    /// int8 on a calibrated input range ([`Dense::set_int8`]).
    Int8(Int8Layer),
    /// 16-bit integers ([`Dense::set_int16`]).
    Int16(QuantWeight16),
}

/// Layers with fewer inputs stay in f32 under int8 and int16: their products are a sliver of
/// the work and their inputs (offsets, normals) the least forgiving of rounding.
pub const MIN_QUANT_D_IN: usize = 16;

/// Layers narrower than one tile's depth or width would mostly multiply padding.
const MIN_TILE_D_IN: usize = 32;
const MIN_TILE_D_OUT: usize = 16;

impl Dense {
    /// A layer computed in f32 until [`Self::set_tiles`] says otherwise.
    pub fn new(d_in: usize, d_out: usize, weight: Vec<f32>, bias: Vec<f32>, relu: bool) -> Self {
        assert_eq!(weight.len(), d_in * d_out);
        assert_eq!(bias.len(), d_out);
        Self {
            d_in,
            d_out,
            weight,
            bias,
            relu,
            form: Form::F32,
            calibrating: None,
        }
    }

    /// Quantises the layer to int8 for inputs in `range` (see [`super::int8`]), or runs it in
    /// f32 (`None`, or a layer under [`MIN_QUANT_D_IN`] inputs).
    pub fn set_int8(&mut self, range: Option<(f32, f32)>) {
        self.form = match range.filter(|_| self.d_in >= MIN_QUANT_D_IN) {
            Some((lo, _)) => Form::Int8(Int8Layer {
                weight: QuantWeight::new(&self.weight, self.d_in, self.d_out),
                act: ActQuant::for_lowest(lo),
            }),
            None => Form::F32,
        };
    }

    /// Quantises the layer's weight for 16-bit integer products (see [`super::int16`]), or
    /// runs it in f32 (`false`, or a layer under [`MIN_QUANT_D_IN`] inputs).
    pub fn set_int16(&mut self, on: bool) {
        self.form = if on && self.d_in >= MIN_QUANT_D_IN {
            Form::Int16(QuantWeight16::new(&self.weight, self.d_in, self.d_out))
        } else {
            Form::F32
        };
    }

    /// Packs the weight for AMX tiles (where the CPU has them and the shape suits them), or
    /// runs the layer in f32.
    pub fn set_tiles(&mut self, tiles: bool) {
        let tiles =
            tiles && amx::available() && self.d_in >= MIN_TILE_D_IN && self.d_out >= MIN_TILE_D_OUT;
        self.form = if tiles {
            Form::Tiles(PackedWeight::new(&self.weight, self.d_in, self.d_out))
        } else {
            Form::F32
        };
    }

    /// The packed weight, where the layer runs on AMX tiles.
    pub fn tiles(&self) -> Option<&PackedWeight> {
        match &self.form {
            Form::Tiles(w) => Some(w),
            _ => None,
        }
    }

    /// `out[..rows * d_out] = x W`, without bias or activation.
    pub fn product(&self, x: &[f32], rows: usize, out: &mut [f32]) {
        self.product_then(x, rows, out, None);
    }

    /// `x W`, then `bias_relu`'s bias and ReLU (as [`bias_act`]) where given, on either kernel.
    fn product_then(
        &self,
        x: &[f32],
        rows: usize,
        out: &mut [f32],
        bias_relu: Option<(&[f32], bool)>,
    ) {
        if let Some(range) = &self.calibrating {
            range.record(&x[..rows * self.d_in]);
        }
        match &self.form {
            Form::Int16(w) => dense_int16(x, rows, w, bias_relu, out),
            Form::Int8(q) => dense_int8(x, rows, &q.weight, &q.act, bias_relu, out),
            Form::Tiles(w) => amx::product(x, rows, w, out, false, bias_relu),
            Form::F32 => {
                matmul(x, rows, self.d_in, &self.weight, self.d_out, out, false);
                if let Some((bias, relu)) = bias_relu {
                    bias_act(out, bias, relu);
                }
            }
        }
    }

    /// `out[..rows * d_out] = act(x W + b)` for `rows` rows of `x`. `out` only ever grows, so a
    /// reused buffer is not zeroed again before the product overwrites it.
    pub fn apply(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        let out = grown(out, rows * self.d_out);
        self.product_then(x, rows, out, Some((&self.bias, self.relu)));
    }

    /// The rows `range` of the weight as a layer of their own, without bias or activation (the
    /// factored halves of a layer whose input is a concatenation).
    pub fn slice_inputs(&self, range: std::ops::Range<usize>) -> Dense {
        Dense::new(
            range.len(),
            self.d_out,
            self.weight[range.start * self.d_out..range.end * self.d_out].to_vec(),
            vec![0.0; self.d_out],
            false,
        )
    }
}

/// `out (+)= x[rows, d_in] w[d_in, d_out]`, single-threaded: callers parallelise over row blocks,
/// so the bias and activation run while the block is still in cache.
pub fn matmul(
    x: &[f32],
    rows: usize,
    d_in: usize,
    w: &[f32],
    d_out: usize,
    out: &mut [f32],
    accumulate: bool,
) {
    assert!(x.len() >= rows * d_in && w.len() == d_in * d_out && out.len() >= rows * d_out);
    if rows == 0 {
        return;
    }
    // SAFETY: the asserts above guarantee every row-major access the strides describe is in bounds.
    unsafe {
        gemm::gemm(
            rows,
            d_out,
            d_in,
            out.as_mut_ptr(),
            1,
            d_out as isize,
            accumulate,
            x.as_ptr(),
            1,
            d_in as isize,
            w.as_ptr(),
            1,
            d_out as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

impl amx::ChainLayer for Dense {
    fn weight(&self) -> &PackedWeight {
        self.tiles().expect("a chained layer is tiled")
    }

    fn bias(&self) -> &[f32] {
        &self.bias
    }

    fn relu(&self) -> bool {
        self.relu
    }
}

/// Layers applied in turn, through two scratch buffers that are reused across calls.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DenseChain {
    pub layers: Vec<Dense>,
}

impl DenseChain {
    pub fn out_width(&self, input: usize) -> usize {
        self.layers.last().map_or(input, |l| l.d_out)
    }

    /// Runs the chain on `rows` rows of `x`; the result is the first `rows` rows of `scratch[i]`
    /// for the returned `i` (or `x` itself, returned as `None`, when the chain is empty).
    /// Consecutive tiled layers run as one [`amx::product_chain`], their activations handed
    /// over as split tiles.
    pub fn run(&self, x: &[f32], rows: usize, scratch: &mut [Vec<f32>; 2]) -> Option<usize> {
        let mut current = None;
        let mut start = 0;
        while start < self.layers.len() {
            let end = start + self.tiled_run(start);
            let (a, b) = scratch.split_at_mut(1);
            let (input, next, output): (&[f32], usize, &mut Vec<f32>) = match current {
                None => (x, 0, &mut a[0]),
                Some(0) => (&a[0], 1, &mut b[0]),
                Some(_) => (&b[0], 0, &mut a[0]),
            };
            let group = &self.layers[start..end];
            if let [layer] = group {
                layer.apply(input, rows, output);
            } else {
                let output = grown(output, rows * group[group.len() - 1].d_out);
                amx::product_chain(input, rows, group, output);
            }
            current = Some(next);
            start = end;
        }
        current
    }

    /// How many layers from `start` run as one tile chain: tiled layers, each but the last as
    /// wide as whole tile k steps (1 where the layer at `start` is alone).
    fn tiled_run(&self, start: usize) -> usize {
        let mut end = start + 1;
        while end < self.layers.len() {
            let (last, next) = (&self.layers[end - 1], &self.layers[end]);
            if last.tiles().is_none() || next.tiles().is_none() || !amx::chains_after(last.d_out) {
                break;
            }
            end += 1;
        }
        end - start
    }
}

/// Per-group row max over `group`-row blocks: `[groups * group, c]` into `[groups, c]`.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn max_over_groups(x: &[f32], group: usize, c: usize, out: &mut Vec<f32>) {
    let groups = x.len() / (group * c);
    out.clear();
    out.reserve(groups * c);
    for block in x.chunks_exact(group * c) {
        let start = out.len();
        out.extend_from_slice(&block[..c]);
        for row in block[c..].chunks_exact(c) {
            out[start..]
                .iter_mut()
                .zip(row)
                .for_each(|(m, v)| *m = m.max(*v));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_matches_a_hand_computed_product_with_bias_and_relu() {
        // x = [[1, 2], [3, -4]], W = [[1, -1, 0.5], [2, 0, -1]], b = [0, 1, -0.5]
        let layer = Dense::new(
            2,
            3,
            vec![1.0, -1.0, 0.5, 2.0, 0.0, -1.0],
            vec![0.0, 1.0, -0.5],
            true,
        );
        let mut out = Vec::new();
        layer.apply(&[1.0, 2.0, 3.0, -4.0], 2, &mut out);
        // row 0: [5, -1, -1.5] + b = [5, 0, -2] -> relu [5, 0, 0]
        // row 1: [-5, -3, 5.5] + b = [-5, -2, 5] -> relu [0, 0, 5]
        assert_eq!(out, vec![5.0, 0.0, 0.0, 0.0, 0.0, 5.0]);
        let lower = layer.slice_inputs(1..2);
        lower.apply(&[1.0, -1.0], 2, &mut out);
        assert_eq!(out, vec![2.0, 0.0, -1.0, -2.0, 0.0, 1.0]);
    }

    #[test]
    fn chain_ping_pongs_and_group_max_reduces() {
        let identity = |relu| Dense::new(2, 2, vec![1.0, 0.0, 0.0, 1.0], vec![1.0, -10.0], relu);
        let chain = DenseChain {
            layers: vec![identity(false), identity(false), identity(true)],
        };
        let mut scratch = [Vec::new(), Vec::new()];
        let i = chain.run(&[0.0, 0.0, 1.0, 50.0], 2, &mut scratch).unwrap();
        assert_eq!(scratch[i], vec![3.0, 0.0, 4.0, 20.0]);
        let mut max = Vec::new();
        max_over_groups(&[1.0, -5.0, 3.0, -7.0, 0.0, 9.0, -1.0, 2.0], 2, 2, &mut max);
        assert_eq!(max, vec![3.0, -5.0, 0.0, 9.0]);
    }
}
