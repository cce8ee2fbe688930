//! Deterministic preprocessing: voxel-grid averaging, subsampling to N points, normals.

mod cell_table;
mod eigen3;
mod normals;
mod subsample;
mod voxel;

pub use normals::{SurfaceNormal, estimate_normals, estimate_normals_of_leaves};
pub use subsample::random_subsample;
pub use voxel::{voxel_downsample, voxel_downsample_points};
