//! Measurements of this machine and of detection, for `usip bench`.

pub mod cpu;
mod idle_memory;
mod int16_peak;
mod sgemm;
mod tile_peak;

pub use idle_memory::{IdleMemory, idle_memory};
pub use int16_peak::int16_peak_gops;
pub use sgemm::sgemm_gflops;
pub use tile_peak::tile_peak_gflops;
