//! The tile products: weights packed for `tdpbf16ps`, the blocked product of split rows and
//! the chain whose blocks are biased, rectified and split straight into the next layer's tiles.

#[cfg(target_arch = "x86_64")]
use std::arch::asm;

use super::split::*;
use super::{BLOCK_ROWS, CHUNK_ROWS, Line, SPLIT, TILE_K, TILE_ROWS, available};
use crate::inference::rows::{bias_act, grown};

/// A weight `[d_in, d_out]` laid out for the tiles: its high and its low bf16 parts, padded to
/// 32-deep k steps and to whole pairs of 16-wide column tiles (so every block is a pair, and an
/// odd last tile multiplies zeros), block after block in the pair-interleaved order `tdpbf16ps`
/// reads B in.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedWeight {
    pub(super) d_in: usize,
    pub(super) d_out: usize,
    /// `d_in` rounded up to whole k steps.
    pub(super) k_pad: usize,
    /// Column tiles, an even number.
    pub(super) col_tiles: usize,
    /// `[k step][column tile][part (high, low)]` blocks of 16 lines: line `p`, element `2c + i`
    /// holds that part of `w[k0 + 2p + i][c0 + c]`. A pair of column tiles' four blocks are then
    /// 1 KiB apart, which the kernel reaches by fixed displacements.
    pub(super) blocks: Vec<Line>,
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

/// The palette-1 configuration: all eight tiles 16 rows of 64 bytes.
#[repr(C, align(64))]
pub(crate) struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    bytes_per_row: [u16; 16],
    rows: [u8; 16],
}

impl TileConfig {
    pub(crate) fn all_full() -> Self {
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
pub(super) struct EdgeBlock([f32; BLOCK_ROWS * 32]);

/// Where [`tile_product`] puts the product.
pub(super) enum Sink<'a> {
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
pub(super) unsafe fn tile_product(split: &[Line], rows: usize, w: &PackedWeight, mut sink: Sink) {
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
                            // SAFETY: the tiles are configured (this function's contract) and
                            // `c` starts a 32 x 32 block of `out` with row stride `d_out` floats.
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
pub(super) unsafe fn split_block(block: &EdgeBlock, bias: &[f32], relu: bool, tiles: &mut [Line]) {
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
pub(super) struct Block {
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
pub(super) unsafe fn block_product(block: &Block, c: *mut f32, c_stride: usize, load: bool) {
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

/// Copies (or adds) the valid rows and columns of an edge block into `out`.
pub(super) fn store_edge(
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
