//! What the server tells clients about a model it serves.

use serde::{Deserialize, Serialize};

use crate::detect::Detector;
use crate::register::DescriptorKind;

/// The served model's identity and input limits, filled from its manifest at load time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    pub name: String,
    pub version: String,
    /// The model configuration as the manifest holds it.
    pub config: serde_json::Value,
    /// SHA-256 of the weights file, hex.
    pub sha256: String,
    /// Fewest points a cloud must have for the model to run.
    pub min_points: usize,
    /// Most keypoints one detection can return (M).
    pub max_keypoints: usize,
    /// Bytes of its weights: the size of the weights file it was loaded from; 0 = not from a file.
    #[serde(default)]
    pub memory_bytes: u64,
    /// The descriptors requests may ask of it, by name (`fpfh`, `shot`, and `learned` when its
    /// folder ships one): [`ModelInfo::descriptors_of`].
    #[serde(default)]
    pub descriptors: Vec<String>,
}

impl ModelInfo {
    /// What `detector` serves: FPFH and SHOT always, its learned descriptor when it has one.
    pub fn descriptors_of(detector: &dyn Detector) -> Vec<String> {
        let mut kinds = vec![DescriptorKind::Fpfh, DescriptorKind::Shot];
        if detector.learned_descriptor().is_some() {
            kinds.push(DescriptorKind::Learned);
        }
        kinds.into_iter().map(|k| k.name().to_string()).collect()
    }
}

#[cfg(test)]
impl ModelInfo {
    pub(crate) fn for_tests(min_points: usize, max_keypoints: usize) -> Self {
        Self {
            name: "test-echo".into(),
            version: "0.0.0-test".into(),
            config: serde_json::json!({ "max_keypoints": max_keypoints }),
            sha256: "0".repeat(64),
            min_points,
            max_keypoints,
            memory_bytes: 0,
            descriptors: vec!["fpfh".into(), "shot".into()],
        }
    }
}
