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
//! overflow (`vpmaddwd` wraps only a pair of -32,768 squares, which the levels exclude), so the
//! three forms agree bit for bit, a tested property.

use crate::inference::rows::grown;

/// Output columns of one packed panel: one AVX-512 vector of `i32`, two AVX2 vectors.
const PANEL: usize = 16;
/// Inputs multiplied and added into one `i32` lane by one `vpmaddwd` / `vpdpwssd`.
const PAIR: usize = 2;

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
    steps.resize(rows, 0.0);
    quantize_each(&x[..rows * d_in], d_in, row_len, levels, out, steps);
}

/// The rows of [`quantize_rows`], compiled for the wider vectors once for all rows (a
/// dispatch a row cost as much as a short row's work).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx512bw+avx2+fma",
    "x86_64+avx2+fma"
))]
fn quantize_each(
    x: &[f32],
    d_in: usize,
    row_len: usize,
    levels: i32,
    out: &mut [i16],
    steps: &mut [f32],
) {
    for ((row, q), step) in x
        .chunks_exact(d_in)
        .zip(out.chunks_exact_mut(row_len))
        .zip(steps.iter_mut())
    {
        *step = quantize_row(row, &mut q[..d_in], levels);
        if row_len > d_in {
            q[d_in..].fill(0);
        }
    }
}

/// One row of [`quantize_rows`], returning its step. The largest magnitude is taken on the
/// bit patterns (an integer maximum, which vectorises; a NaN's bits exceed infinity's). A row
/// of finite values, each within `levels` steps of zero, converts without the saturating
/// cast's checks (which kept the loop scalar); any other row goes through them on step 1, so a
/// NaN becomes 0 and an infinity the bound.
#[inline(always)]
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

/// Where a kernel's sums go: into `i32` rows as they are, or dequantised into f32 rows while
/// they are in registers (`y = (step[r] · scale[c]) · acc (+ b[c])`, then ReLU where asked), so
/// the sums never make a round trip through memory.
pub enum Sink<'a> {
    Sums(&'a mut [i32]),
    Dequantised {
        out: &'a mut [f32],
        steps: &'a [f32],
        scale: &'a [f32],
        bias_relu: Option<(&'a [f32], bool)>,
    },
}

impl Sink<'_> {
    /// Writes the sums `lanes` of rows `r0..` at columns `col..` (up to 16, as the layer has).
    #[inline(always)]
    fn put(&mut self, lanes: &[[i32; PANEL]], d_out: usize, r0: usize, col: usize) {
        debug_assert!(col < d_out, "a panel inside the layer");
        let width = (d_out - col).min(PANEL);
        for (i, l) in lanes.iter().enumerate() {
            let at = (r0 + i) * d_out + col;
            match self {
                Sink::Sums(out) => out[at..at + width].copy_from_slice(&l[..width]),
                Sink::Dequantised {
                    out,
                    steps,
                    scale,
                    bias_relu,
                } => {
                    let (o, sc) = (&mut out[at..at + width], &scale[col..col + width]);
                    dequantize_row(&l[..width], steps[r0 + i], sc, *bias_relu, col, o);
                }
            }
        }
    }
}

/// One row's `y = (step · scale[c]) · acc (+ b[c])`, then ReLU where asked, for columns from
/// `col`: the one formula every kernel and [`dequantize`] use, so all give the same bits.
#[inline(always)]
fn dequantize_row(
    acc: &[i32],
    step: f32,
    scale: &[f32],
    bias_relu: Option<(&[f32], bool)>,
    col: usize,
    out: &mut [f32],
) {
    let s = out.iter_mut().zip(acc).zip(scale);
    match bias_relu {
        Some((bias, relu)) => {
            for (((o, &a), &sc), &b) in s.zip(&bias[col..]) {
                let v = (step * sc) * a as f32 + b;
                *o = if relu { v.max(0.0) } else { v };
            }
        }
        None => s.for_each(|((o, &a), &sc)| *o = (step * sc) * a as f32),
    }
}

/// `out[r][c] = Σ_k a[r][k] · w[k][c]` exactly in `i32`, for `rows` rows of `a` (each
/// `w.row_len()` long, values at most `w.levels` in magnitude); `out` is `rows × d_out`.
pub fn product_i32(a: &[i16], rows: usize, w: &QuantWeight16, out: &mut [i32]) {
    product_into(a, rows, w, &mut Sink::Sums(out));
}

/// The product of [`product_i32`] into `sink`, on the fastest kernel here.
pub fn product_into(a: &[i16], rows: usize, w: &QuantWeight16, sink: &mut Sink) {
    let rl = w.row_len();
    assert!(a.len() >= rows * rl, "a holds rows x row_len");
    match sink {
        Sink::Sums(out) => assert!(out.len() >= rows * w.d_out, "out holds rows x d_out"),
        Sink::Dequantised {
            out,
            steps,
            scale,
            bias_relu,
        } => {
            assert!(out.len() >= rows * w.d_out && steps.len() >= rows);
            assert_eq!(scale.len(), w.d_out);
            assert!(bias_relu.is_none_or(|(b, _)| b.len() == w.d_out));
        }
    }
    debug_assert!(a[..rows * rl].iter().all(|&v| (v as i32).abs() <= w.levels));
    #[cfg(target_arch = "x86_64")]
    {
        if crate::kernels::avx512_vnni() {
            // SAFETY: AVX-512F and AVX-512 VNNI are present; the slices were checked above.
            unsafe { product_vnni(a, rows, w, sink) };
            return;
        }
        if crate::kernels::avx2() {
            // SAFETY: AVX2 is present; the slices were checked above.
            unsafe { product_avx2(a, rows, w, sink) };
            return;
        }
    }
    product_portable_into(a, rows, w, sink);
}

/// Which kernel [`product_i32`] runs here.
pub fn kernel_name() -> &'static str {
    crate::kernels::integer_kernel()
}

/// [`product_i32`] in portable code: the definition the vector forms are tested against.
pub fn product_portable(a: &[i16], rows: usize, w: &QuantWeight16, out: &mut [i32]) {
    let rl = w.row_len();
    for r in 0..rows {
        for c in 0..w.d_out {
            out[r * w.d_out + c] = dot(&a[r * rl..(r + 1) * rl], w, c);
        }
    }
}

/// Row `row` of activations times column `c` of the weight, in `i32`.
fn dot(row: &[i16], w: &QuantWeight16, c: usize) -> i32 {
    row.iter()
        .take(w.d_in)
        .enumerate()
        .map(|(k, &v)| v as i32 * w.at(k, c) as i32)
        .sum()
}

/// [`product_portable`] into `sink`, a panel of a row at a time.
fn product_portable_into(a: &[i16], rows: usize, w: &QuantWeight16, sink: &mut Sink) {
    let rl = w.row_len();
    for r in 0..rows {
        let row = &a[r * rl..(r + 1) * rl];
        for col in (0..w.d_out).step_by(PANEL) {
            let mut lanes = [[0i32; PANEL]];
            for (c, l) in (col..w.d_out.min(col + PANEL)).zip(&mut lanes[0]) {
                *l = dot(row, w, c);
            }
            sink.put(&lanes, w.d_out, r, col);
        }
    }
}

/// Rows one kernel step keeps in accumulators against two panels on AVX-512 (12 of its 32
/// vector registers; four against four panels) and against one panel's two halves on AVX2 (12
/// of its 16).
const BLOCK_ROWS: usize = 6;

/// [`product_into`] on AVX-512 VNNI: four rows against four 16-column panels, or six against
/// two (sixteen or twelve `i32` vectors); each pair of a row, broadcast from memory, adds 32
/// products to a panel's vector in one `vpdpwssd`.
///
/// # Safety
/// The CPU must have AVX-512F and AVX-512 VNNI; `a` and the sink must hold `rows` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn product_vnni(a: &[i16], rows: usize, w: &QuantWeight16, sink: &mut Sink) {
    let panels = w.d_out.div_ceil(PANEL);
    let mut p = 0;
    while p < panels {
        // SAFETY: the features are present; panels p.. of the weight exist as many as taken.
        unsafe {
            p += match panels - p {
                4.. => vnni_rows::<4>(a, rows, w, p, sink),
                2 | 3 => vnni_rows::<2>(a, rows, w, p, sink),
                _ => vnni_rows::<1>(a, rows, w, p, sink),
            };
        }
    }
}

/// Every row against panels `p..p + P`, in blocks of as many rows as leave room in the
/// registers (four for four panels, else six); returns P.
///
/// # Safety
/// As [`product_vnni`]; those panels must exist.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vnni")]
#[inline]
unsafe fn vnni_rows<const P: usize>(
    a: &[i16],
    rows: usize,
    w: &QuantWeight16,
    p: usize,
    sink: &mut Sink,
) -> usize {
    let block = if P >= 4 { 4 } else { BLOCK_ROWS };
    let mut r0 = 0;
    while r0 < rows {
        let n = (rows - r0).min(block);
        // SAFETY: rows r0..r0 + n of `a` and panels p..p + P exist.
        unsafe {
            match n {
                6 => vnni_block::<6, P>(a, w, r0, p, sink),
                5 => vnni_block::<5, P>(a, w, r0, p, sink),
                4 => vnni_block::<4, P>(a, w, r0, p, sink),
                3 => vnni_block::<3, P>(a, w, r0, p, sink),
                2 => vnni_block::<2, P>(a, w, r0, p, sink),
                _ => vnni_block::<1, P>(a, w, r0, p, sink),
            }
        }
        r0 += n;
    }
    P
}

/// Rows `r0..r0 + R` against panels `p..p + P` on AVX-512 VNNI, into `sink`.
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
    sink: &mut Sink,
) {
    use std::arch::x86_64::*;
    let rl = w.row_len();
    assert!(a.len() >= (r0 + R) * rl && w.packed.len() >= (p + P) * w.panel_len());
    let x = a.as_ptr().wrapping_add(r0 * rl);
    let b = w.packed.as_ptr().wrapping_add(p * w.panel_len());
    let mut acc = [[_mm512_setzero_si512(); P]; R];
    // each row as pairs (one i32 a pair), and each panel as 16 pairs of 32-bit lanes a step
    let rows: [*const i32; R] = std::array::from_fn(|i| x.wrapping_add(i * rl).cast::<i32>());
    let panel = w.panel_len() / PAIR;
    let b = b.cast::<i32>();
    for g in 0..rl / PAIR {
        // SAFETY: the assert above bounds every load: pair g of rows r0..r0 + R, and 64 bytes
        // of pair g in panels p..p + P.
        unsafe {
            let wv: [__m512i; P] =
                std::array::from_fn(|j| _mm512_loadu_si512(b.add(j * panel + g * PANEL).cast()));
            for (row, &ptr) in acc.iter_mut().zip(&rows) {
                let xv = _mm512_set1_epi32(std::ptr::read_unaligned(ptr.add(g)));
                for (v, wj) in row.iter_mut().zip(&wv) {
                    *v = _mm512_dpwssd_epi32(*v, xv, *wj);
                }
            }
        }
    }
    for j in 0..P {
        let col = (p + j) * PANEL;
        if let Sink::Dequantised {
            out,
            steps,
            scale,
            bias_relu,
        } = sink
        {
            // Dequantised in registers, the lanes past the layer's columns masked off: the
            // scalar epilogue took longer than the product on layers 32 inputs deep.
            let width = (w.d_out - col).min(PANEL);
            let mask: __mmask16 = ((1u32 << width) - 1) as __mmask16;
            assert!(out.len() >= (r0 + R) * w.d_out && steps.len() >= r0 + R);
            // SAFETY: the masked loads and stores touch columns col..col + width of scale,
            // bias and rows r0..r0 + R of `out`, all inside them (asserted above and by
            // `product_into`).
            unsafe {
                let sc = _mm512_maskz_loadu_ps(mask, scale.as_ptr().add(col));
                let bias = bias_relu
                    .map(|(b, relu)| (_mm512_maskz_loadu_ps(mask, b.as_ptr().add(col)), relu));
                for (i, v) in acc.iter().enumerate() {
                    let k = _mm512_mul_ps(_mm512_set1_ps(steps[r0 + i]), sc);
                    let mut y = _mm512_mul_ps(k, _mm512_cvtepi32_ps(v[j]));
                    if let Some((b, relu)) = bias {
                        y = _mm512_add_ps(y, b);
                        if relu {
                            y = _mm512_max_ps(y, _mm512_setzero_ps());
                        }
                    }
                    _mm512_mask_storeu_ps(out.as_mut_ptr().add((r0 + i) * w.d_out + col), mask, y);
                }
            }
            continue;
        }
        let mut lanes = [[0i32; PANEL]; R];
        for (l, v) in lanes.iter_mut().zip(&acc) {
            // SAFETY: 64 bytes into a 16-lane array.
            unsafe { _mm512_storeu_si512(l.as_mut_ptr().cast(), v[j]) };
        }
        sink.put(&lanes, w.d_out, r0, col);
    }
}

/// [`product_into`] on AVX2: six rows against a panel's two 8-column halves at a time (twelve
/// `i32` vectors); a row's broadcast pair times a half's 16 weights gives 8 pairwise `i32` sums
/// in one `vpmaddwd`, added to the accumulator.
///
/// # Safety
/// The CPU must have AVX2; `a` and the sink must hold `rows` rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn product_avx2(a: &[i16], rows: usize, w: &QuantWeight16, sink: &mut Sink) {
    for p in 0..w.d_out.div_ceil(PANEL) {
        let mut r0 = 0;
        while r0 < rows {
            let n = (rows - r0).min(BLOCK_ROWS);
            // SAFETY: AVX2 is present; rows r0..r0 + n of `a` and panel p exist.
            unsafe {
                match n {
                    6 => avx2_block::<6>(a, w, r0, p, sink),
                    5 => avx2_block::<5>(a, w, r0, p, sink),
                    4 => avx2_block::<4>(a, w, r0, p, sink),
                    3 => avx2_block::<3>(a, w, r0, p, sink),
                    2 => avx2_block::<2>(a, w, r0, p, sink),
                    _ => avx2_block::<1>(a, w, r0, p, sink),
                }
            }
            r0 += n;
        }
    }
}

/// Rows `r0..r0 + R` against panel `p` on AVX2, into `sink`.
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
    sink: &mut Sink,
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
    let col = p * PANEL;
    if let Sink::Dequantised {
        out,
        steps,
        scale,
        bias_relu,
    } = sink
        && col + PANEL <= w.d_out
    {
        // A whole panel dequantised in registers (a part panel takes the lanes below).
        assert!(out.len() >= (r0 + R) * w.d_out && steps.len() >= r0 + R);
        // SAFETY: columns col..col + 16 of scale, bias and rows r0..r0 + R of `out` exist
        // (asserted above and by `product_into`).
        unsafe {
            let sc = [0, 8].map(|h| _mm256_loadu_ps(scale.as_ptr().add(col + h)));
            let bias = bias_relu.map(|(b, relu)| {
                (
                    [0, 8].map(|h| _mm256_loadu_ps(b.as_ptr().add(col + h))),
                    relu,
                )
            });
            for (i, halves) in acc.iter().enumerate() {
                let step = _mm256_set1_ps(steps[r0 + i]);
                for (h, v) in halves.iter().enumerate() {
                    let mut y = _mm256_mul_ps(_mm256_mul_ps(step, sc[h]), _mm256_cvtepi32_ps(*v));
                    if let Some((b, relu)) = bias {
                        y = _mm256_add_ps(y, b[h]);
                        if relu {
                            y = _mm256_max_ps(y, _mm256_setzero_ps());
                        }
                    }
                    _mm256_storeu_ps(out.as_mut_ptr().add((r0 + i) * w.d_out + col + 8 * h), y);
                }
            }
        }
        return;
    }
    let mut lanes = [[0i32; PANEL]; R];
    for (l, [lo, hi]) in lanes.iter_mut().zip(&acc) {
        // SAFETY: 2 x 32 bytes into a 16-lane array.
        unsafe {
            _mm256_storeu_si256(l.as_mut_ptr().cast(), *lo);
            _mm256_storeu_si256(l.as_mut_ptr().add(8).cast(), *hi);
        }
    }
    sink.put(&lanes, w.d_out, r0, col);
}

/// `x W (+ b, then ReLU)` through 16-bit integers: `x` quantised a row at a time
/// ([`quantize_rows`]), the product in `i32` dequantised as it leaves the registers
/// ([`Sink::Dequantised`]).
pub fn dense_int16(
    x: &[f32],
    rows: usize,
    w: &QuantWeight16,
    bias_relu: Option<(&[f32], bool)>,
    out: &mut [f32],
) {
    INT16_SCRATCH.with_borrow_mut(|(q, steps)| {
        quantize_rows(x, rows, w.d_in, w.row_len(), w.levels, q, steps);
        let mut sink = Sink::Dequantised {
            out: &mut out[..rows * w.d_out],
            steps,
            scale: &w.scale,
            bias_relu,
        };
        product_into(q, rows, w, &mut sink);
    });
}

/// The f32 rows of [`dense_int16`] from `i32` sums already in memory: the definition the fused
/// kernels are tested against.
pub fn dequantize(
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
        dequantize_row(a, step, scale, bias_relu, 0, o);
    }
}

thread_local! {
    /// Each worker's quantised input and row steps, kept across layers so the hot
    /// path does not allocate once they have grown.
    static INT16_SCRATCH: std::cell::RefCell<(Vec<i16>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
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
                    unsafe { product_avx2(&a, rows, w, &mut Sink::Sums(&mut avx2)) };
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

    /// The kernels dequantise in registers exactly as [`dequantize`] does from the sums in
    /// memory, on every kernel, with and without bias and ReLU, at ragged sizes.
    #[test]
    fn every_kernel_dequantises_to_the_same_bits_as_the_sums_in_memory() {
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        for (d_in, d_out, rows) in [(16, 16, 1), (33, 40, 7), (128, 64, 13), (64, 3, 6)] {
            let w = QuantWeight16::new(&random_weight(&mut rng, d_in, d_out), d_in, d_out);
            let x: Vec<f32> = (0..rows * d_in)
                .map(|_| rng.random_range(-2.0f32..2.0))
                .collect();
            let bias: Vec<f32> = (0..d_out).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let (mut q, mut steps) = (Vec::new(), Vec::new());
            quantize_rows(&x, rows, d_in, w.row_len(), w.levels, &mut q, &mut steps);
            let mut sums = vec![0i32; rows * d_out];
            product_portable(&q, rows, &w, &mut sums);
            for bias_relu in [None, Some((&bias[..], false)), Some((&bias[..], true))] {
                let mut want = vec![0.0f32; rows * d_out];
                dequantize(&sums, &steps, &w.scale, bias_relu, &mut want);
                let fused = |kernel: &dyn Fn(&mut Sink)| {
                    let mut got = vec![f32::NAN; rows * d_out];
                    kernel(&mut Sink::Dequantised {
                        out: &mut got,
                        steps: &steps,
                        scale: &w.scale,
                        bias_relu,
                    });
                    got.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                };
                let want: Vec<u32> = want.iter().map(|v| v.to_bits()).collect();
                let here = fused(&|s| product_into(&q, rows, &w, s));
                assert_eq!(here, want, "{} kernel, {d_in}x{d_out}", kernel_name());
                let portable = fused(&|s| product_portable_into(&q, rows, &w, s));
                assert_eq!(portable, want, "portable, {d_in}x{d_out}");
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 is present; the sink holds `rows` rows.
                    let avx2 = fused(&|s| unsafe { product_avx2(&q, rows, &w, s) });
                    assert_eq!(avx2, want, "avx2, {d_in}x{d_out}");
                }
            }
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
