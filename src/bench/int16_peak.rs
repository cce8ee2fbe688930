//! The CPU's own peak for the int16 kernel's instruction, the bound `usip bench` holds
//! `--precision int16` to: `vpdpwssd` where the int16 products run on AVX-512 VNNI,
//! `vpmaddwd` and `vpaddd` where they run on AVX2.

/// The int16 kernel's multiply-add peak on every rayon thread at once, in GOPS (two operations
/// a multiply-add, as GFLOPS count them), with the instruction it timed; accumulators that stay
/// in registers, so no memory traffic limits it. None where the products run portable code.
pub fn int16_peak_gops() -> Option<(f64, &'static str)> {
    #[cfg(target_arch = "x86_64")]
    {
        let per_thread: fn(usize) -> f64 = match crate::inference::int16::kernel_name() {
            // SAFETY: the kernel name says AVX-512F and AVX-512 VNNI are present.
            "avx512-vnni" => |n| unsafe { vnni_gops(n) },
            // SAFETY: the kernel name says AVX2 is present.
            "avx2" => |n| unsafe { avx2_gops(n) },
            _ => return None,
        };
        let name = match crate::inference::int16::kernel_name() {
            "avx512-vnni" => "vpdpwssd",
            _ => "vpmaddwd + vpaddd",
        };
        let gops = rayon::broadcast(|_| per_thread(2_000_000)).iter().sum();
        Some((gops, name))
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// Chains of accumulations a loop keeps in flight: more than a multiply-add's latency times
/// the ports that take it.
const CHAINS: usize = 12;

/// GOPS of `iterations` rounds of [`CHAINS`] independent `vpdpwssd` (32 multiply-adds each).
///
/// # Safety
/// The CPU must have AVX-512F and AVX-512 VNNI.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn vnni_gops(iterations: usize) -> f64 {
    use std::arch::x86_64::*;
    use std::hint::black_box;
    let (a, b) = (
        _mm512_set1_epi32(black_box(0x0001_0002)),
        _mm512_set1_epi32(black_box(0x0003_0001)),
    );
    let mut acc = [_mm512_setzero_si512(); CHAINS];
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        for v in acc.iter_mut() {
            *v = _mm512_dpwssd_epi32(*v, a, b);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    black_box(acc);
    (iterations * CHAINS * 32 * 2) as f64 / seconds / 1e9
}

/// GOPS of `iterations` rounds of [`CHAINS`] independent `vpmaddwd` + `vpaddd` (16
/// multiply-adds each). Each product reads its own accumulator, so it cannot be hoisted out of
/// the loop.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn avx2_gops(iterations: usize) -> f64 {
    use std::arch::x86_64::*;
    use std::hint::black_box;
    let b = _mm256_set1_epi32(black_box(0x0003_0001));
    let mut acc = [_mm256_set1_epi32(black_box(1)); CHAINS];
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        for v in acc.iter_mut() {
            *v = _mm256_add_epi32(*v, _mm256_madd_epi16(*v, b));
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    black_box(acc);
    (iterations * CHAINS * 16 * 2) as f64 / seconds / 1e9
}
