//! The CPU stages that turn a raw cloud into network input, one file a stage.

mod graph;
mod sample;

pub use graph::{Graph, build_graph, build_nodes};
pub use sample::{
    SampledCloud, VoxelSample, sample_cloud, sample_points, sample_points_keeping_voxels,
};
