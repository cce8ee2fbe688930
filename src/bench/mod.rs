//! Measurements of this machine and of detection, for `usip bench`.

pub mod cpu;
mod idle_memory;
mod sgemm;
mod tile_peak;

pub use idle_memory::{IdleMemory, idle_memory};
pub use sgemm::sgemm_gflops;
pub use tile_peak::tile_peak_gflops;
