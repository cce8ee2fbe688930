//! How the C allocator hands back large blocks. A detection allocates a few megabytes of
//! scratch (the voxel grid's runs, tables and cells, the network's activations). By default
//! glibc serves blocks over its mmap threshold with fresh mappings and unmaps them when freed,
//! and trims its arenas' tops, so the next request faults every page in again and the kernel
//! clears each: in `usip serve` the voxel grid took 4.6-5.8 ms a raw scan against 2.8-2.9 ms
//! with the blocks kept (`docs/performance.md`). Kept blocks fragment under open streams, to well
//! over the live data ("Memory" there); an idle server hands them back (`serve::idle_trim`).

/// The largest mmap threshold glibc accepts on 64-bit targets (its `DEFAULT_MMAP_THRESHOLD_MAX`).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;
/// Free memory an arena keeps at its top before it gives any back.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD: libc::c_int = 512 << 20;

/// Serves blocks up to 32 MiB from the arenas and keeps up to 512 MiB of freed memory there,
/// where the allocator is glibc's; elsewhere it does nothing. Returns whether both settings took.
/// Call it first thing, before threads start allocating.
pub fn keep_freed_blocks() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes the allocator's parameters; it takes plain integers and
        // returns 0 where it refuses one.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    false
}

/// Hands the arenas' free pages back to the kernel (glibc's `malloc_trim`), where the allocator
/// is glibc's; elsewhere it does nothing. Returns whether any memory was released.
pub fn release_freed() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: malloc_trim only returns free pages of the allocator's own arenas to the
        // kernel; live blocks are untouched.
        unsafe { libc::malloc_trim(0) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    false
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_both_settings() {
        assert!(super::keep_freed_blocks());
    }
}
