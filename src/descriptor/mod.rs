//! The learned keypoint descriptor: the supplementary's "Our Desc." after 3DFeat-Net's, trained
//! with strong supervision on simulated pairs whose poses are known exactly (docs/descriptor.md).

/// Floats a descriptor (3DFeat-Net's dimension).
pub const DESCRIPTOR_DIM: usize = 32;
/// Radius of a keypoint's neighbourhood in metres (3DFeat-Net's cluster radius).
pub const DESCRIPTOR_RADIUS: f32 = 2.0;

mod cluster;
mod cpu;
pub mod dataset;
mod file;
pub mod loss;
mod network;
mod trainer;

pub use cluster::{CLUSTER_POINTS, POINT_FEATURES, cluster_features};
pub use cpu::LearnedDescriptor;
pub use file::{
    DESCRIPTOR_FILE, DescriptorManifest, load_descriptor, load_descriptor_net, save_descriptor,
};
pub use network::DescriptorNet;
pub use trainer::{DescriptorRun, DescriptorSettings, inlier_ratio, train_descriptor};
