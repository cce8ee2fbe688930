//! The detection API shared by the USIP network and the classical detectors.

mod calibration;
mod error;
mod int8;
mod keypoints;
mod options;
mod usip;

pub use calibration::{
    ProposalShift, TILE_MOVE, TILE_SIGMA, calibration_scene, proposal_difference,
};
pub use error::DetectError;
pub use int8::{
    AUTO_DISTANCE, AUTO_SHARE, INT8_FILE, INT8_FORMAT, Int8Calibration, Precision, share_within,
};
pub use keypoints::{Keypoint, Keypoints, StageTimings};
pub use options::DetectOptions;
pub use usip::{DEFAULT_MAX_POINTS, UsipDetector, describe_keypoints, select_keypoints};

use crate::cloud::PointCloud;

/// A keypoint detector: a cloud in, keypoints sorted by ascending sigma (most stable first) out.
pub trait Detector: Send + Sync {
    /// Short name used in tables and on the command line (`usip`, `iss`, ...).
    fn name(&self) -> &str;

    /// Largest keypoint count this detector accepts (M for the network).
    fn max_keypoints(&self) -> usize;

    fn detect(&self, cloud: &PointCloud, options: &DetectOptions)
    -> Result<Keypoints, DetectError>;

    /// The learned descriptor the detector's model ships, if any (classical detectors: none).
    fn learned_descriptor(&self) -> Option<&crate::descriptor::LearnedDescriptor> {
        None
    }

    /// One result per cloud, in order; one bad cloud does not fail the rest.
    fn detect_batch(
        &self,
        clouds: &[&PointCloud],
        options: &[DetectOptions],
    ) -> Vec<Result<Keypoints, DetectError>> {
        clouds
            .iter()
            .zip(options)
            .map(|(c, o)| self.detect(c, o))
            .collect()
    }
}
