/// One linear layer of the CPU inference path, batch norm already folded in: `act(x W + b)`.
/// The weight is row-major `[d_in, d_out]`, as burn's `Linear` stores it.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub relu: bool,
}

impl Dense {
    /// `out[..rows * d_out] = act(x W + b)` for `rows` rows of `x`. `out` only ever grows, so a
    /// reused buffer is not zeroed again before the product overwrites it.
    pub fn apply(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        let n = rows * self.d_out;
        if out.len() < n {
            out.resize(n, 0.0);
        }
        let out = &mut out[..n];
        matmul(x, rows, self.d_in, &self.weight, self.d_out, out, false);
        bias_act(out, &self.bias, self.relu);
    }

    /// The rows `range` of the weight as a layer of their own, without bias or activation (the
    /// factored halves of a layer whose input is a concatenation).
    pub fn slice_inputs(&self, range: std::ops::Range<usize>) -> Dense {
        Dense {
            d_in: range.len(),
            d_out: self.d_out,
            weight: self.weight[range.start * self.d_out..range.end * self.d_out].to_vec(),
            bias: vec![0.0; self.d_out],
            relu: false,
        }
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

/// Adds the bias (or a factored layer's shared half) to every row and applies ReLU when asked,
/// in one pass.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn bias_act(out: &mut [f32], bias: &[f32], relu: bool) {
    for row in out.chunks_exact_mut(bias.len()) {
        if relu {
            row.iter_mut()
                .zip(bias)
                .for_each(|(v, b)| *v = (*v + b).max(0.0));
        } else {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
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
    pub fn run(&self, x: &[f32], rows: usize, scratch: &mut [Vec<f32>; 2]) -> Option<usize> {
        let mut current = None;
        for layer in &self.layers {
            let (a, b) = scratch.split_at_mut(1);
            let next = match current {
                None => {
                    layer.apply(x, rows, &mut a[0]);
                    0
                }
                Some(0) => {
                    layer.apply(&a[0], rows, &mut b[0]);
                    1
                }
                Some(_) => {
                    layer.apply(&b[0], rows, &mut a[0]);
                    0
                }
            };
            current = Some(next);
        }
        current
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
        let layer = Dense {
            d_in: 2,
            d_out: 3,
            weight: vec![1.0, -1.0, 0.5, 2.0, 0.0, -1.0],
            bias: vec![0.0, 1.0, -0.5],
            relu: true,
        };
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
        let identity = |relu| Dense {
            d_in: 2,
            d_out: 2,
            weight: vec![1.0, 0.0, 0.0, 1.0],
            bias: vec![1.0, -10.0],
            relu,
        };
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
