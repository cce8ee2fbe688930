//! The CPU stages that turn a raw cloud into network input, one file a stage.

mod graph;
mod sample;

pub use graph::build_graph;
pub use sample::{SampledCloud, sample_cloud};
