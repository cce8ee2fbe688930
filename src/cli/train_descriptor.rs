use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use usip::descriptor::loss::TripletSettings;
use usip::descriptor::{DescriptorRun, DescriptorSettings, train_descriptor};
use usip::train::LrSchedule;

/// Train the learned keypoint descriptor on simulated sequences with their true poses, at the
/// keypoints of a USIP model; writes that model's folder with the descriptor beside it.
#[derive(Debug, Args)]
pub struct TrainDescriptorArgs {
    /// KITTI odometry root with poses (e.g. from `usip simulate`).
    #[arg(long)]
    pub data: PathBuf,
    /// The USIP model folder whose keypoints (all its proposals) are described.
    #[arg(long)]
    pub detector: PathBuf,
    /// Output folder: checkpoint/, log.jsonl, loss.svg and the model with its descriptor.
    #[arg(long)]
    pub out: PathBuf,
    /// Optimisation steps.
    #[arg(long, default_value_t = 3000)]
    pub steps: u64,
    /// Scan pairs a step (each gives triplets both ways).
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// Initial learning rate (Adam).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Halve the learning rate every this many steps.
    #[arg(long, default_value_t = 1000)]
    pub lr_halve_every: u64,
    /// A positive keypoint lies within this many metres of its anchor under the true pose.
    #[arg(long, default_value_t = 0.5)]
    pub rho: f32,
    /// A negative keypoint lies beyond this many metres.
    #[arg(long, default_value_t = 1.0)]
    pub negative_beyond: f32,
    /// Margin of the triplet hinge (3DFeat-Net's 0.2).
    #[arg(long, default_value_t = 0.2)]
    pub margin: f32,
    /// Upper bound xi of sigma in the anchor weight max(xi - sigma, 0).
    #[arg(long, default_value_t = 2.0)]
    pub xi: f32,
    /// Nearest and farthest sensor distance of a training pair, metres.
    #[arg(long, value_delimiter = ',', default_values_t = [2.0, 12.0])]
    pub pair_distance: Vec<f64>,
    /// Detect every this many scans of a sequence.
    #[arg(long, default_value_t = 2)]
    pub stride: usize,
    /// Sequences held out for validation.
    #[arg(long, value_delimiter = ',', default_value = "03")]
    pub validation_sequences: Vec<String>,
    /// Validate every this many steps.
    #[arg(long, default_value_t = 250)]
    pub validate_every: u64,
    /// Seed of initialisation and batches.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Minutes between checkpoints.
    #[arg(long, default_value_t = 3.0)]
    pub checkpoint_minutes: f64,
}

impl TrainDescriptorArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.pair_distance.len() == 2 && self.pair_distance[0] < self.pair_distance[1],
            "--pair-distance takes MIN,MAX with MIN < MAX"
        );
        let settings = DescriptorSettings {
            triplets: TripletSettings {
                rho: self.rho,
                negative_beyond: self.negative_beyond,
                margin: self.margin,
                xi: self.xi,
            },
            batch: self.batch,
            steps: self.steps,
            lr: LrSchedule {
                initial: self.lr,
                halve_every: self.lr_halve_every,
                min: 1e-5,
            },
            seed: self.seed,
            pair_distance: (self.pair_distance[0], self.pair_distance[1]),
            stride: self.stride,
            validate_every: self.validate_every,
        };
        let run = DescriptorRun {
            settings,
            data: self.data,
            validation_sequences: self.validation_sequences,
            detector: self.detector,
            out: self.out,
            resume: self.resume,
            checkpoint_every: Duration::from_secs_f64(self.checkpoint_minutes * 60.0),
            command: usip::paths::command_line(std::env::args()),
        };
        let manifest = train_descriptor(&run)?;
        println!("{}", serde_json::to_string_pretty(&manifest.descriptor)?);
        Ok(())
    }
}
