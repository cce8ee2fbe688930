//! The split of f32 rows into the bf16 high and low parts the tiles multiply, laid out as
//! tile lines: the scalar rule (the CPU's `vcvtneps2bf16` rounding) and its AVX512-BF16 form.

use super::{BLOCK_ROWS, Line, TILE_K, TILE_ROWS};
use crate::inference::rows::grown;

/// bf16 nearest to `x` (ties to even), as its bit pattern, with the rules of the CPU's
/// `vcvtneps2bf16`: a subnormal becomes a zero of its sign and a NaN is quieted, so the vector
/// split gives these bits exactly.
pub(super) fn bf16_bits(x: f32) -> u16 {
    let u = x.to_bits();
    if x.is_nan() {
        return ((u >> 16) | 0x40) as u16;
    }
    if x.is_subnormal() {
        return ((u >> 16) & 0x8000) as u16;
    }
    (u.wrapping_add(0x7fff + ((u >> 16) & 1)) >> 16) as u16
}

pub(super) fn bf16_value(bits: u16) -> f32 {
    f32::from_bits((bits as u32) << 16)
}

/// The high and low bf16 parts of `x`: `x - hi` is exact in f32, and `lo` is its nearest bf16.
pub fn split(x: f32) -> [u16; 2] {
    let hi = bf16_bits(x);
    [hi, bf16_bits(x - bf16_value(hi))]
}

/// Writes x tile by tile: for each 32-row block and k step, the four 1 KiB tiles the kernel
/// loads (rows 0-15 high, rows 0-15 low, rows 16-31 high, rows 16-31 low), each 16 lines of 32
/// parts, so every tile load reads consecutive lines (a row-major copy put a tile's lines a whole
/// row apart, and those loads ran 6-10% slower). Rows are padded with
/// zeros to whole blocks and depth to whole steps (the tiles read the padding; products in
/// padded rows are never stored, and padded depth meets zero weights).
pub(super) fn split_rows(x: &[f32], rows: usize, d_in: usize, k_pad: usize, lines: &mut Vec<Line>) {
    let steps = k_pad / TILE_K;
    let padded = rows.div_ceil(BLOCK_ROWS) * BLOCK_ROWS;
    let lines = grown(lines, padded * 2 * steps);
    #[cfg(target_arch = "x86_64")]
    if vector_split() {
        // SAFETY: AVX-512F and AVX512-BF16 are present.
        unsafe { split_rows_avx512(x, rows, d_in, steps, lines) };
        return;
    }
    split_tiles(x, rows, d_in, steps, lines, split_step);
}

/// [`split_tiles`] compiled for AVX-512 with [`split_step_avx512`] inlined into the loop (one
/// feature check a product instead of one a row and step).
///
/// # Safety
/// The CPU must have AVX-512F and AVX512-BF16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
pub(super) unsafe fn split_rows_avx512(
    x: &[f32],
    rows: usize,
    d_in: usize,
    steps: usize,
    lines: &mut [Line],
) {
    // SAFETY: the features are present.
    split_tiles(x, rows, d_in, steps, lines, |chunk, hi, lo| unsafe {
        split_step_avx512(chunk, hi, lo)
    });
}

/// The loop of [`split_rows`] over `lines` (already sized), with `split` for each row's k step.
#[inline(always)]
pub(super) fn split_tiles(
    x: &[f32],
    rows: usize,
    d_in: usize,
    steps: usize,
    lines: &mut [Line],
    split: impl Fn(&[f32], &mut [u16], &mut [u16]),
) {
    for (block, tiles) in lines.chunks_exact_mut(BLOCK_ROWS * 2 * steps).enumerate() {
        for row in 0..BLOCK_ROWS {
            let r = block * BLOCK_ROWS + row;
            for step in 0..steps {
                let at = tile_line(step, row);
                let (hi, lo) = tiles_pair(tiles, at, at + TILE_ROWS);
                if r >= rows {
                    hi.fill(0);
                    lo.fill(0);
                    continue;
                }
                let depth = d_in.saturating_sub(step * TILE_K).min(TILE_K);
                let from = r * d_in + step * TILE_K;
                split(&x[from..from + depth], hi, lo);
                if depth < TILE_K {
                    hi[depth..].fill(0);
                    lo[depth..].fill(0);
                }
            }
        }
    }
}

/// Whether the split can take [`split16`]'s bf16 conversions (every CPU with AMX has them).
#[cfg(target_arch = "x86_64")]
pub(super) fn vector_split() -> bool {
    crate::kernels::avx512_bf16()
}

/// Where row `row` (0-31) of a 32-row block lies within the block's k step `step` of the
/// split layout: the index of its high line; its low line is [`TILE_ROWS`] further on.
pub(super) fn tile_line(step: usize, row: usize) -> usize {
    (step * 2 + row / TILE_ROWS) * 2 * TILE_ROWS + row % TILE_ROWS
}

/// Lines `a` and `b` (`a < b`) of `lines` as two mutable part arrays.
pub(super) fn tiles_pair(lines: &mut [Line], a: usize, b: usize) -> (&mut [u16], &mut [u16]) {
    let (head, tail) = lines.split_at_mut(b);
    (&mut head[a].0, &mut tail[0].0)
}

/// [`split`] of each float of `chunk` into `hi` and `lo`, 16 lanes at a time where the CPU has
/// AVX-512 (1.3-1.9x faster than the loop the compiler makes of `split`, measured interleaved).
pub(super) fn split_step(chunk: &[f32], hi: &mut [u16], lo: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if vector_split() {
        // SAFETY: AVX-512F and AVX512-BF16 are present.
        unsafe { split_step_avx512(chunk, hi, lo) };
        return;
    }
    split_tail(chunk, hi, lo);
}

/// [`split_step`] on AVX-512: [`split16`] on each whole 16 floats, [`split`] on the rest.
///
/// # Safety
/// The CPU must have AVX-512F and AVX512-BF16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
pub(super) unsafe fn split_step_avx512(chunk: &[f32], hi: &mut [u16], lo: &mut [u16]) {
    assert!(hi.len() >= chunk.len() && lo.len() >= chunk.len());
    let mut done = 0;
    while done + 16 <= chunk.len() {
        // SAFETY: the features are present, and 16 floats are read and 16 parts written at `done`.
        unsafe {
            split16(
                chunk.as_ptr().add(done),
                hi.as_mut_ptr().add(done),
                lo.as_mut_ptr().add(done),
            )
        };
        done += 16;
    }
    split_tail(&chunk[done..], &mut hi[done..], &mut lo[done..]);
}

/// [`split`] of each float of `chunk`, one at a time.
pub(super) fn split_tail(chunk: &[f32], hi: &mut [u16], lo: &mut [u16]) {
    for ((h, l), &v) in hi.iter_mut().zip(lo.iter_mut()).zip(chunk) {
        [*h, *l] = split(v);
    }
}

/// [`split`] of 16 floats by the CPU's own bf16 rounding (`vcvtneps2bf16`, the rules
/// [`bf16_bits`] follows), so the same bits; the integer rounding it replaces took twice the
/// instructions, and the split was a fifth of the network's time.
///
/// # Safety
/// The CPU must have AVX-512F and AVX512-BF16; `src` must hold 16 floats, `hi` and `lo` room
/// for 16 parts each.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
pub(super) unsafe fn split16(src: *const f32, hi: *mut u16, lo: *mut u16) {
    // SAFETY: the caller's contract bounds the load and the stores.
    unsafe { split_lanes(std::arch::x86_64::_mm512_loadu_ps(src), hi, lo) }
}

/// [`split16`] of 16 floats already in a register.
///
/// # Safety
/// As [`split16`], for the stores.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
pub(super) unsafe fn split_lanes(v: std::arch::x86_64::__m512, hi: *mut u16, lo: *mut u16) {
    use std::arch::x86_64::*;
    // SAFETY: the caller bounds the two stores; a bf16 vector is 16 bit patterns, as the u16
    // parts are.
    unsafe {
        let h = _mm512_cvtneps_pbh(v);
        let l = _mm512_cvtneps_pbh(_mm512_sub_ps(v, _mm512_cvtpbh_ps(h)));
        _mm256_storeu_si256(hi.cast(), std::mem::transmute::<__m256bh, __m256i>(h));
        _mm256_storeu_si256(lo.cast(), std::mem::transmute::<__m256bh, __m256i>(l));
    }
}
