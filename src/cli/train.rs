use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;

use usip::model::FpnConfig;
use usip::train::{Augment, LrSchedule, Rotation, Thinning, TrainRun, TrainSettings, train};

/// Train the FPN without labels on a KITTI-layout dataset (e.g. from `usip simulate`).
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// KITTI odometry root (sequences/NN/velodyne/*.bin); repeat it (or separate by commas) to
    /// train on a mix, one root a sensor profile.
    #[arg(long, required = true, value_delimiter = ',')]
    pub data: Vec<PathBuf>,
    /// Network configuration: a built-in name (paper, small, tiny) or a JSON file.
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Output directory: checkpoint/, log.jsonl, loss plots and the final model.
    #[arg(long)]
    pub out: PathBuf,
    /// Optimisation steps.
    #[arg(long, default_value_t = 4000)]
    pub steps: u64,
    /// Pairs per step.
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// Fine-tune: start from this model directory's weights (same configuration), fresh optimiser.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Initial learning rate (Adam).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Halve the learning rate every this many steps (the reference: every 10 epochs).
    #[arg(long, default_value_t = 1500)]
    pub lr_halve_every: u64,
    /// Weight of the point-to-point loss (the reference's KITTI value).
    #[arg(long, default_value_t = 0.01)]
    pub lambda: f32,
    /// Rotations of training pairs.
    #[arg(long, value_enum, default_value_t = Rotation::Yaw)]
    pub rotation: Rotation,
    /// Density augmentation: each view keeps a fraction of the scan's points drawn from
    /// [this, 1] (1 = off).
    #[arg(long, default_value_t = 1.0, value_parser = fraction)]
    pub min_keep: f32,
    /// Beam dropout: each view drops every 0.3-degree elevation band with a probability drawn
    /// from [0, this] (0 = off), as if the lidar had fewer lasers.
    #[arg(long, default_value_t = 0.0, value_parser = fraction)]
    pub beam_dropout: f32,
    /// Seed of initialisation and data.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sequences held out for validation.
    #[arg(long, value_delimiter = ',', default_value = "03")]
    pub validation_sequences: Vec<String>,
    /// Validate every this many steps.
    #[arg(long, default_value_t = 250)]
    pub validate_every: u64,
    /// Minutes between checkpoints.
    #[arg(long, default_value_t = 3.0)]
    pub checkpoint_minutes: f64,
    /// Name recorded in the manifest.
    #[arg(long, default_value = "usip-kitti-sim")]
    pub name: String,
}

impl TrainArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let fpn = match FpnConfig::by_name(&self.config) {
            Some(c) => c,
            None => serde_json::from_slice(
                &std::fs::read(&self.config)
                    .with_context(|| format!("reading config {}", self.config))?,
            )
            .with_context(|| format!("parsing config {}", self.config))?,
        };
        fpn.validate().map_err(anyhow::Error::msg)?;
        let settings = TrainSettings {
            fpn,
            batch: self.batch,
            steps: self.steps,
            lr: LrSchedule {
                initial: self.lr,
                halve_every: self.lr_halve_every,
                min: 1e-5,
            },
            lambda: self.lambda,
            augment: Augment {
                rotation: self.rotation,
                thinning: Thinning {
                    min_keep: self.min_keep,
                    beam_dropout: self.beam_dropout,
                },
                ..Default::default()
            },
            seed: self.seed,
            validate_every: self.validate_every,
            validate_keypoints: 64,
            validate_epsilon: 0.5,
        };
        let run = TrainRun {
            settings,
            data: self.data.clone(),
            validation_sequences: self.validation_sequences.clone(),
            out: self.out.clone(),
            resume: self.resume,
            init: self.init.clone(),
            checkpoint_every: Duration::from_secs_f64(self.checkpoint_minutes * 60.0),
            command: usip::paths::command_line(std::env::args()),
            model_name: self.name.clone(),
        };
        let manifest = train(&run)?;
        println!("{}", serde_json::to_string_pretty(&manifest)?);
        Ok(())
    }
}

/// A fraction in [0, 1].
fn fraction(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|e| format!("{e}"))?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is not in [0, 1]"))
    }
}
