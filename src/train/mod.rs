//! Unsupervised training of the FPN with the probabilistic chamfer and point-to-point losses.

mod checkpoint;
mod curves;
mod data;
pub mod loss;
mod pairs;
mod schedule;
mod step;
mod thinning;
mod trainer;
mod validate;

pub use checkpoint::{Cadence, Checkpoint, CheckpointState};
pub use curves::{write_curves, write_loss_curves};
pub use data::{ScanSet, batch_for_step, prefetch};
pub use pairs::{Augment, Rotation, TrainPair, make_pair};
pub use schedule::LrSchedule;
pub use step::{StepStats, train_step};
pub use thinning::Thinning;
pub use trainer::{TrainRun, train};
pub use validate::{ValidationPair, validation_pairs, validation_repeatability};

use serde::{Deserialize, Serialize};

use crate::model::FpnConfig;

/// Everything that defines a training run; stored in checkpoints and the model manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    pub fpn: FpnConfig,
    pub batch: usize,
    pub steps: u64,
    pub lr: LrSchedule,
    /// Weight of the point-to-point loss.
    pub lambda: f32,
    pub augment: Augment,
    pub seed: u64,
    /// Validation every this many steps (0 = only at the end).
    pub validate_every: u64,
    /// Keypoints and epsilon of the validation repeatability.
    pub validate_keypoints: usize,
    pub validate_epsilon: f32,
}
