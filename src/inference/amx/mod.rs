//! f32 matrix products on Intel AMX tiles. Each f32 is split into a bf16 high part and a bf16
//! low part, and `x w` is taken as `hi·hi + hi·lo + lo·hi`, accumulated in f32 by the tiles. The
//! two parts together keep 16 of f32's 24 bits, so a product is off by at most 3·2^-16 (4.6e-5)
//! relative (about 1e-5 typically; f32 rounds to 6e-8), for three bf16 tile products, each of
//! which does sixteen times the multiply-adds of an AVX-512 FMA a cycle.
//!
//! No crate offers AMX kernels and the intrinsics are unstable, so the few tile instructions are
//! written as inline assembly.

use std::cell::RefCell;
use std::sync::OnceLock;

mod kernel;
mod split;

pub(crate) use kernel::TileConfig;
pub use kernel::{ChainLayer, PackedWeight, chains_after, product, product_chain};

/// Tile rows (of A and of the accumulators) and the k-depth of one tile in bf16 elements.
pub(crate) const TILE_ROWS: usize = 16;
pub(crate) const TILE_K: usize = 32;
/// Rows of x one pass covers: two A tiles share every B tile loaded.
pub(super) const BLOCK_ROWS: usize = 2 * TILE_ROWS;
/// x's rows are processed this many at a time against every column tile, so that their split
/// copy stays in L2 while all of the weight passes (5% faster than all rows at once).
pub(super) const CHUNK_ROWS: usize = 128;

/// 32 bf16, one tile row of 64 bytes; aligned so that no tile row straddles two cache lines.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C, align(64))]
pub(crate) struct Line(pub(super) [u16; TILE_K]);

thread_local! {
    /// Each worker's split copies of x (a chain's layers hand over between the two), kept
    /// across calls so the hot path does not allocate.
    pub(super) static SPLIT: RefCell<[Vec<Line>; 2]> = const { RefCell::new([Vec::new(), Vec::new()]) };
}

/// Whether this CPU has AMX-BF16 tiles and the kernel lets this process use them (checked once).
/// `USIP_KERNELS=portable` turns them off.
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    crate::kernels::beyond_avx2() && *AVAILABLE.get_or_init(request_tiles)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tiles() -> bool {
    // CPUID leaf 7: EDX bit 22 is AMX-BF16, bit 24 AMX-TILE.
    let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
    if leaf7.edx & (1 << 22) == 0
        || leaf7.edx & (1 << 24) == 0
        || !(std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bf16"))
    {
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

#[cfg(test)]
mod tests {
    use super::kernel::*;
    use super::split::*;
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
            return crate::require::skip(
                "avx512bf16",
                "no AVX512-BF16 kernels here, so only the scalar split runs",
            );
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
            return crate::require::skip("amx", "this machine has no usable AMX-BF16 tiles");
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
            return crate::require::skip("amx", "this machine has no usable AMX-BF16 tiles");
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
