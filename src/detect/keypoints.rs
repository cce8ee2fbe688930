use serde::{Deserialize, Serialize};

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
}

impl StageTimings {
    pub fn total(&self) -> f64 {
        self.preprocess + self.normals + self.sampling + self.grouping + self.network + self.select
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
}
