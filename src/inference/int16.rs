//! 16-bit integer matrix products for the CPU inference path: `i16` activations times `i16`
//! weights summed exactly in `i32`, on AVX-512 VNNI (`vpdpwssd`), AVX2 (`vpmaddwd`, then
//! `vpaddd`) or in portable code, chosen at run time; every form gives the same integers.
//!
//! Why 16 bits and not 8: rounding the shipped model's weights alone to 8 bits (activations
//! exact) left 59% of its proposals on the real scans within 2 cm of f32's; at this module's
//! levels 99.8% stay (docs/performance.md, "Integer products").
//!
//! Exactness: a layer `d_in` deep quantises both sides to at most [`levels`]`(d_in)` in
//! magnitude, so that `d_in` products sum to at most `i32::MAX` in any order. No kernel can
//! overflow or saturate (`vpmaddwd` saturates nothing; its pair sums stay far below `i32`),
//! so the three forms agree bit for bit, a tested property.

use crate::inference::rows::grown;

/// Output columns of one packed panel: one AVX-512 vector of `i32`, two AVX2 vectors.
const PANEL: usize = 16;
/// Inputs multiplied and added into one `i32` lane by one `vpmaddwd` / `vpdpwssd`.
const PAIR: usize = 2;
/// Rows one kernel step keeps in accumulators.
const ROWS: usize = 4;

/// The largest magnitude either side of a `d_in`-deep product is quantised to: `L` with
/// `L² · d_in ≤ i32::MAX` (2,896 for 256 inputs, 11,585 for 16), at most `i16::MAX`.
pub fn levels(d_in: usize) -> i32 {
    let bound = (i32::MAX as f64 / d_in.max(1) as f64).sqrt().floor();
    (bound as i32).min(i16::MAX as i32)
}

/// `v` rounded to the nearest integer, ties to even, for `|v| < 2^22`: the add and subtract of
/// 1.5 · 2^23 round in the FPU's own mode (`f32::round` is a libm call on the baseline x86-64
/// target, which has no `roundss`).
#[inline(always)]
fn round_even(v: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    (v + MAGIC) - MAGIC
}

/// A layer's weight `[d_in, d_out]` quantised per output column (symmetric, scale = max |w| /
/// [`levels`]) and packed in panels of 16 columns, each pair of inputs contiguous per column, the
/// layout `vpmaddwd` and `vpdpwssd` read: `packed[p][g][c][j]` = weight of input `2g + j`, column
/// `16p + c` (zero beyond the layer's inputs and columns).
#[derive(Debug, Clone, PartialEq)]
pub struct QuantWeight16 {
    pub d_in: usize,
    pub d_out: usize,
    /// Quantised magnitude bound of this layer: [`levels`]`(d_in)`.
    pub levels: i32,
    /// d_in rounded up to a whole pair.
    k_padded: usize,
    packed: Vec<i16>,
    /// Per output column: the real weight is `scale[c] * q`.
    pub scale: Vec<f32>,
}

impl QuantWeight16 {
    /// Quantises row-major `weight` (`[d_in, d_out]`, as burn's `Linear` stores it).
    pub fn new(weight: &[f32], d_in: usize, d_out: usize) -> Self {
        assert_eq!(weight.len(), d_in * d_out, "weight is d_in x d_out");
        let levels = levels(d_in);
        let scale: Vec<f32> = (0..d_out)
            .map(|c| {
                let max = (0..d_in)
                    .map(|k| weight[k * d_out + c].abs())
                    .fold(0.0f32, f32::max);
                if max > 0.0 && max.is_finite() {
                    max / levels as f32
                } else {
                    1.0
                }
            })
            .collect();
        let bound = levels as f32;
        let q = |k: usize, c: usize| -> i16 {
            if k >= d_in || c >= d_out {
                return 0;
            }
            round_even(weight[k * d_out + c] / scale[c]).clamp(-bound, bound) as i16
        };
        let k_padded = d_in.div_ceil(PAIR) * PAIR;
        let panels = d_out.div_ceil(PANEL);
        let mut packed = Vec::with_capacity(panels * k_padded * PANEL);
        for p in 0..panels {
            for g in 0..k_padded / PAIR {
                for c in 0..PANEL {
                    for j in 0..PAIR {
                        packed.push(q(g * PAIR + j, p * PANEL + c));
                    }
                }
            }
        }
        Self {
            d_in,
            d_out,
            levels,
            k_padded,
            packed,
            scale,
        }
    }

    /// The quantised weight of input `k`, column `c`.
    pub fn at(&self, k: usize, c: usize) -> i16 {
        let (p, c) = (c / PANEL, c % PANEL);
        let (g, j) = (k / PAIR, k % PAIR);
        self.packed[((p * (self.k_padded / PAIR) + g) * PANEL + c) * PAIR + j]
    }

    /// Values a row of activations takes, padded to a whole pair.
    pub fn row_len(&self) -> usize {
        self.k_padded
    }

    /// `i16` values of one panel.
    fn panel_len(&self) -> usize {
        self.k_padded * PANEL
    }
}

/// Quantises `rows` rows of `d_in` floats into rows of `row_len` `i16` (zero padded), each row
/// on a step of its own, its largest magnitude over `levels`, returned one a row in `steps` (a
/// per-tensor step leaves a point's activations a small part of the layer's range). A row of
/// zeros, or one holding a non-finite value, takes step 1 (the detector checks its input, so
/// the network meets none).
pub fn quantize_rows(
    x: &[f32],
    rows: usize,
    d_in: usize,
    row_len: usize,
    levels: i32,
    out: &mut Vec<i16>,
    steps: &mut Vec<f32>,
) {
    assert!(x.len() >= rows * d_in && row_len >= d_in);
    let out = grown(out, rows * row_len);
    steps.clear();
    for (row, q) in x
        .chunks_exact(d_in)
        .take(rows)
        .zip(out.chunks_exact_mut(row_len))
    {
        steps.push(quantize_row(row, &mut q[..d_in], levels));
        q[d_in..].fill(0);
    }
}

/// One row of [`quantize_rows`], returning its step. The largest magnitude is taken on the
/// bit patterns (an integer maximum, which vectorises; a NaN's bits exceed infinity's). A row
/// of finite values, each within `levels` steps of zero, converts without the saturating
/// cast's checks (which kept the loop scalar); any other row goes through them on step 1, so a
/// NaN becomes 0 and an infinity the bound.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx512bw+avx2+fma",
    "x86_64+avx2+fma"
))]
fn quantize_row(row: &[f32], q: &mut [i16], levels: i32) -> f32 {
    let bits = row
        .iter()
        .fold(0u32, |m, v| m.max(v.to_bits() & 0x7fff_ffff));
    let m = f32::from_bits(bits);
    if !(m > 0.0 && m.is_finite()) {
        for (o, &v) in q.iter_mut().zip(row) {
            *o = (round_even(v) as i32).clamp(-levels, levels) as i16;
        }
        return 1.0;
    }
    let step = m / levels as f32;
    let inv = 1.0 / step;
    for (o, &v) in q.iter_mut().zip(row) {
        let t = round_even(v * inv);
        // SAFETY: |v| <= m, so t is finite and within a step of ±levels, inside i32.
        let t = unsafe { t.to_int_unchecked::<i32>() };
        *o = t.clamp(-levels, levels) as i16;
    }
    step
}

/// `out[r][c] = Σ_k a[r][k] · w[k][c]` exactly in `i32`, for `rows` rows of `a` (each
/// `w.row_len()` long, values at most `w.levels` in magnitude); `out` is `rows × d_out`.
pub fn product_i32(a: &[i16], rows: usize, w: &QuantWeight16, out: &mut [i32]) {
    let rl = w.row_len();
    assert!(a.len() >= rows * rl, "a holds rows x row_len");
    assert!(out.len() >= rows * w.d_out, "out holds rows x d_out");
    debug_assert!(a[..rows * rl].iter().all(|&v| (v as i32).abs() <= w.levels));
    #[cfg(target_arch = "x86_64")]
    {
        if vnni() {
            // SAFETY: AVX-512F and AVX-512 VNNI are present; the slices were checked above.
            unsafe { product_vnni(a, rows, w, out) };
            return;
        }
        if avx2() {
            // SAFETY: AVX2 is present; the slices were checked above.
            unsafe { product_avx2(a, rows, w, out) };
            return;
        }
    }
    product_portable(a, rows, w, out);
}

/// Which kernel [`product_i32`] runs here.
pub fn kernel_name() -> &'static str {
    if vnni() {
        "avx512-vnni"
    } else if avx2() {
        "avx2"
    } else {
        "portable"
    }
}

fn vnni() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        crate::kernels::avx512f() && std::arch::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !crate::kernels::portable_only() && std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`product_i32`] in portable code: the definition the vector forms are tested against.
pub fn product_portable(a: &[i16], rows: usize, w: &QuantWeight16, out: &mut [i32]) {
    let rl = w.row_len();
    for r in 0..rows {
        let row = &a[r * rl..(r + 1) * rl];
        for c in 0..w.d_out {
            let mut acc = 0i32;
            for (k, &v) in row.iter().enumerate().take(w.d_in) {
                acc += v as i32 * w.at(k, c) as i32;
            }
            out[r * w.d_out + c] = acc;
        }
    }
}

/// Copies the leading `d_out - col` (at most 16) lanes of each accumulated row into `out`.
#[inline(always)]
fn store_rows<const R: usize>(
    lanes: &[[i32; PANEL]; R],
    out: &mut [i32],
    d_out: usize,
    r0: usize,
    col: usize,
) {
    if col >= d_out {
        return;
    }
    let width = (d_out - col).min(PANEL);
    for (i, l) in lanes.iter().enumerate() {
        let at = (r0 + i) * d_out + col;
        out[at..at + width].copy_from_slice(&l[..width]);
    }
}

/// [`product_i32`] on AVX-512 VNNI: four rows against two 16-column panels at a time (eight
/// `i32` vectors); each pair of a row, broadcast from memory, adds 32 products to a panel's
/// vector in one `vpdpwssd`.
///
/// # Safety
/// The CPU must have AVX-512F and AVX-512 VNNI; `a` and `out` must hold `rows` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn product_vnni(a: &[i16], rows: usize, w: &QuantWeight16, out: &mut [i32]) {
    let panels = w.d_out.div_ceil(PANEL);
    for p in (0..panels).step_by(2) {
        let two = p + 1 < panels;
        let mut r0 = 0;
        while r0 < rows {
            let n = (rows - r0).min(ROWS);
            // SAFETY: the features are present; rows r0..r0 + n of `a` and panels p (and p + 1
            // where `two`) of the weight exist.
            unsafe {
                match (n, two) {
                    (4, true) => vnni_block::<4, 2>(a, w, r0, p, out),
                    (3, true) => vnni_block::<3, 2>(a, w, r0, p, out),
                    (2, true) => vnni_block::<2, 2>(a, w, r0, p, out),
                    (_, true) => vnni_block::<1, 2>(a, w, r0, p, out),
                    (4, false) => vnni_block::<4, 1>(a, w, r0, p, out),
                    (3, false) => vnni_block::<3, 1>(a, w, r0, p, out),
                    (2, false) => vnni_block::<2, 1>(a, w, r0, p, out),
                    (_, false) => vnni_block::<1, 1>(a, w, r0, p, out),
                }
            }
            r0 += n;
        }
    }
}

/// Rows `r0..r0 + R` against panels `p..p + P` on AVX-512 VNNI, into `out`.
///
/// # Safety
/// As [`product_vnni`]; those rows and panels must exist.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vnni")]
#[inline]
unsafe fn vnni_block<const R: usize, const P: usize>(
    a: &[i16],
    w: &QuantWeight16,
    r0: usize,
    p: usize,
    out: &mut [i32],
) {
    use std::arch::x86_64::*;
    let rl = w.row_len();
    assert!(a.len() >= (r0 + R) * rl && w.packed.len() >= (p + P) * w.panel_len());
    let x = a.as_ptr().wrapping_add(r0 * rl);
    let b = w.packed.as_ptr().wrapping_add(p * w.panel_len());
    let mut acc = [[_mm512_setzero_si512(); P]; R];
    for g in 0..rl / PAIR {
        // SAFETY: the assert above bounds every load: pair g of rows r0..r0 + R, and 64 bytes
        // of pair g in panels p..p + P.
        unsafe {
            let mut wv = [_mm512_setzero_si512(); P];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm512_loadu_si512(b.add(j * w.panel_len() + g * PANEL * PAIR).cast());
            }
            for (i, row) in acc.iter_mut().enumerate() {
                let xv = _mm512_set1_epi32(std::ptr::read_unaligned(
                    x.add(i * rl + g * PAIR).cast::<i32>(),
                ));
                for (v, wj) in row.iter_mut().zip(&wv) {
                    *v = _mm512_dpwssd_epi32(*v, xv, *wj);
                }
            }
        }
    }
    for j in 0..P {
        let mut lanes = [[0i32; PANEL]; R];
        for (l, v) in lanes.iter_mut().zip(&acc) {
            // SAFETY: 64 bytes into a 16-lane array.
            unsafe { _mm512_storeu_si512(l.as_mut_ptr().cast(), v[j]) };
        }
        store_rows(&lanes, out, w.d_out, r0, (p + j) * PANEL);
    }
}

/// [`product_i32`] on AVX2: four rows against a panel's two 8-column halves at a time (eight
/// `i32` vectors); a row's broadcast pair times a half's 16 weights gives 8 pairwise `i32` sums
/// in one `vpmaddwd`, added to the accumulator.
///
/// # Safety
/// The CPU must have AVX2; `a` and `out` must hold `rows` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn product_avx2(a: &[i16], rows: usize, w: &QuantWeight16, out: &mut [i32]) {
    for p in 0..w.d_out.div_ceil(PANEL) {
        let mut r0 = 0;
        while r0 < rows {
            let n = (rows - r0).min(ROWS);
            // SAFETY: AVX2 is present; rows r0..r0 + n of `a` and panel p exist.
            unsafe {
                match n {
                    4 => avx2_block::<4>(a, w, r0, p, out),
                    3 => avx2_block::<3>(a, w, r0, p, out),
                    2 => avx2_block::<2>(a, w, r0, p, out),
                    _ => avx2_block::<1>(a, w, r0, p, out),
                }
            }
            r0 += n;
        }
    }
}

/// Rows `r0..r0 + R` against panel `p` on AVX2, into `out`.
///
/// # Safety
/// As [`product_avx2`]; those rows and the panel must exist.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn avx2_block<const R: usize>(
    a: &[i16],
    w: &QuantWeight16,
    r0: usize,
    p: usize,
    out: &mut [i32],
) {
    use std::arch::x86_64::*;
    let rl = w.row_len();
    assert!(a.len() >= (r0 + R) * rl && w.packed.len() >= (p + 1) * w.panel_len());
    let x = a.as_ptr().wrapping_add(r0 * rl);
    let b = w.packed.as_ptr().wrapping_add(p * w.panel_len());
    let mut acc = [[_mm256_setzero_si256(); 2]; R];
    for g in 0..rl / PAIR {
        // SAFETY: the assert above bounds every load: pair g of rows r0..r0 + R, and the 64
        // bytes of pair g in panel p.
        unsafe {
            let at = b.add(g * PANEL * PAIR);
            let (b0, b1) = (
                _mm256_loadu_si256(at.cast()),
                _mm256_loadu_si256(at.add(PANEL).cast()),
            );
            for (i, [lo, hi]) in acc.iter_mut().enumerate() {
                let xv = _mm256_set1_epi32(std::ptr::read_unaligned(
                    x.add(i * rl + g * PAIR).cast::<i32>(),
                ));
                *lo = _mm256_add_epi32(*lo, _mm256_madd_epi16(xv, b0));
                *hi = _mm256_add_epi32(*hi, _mm256_madd_epi16(xv, b1));
            }
        }
    }
    let mut lanes = [[0i32; PANEL]; R];
    for (l, [lo, hi]) in lanes.iter_mut().zip(&acc) {
        // SAFETY: 2 x 32 bytes into a 16-lane array.
        unsafe {
            _mm256_storeu_si256(l.as_mut_ptr().cast(), *lo);
            _mm256_storeu_si256(l.as_mut_ptr().add(8).cast(), *hi);
        }
    }
    store_rows(&lanes, out, w.d_out, r0, p * PANEL);
}

/// `x W (+ b, then ReLU)` through 16-bit integers: `x` quantised a row at a time
/// ([`quantize_rows`]), the product in `i32`, then `y = (step[r] · w.scale[c]) · acc (+ b[c])`.
pub fn dense_int16(
    x: &[f32],
    rows: usize,
    w: &QuantWeight16,
    bias_relu: Option<(&[f32], bool)>,
    out: &mut [f32],
) {
    INT16_SCRATCH.with_borrow_mut(|(q, acc, steps)| {
        quantize_rows(x, rows, w.d_in, w.row_len(), w.levels, q, steps);
        let acc = grown(acc, rows * w.d_out);
        product_i32(q, rows, w, acc);
        dequantize(acc, steps, &w.scale, bias_relu, &mut out[..rows * w.d_out]);
    });
}

/// The f32 rows of [`dense_int16`] from the `i32` sums, in one pass.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn dequantize(
    acc: &[i32],
    steps: &[f32],
    scale: &[f32],
    bias_relu: Option<(&[f32], bool)>,
    out: &mut [f32],
) {
    let d_out = scale.len();
    for ((o, a), &step) in out
        .chunks_exact_mut(d_out)
        .zip(acc.chunks_exact(d_out))
        .zip(steps)
    {
        let s = o.iter_mut().zip(a).zip(scale);
        match bias_relu {
            Some((bias, true)) => s
                .zip(bias)
                .for_each(|(((o, &a), &sc), b)| *o = ((step * sc) * a as f32 + b).max(0.0)),
            Some((bias, false)) => s
                .zip(bias)
                .for_each(|(((o, &a), &sc), b)| *o = (step * sc) * a as f32 + b),
            None => s.for_each(|((o, &a), &sc)| *o = (step * sc) * a as f32),
        }
    }
}

thread_local! {
    /// Each worker's quantised input, `i32` sums and row steps, kept across layers so the hot
    /// path does not allocate once they have grown.
    static INT16_SCRATCH: std::cell::RefCell<(Vec<i16>, Vec<i32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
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
    fn levels_keep_a_full_scale_product_inside_i32() {
        assert_eq!(levels(1), i16::MAX as i32);
        assert_eq!(levels(16), 11_585);
        assert_eq!(levels(256), 2_896);
        for d_in in [1usize, 2, 3, 16, 17, 100, 256, 384, 512, 1024, 4096] {
            let l = levels(d_in) as i64;
            assert!(l * l * d_in as i64 <= i32::MAX as i64, "{d_in}");
            // and not needlessly coarse: one more level would overflow (or hit i16's end)
            assert!(l == i16::MAX as i64 || (l + 1) * (l + 1) * d_in as i64 > i32::MAX as i64);
        }
    }

    #[test]
    fn quantised_weights_pack_and_scale_per_column_by_hand() {
        // d_in 2 (levels 32,767), d_out 2: column 0 max 0.5, column 1 max 2.0
        let w = QuantWeight16::new(&[0.5, -2.0, -0.2, 0.6], 2, 2);
        let l = 32_767.0f32;
        assert_eq!(w.scale, vec![0.5 / l, 2.0 / l]);
        // -0.2 / (0.5 / 32767) = -13106.8 -> -13107; 0.6 / (2 / 32767) = 9830.1 -> 9830
        assert_eq!((w.at(0, 0), w.at(1, 0)), (32_767, -13_107));
        assert_eq!((w.at(0, 1), w.at(1, 1)), (-32_767, 9_830));
        assert_eq!(w.row_len(), 2);
        // a zero column keeps a unit scale and zero weights; an odd depth pads a zero
        let z = QuantWeight16::new(&[0.0, 1.0, 0.0, 3.0, 0.0, -1.0], 3, 2);
        assert_eq!((z.scale[0], z.at(0, 0), z.at(2, 0)), (1.0, 0, 0));
        assert_eq!(z.row_len(), 4);
        assert_eq!(z.at(3, 1), 0);
    }

    #[test]
    fn rows_quantise_on_their_own_steps_by_hand() {
        let (mut q, mut steps) = (Vec::new(), Vec::new());
        // levels 128 for the test's sake, so the steps are exact: row 0 max 2 (step 1/64), row 1
        // zeros, row 2 max 0.5 (step 1/256)
        let x = [
            2.0,
            -1.0,
            1.0 / 128.0,
            0.0,
            0.0,
            0.0,
            0.5,
            0.25,
            -3.0 / 512.0,
        ];
        quantize_rows(&x, 3, 3, 4, 128, &mut q, &mut steps);
        assert_eq!(steps, vec![1.0 / 64.0, 1.0, 1.0 / 256.0]);
        // 1/128 is half a step: ties to even (0); -3/512 is -1.5 steps (-2)
        assert_eq!(q, vec![128, -64, 0, 0, 0, 0, 0, 0, 128, 64, -2, 0]);
        // a non-finite row keeps step 1, its NaN becomes 0 and the infinity the bound
        quantize_rows(
            &[f32::NAN, f32::INFINITY, 1.0],
            1,
            3,
            4,
            128,
            &mut q,
            &mut steps,
        );
        assert_eq!((steps[0], &q[..4]), (1.0, &[0, 128, 1, 0][..]));
    }

    #[test]
    fn every_kernel_gives_the_portable_integers_at_the_extremes_and_odd_sizes() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        // ragged panels (d_out 1, 17, 40), odd depths (1, 7, 131), row counts that leave every
        // remainder of the four-row step, and a deep layer at full scale
        for (d_in, d_out, rows) in [
            (1, 1, 1),
            (7, 17, 3),
            (131, 40, 9),
            (64, 128, 33),
            (512, 16, 6),
            (256, 48, 4),
        ] {
            let mut weight = random_weight(&mut rng, d_in, d_out);
            // full-scale weights of both signs in every column
            for (c, v) in weight.iter_mut().take(d_out).enumerate() {
                *v = if c % 2 == 0 { 1.0 } else { -1.0 };
            }
            let w = QuantWeight16::new(&weight, d_in, d_out);
            let (rl, l) = (w.row_len(), w.levels);
            let mut a = vec![0i16; rows * rl];
            for r in 0..rows {
                for k in 0..d_in {
                    // the first row all +L, the second all -L (the largest sums, against
                    // full-scale weights), the rest random
                    a[r * rl + k] = match r {
                        0 => l as i16,
                        1 => -l as i16,
                        _ => rng.random_range(-l..=l) as i16,
                    };
                }
            }
            // every weight at full scale in column 0: the sum reaches -L^2 d_in exactly
            let full = QuantWeight16::new(&vec![-1.0; d_in * d_out], d_in, d_out);
            for w in [&w, &full] {
                let mut want = vec![0i32; rows * d_out];
                product_portable(&a, rows, w, &mut want);
                if w == &full {
                    assert_eq!(want[0] as i64, -(l as i64) * l as i64 * d_in as i64);
                }
                // by hand for one entry
                let hand: i32 = (0..d_in)
                    .map(|k| a[(rows - 1) * rl + k] as i32 * w.at(k, d_out - 1) as i32)
                    .sum();
                assert_eq!(want[rows * d_out - 1], hand);
                let mut got = vec![0i32; rows * d_out];
                product_i32(&a, rows, w, &mut got);
                assert_eq!(got, want, "{} kernel, {d_in}x{d_out}", kernel_name());
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    let mut avx2 = vec![0i32; rows * d_out];
                    // SAFETY: AVX2 is present; the slices hold `rows` rows.
                    unsafe { product_avx2(&a, rows, w, &mut avx2) };
                    assert_eq!(avx2, want, "avx2, {d_in}x{d_out}");
                }
            }
        }
        if kernel_name() == "portable" {
            crate::require::skip(
                "int16-vector",
                "no AVX2 or VNNI here: only the portable form ran",
            );
        }
    }

    #[test]
    fn the_int16_layer_is_the_f32_layer_within_its_quantisation_steps() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let (d_in, d_out, rows) = (64, 48, 21);
        let weight = random_weight(&mut rng, d_in, d_out);
        let bias: Vec<f32> = (0..d_out).map(|_| rng.random_range(-0.5f32..0.5)).collect();
        let w = QuantWeight16::new(&weight, d_in, d_out);
        let x: Vec<f32> = (0..rows * d_in)
            .map(|_| rng.random_range(-3.0f32..3.0))
            .collect();
        for relu in [false, true] {
            let mut got = vec![0.0f32; rows * d_out];
            dense_int16(&x, rows, &w, Some((&bias, relu)), &mut got);
            let mut worst = 0.0f32;
            for r in 0..rows {
                let row = &x[r * d_in..(r + 1) * d_in];
                let step = row.iter().fold(0.0f32, |m, v| m.max(v.abs())) / w.levels as f32;
                for c in 0..d_out {
                    let exact: f32 = (0..d_in)
                        .map(|k| row[k] * weight[k * d_out + c])
                        .sum::<f32>()
                        + bias[c];
                    let exact = if relu { exact.max(0.0) } else { exact };
                    // each product is off by at most half a step of x times |w| plus half a
                    // step of w times |x| (and the two halves' product): sum the bounds
                    let bound: f32 = (0..d_in)
                        .map(|k| {
                            0.5 * step * weight[k * d_out + c].abs()
                                + 0.5 * w.scale[c] * (row[k].abs() + 0.5 * step)
                        })
                        .sum();
                    let err = (got[r * d_out + c] - exact).abs();
                    assert!(
                        err <= bound * 1.001 + 1e-5,
                        "row {r} col {c}: {err} over {bound}"
                    );
                    worst = worst.max(err / bound.max(1e-12));
                }
            }
            // the bound is not vacuous: the worst error uses a real part of it
            assert!(worst > 0.01, "worst {worst}");
        }
    }
}
