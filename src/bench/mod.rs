//! Measurements of this machine and of detection, for `usip bench`.

pub mod cpu;
mod sgemm;
mod tile_peak;

pub use sgemm::sgemm_gflops;
pub use tile_peak::tile_peak_gflops;
