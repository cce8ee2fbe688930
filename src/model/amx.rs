//! f32 matrix products on Intel AMX tiles. Each f32 is split into a bf16 high part and a bf16
//! low part, and `x w` is taken as `hi·hi + hi·lo + lo·hi`, accumulated in f32 by the tiles: each
//! product keeps about 17 bits (relative error under 1.2e-5, against f32's 6e-8) for three bf16
//! tile products, each of which does sixteen times the multiply-adds of an AVX-512 FMA a cycle.
//!
//! No crate offers AMX kernels and the intrinsics are unstable, so the few tile instructions are
//! written as inline assembly.

#[cfg(target_arch = "x86_64")]
use std::arch::asm;
use std::cell::RefCell;
use std::sync::OnceLock;

use super::dense::bias_act;

/// Tile rows (of A and of the accumulators) and the k-depth of one tile in bf16 elements.
const TILE_ROWS: usize = 16;
const TILE_K: usize = 32;
/// Rows of x one pass covers: two A tiles share every B tile loaded.
const BLOCK_ROWS: usize = 2 * TILE_ROWS;
/// x's rows are processed this many at a time against every column tile, so that their split
/// copy stays in L2 while all of the weight passes (5% faster than all rows at once).
const CHUNK_ROWS: usize = 128;

/// 32 bf16, one tile row of 64 bytes; aligned so that no tile row straddles two cache lines.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C, align(64))]
struct Line([u16; TILE_K]);

thread_local! {
    /// Each worker's split copy of x, kept across calls so the hot path does not allocate.
    static SPLIT: RefCell<Vec<Line>> = const { RefCell::new(Vec::new()) };
}

/// Whether this CPU has AMX-BF16 tiles and the kernel lets this process use them (checked once).
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(request_tiles)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tiles() -> bool {
    // CPUID leaf 7: EDX bit 22 is AMX-BF16, bit 24 AMX-TILE.
    let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
    if leaf7.edx & (1 << 22) == 0 || leaf7.edx & (1 << 24) == 0 {
        return false;
    }
    // Linux gives a process the 8 KiB tile state only once it asks (arch_prctl, since 5.16).
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: this arch_prctl request takes two integers and touches no memory of ours.
    unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        ) == 0
    }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn request_tiles() -> bool {
    false
}

/// bf16 nearest to `x` (ties to even), as its bit pattern.
fn bf16_bits(x: f32) -> u16 {
    let u = x.to_bits();
    (u.wrapping_add(0x7fff + ((u >> 16) & 1)) >> 16) as u16
}

fn bf16_value(bits: u16) -> f32 {
    f32::from_bits((bits as u32) << 16)
}

/// The high and low bf16 parts of `x`: `x - hi` is exact in f32, and `lo` is its nearest bf16.
pub fn split(x: f32) -> [u16; 2] {
    let hi = bf16_bits(x);
    [hi, bf16_bits(x - bf16_value(hi))]
}

/// A weight `[d_in, d_out]` laid out for the tiles: its high and its low bf16 parts, padded to
/// 32-deep k steps and 16-wide column tiles, block after block in the pair-interleaved order
/// `tdpbf16ps` reads B in.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedWeight {
    d_in: usize,
    d_out: usize,
    /// `d_in` rounded up to whole k steps.
    k_pad: usize,
    col_tiles: usize,
    /// `[part (high, low)][k step][column tile]` blocks of 16 lines: line `p`, element `2c + i`
    /// holds that part of `w[k0 + 2p + i][c0 + c]`.
    blocks: Vec<Line>,
}

impl PackedWeight {
    pub fn new(weight: &[f32], d_in: usize, d_out: usize) -> Self {
        assert_eq!(weight.len(), d_in * d_out);
        let k_pad = d_in.div_ceil(TILE_K) * TILE_K;
        let steps = k_pad / TILE_K;
        let col_tiles = d_out.div_ceil(16);
        let mut blocks = vec![Line::default(); 2 * steps * col_tiles * TILE_ROWS];
        for part in 0..2 {
            for k in 0..d_in {
                let (step, depth) = (k / TILE_K, k % TILE_K);
                for c in 0..d_out {
                    let block = (part * steps + step) * col_tiles + c / 16;
                    let line = &mut blocks[block * TILE_ROWS + depth / 2];
                    line.0[(c % 16) * 2 + depth % 2] = split(weight[k * d_out + c])[part];
                }
            }
        }
        Self {
            d_in,
            d_out,
            k_pad,
            col_tiles,
            blocks,
        }
    }
}

/// `out[..rows * d_out] (+)= x[rows, d_in] w` on the tiles, single-threaded like
/// [`super::dense::matmul`], then `bias_relu`'s bias and ReLU (as [`bias_act`]) on each chunk of
/// rows while it is still in cache. Panics unless [`available`].
pub fn product(
    x: &[f32],
    rows: usize,
    w: &PackedWeight,
    out: &mut [f32],
    accumulate: bool,
    bias_relu: Option<(&[f32], bool)>,
) {
    assert!(available(), "AMX tiles are not available on this machine");
    assert!(x.len() >= rows * w.d_in && out.len() >= rows * w.d_out);
    if rows == 0 {
        return;
    }
    SPLIT.with_borrow_mut(|split| {
        split_rows(x, rows, w.d_in, w.k_pad, split);
        // SAFETY: `available` granted this process the tile state; `split` holds the padded rows
        // `tile_product` reads, and the asserts above bound its writes to `out`.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            tile_product(split, rows, w, out, accumulate, bias_relu)
        };
    });
}

/// Writes x as rows of `[hi parts | lo parts]`, each half `k_pad` wide, rows padded with zeros
/// to whole 32-row blocks (the tiles read them; their products are never stored).
#[multiversion::multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma"))]
fn split_rows(x: &[f32], rows: usize, d_in: usize, k_pad: usize, lines: &mut Vec<Line>) {
    let padded = rows.div_ceil(BLOCK_ROWS) * BLOCK_ROWS;
    lines.resize(padded * 2 * k_pad / TILE_K, Line::default());
    let values = lines_as_bits(lines);
    for (r, row) in values.chunks_exact_mut(2 * k_pad).enumerate() {
        let (hi, lo) = row.split_at_mut(k_pad);
        if r >= rows {
            hi.fill(0);
            lo.fill(0);
            continue;
        }
        let src = &x[r * d_in..(r + 1) * d_in];
        for ((h, l), &v) in hi.iter_mut().zip(lo.iter_mut()).zip(src) {
            [*h, *l] = split(v);
        }
        hi[d_in..].fill(0);
        lo[d_in..].fill(0);
    }
}

fn lines_as_bits(lines: &mut [Line]) -> &mut [u16] {
    // SAFETY: `Line` is `repr(C)` around `[u16; 32]`, of size 64 with no padding.
    unsafe {
        std::slice::from_raw_parts_mut(lines.as_mut_ptr().cast::<u16>(), lines.len() * TILE_K)
    }
}

/// The palette-1 configuration: all eight tiles 16 rows of 64 bytes.
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    bytes_per_row: [u16; 16],
    rows: [u8; 16],
}

impl TileConfig {
    fn all_full() -> Self {
        let mut config = Self {
            palette: 1,
            start_row: 0,
            reserved: [0; 14],
            bytes_per_row: [0; 16],
            rows: [0; 16],
        };
        config.bytes_per_row[..8].fill(64);
        config.rows[..8].fill(TILE_ROWS as u8);
        config
    }
}

/// Four f32 accumulator tiles as stored: rows 0-15 and 16-31 of a block, by two column tiles.
#[repr(C, align(64))]
struct Accumulators([[f32; 256]; 4]);

/// Tiles 0-3 accumulate a 32 x 32 block of the product (two A tiles in 4-5, two B tiles in 6-7)
/// over every k step of the three terms; whole blocks load from and store to `out` directly,
/// edge blocks are stored to `acc` and copied.
///
/// # Safety
/// The process must hold the tile permission, and `split` must be [`split_rows`]'s layout for
/// `rows` rows and `w.k_pad`.
#[cfg(target_arch = "x86_64")]
unsafe fn tile_product(
    split: &[Line],
    rows: usize,
    w: &PackedWeight,
    out: &mut [f32],
    accumulate: bool,
    bias_relu: Option<(&[f32], bool)>,
) {
    let steps = w.k_pad / TILE_K;
    let row_bytes = 2 * w.k_pad * 2;
    let config = TileConfig::all_full();
    let mut acc = Accumulators([[0.0; 256]; 4]);
    let base = split.as_ptr().cast::<u8>();
    // SAFETY (whole block): every tile load reads 16 rows of 64 bytes inside `split` (rows padded
    // to 32, k steps inside each half), inside one 16-line block of `w.blocks`, or inside a whole
    // block of `out` (rows and columns checked by `whole`); stores go to such blocks or to `acc`.
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) &config, options(nostack));
        for chunk in (0..rows).step_by(CHUNK_ROWS) {
            for tile in (0..w.col_tiles).step_by(2) {
                let pair = tile + 1 < w.col_tiles;
                for first in (chunk..rows.min(chunk + CHUNK_ROWS)).step_by(BLOCK_ROWS) {
                    // A whole block goes straight between the tiles and `out`; a block over the last
                    // row or column goes through `acc`.
                    let whole = first + BLOCK_ROWS <= rows
                        && (tile + 1 + usize::from(pair)) * 16 <= w.d_out;
                    // Dereferenced only for a whole block (tile 1 aliases tile 0 when there is no
                    // second column tile, and is then neither read for use nor stored).
                    let c00 = out.as_mut_ptr().wrapping_add(first * w.d_out + tile * 16);
                    let c10 = c00.wrapping_add(TILE_ROWS * w.d_out);
                    let out_stride = w.d_out * 4;
                    if whole && accumulate {
                        asm!(
                            "tileloadd tmm0, [{c00} + {stride}*1]",
                            "tileloadd tmm1, [{c01} + {stride}*1]",
                            "tileloadd tmm2, [{c10} + {stride}*1]",
                            "tileloadd tmm3, [{c11} + {stride}*1]",
                            c00 = in(reg) c00,
                            c01 = in(reg) c00.wrapping_add(16 * usize::from(pair)),
                            c10 = in(reg) c10,
                            c11 = in(reg) c10.wrapping_add(16 * usize::from(pair)),
                            stride = in(reg) out_stride,
                            options(nostack, readonly)
                        );
                    } else {
                        asm!(
                            "tilezero tmm0",
                            "tilezero tmm1",
                            "tilezero tmm2",
                            "tilezero tmm3",
                            options(nostack)
                        );
                    }
                    // Per k step: hi·hi, then lo·hi on the same B tiles, then hi·lo on the same
                    // rows, so ten tile loads feed twelve tile products.
                    for step in 0..steps {
                        let a0 = base.add(first * row_bytes + step * TILE_K * 2);
                        let a1 = a0.add(TILE_ROWS * row_bytes);
                        let lo = w.k_pad * 2;
                        let b0 = w
                            .blocks
                            .as_ptr()
                            .add((step * w.col_tiles + tile) * TILE_ROWS);
                        let b0_lo = b0.add(steps * w.col_tiles * TILE_ROWS);
                        if pair {
                            asm!(
                                "tileloadd tmm4, [{a0} + {stride}*1]",
                                "tileloadd tmm6, [{b0} + {line}*1]",
                                "tdpbf16ps tmm0, tmm4, tmm6",
                                "tileloadd tmm7, [{b1} + {line}*1]",
                                "tdpbf16ps tmm1, tmm4, tmm7",
                                "tileloadd tmm5, [{a1} + {stride}*1]",
                                "tdpbf16ps tmm2, tmm5, tmm6",
                                "tdpbf16ps tmm3, tmm5, tmm7",
                                "tileloadd tmm4, [{a0_lo} + {stride}*1]",
                                "tdpbf16ps tmm0, tmm4, tmm6",
                                "tdpbf16ps tmm1, tmm4, tmm7",
                                "tileloadd tmm5, [{a1_lo} + {stride}*1]",
                                "tdpbf16ps tmm2, tmm5, tmm6",
                                "tdpbf16ps tmm3, tmm5, tmm7",
                                "tileloadd tmm4, [{a0} + {stride}*1]",
                                "tileloadd tmm6, [{b0_lo} + {line}*1]",
                                "tdpbf16ps tmm0, tmm4, tmm6",
                                "tileloadd tmm7, [{b1_lo} + {line}*1]",
                                "tdpbf16ps tmm1, tmm4, tmm7",
                                "tileloadd tmm5, [{a1} + {stride}*1]",
                                "tdpbf16ps tmm2, tmm5, tmm6",
                                "tdpbf16ps tmm3, tmm5, tmm7",
                                a0 = in(reg) a0,
                                a1 = in(reg) a1,
                                a0_lo = in(reg) a0.add(lo),
                            a1_lo = in(reg) a1.add(lo),
                                b0 = in(reg) b0,
                                b1 = in(reg) b0.add(TILE_ROWS),
                                b0_lo = in(reg) b0_lo,
                                b1_lo = in(reg) b0_lo.add(TILE_ROWS),
                                stride = in(reg) row_bytes,
                                line = in(reg) 64usize,
                                options(nostack, readonly)
                            );
                        } else {
                            asm!(
                                "tileloadd tmm4, [{a0} + {stride}*1]",
                                "tileloadd tmm6, [{b0} + {line}*1]",
                                "tdpbf16ps tmm0, tmm4, tmm6",
                                "tileloadd tmm5, [{a1} + {stride}*1]",
                                "tdpbf16ps tmm2, tmm5, tmm6",
                                "tileloadd tmm4, [{a0_lo} + {stride}*1]",
                                "tdpbf16ps tmm0, tmm4, tmm6",
                                "tileloadd tmm5, [{a1_lo} + {stride}*1]",
                                "tdpbf16ps tmm2, tmm5, tmm6",
                                "tileloadd tmm4, [{a0} + {stride}*1]",
                                "tileloadd tmm6, [{b0_lo} + {line}*1]",
                                "tdpbf16ps tmm0, tmm4, tmm6",
                                "tileloadd tmm5, [{a1} + {stride}*1]",
                                "tdpbf16ps tmm2, tmm5, tmm6",
                                a0 = in(reg) a0,
                                a1 = in(reg) a1,
                                a0_lo = in(reg) a0.add(lo),
                            a1_lo = in(reg) a1.add(lo),
                                b0 = in(reg) b0,
                                b0_lo = in(reg) b0_lo,
                                stride = in(reg) row_bytes,
                                line = in(reg) 64usize,
                                options(nostack, readonly)
                            );
                        }
                    }
                    if whole {
                        if pair {
                            asm!(
                                "tilestored [{c00} + {stride}*1], tmm0",
                                "tilestored [{c01} + {stride}*1], tmm1",
                                "tilestored [{c10} + {stride}*1], tmm2",
                                "tilestored [{c11} + {stride}*1], tmm3",
                                c00 = in(reg) c00,
                                c01 = in(reg) c00.wrapping_add(16),
                                c10 = in(reg) c10,
                                c11 = in(reg) c10.wrapping_add(16),
                                stride = in(reg) out_stride,
                                options(nostack)
                            );
                        } else {
                            asm!(
                                "tilestored [{c00} + {stride}*1], tmm0",
                                "tilestored [{c10} + {stride}*1], tmm2",
                                c00 = in(reg) c00,
                                c10 = in(reg) c10,
                                stride = in(reg) out_stride,
                                options(nostack)
                            );
                        }
                        continue;
                    }
                    asm!(
                        "tilestored [{t0} + {line}*1], tmm0",
                        "tilestored [{t1} + {line}*1], tmm1",
                        "tilestored [{t2} + {line}*1], tmm2",
                        "tilestored [{t3} + {line}*1], tmm3",
                        t0 = in(reg) acc.0[0].as_mut_ptr(),
                        t1 = in(reg) acc.0[1].as_mut_ptr(),
                        t2 = in(reg) acc.0[2].as_mut_ptr(),
                        t3 = in(reg) acc.0[3].as_mut_ptr(),
                        line = in(reg) 64usize,
                        options(nostack)
                    );
                    store_block(&acc, first, rows, tile, w.d_out, out, accumulate);
                }
            }
            if let Some((bias, relu)) = bias_relu {
                let end = rows.min(chunk + CHUNK_ROWS);
                bias_act(&mut out[chunk * w.d_out..end * w.d_out], bias, relu);
            }
        }
        asm!("tilerelease", options(nostack));
    }
}

/// The tiles' bf16 peak on every rayon thread at once, in GFLOPS: products of tiles that stay in
/// the registers, so no memory traffic limits it (0 without tiles).
pub fn tile_peak_gflops() -> f64 {
    if !available() {
        return 0.0;
    }
    // SAFETY: `available` granted this process the tile state.
    #[cfg(target_arch = "x86_64")]
    return rayon::broadcast(|_| unsafe { tile_loop_gflops(100_000) })
        .iter()
        .sum();
    #[cfg(not(target_arch = "x86_64"))]
    0.0
}

/// GFLOPS of `iterations` rounds of four independent 16 x 16 x 32 tile products.
///
/// # Safety
/// The process must hold the tile permission.
#[cfg(target_arch = "x86_64")]
unsafe fn tile_loop_gflops(iterations: usize) -> f64 {
    let zeros = vec![Line::default(); TILE_ROWS];
    let config = TileConfig::all_full();
    // SAFETY: each load reads the 16 lines of `zeros`.
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) &config, options(nostack));
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "tileloadd tmm4, [{z} + {line}*1]",
            "tileloadd tmm5, [{z} + {line}*1]",
            "tileloadd tmm6, [{z} + {line}*1]",
            "tileloadd tmm7, [{z} + {line}*1]",
            z = in(reg) zeros.as_ptr(),
            line = in(reg) 64usize,
            options(nostack, readonly)
        );
        let start = std::time::Instant::now();
        for _ in 0..iterations {
            asm!(
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                "tdpbf16ps tmm2, tmm5, tmm6",
                "tdpbf16ps tmm3, tmm5, tmm7",
                options(nostack, nomem)
            );
        }
        let seconds = start.elapsed().as_secs_f64();
        asm!("tilerelease", options(nostack));
        (iterations * 4 * TILE_ROWS * 16 * TILE_K * 2) as f64 / seconds / 1e9
    }
}

/// Copies (or adds) the valid rows and columns of a stored 32 x 32 block into `out`.
fn store_block(
    acc: &Accumulators,
    first: usize,
    rows: usize,
    tile: usize,
    d_out: usize,
    out: &mut [f32],
    accumulate: bool,
) {
    for (q, values) in acc.0.iter().enumerate() {
        let c0 = (tile + q % 2) * 16;
        if c0 >= d_out {
            continue;
        }
        let width = (d_out - c0).min(16);
        let r0 = first + (q / 2) * TILE_ROWS;
        for i in 0..TILE_ROWS.min(rows.saturating_sub(r0)) {
            let dst = &mut out[(r0 + i) * d_out + c0..(r0 + i) * d_out + c0 + width];
            let src = &values[i * 16..i * 16 + width];
            if accumulate {
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
            } else {
                dst.copy_from_slice(src);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_parts_are_nearest_bf16_and_sum_back_to_the_value() {
        // 1 + 2^-8 lies halfway between bf16 1 and 1 + 2^-7: ties go to the even 1.
        assert_eq!(split(1.0), [0x3f80, 0]);
        assert_eq!(split(1.0 + 1.0 / 256.0)[0], 0x3f80);
        assert_eq!(bf16_value(split(1.0 + 1.0 / 256.0)[1]), 1.0 / 256.0);
        assert_eq!(split(-2.5), [0xc020, 0]);
        for &x in &[0.1f32, -3.7e-3, 123.456, 7.0e-20, -9.9e15] {
            let [hi, lo] = split(x);
            let back = bf16_value(hi) + bf16_value(lo);
            assert!(
                ((back - x) / x).abs() <= 1.0 / (1 << 17) as f32,
                "{x}: {back}"
            );
        }
    }

    #[test]
    fn packed_blocks_hold_each_weight_part_where_the_tiles_read_it() {
        let (d_in, d_out) = (40, 20);
        let weight: Vec<f32> = (0..d_in * d_out).map(|i| 0.37 + i as f32 * 0.01).collect();
        let w = PackedWeight::new(&weight, d_in, d_out);
        assert_eq!((w.k_pad, w.col_tiles), (64, 2));
        // The low part, k = 33 (step 1, depth 1), column 17.
        let block = (2 + 1) * 2 + 1;
        let line = w.blocks[block * 16];
        assert_eq!(line.0[2 + 1], split(weight[33 * d_out + 17])[1]);
        // Padding beyond d_in and d_out stays zero.
        let pad = &w.blocks[(2 + 1) * 2 * 16 + 4];
        assert!(pad.0.iter().all(|&v| v == 0));
    }

    /// Uniform values in [-1, 1) from a fixed LCG.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    #[test]
    fn tile_product_matches_f64_within_the_split_error_bound() {
        if !available() {
            eprintln!("skipped: this machine has no usable AMX-BF16 tiles");
            return;
        }
        // Tails in every dimension: rows not a multiple of 32, d_in of 32, d_out of 16 or 32.
        for (i, &(rows, d_in, d_out)) in [(1, 32, 16), (45, 40, 20), (100, 256, 512), (33, 7, 48)]
            .iter()
            .enumerate()
        {
            let x = values(rows * d_in, 2 * i as u64 + 1);
            let weight = values(d_in * d_out, 2 * i as u64 + 2);
            let w = PackedWeight::new(&weight, d_in, d_out);
            let mut out = vec![f32::NAN; rows * d_out];
            product(&x, rows, &w, &mut out, false, None);
            let mut summed = vec![1.0f32; rows * d_out];
            product(&x, rows, &w, &mut summed, true, None);
            let bias = values(d_out, 99);
            let mut activated = vec![f32::NAN; rows * d_out];
            product(&x, rows, &w, &mut activated, false, Some((&bias, true)));
            for r in 0..rows {
                for c in 0..d_out {
                    let (mut exact, mut scale) = (0.0f64, 0.0f64);
                    for k in 0..d_in {
                        let p = x[r * d_in + k] as f64 * weight[k * d_out + c] as f64;
                        exact += p;
                        scale += p.abs();
                    }
                    // Three dropped products of at most 2^-18 each, plus f32 accumulation; a
                    // single bf16 product (2^-8) or a lost term would be far outside.
                    let got = out[r * d_out + c] as f64;
                    assert!(
                        (got - exact).abs() <= 2e-5 * scale,
                        "{rows}x{d_in}x{d_out} at ({r}, {c}): {got} against {exact}"
                    );
                    // Accumulating onto 1 rounds differently, within the same bound.
                    let summed = summed[r * d_out + c] as f64 - 1.0;
                    assert!(
                        (summed - exact).abs() <= 2e-5 * scale + 2e-7,
                        "accumulated at ({r}, {c}): {summed} against {exact}"
                    );
                    let want = (got + bias[c] as f64).max(0.0);
                    assert!((activated[r * d_out + c] as f64 - want).abs() <= 1e-6 * (1.0 + want));
                }
            }
        }
    }
}
