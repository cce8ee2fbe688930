//! The AMX tiles' own bf16 peak, the bound `usip bench` holds the tiled layers to.

#[cfg(target_arch = "x86_64")]
use std::arch::asm;

use crate::inference::amx::available;
#[cfg(target_arch = "x86_64")]
use crate::inference::amx::{Line, TILE_K, TILE_ROWS, TileConfig};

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
