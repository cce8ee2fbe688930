//! int8 matrix products for the CPU inference path: `u8` activations times `i8` weights summed
//! exactly in `i32`, on AVX-512 VNNI (`vpdpbusd`), AVX2 (`vpmaddubsw` then `vpmaddwd`) or in
//! portable code, chosen at run time; every form gives the same integers.
//!
//! AVX2's `vpmaddubsw` adds two `u8 × i8` products into an `i16` with saturation. Activations
//! are therefore quantised to 7 bits (0..=127) on every CPU: two products then reach at most
//! 2 · 127 · 127 = 32,258, under `i16::MAX`, so nothing saturates and the AVX2, VNNI and portable
//! sums agree bit for bit (a tested property), at the cost of one bit of activation precision.

/// Largest quantised activation: 7 bits, so AVX2's pairwise `i16` sums cannot saturate.
pub const ACT_MAX: u8 = 127;
/// Largest weight magnitude (symmetric, so -128 is never used).
pub const WEIGHT_MAX: i8 = 127;
/// k-depth of one packed group: four `u8 × i8` products per `i32` lane.
const K_GROUP: usize = 4;
/// Output columns of one packed panel: one AVX-512 vector of `i32`.
const PANEL: usize = 16;

/// A layer's weight `[d_in, d_out]` quantised per output channel (symmetric, scale = max |w| /
/// 127) and packed in panels of 16 columns, each k-group of 4 inputs contiguous per column, the
/// layout `vpdpbusd` reads: `panels[p][g][c][j]` = weight of input `4g + j`, column `16p + c`.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantWeight {
    pub d_in: usize,
    pub d_out: usize,
    /// d_in rounded up to a whole k-group.
    k_padded: usize,
    packed: Vec<i8>,
    /// Per output column: the real weight is `scale[c] * q`.
    pub scale: Vec<f32>,
    /// Per output column: the sum of its quantised weights, for an activation zero point.
    pub column_sum: Vec<i32>,
}

impl QuantWeight {
    /// Quantises row-major `weight` (`[d_in, d_out]`, as burn's `Linear` stores it).
    pub fn new(weight: &[f32], d_in: usize, d_out: usize) -> Self {
        assert_eq!(weight.len(), d_in * d_out, "weight is d_in x d_out");
        let scale: Vec<f32> = (0..d_out)
            .map(|c| {
                let max = (0..d_in)
                    .map(|k| weight[k * d_out + c].abs())
                    .fold(0.0f32, f32::max);
                if max > 0.0 {
                    max / WEIGHT_MAX as f32
                } else {
                    1.0
                }
            })
            .collect();
        let q = |k: usize, c: usize| -> i8 {
            if k >= d_in || c >= d_out {
                return 0;
            }
            let v = (weight[k * d_out + c] / scale[c]).round();
            v.clamp(-(WEIGHT_MAX as f32), WEIGHT_MAX as f32) as i8
        };
        let k_padded = d_in.div_ceil(K_GROUP) * K_GROUP;
        let panels = d_out.div_ceil(PANEL);
        let mut packed = Vec::with_capacity(panels * k_padded * PANEL);
        for p in 0..panels {
            for g in 0..k_padded / K_GROUP {
                for c in 0..PANEL {
                    for j in 0..K_GROUP {
                        packed.push(q(g * K_GROUP + j, p * PANEL + c));
                    }
                }
            }
        }
        let column_sum = (0..d_out)
            .map(|c| (0..d_in).map(|k| q(k, c) as i32).sum())
            .collect();
        Self {
            d_in,
            d_out,
            k_padded,
            packed,
            scale,
            column_sum,
        }
    }

    /// The quantised weight of input `k`, column `c`.
    pub fn at(&self, k: usize, c: usize) -> i8 {
        let (p, c) = (c / PANEL, c % PANEL);
        let (g, j) = (k / K_GROUP, k % K_GROUP);
        self.packed[((p * (self.k_padded / K_GROUP) + g) * PANEL + c) * K_GROUP + j]
    }

    /// Bytes a row of activations takes, padded to whole k-groups.
    pub fn row_bytes(&self) -> usize {
        self.k_padded
    }
}

/// How a layer's input is quantised: `q = clamp(round(x / step) + zero, 0, 127)`, with the zero
/// point from the calibrated sign of the inputs and each row's own step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActQuant {
    pub zero: u8,
}

impl ActQuant {
    /// For inputs calibrated to be at least `min`: all of 0..=127 for a non-negative input
    /// (after a ReLU, zero point 0), the zero point in the middle for a signed one.
    pub fn for_lowest(min: f32) -> Self {
        let zero = if min >= 0.0 { 0 } else { ACT_MAX / 2 + 1 };
        Self { zero }
    }

    /// Quantises `rows` rows of `d_in` floats into rows of `row_bytes` (zero padded), each row
    /// on a step of its own (its largest magnitude over the 7 bits, or over 6 bits and a sign
    /// where the calibrated inputs are signed), returned one a row. A per-tensor step from the
    /// calibrated range moved most of the shipped model's proposals by over 2 cm even with one
    /// layer in int8: a point's activations span a small part of the layer's range.
    pub fn quantize(
        &self,
        x: &[f32],
        rows: usize,
        d_in: usize,
        row_bytes: usize,
        out: &mut Vec<u8>,
        steps: &mut Vec<f32>,
    ) {
        assert!(x.len() >= rows * d_in && row_bytes >= d_in);
        out.clear();
        out.resize(rows * row_bytes, 0);
        steps.clear();
        let levels = if self.zero == 0 {
            ACT_MAX as f32
        } else {
            (ACT_MAX - self.zero) as f32
        };
        for (row, q) in x
            .chunks_exact(d_in)
            .take(rows)
            .zip(out.chunks_exact_mut(row_bytes))
        {
            let m = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let step = if m > 0.0 && m.is_finite() {
                m / levels
            } else {
                1.0
            };
            let inv = 1.0 / step;
            for (o, &v) in q.iter_mut().zip(row) {
                let t = (v * inv).round() + self.zero as f32;
                *o = t.clamp(0.0, ACT_MAX as f32) as u8;
            }
            // the padding of a row is the zero point times zero weights: leave it 0
            steps.push(step);
        }
    }
}

/// `out[r][c] = Σ_k a[r][k] · w[k][c]` exactly in `i32`, for `rows` rows of `a` (each
/// `w.row_bytes()` long, values at most [`ACT_MAX`]); `out` is `rows × d_out`.
pub fn product_i32(a: &[u8], rows: usize, w: &QuantWeight, out: &mut [i32]) {
    let rb = w.row_bytes();
    assert!(a.len() >= rows * rb, "a holds rows x row_bytes");
    assert!(out.len() >= rows * w.d_out, "out holds rows x d_out");
    debug_assert!(a[..rows * rb].iter().all(|&v| v <= ACT_MAX));
    #[cfg(target_arch = "x86_64")]
    {
        if crate::kernels::avx512_vnni() {
            // SAFETY: AVX-512F and AVX-512 VNNI are present; the slices were checked above.
            unsafe { product_vnni(a, rows, w, out) };
            return;
        }
        if crate::kernels::avx2() {
            // SAFETY: AVX2 is present; the slices were checked above.
            unsafe { product_avx2(a, rows, w, out) };
            return;
        }
    }
    product_portable(a, rows, w, out);
}

/// Which kernel [`product_i32`] runs here.
pub fn kernel_name() -> &'static str {
    crate::kernels::integer_kernel()
}

/// [`product_i32`] in portable code: the definition the vector forms are tested against.
pub fn product_portable(a: &[u8], rows: usize, w: &QuantWeight, out: &mut [i32]) {
    let rb = w.row_bytes();
    for r in 0..rows {
        let row = &a[r * rb..(r + 1) * rb];
        for c in 0..w.d_out {
            let mut acc = 0i32;
            for (k, &v) in row.iter().enumerate().take(w.d_in) {
                acc += v as i32 * w.at(k, c) as i32;
            }
            out[r * w.d_out + c] = acc;
        }
    }
}

/// [`product_i32`] on AVX-512 VNNI: per row, a panel of 16 columns is one `i32` vector, and each
/// k-group of the row (4 bytes broadcast) adds 64 products in one `vpdpbusd`.
///
/// # Safety
/// The CPU must have AVX-512F and AVX-512 VNNI; `a` and `out` must hold `rows` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn product_vnni(a: &[u8], rows: usize, w: &QuantWeight, out: &mut [i32]) {
    use std::arch::x86_64::*;
    let rb = w.row_bytes();
    let groups = rb / K_GROUP;
    let panels = w.d_out.div_ceil(PANEL);
    for r in 0..rows {
        let row = &a[r * rb..(r + 1) * rb];
        for p in 0..panels {
            let panel = &w.packed[p * groups * PANEL * K_GROUP..(p + 1) * groups * PANEL * K_GROUP];
            let mut acc = _mm512_setzero_si512();
            for g in 0..groups {
                let quad =
                    i32::from_le_bytes(row[g * K_GROUP..(g + 1) * K_GROUP].try_into().unwrap());
                // SAFETY: a 64-byte load inside this panel's slice.
                let b =
                    unsafe { _mm512_loadu_si512(panel.as_ptr().add(g * PANEL * K_GROUP).cast()) };
                acc = _mm512_dpbusd_epi32(acc, _mm512_set1_epi32(quad), b);
            }
            let width = (w.d_out - p * PANEL).min(PANEL);
            let mut lanes = [0i32; PANEL];
            // SAFETY: 64 bytes into a 16-lane array.
            unsafe { _mm512_storeu_si512(lanes.as_mut_ptr().cast(), acc) };
            out[r * w.d_out + p * PANEL..r * w.d_out + p * PANEL + width]
                .copy_from_slice(&lanes[..width]);
        }
    }
}

/// [`product_i32`] on AVX2: a panel is two 8-column halves; a k-group's broadcast bytes times a
/// half's 32 weight bytes give 16 pairwise `i16` sums (`vpmaddubsw`, which 7-bit activations
/// keep from saturating), widened and added in pairs to 8 `i32` (`vpmaddwd` by ones).
///
/// # Safety
/// The CPU must have AVX2; `a` and `out` must hold `rows` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn product_avx2(a: &[u8], rows: usize, w: &QuantWeight, out: &mut [i32]) {
    use std::arch::x86_64::*;
    let rb = w.row_bytes();
    let groups = rb / K_GROUP;
    let panels = w.d_out.div_ceil(PANEL);
    let ones = _mm256_set1_epi16(1);
    for r in 0..rows {
        let row = &a[r * rb..(r + 1) * rb];
        for p in 0..panels {
            let panel = &w.packed[p * groups * PANEL * K_GROUP..(p + 1) * groups * PANEL * K_GROUP];
            let (mut lo, mut hi) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            for g in 0..groups {
                let quad =
                    i32::from_le_bytes(row[g * K_GROUP..(g + 1) * K_GROUP].try_into().unwrap());
                let x = _mm256_set1_epi32(quad);
                let at = panel.as_ptr().wrapping_add(g * PANEL * K_GROUP);
                // SAFETY: two 32-byte loads inside this panel's slice (64 bytes a k-group).
                let (b0, b1) = unsafe {
                    (
                        _mm256_loadu_si256(at.cast()),
                        _mm256_loadu_si256(at.add(32).cast()),
                    )
                };
                lo = _mm256_add_epi32(lo, _mm256_madd_epi16(_mm256_maddubs_epi16(x, b0), ones));
                hi = _mm256_add_epi32(hi, _mm256_madd_epi16(_mm256_maddubs_epi16(x, b1), ones));
            }
            let width = (w.d_out - p * PANEL).min(PANEL);
            let mut lanes = [0i32; PANEL];
            // SAFETY: 2 x 32 bytes into a 16-lane array.
            unsafe {
                _mm256_storeu_si256(lanes.as_mut_ptr().cast(), lo);
                _mm256_storeu_si256(lanes.as_mut_ptr().add(8).cast(), hi);
            }
            out[r * w.d_out + p * PANEL..r * w.d_out + p * PANEL + width]
                .copy_from_slice(&lanes[..width]);
        }
    }
}

/// `x W (+ b, then ReLU)` through int8: `x` quantised by `act`, the product in `i32`, then
/// `y = step[r] · w.scale[c] · (acc - zero · column_sum[c]) (+ bias[c])`, `step[r]` the row's own
/// quantisation step ([`ActQuant::quantize`]).
pub fn dense_int8(
    x: &[f32],
    rows: usize,
    w: &QuantWeight,
    act: &ActQuant,
    bias_relu: Option<(&[f32], bool)>,
    out: &mut [f32],
) {
    INT8_SCRATCH.with_borrow_mut(|(q, acc, steps)| {
        act.quantize(x, rows, w.d_in, w.row_bytes(), q, steps);
        acc.clear();
        acc.resize(rows * w.d_out, 0);
        product_i32(q, rows, w, acc);
        let zero = act.zero as i32;
        for ((o_row, a_row), &step) in out
            .chunks_exact_mut(w.d_out)
            .zip(acc.chunks_exact(w.d_out))
            .zip(steps.iter())
            .take(rows)
        {
            for c in 0..w.d_out {
                let v = step * w.scale[c] * (a_row[c] - zero * w.column_sum[c]) as f32;
                o_row[c] = match bias_relu {
                    Some((bias, true)) => (v + bias[c]).max(0.0),
                    Some((bias, false)) => v + bias[c],
                    None => v,
                };
            }
        }
    });
}

thread_local! {
    /// Each worker's quantised input and `i32` sums, kept across layers so the hot path does not
    /// allocate once they have grown.
    static INT8_SCRATCH: std::cell::RefCell<(Vec<u8>, Vec<i32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

/// A layer's int8 form: its weight quantised and its input's calibrated quantisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Int8Layer {
    pub weight: QuantWeight,
    pub act: ActQuant,
}

/// The range of a layer's inputs seen while calibrating, shared by the threads of a forward
/// (a lock: calibration runs a few forwards, off the serving path).
#[derive(Debug, Default)]
pub struct InputRange(std::sync::Mutex<Option<(f32, f32)>>);

impl PartialEq for InputRange {
    fn eq(&self, other: &Self) -> bool {
        self.range() == other.range()
    }
}

impl InputRange {
    /// Widens the range to hold the finite values of `x`.
    pub fn record(&self, x: &[f32]) {
        let (lo, hi) = x
            .iter()
            .filter(|v| v.is_finite())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if lo > hi {
            return;
        }
        let mut r = self.0.lock().unwrap_or_else(|e| e.into_inner());
        *r = Some(r.map_or((lo, hi), |(a, b)| (a.min(lo), b.max(hi))));
    }

    /// (min, max) seen, if any input was.
    pub fn range(&self) -> Option<(f32, f32)> {
        *self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random_weight(rng: &mut Pcg64Mcg, d_in: usize, d_out: usize) -> Vec<f32> {
        (0..d_in * d_out)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect()
    }

    #[test]
    fn quantised_weights_pack_and_scale_per_column_by_hand() {
        // d_in 2, d_out 2: column 0 max 0.5, column 1 max 2.0
        let w = QuantWeight::new(&[0.5, -2.0, -0.25, 1.0], 2, 2);
        assert_eq!(w.scale, vec![0.5 / 127.0, 2.0 / 127.0]);
        assert_eq!((w.at(0, 0), w.at(1, 0)), (127, -64)); // -0.25 / (0.5/127) = -63.5 -> -64
        assert_eq!((w.at(0, 1), w.at(1, 1)), (-127, 64)); // 1.0 / (2/127) = 63.5 -> 64
        assert_eq!(w.column_sum, vec![63, -63]);
        assert_eq!(w.row_bytes(), 4);
        // a zero column keeps a unit scale and zero weights
        let z = QuantWeight::new(&[0.0, 1.0], 1, 2);
        assert_eq!((z.scale[0], z.at(0, 0)), (1.0, 0));
    }

    #[test]
    fn every_kernel_gives_the_portable_integers_at_the_extremes_and_odd_sizes() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        // ragged panels (d_out 1, 17, 40), ragged k-groups (d_in 1, 6, 131), one to many rows
        for (d_in, d_out, rows) in [(1, 1, 1), (6, 17, 3), (131, 40, 9), (64, 128, 33)] {
            let mut weight = random_weight(&mut rng, d_in, d_out);
            // full-scale weights of both signs in every column: the extremes +-127
            for (c, v) in weight.iter_mut().take(d_out).enumerate() {
                *v = if c % 2 == 0 { 1.0 } else { -1.0 };
            }
            let w = QuantWeight::new(&weight, d_in, d_out);
            let rb = w.row_bytes();
            let mut a = vec![0u8; rows * rb];
            for r in 0..rows {
                for k in 0..d_in {
                    // the first row all 127 (the most a pair can sum), the rest random
                    a[r * rb + k] = if r == 0 {
                        ACT_MAX
                    } else {
                        rng.random_range(0..=ACT_MAX)
                    };
                }
            }
            let mut want = vec![0i32; rows * d_out];
            product_portable(&a, rows, &w, &mut want);
            // by hand for one entry
            if rows > 1 {
                let hand: i32 = (0..d_in)
                    .map(|k| a[rb + k] as i32 * w.at(k, 0) as i32)
                    .sum();
                assert_eq!(want[d_out], hand);
            }
            let mut got = vec![0i32; rows * d_out];
            product_i32(&a, rows, &w, &mut got);
            assert_eq!(got, want, "{} kernel, {d_in}x{d_out}", kernel_name());
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                let mut avx2 = vec![0i32; rows * d_out];
                // SAFETY: AVX2 is present; the slices hold `rows` rows.
                unsafe { product_avx2(&a, rows, &w, &mut avx2) };
                assert_eq!(avx2, want, "avx2, {d_in}x{d_out}");
            }
        }
        if kernel_name() == "portable" {
            crate::require::skip(
                "int8-vector",
                "no AVX2 or VNNI here: only the portable form ran",
            );
        }
    }

    #[test]
    fn the_int8_layer_is_the_f32_layer_within_its_quantisation_steps() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let (d_in, d_out, rows) = (64, 48, 20);
        let weight = random_weight(&mut rng, d_in, d_out);
        let bias: Vec<f32> = (0..d_out).map(|_| rng.random_range(-0.5f32..0.5)).collect();
        for signed in [false, true] {
            let lo = if signed { -3.0 } else { 0.0 };
            let x: Vec<f32> = (0..rows * d_in)
                .map(|_| rng.random_range(lo..3.0f32))
                .collect();
            let w = QuantWeight::new(&weight, d_in, d_out);
            let act = ActQuant::for_lowest(lo);
            assert_eq!(act.zero, if signed { 64 } else { 0 });
            // the largest a row's step can be for inputs within [lo, 3]
            let step = if signed { 3.0 / 63.0 } else { 3.0 / 127.0 };
            let mut got = vec![0.0f32; rows * d_out];
            dense_int8(&x, rows, &w, &act, Some((&bias, false)), &mut got);
            for r in 0..rows {
                for c in 0..d_out {
                    let exact: f32 = (0..d_in)
                        .map(|k| x[r * d_in + k] * weight[k * d_out + c])
                        .sum::<f32>()
                        + bias[c];
                    // each product is off by at most half a step of x times |w| plus half a
                    // step of w times |x|: sum the bounds
                    let bound: f32 = (0..d_in)
                        .map(|k| {
                            0.5 * step * weight[k * d_out + c].abs()
                                + 0.5 * w.scale[c] * (x[r * d_in + k].abs() + 0.5 * step)
                        })
                        .sum();
                    let err = (got[r * d_out + c] - exact).abs();
                    assert!(
                        err <= bound * 1.001 + 1e-5,
                        "row {r} col {c}: {err} over {bound}"
                    );
                }
            }
        }
    }
}
