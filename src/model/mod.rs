//! The Feature Proposal Network as burn defines it (training and the reference forward), its
//! configuration and its model files; `crate::inference` runs it on the CPU.

mod config;
mod file;
mod fpn;
mod input;
mod mlp;
mod segment;

pub use config::{ConfigShapeError, FpnConfig};
pub use file::{
    MANIFEST_FILE, MANIFEST_FORMAT, ModelError, ModelFiles, ModelManifest, Provenance,
    WEIGHTS_FILE, default_model_dir, read_verified,
};
pub use fpn::{Fpn, FpnOutput, SIGMA_FLOOR};
pub use input::{FpnBatch, PreparedCloud};
pub use mlp::Mlp;
pub use segment::segment_max;
