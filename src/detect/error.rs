use thiserror::Error;

use crate::cloud::CloudError;

/// Why a detection request was refused or failed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DetectError {
    #[error(transparent)]
    Cloud(#[from] CloudError),
    #[error("keypoint_count must be in 1..={max}, got {got}")]
    KeypointCount { got: usize, max: usize },
    #[error("sigma_threshold must be a positive finite number, got {got}")]
    SigmaThreshold { got: f32 },
    #[error("nms_radius must be a finite number >= 0, got {got}")]
    NmsRadius { got: f32 },
    #[error("viewpoint must be three finite coordinates in metres, got {got:?}")]
    Viewpoint { got: [f32; 3] },
    #[error(
        "after the {voxel} m voxel grid the cloud keeps {got} points, fewer than the {min} the model needs"
    )]
    TooFewAfterVoxel { got: usize, min: usize, voxel: f32 },
    #[error(transparent)]
    Describe(crate::register::RegisterError),
    #[error("inference failed: {0}")]
    Inference(String),
}
