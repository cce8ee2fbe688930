//! Measurements of this machine and of detection, for `usip bench`.

mod sgemm;

pub use sgemm::sgemm_gflops;
