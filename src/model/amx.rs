//! f32 matrix products on Intel AMX tiles. Each f32 is split into a bf16 high part and a bf16
//! low part, and `x w` is taken as `hi·hi + hi·lo + lo·hi`, accumulated in f32 by the tiles. The
//! two parts together keep 16 of f32's 24 bits, so a product is off by at most 3·2^-16 (4.6e-5)
//! relative (about 1e-5 typically; f32 rounds to 6e-8), for three bf16 tile products, each of
//! which does sixteen times the multiply-adds of an AVX-512 FMA a cycle.
//!
//! No crate offers AMX kernels and the intrinsics are unstable, so the few tile instructions are
//! written as inline assembly.

#[cfg(target_arch = "x86_64")]
use std::arch::asm;
use std::cell::RefCell;
use std::sync::OnceLock;

use super::dense::{bias_act, grown};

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
    /// Each worker's split copies of x (a chain's layers hand over between the two), kept
    /// across calls so the hot path does not allocate.
    static SPLIT: RefCell<[Vec<Line>; 2]> = const { RefCell::new([Vec::new(), Vec::new()]) };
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
    if leaf7.edx & (1 << 22) == 0 || leaf7.edx & (1 << 24) == 0 || !vector_split() {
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

/// bf16 nearest to `x` (ties to even), as its bit pattern, with the rules of the CPU's
/// `vcvtneps2bf16`: a subnormal becomes a zero of its sign and a NaN is quieted, so the vector
/// split gives these bits exactly.
fn bf16_bits(x: f32) -> u16 {
    let u = x.to_bits();
    if x.is_nan() {
        return ((u >> 16) | 0x40) as u16;
    }
    if x.is_subnormal() {
        return ((u >> 16) & 0x8000) as u16;
    }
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
/// 32-deep k steps and to whole pairs of 16-wide column tiles (so every block is a pair, and an
/// odd last tile multiplies zeros), block after block in the pair-interleaved order `tdpbf16ps`
/// reads B in.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedWeight {
    d_in: usize,
    d_out: usize,
    /// `d_in` rounded up to whole k steps.
    k_pad: usize,
    /// Column tiles, an even number.
    col_tiles: usize,
    /// `[k step][column tile][part (high, low)]` blocks of 16 lines: line `p`, element `2c + i`
    /// holds that part of `w[k0 + 2p + i][c0 + c]`. A pair of column tiles' four blocks are then
    /// 1 KiB apart, which the kernel reaches by fixed displacements.
    blocks: Vec<Line>,
}

impl PackedWeight {
    pub fn new(weight: &[f32], d_in: usize, d_out: usize) -> Self {
        assert_eq!(weight.len(), d_in * d_out);
        let k_pad = d_in.div_ceil(TILE_K) * TILE_K;
        let steps = k_pad / TILE_K;
        let col_tiles = d_out.div_ceil(32) * 2;
        let mut blocks = vec![Line::default(); 2 * steps * col_tiles * TILE_ROWS];
        for part in 0..2 {
            for k in 0..d_in {
                let (step, depth) = (k / TILE_K, k % TILE_K);
                for c in 0..d_out {
                    let block = (step * col_tiles + c / 16) * 2 + part;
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
    SPLIT.with_borrow_mut(|[split, _]| {
        split_rows(x, rows, w.d_in, w.k_pad, split);
        let sink = Sink::F32 {
            out,
            accumulate,
            bias_relu,
        };
        // SAFETY: `available` granted this process the tile state; `split` holds the padded rows
        // `tile_product` reads, and the asserts above bound its writes to `out`.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            tile_product(split, rows, w, sink)
        };
    });
}

/// Whether a layer `d_out` wide can hand its activations to the next one as split tiles in
/// [`product_chain`]: its product blocks must be whole k steps.
pub fn chains_after(d_out: usize) -> bool {
    d_out.is_multiple_of(TILE_K)
}

/// One layer of [`product_chain`]: its packed weight, bias and whether ReLU follows.
pub trait ChainLayer {
    fn weight(&self) -> &PackedWeight;
    fn bias(&self) -> &[f32];
    fn relu(&self) -> bool;
}

/// `out[..rows * d_out]` = the layers applied in turn to `x[rows, d_in]`, each as [`product`]
/// with its bias and ReLU. Between layers the activations never return to f32 rows: each
/// 32 x 32 block of a product, one k step of the next layer, is biased, rectified and split
/// straight into the next layer's tiles while in L1, which saves the f32 store, the bias pass
/// and the next split's read (a fifth of the network's time went to those). The same values as
/// layer-by-layer [`product`]s. Panics unless [`available`], or where an inner layer's width
/// is not whole k steps.
pub fn product_chain(x: &[f32], rows: usize, layers: &[impl ChainLayer], out: &mut [f32]) {
    assert!(available(), "AMX tiles are not available on this machine");
    let (first, last) = (
        layers.first().expect("a layer"),
        layers.last().expect("a layer"),
    );
    for pair in layers.windows(2) {
        let (w, next) = (pair[0].weight(), pair[1].weight());
        assert_eq!(w.d_out, next.d_in, "chained layers' widths");
        assert!(
            chains_after(w.d_out),
            "an inner layer's width is whole k steps"
        );
        assert_eq!(pair[0].bias().len(), w.d_out);
    }
    let (d_in, d_out) = (first.weight().d_in, last.weight().d_out);
    assert!(x.len() >= rows * d_in && out.len() >= rows * d_out);
    if rows == 0 {
        return;
    }
    SPLIT.with_borrow_mut(|[input, next]| {
        split_rows(x, rows, d_in, first.weight().k_pad, input);
        for (i, layer) in layers.iter().enumerate() {
            let w = layer.weight();
            let sink = if i + 1 == layers.len() {
                Sink::F32 {
                    out: &mut *out,
                    accumulate: false,
                    bias_relu: Some((layer.bias(), layer.relu())),
                }
            } else {
                Sink::Split {
                    lines: grown(
                        next,
                        rows.div_ceil(BLOCK_ROWS) * BLOCK_ROWS * 2 * (w.d_out / TILE_K),
                    ),
                    bias: layer.bias(),
                    relu: layer.relu(),
                }
            };
            // SAFETY: as in `product`; a split sink was sized above for `rows` padded rows of
            // the next layer's whole k steps.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                tile_product(input, rows, w, sink)
            };
            std::mem::swap(input, next);
        }
    });
}

/// Writes x tile by tile: for each 32-row block and k step, the four 1 KiB tiles the kernel
/// loads (rows 0-15 high, rows 0-15 low, rows 16-31 high, rows 16-31 low), each 16 lines of 32
/// parts, so every tile load reads consecutive lines (a row-major copy put a tile's lines a whole
/// row apart, and those loads ran 6-10% slower). Rows are padded with
/// zeros to whole blocks and depth to whole steps (the tiles read the padding; products in
/// padded rows are never stored, and padded depth meets zero weights).
fn split_rows(x: &[f32], rows: usize, d_in: usize, k_pad: usize, lines: &mut Vec<Line>) {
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
unsafe fn split_rows_avx512(x: &[f32], rows: usize, d_in: usize, steps: usize, lines: &mut [Line]) {
    // SAFETY: the features are present.
    split_tiles(x, rows, d_in, steps, lines, |chunk, hi, lo| unsafe {
        split_step_avx512(chunk, hi, lo)
    });
}

/// The loop of [`split_rows`] over `lines` (already sized), with `split` for each row's k step.
#[inline(always)]
fn split_tiles(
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
fn vector_split() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bf16")
}

/// Where row `row` (0-31) of a 32-row block lies within the block's k step `step` of the
/// split layout: the index of its high line; its low line is [`TILE_ROWS`] further on.
fn tile_line(step: usize, row: usize) -> usize {
    (step * 2 + row / TILE_ROWS) * 2 * TILE_ROWS + row % TILE_ROWS
}

/// Lines `a` and `b` (`a < b`) of `lines` as two mutable part arrays.
fn tiles_pair(lines: &mut [Line], a: usize, b: usize) -> (&mut [u16], &mut [u16]) {
    let (head, tail) = lines.split_at_mut(b);
    (&mut head[a].0, &mut tail[0].0)
}

/// [`split`] of each float of `chunk` into `hi` and `lo`, 16 lanes at a time where the CPU has
/// AVX-512 (1.3-1.9x faster than the loop the compiler makes of `split`, measured interleaved).
fn split_step(chunk: &[f32], hi: &mut [u16], lo: &mut [u16]) {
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
unsafe fn split_step_avx512(chunk: &[f32], hi: &mut [u16], lo: &mut [u16]) {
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
fn split_tail(chunk: &[f32], hi: &mut [u16], lo: &mut [u16]) {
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
unsafe fn split16(src: *const f32, hi: *mut u16, lo: *mut u16) {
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
unsafe fn split_lanes(v: std::arch::x86_64::__m512, hi: *mut u16, lo: *mut u16) {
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

/// An edge block's product, row-major 32 x 32, where the tiles store it as they would into `out`.
#[repr(C, align(64))]
struct EdgeBlock([f32; BLOCK_ROWS * 32]);

/// Where [`tile_product`] puts the product.
enum Sink<'a> {
    /// Rows of f32 in `out`, added to its values when `accumulate`, then `bias_relu` (as
    /// [`bias_act`]) on each chunk of rows while it is in cache.
    F32 {
        out: &'a mut [f32],
        accumulate: bool,
        bias_relu: Option<(&'a [f32], bool)>,
    },
    /// Biased, rectified where `relu`, and split into `lines` as [`split_rows`] lays out the
    /// next layer's input, whose k steps are the product's width.
    Split {
        lines: &'a mut [Line],
        bias: &'a [f32],
        relu: bool,
    },
}

/// Computes every 32 x 32 block of the product (see [`block_product`]). Into an f32 sink,
/// whole blocks load from and store to `out` directly and edge blocks go through an
/// [`EdgeBlock`] and are copied; into a split sink, every block goes through the [`EdgeBlock`].
///
/// # Safety
/// The process must hold the tile permission, and `split` must be [`split_rows`]'s layout for
/// `rows` rows and `w.k_pad`; a split sink must hold `rows` padded to whole blocks of
/// `w.d_out / 32` k steps.
#[cfg(target_arch = "x86_64")]
unsafe fn tile_product(split: &[Line], rows: usize, w: &PackedWeight, mut sink: Sink) {
    let block_bytes = BLOCK_ROWS * 2 * w.k_pad * 2;
    let mut edge = EdgeBlock([0.0; BLOCK_ROWS * 32]);
    let config = TileConfig::all_full();
    // The tile configuration is mode state, like MXCSR: only ldtilecfg, tilerelease and the
    // kernel's context switches change it, and the compiler emits none of them, so it holds
    // from here to the release below (configuring each block instead cost 40%).
    // SAFETY: reads the 64-byte configuration.
    unsafe { asm!("ldtilecfg [{}]", in(reg) &config, options(nostack, readonly)) };
    for chunk in (0..rows).step_by(CHUNK_ROWS) {
        for tile in (0..w.col_tiles).step_by(2) {
            for first in (chunk..rows.min(chunk + CHUNK_ROWS)).step_by(BLOCK_ROWS) {
                let block = Block {
                    // SAFETY: rows are padded to whole blocks, so the block lies inside `split`.
                    a: unsafe {
                        split
                            .as_ptr()
                            .cast::<u8>()
                            .add(first / BLOCK_ROWS * block_bytes)
                    },
                    // SAFETY: block (step 0, `tile`, high) is inside `w.blocks`.
                    b: unsafe { w.blocks.as_ptr().add(tile * 2 * TILE_ROWS).cast::<u8>() },
                    step_bytes: w.col_tiles * 2 * 1024,
                    steps: w.k_pad / TILE_K,
                };
                match &mut sink {
                    Sink::F32 {
                        out, accumulate, ..
                    } => {
                        if first + BLOCK_ROWS <= rows && (tile + 2) * 16 <= w.d_out {
                            // SAFETY: all 32 rows and every stored column lie inside `out`.
                            let c = unsafe { out.as_mut_ptr().add(first * w.d_out + tile * 16) };
                            unsafe { block_product(&block, c, w.d_out * 4, *accumulate) };
                        } else {
                            let c = edge.0.as_mut_ptr();
                            // SAFETY: an edge block is 32 rows of 32 floats, the tiles' extent.
                            unsafe { block_product(&block, c, 32 * 4, false) };
                            store_edge(&edge, first, rows, tile, w.d_out, out, *accumulate);
                        }
                    }
                    Sink::Split { lines, bias, relu } => {
                        // SAFETY: as above.
                        unsafe { block_product(&block, edge.0.as_mut_ptr(), 32 * 4, false) };
                        // This block's columns are the next layer's k step `tile / 2`.
                        let at =
                            (first / BLOCK_ROWS * (w.d_out / TILE_K) + tile / 2) * 4 * TILE_ROWS;
                        // SAFETY: `available` implies the split's CPU features.
                        unsafe {
                            split_block(
                                &edge,
                                &bias[tile * 16..tile * 16 + 32],
                                *relu,
                                &mut lines[at..at + 4 * TILE_ROWS],
                            )
                        };
                    }
                }
            }
        }
        if let Sink::F32 {
            out,
            bias_relu: Some((bias, relu)),
            ..
        } = &mut sink
        {
            let end = rows.min(chunk + CHUNK_ROWS);
            bias_act(&mut out[chunk * w.d_out..end * w.d_out], bias, *relu);
        }
    }
    // SAFETY: returns the tiles to their initial state; no tile data is live.
    unsafe { asm!("tilerelease", options(nostack, nomem)) };
}

/// `act(block + bias)` of a 32 x 32 product block, split into the four tiles of one k step of
/// the next layer (rows 0-15 high, rows 0-15 low, rows 16-31 high, rows 16-31 low), as
/// [`bias_act`] and then [`split_rows`] would make them.
///
/// # Safety
/// The CPU must have AVX-512F and AVX512-BF16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn split_block(block: &EdgeBlock, bias: &[f32], relu: bool, tiles: &mut [Line]) {
    use std::arch::x86_64::*;
    assert!(bias.len() == 32 && tiles.len() == 4 * TILE_ROWS);
    // SAFETY: the asserts bound the bias loads and the tile stores; the block's rows are 32
    // floats each.
    unsafe {
        let bias = [
            _mm512_loadu_ps(bias.as_ptr()),
            _mm512_loadu_ps(bias.as_ptr().add(16)),
        ];
        for (row, product) in block.0.chunks_exact(32).enumerate() {
            let at = tile_line(0, row);
            let (hi, lo) = tiles_pair(tiles, at, at + TILE_ROWS);
            for (half, &bias) in bias.iter().enumerate() {
                let mut v = _mm512_add_ps(_mm512_loadu_ps(product.as_ptr().add(16 * half)), bias);
                if relu {
                    v = _mm512_max_ps(v, _mm512_setzero_ps());
                }
                split_lanes(
                    v,
                    hi.as_mut_ptr().add(16 * half),
                    lo.as_mut_ptr().add(16 * half),
                );
            }
        }
    }
}

/// One 32 x 32 block's operands: the split x's tiles of 32 rows from `a` (four a k step, 4 KiB),
/// and a pair of column tiles of the packed weight from `b`, over `steps` k steps.
struct Block {
    a: *const u8,
    b: *const u8,
    step_bytes: usize,
    steps: usize,
}

/// Tiles 0-3 accumulate the block (rows 0-15 and 16-31 by column tiles 0 and 1; A tiles in 4-5,
/// B tiles in 6-7), from zero or from `c` when `load`, and are stored to `c` with `c_stride`.
/// Per k step: lo·hi, then hi·hi on the same B tiles, then hi·lo on the same A tiles, so each of
/// the step's eight tiles is loaded once for twelve tile products. The whole life of the tiles'
/// data is this one asm block, which declares them clobbered.
///
/// # Safety
/// The tiles must be configured as [`TileConfig::all_full`]; `block` must point at its operands
/// as [`tile_product`] builds them, and `c` at 32 rows of `c_stride` bytes holding 32 floats each.
#[cfg(target_arch = "x86_64")]
unsafe fn block_product(block: &Block, c: *mut f32, c_stride: usize, load: bool) {
    // SAFETY: the caller's contract; every load stays inside the operands, every store in `c`.
    unsafe {
        let c_low = c.cast::<u8>().add(TILE_ROWS * c_stride);
        asm!(
            "test {load}, {load}",
            "jz 2f",
            "tileloadd tmm0, [{c} + {cs}*1]",
            "tileloadd tmm1, [{c} + {cs}*1 + 64]",
            "tileloadd tmm2, [{c_low} + {cs}*1]",
            "tileloadd tmm3, [{c_low} + {cs}*1 + 64]",
            "jmp 3f",
            "2:",
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "3:",
            "tileloadd tmm6, [{b} + {line}*1]",
            "tileloadd tmm7, [{b} + {line}*1 + 2048]",
            "tileloadd tmm4, [{a} + {line}*1 + 1024]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tileloadd tmm5, [{a} + {line}*1 + 3072]",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "tileloadd tmm4, [{a} + {line}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tileloadd tmm5, [{a} + {line}*1 + 2048]",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "tileloadd tmm6, [{b} + {line}*1 + 1024]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tileloadd tmm7, [{b} + {line}*1 + 3072]",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "add {a}, 4096",
            "add {b}, {step}",
            "dec {n}",
            "jnz 3b",
            "tilestored [{c} + {cs}*1], tmm0",
            "tilestored [{c} + {cs}*1 + 64], tmm1",
            "tilestored [{c_low} + {cs}*1], tmm2",
            "tilestored [{c_low} + {cs}*1 + 64], tmm3",
            load = in(reg) usize::from(load),
            c = in(reg) c,
            c_low = in(reg) c_low,
            cs = in(reg) c_stride,
            a = inout(reg) block.a => _,
            b = inout(reg) block.b => _,
            line = in(reg) 64usize,
            step = in(reg) block.step_bytes,
            n = inout(reg) block.steps => _,
            out("tmm0") _,
            out("tmm1") _,
            out("tmm2") _,
            out("tmm3") _,
            out("tmm4") _,
            out("tmm5") _,
            out("tmm6") _,
            out("tmm7") _,
            options(nostack)
        );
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
    let start = std::time::Instant::now();
    // SAFETY: each load reads the 16 lines of `zeros`; the whole tile lifetime is this block.
    unsafe {
        asm!(
            "ldtilecfg [{config}]",
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "tileloadd tmm4, [{z} + {line}*1]",
            "tileloadd tmm5, [{z} + {line}*1]",
            "tileloadd tmm6, [{z} + {line}*1]",
            "tileloadd tmm7, [{z} + {line}*1]",
            "2:",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "dec {n}",
            "jnz 2b",
            "tilerelease",
            config = in(reg) &config,
            z = in(reg) zeros.as_ptr(),
            line = in(reg) 64usize,
            n = inout(reg) iterations.max(1) => _,
            out("tmm0") _,
            out("tmm1") _,
            out("tmm2") _,
            out("tmm3") _,
            out("tmm4") _,
            out("tmm5") _,
            out("tmm6") _,
            out("tmm7") _,
            options(nostack, readonly)
        );
    }
    let seconds = start.elapsed().as_secs_f64();
    (iterations.max(1) * 4 * TILE_ROWS * 16 * TILE_K * 2) as f64 / seconds / 1e9
}

/// Copies (or adds) the valid rows and columns of an edge block into `out`.
fn store_edge(
    edge: &EdgeBlock,
    first: usize,
    rows: usize,
    tile: usize,
    d_out: usize,
    out: &mut [f32],
    accumulate: bool,
) {
    let c0 = tile * 16;
    let width = (d_out - c0).min(32);
    for (i, src) in edge.0.chunks_exact(32).take(rows - first).enumerate() {
        let r = first + i;
        let dst = &mut out[r * d_out + c0..r * d_out + c0 + width];
        if accumulate {
            dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
        } else {
            dst.copy_from_slice(&src[..width]);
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
    fn vector_split_gives_the_scalar_split_bit_for_bit() {
        if !vector_split() {
            eprintln!("skipped: this CPU has no AVX512-BF16, so only the scalar split runs");
            return;
        }
        let check = |chunk: &[f32]| {
            let (mut hi, mut lo) = ([0u16; TILE_K], [0u16; TILE_K]);
            split_step(chunk, &mut hi, &mut lo);
            // A NaN's sign is the subtraction's (an infinity's low part is inf - inf): any NaN
            // stands for any other.
            let same =
                |a: u16, b: u16| a == b || (bf16_value(a).is_nan() && bf16_value(b).is_nan());
            for (i, &x) in chunk.iter().enumerate() {
                let want = split(x);
                assert!(
                    same(hi[i], want[0]) && same(lo[i], want[1]),
                    "{x:e} at lane {i}: {:?} against {want:?}",
                    [hi[i], lo[i]]
                );
            }
        };
        // Random values in chunks of 29: 16 vector lanes, then 13 scalar ones.
        let random = values(1000, 7);
        let tiny: Vec<f32> = random.iter().map(|x| x * 1e-30).collect();
        random.chunks(29).chain(tiny.chunks(29)).for_each(check);
        // Specials and rounding ties, 16 at a time, so every one goes through a vector lane.
        let tie = 2f32.powi(-8);
        let specials = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            f32::MAX,
            f32::MIN_POSITIVE,
            1e-40,
            -1e-40,
            -3.0e38,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1.0 + tie,
            1.0 + 3.0 * tie,
            -(1.0 + tie),
            1.0 + tie + tie * tie,
            2f32.powi(-9) + 1.0,
            1.0 + 2f32.powi(-16) + 2f32.powi(-17),
            // NaN, subnormals (flushed), and normal values whose low part would be subnormal.
            f32::NAN,
            2f32.powi(-120) * (1.0 + 2f32.powi(-10)),
            -(2f32.powi(-125) + 2f32.powi(-140)),
            f32::MIN_POSITIVE * 1.5,
            65504.0,
            3.0e-39,
            -f32::MIN_POSITIVE,
            1.0e-38,
            1.5,
            -7.25e5,
            2f32.powi(-126) + 2f32.powi(-140),
            0.3333,
            -1e-4,
            f32::EPSILON,
            -2.0e-39,
        ];
        assert_eq!(specials.len(), 2 * 16);
        specials.chunks(16).for_each(check);
    }

    #[test]
    fn packed_blocks_hold_each_weight_part_where_the_tiles_read_it() {
        let (d_in, d_out) = (40, 20);
        let weight: Vec<f32> = (0..d_in * d_out).map(|i| 0.37 + i as f32 * 0.01).collect();
        let w = PackedWeight::new(&weight, d_in, d_out);
        assert_eq!((w.k_pad, w.col_tiles), (64, 2));
        // The low part of k = 35 (step 1, depth 3), column 18 (tile 1, column 2): block
        // (step 1 * 2 tiles + tile 1) * 2 parts + low = 7, line 3 / 2 = 1, element 2 * 2 + 1.
        let line = w.blocks[7 * 16 + 1];
        assert_eq!(line.0[5], split(weight[35 * d_out + 18])[1]);
        assert_eq!(w.blocks[6 * 16 + 1].0[5], split(weight[35 * d_out + 18])[0]);
        // Padding beyond d_in (k = 40 and 41 are line 4 of step 1) and d_out stays zero.
        assert!(w.blocks[6 * 16 + 4].0.iter().all(|&v| v == 0));
        assert!(w.blocks[6 * 16].0[8..].iter().all(|&v| v == 0));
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

    struct Layer {
        weight: PackedWeight,
        bias: Vec<f32>,
        relu: bool,
    }

    impl ChainLayer for Layer {
        fn weight(&self) -> &PackedWeight {
            &self.weight
        }
        fn bias(&self) -> &[f32] {
            &self.bias
        }
        fn relu(&self) -> bool {
            self.relu
        }
    }

    #[test]
    fn chained_products_give_the_layer_by_layer_products_bit_for_bit() {
        if !available() {
            eprintln!("skipped: this machine has no usable AMX-BF16 tiles");
            return;
        }
        // Widths 40 -> 64 -> 32 -> 96 -> 48: a ragged first depth, inner widths of one to three
        // k steps, a last width of an odd column tile; an inner layer without ReLU hands negatives on.
        let widths = [40, 64, 32, 96, 48];
        let relus = [true, false, true, false];
        let layers: Vec<Layer> = (0..4)
            .map(|i| Layer {
                weight: PackedWeight::new(
                    &values(widths[i] * widths[i + 1], 10 + i as u64),
                    widths[i],
                    widths[i + 1],
                ),
                bias: values(widths[i + 1], 20 + i as u64),
                relu: relus[i],
            })
            .collect();
        // One row, a row tail, whole blocks, and more rows than one chunk.
        for rows in [1, 45, 64, 300] {
            let x = values(rows * widths[0], rows as u64);
            let mut want = x.clone();
            for l in &layers {
                let mut next = vec![f32::NAN; rows * l.weight.d_out];
                product(
                    &want,
                    rows,
                    &l.weight,
                    &mut next,
                    false,
                    Some((&l.bias, l.relu)),
                );
                want = next;
            }
            let mut got = vec![f32::NAN; rows * widths[4]];
            product_chain(&x, rows, &layers, &mut got);
            assert!(
                want.iter().any(|&v| v < 0.0),
                "the last layer has negatives"
            );
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!(g == w, "{rows} rows, element {i}: chained {g} against {w}");
            }
        }
    }

    #[test]
    fn tile_product_matches_f64_within_the_split_error_bound() {
        if !available() {
            eprintln!("skipped: this machine has no usable AMX-BF16 tiles");
            return;
        }
        // Tails in every dimension (rows not a multiple of 32, d_in of 32, d_out of 16 or 32), an
        // odd last column tile, and more rows than one chunk.
        let shapes = [
            (1, 32, 16),
            (45, 40, 20),
            (100, 256, 512),
            (33, 7, 48),
            (300, 64, 48),
            (130, 32, 16),
        ];
        for (i, &(rows, d_in, d_out)) in shapes.iter().enumerate() {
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
            // One bf16 product a pair, what a lost low part would leave.
            let hi = |v: f32| bf16_value(bf16_bits(v)) as f64;
            let plain_bf16 = |r: usize, c: usize| -> f64 {
                (0..d_in)
                    .map(|k| hi(x[r * d_in + k]) * hi(weight[k * d_out + c]))
                    .sum()
            };
            let (mut ours, mut plain) = (0.0f64, 0.0f64);
            for r in 0..rows {
                for c in 0..d_out {
                    let (mut exact, mut scale) = (0.0f64, 0.0f64);
                    for k in 0..d_in {
                        let p = x[r * d_in + k] as f64 * weight[k * d_out + c] as f64;
                        exact += p;
                        scale += p.abs();
                    }
                    // The dropped lo·lo and the two parts' residuals (2^-16 each), plus f32
                    // accumulation over the three terms.
                    let bound = (3.0 * 2f64.powi(-16) + 3.0 * d_in as f64 * 2f64.powi(-24)) * scale;
                    let got = out[r * d_out + c] as f64;
                    ours = ours.max((got - exact).abs() / scale);
                    plain = plain.max((plain_bf16(r, c) - exact).abs() / scale);
                    assert!(
                        (got - exact).abs() <= bound,
                        "{rows}x{d_in}x{d_out} at ({r}, {c}): {got} against {exact}"
                    );
                    // Accumulating onto 1 rounds differently, within the same bound.
                    let summed = summed[r * d_out + c] as f64 - 1.0;
                    assert!(
                        (summed - exact).abs() <= bound + 2e-7,
                        "accumulated at ({r}, {c}): {summed} against {exact}"
                    );
                    let want = (got + bias[c] as f64).max(0.0);
                    assert!((activated[r * d_out + c] as f64 - want).abs() <= 1e-6 * (1.0 + want));
                }
            }
            assert!(
                ours * 50.0 < plain,
                "{rows}x{d_in}x{d_out}: split error {ours:.1e} is not far below bf16's {plain:.1e}"
            );
        }
    }
}
