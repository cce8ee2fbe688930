//! The CPU inference path: the trained network read into folded dense layers (batch norm folded,
//! per-node factoring) and run block by block on the f32 or the AMX tile kernels.

pub(crate) mod amx;
mod cpu_forward;
mod dense;
mod folded;
pub mod int16;
pub mod int8;
mod rows;

pub use amx::available as tiles_available;
pub use dense::{Dense, DenseChain, Form, Matmul, max_over_groups};
pub use folded::FoldedFpn;
pub(crate) use folded::fold_layer;
#[cfg(test)]
pub(crate) use folded::values;
pub use rows::bias_act;
pub(crate) use rows::grown;
