use serde::{Deserialize, Serialize};

use super::DetectError;
use crate::register::describe::DescriptorKind;

/// What the caller asks of one detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectOptions {
    /// How many keypoints to return (1..=M).
    pub keypoint_count: usize,
    /// Keep only keypoints with sigma strictly below this; None keeps all.
    pub sigma_threshold: Option<f32>,
    /// Greedy non-maximum suppression radius in metres, smallest sigma first; 0 turns it off.
    pub nms_radius: f32,
    /// Seeds the random subsampling and FPS, so equal inputs give bitwise equal keypoints.
    pub seed: u64,
    /// A descriptor for every keypoint, taken on the voxel cloud; None computes none.
    pub descriptor: Option<DescriptorKind>,
    /// The descriptor's support radius in metres; None takes the descriptor's default.
    pub descriptor_radius: Option<f32>,
    /// The sensor's position in the cloud's frame, which normals turn towards; None is the
    /// origin (a scan in its sensor's frame).
    pub viewpoint: Option<[f32; 3]>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            keypoint_count: 128,
            sigma_threshold: None,
            nms_radius: 0.0,
            seed: 0,
            descriptor: None,
            descriptor_radius: None,
            viewpoint: None,
        }
    }
}

impl DetectOptions {
    /// Checks every field against its limit; `max_keypoints` is the detector's M.
    pub fn validate(&self, max_keypoints: usize) -> Result<(), DetectError> {
        if self.keypoint_count == 0 || self.keypoint_count > max_keypoints {
            return Err(DetectError::KeypointCount {
                got: self.keypoint_count,
                max: max_keypoints,
            });
        }
        if let Some(t) = self.sigma_threshold
            && !(t.is_finite() && t > 0.0)
        {
            return Err(DetectError::SigmaThreshold { got: t });
        }
        if !(self.nms_radius.is_finite() && self.nms_radius >= 0.0) {
            return Err(DetectError::NmsRadius {
                got: self.nms_radius,
            });
        }
        if let Some(v) = self.viewpoint
            && !v.iter().all(|c| c.is_finite())
        {
            return Err(DetectError::Viewpoint { got: v });
        }
        if let Some(r) = self.descriptor_radius {
            crate::register::describe::check_radius(r).map_err(DetectError::Describe)?;
        }
        Ok(())
    }

    /// Where normals face: the asked viewpoint, else the origin.
    pub fn viewpoint_or_origin(&self) -> [f32; 3] {
        self.viewpoint.unwrap_or([0.0; 3])
    }

    /// The descriptor asked for and its radius, defaults filled in.
    pub fn descriptor_settings(&self) -> Option<(DescriptorKind, f32)> {
        self.descriptor
            .map(|k| (k, self.descriptor_radius.unwrap_or(k.default_radius())))
    }
}
