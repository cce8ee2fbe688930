//! What the f32 and the tile kernels share on a block of rows: the grow-only buffers that keep
//! the hot path from allocating, and the bias and ReLU pass that follows a product.

/// The first `n` elements of a reused buffer that only ever grows, so it is not filled again
/// before its user overwrites it.
pub(crate) fn grown<T: Clone + Default>(buffer: &mut Vec<T>, n: usize) -> &mut [T] {
    if buffer.len() < n {
        buffer.resize(n, T::default());
    }
    &mut buffer[..n]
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
