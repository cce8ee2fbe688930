//! The Feature Proposal Network in burn, its configuration and its model files.

mod amx;
mod config;
mod cpu_forward;
mod dense;
mod file;
mod folded;
mod fpn;
mod input;
mod mlp;
mod segment;

pub use amx::{available as tiles_available, tile_peak_gflops};
pub use config::FpnConfig;
pub use dense::{Dense, DenseChain, Matmul};
pub use file::{
    MANIFEST_FORMAT, ModelError, ModelFiles, ModelManifest, Provenance, default_model_dir,
};
pub use folded::FoldedFpn;
pub use fpn::{Fpn, FpnOutput, SIGMA_FLOOR};
pub use input::{FpnBatch, PreparedCloud};
pub use mlp::Mlp;
pub use segment::segment_max;
