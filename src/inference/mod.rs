//! The CPU inference path: the trained network read into folded dense layers (batch norm folded,
//! per-node factoring) and run block by block on the f32 or the AMX tile kernels.

pub(crate) mod amx;
mod cpu_forward;
mod dense;
mod folded;
mod rows;

pub use amx::available as tiles_available;
pub use dense::{Dense, DenseChain, Matmul};
pub use folded::FoldedFpn;
