use burn::tensor::IndexingUpdateOp;
use burn::tensor::{Int, Tensor};

/// Per-segment max over rows: `out[s] = max { x[r] : seg[r] = s }`, for `segments` segments,
/// every one of which must be non-empty.
///
/// The values come from a scatter-max, whose own backward is wrong in burn 0.22 (it feeds every
/// row). So the differentiable result is rebuilt as the mean of the rows that attain the max,
/// with the argmax mask detached: equal forward values, gradient only to the maxima.
pub fn segment_max(x: Tensor<2>, seg: &Tensor<1, Int>, segments: usize) -> Tensor<2> {
    let [_, c] = x.dims();
    let device = x.device();
    let max = Tensor::<2>::full([segments, c], f32::NEG_INFINITY, &device).select_assign(
        0,
        seg.clone(),
        x.clone().detach(),
        IndexingUpdateOp::Max,
    );
    // A cluster with no rows stays -inf; zero it so it cannot poison later layers.
    let max = max
        .clone()
        .mask_fill(max.equal_elem(f32::NEG_INFINITY), 0.0);
    if !device.is_autodiff() {
        return max;
    }
    let at_max = x.clone().detach().equal(max.select(0, seg.clone())).float();
    let zeros = Tensor::<2>::zeros([segments, c], &device);
    let sum =
        zeros
            .clone()
            .select_assign(0, seg.clone(), x * at_max.clone(), IndexingUpdateOp::Add);
    let count = zeros.select_assign(0, seg.clone(), at_max, IndexingUpdateOp::Add);
    sum / count.clamp_min(1.0)
}
