use serde::{Deserialize, Serialize};

use crate::register::describe::{Descriptors, SharedSupport};

/// One interest point: its position and its saliency uncertainty (smaller = more stable).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    pub position: [f32; 3],
    pub sigma: f32,
}

/// Seconds spent in each stage of one detection.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimings {
    pub preprocess: f64,
    pub normals: f64,
    pub sampling: f64,
    pub grouping: f64,
    pub network: f64,
    pub select: f64,
    /// Descriptors at the keypoints, with the voxel cloud's normals.
    #[serde(default)]
    pub describe: f64,
}

impl StageTimings {
    pub fn total(&self) -> f64 {
        self.preprocess
            + self.normals
            + self.sampling
            + self.grouping
            + self.network
            + self.select
            + self.describe
    }
}

/// A detector's answer for one cloud.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Keypoints {
    /// Sorted by ascending sigma.
    pub points: Vec<Keypoint>,
    /// Candidates the detector produced before the sigma threshold, NMS and the count cut.
    pub proposals: usize,
    pub timings: StageTimings,
    /// One a keypoint, in the same order, when the options asked for them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub descriptors: Option<Descriptors>,
    /// The voxel cloud the descriptors were taken on (for a registration's refinement).
    #[serde(skip)]
    pub support: Option<SharedSupport>,
}
