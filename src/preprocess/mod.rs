//! Deterministic preprocessing: voxel-grid averaging, subsampling to N points, normals.

mod eigen3;
mod normals;
mod subsample;
mod voxel;

pub use normals::{SurfaceNormal, estimate_normals};
pub use subsample::random_subsample;
pub use voxel::voxel_downsample;
