use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};

use crate::cloud;
use crate::detect::UsipDetector;
use crate::model::{Fpn, MANIFEST_FORMAT, ModelFiles, ModelManifest, Provenance};

use super::{
    Cadence, Checkpoint, CheckpointState, ScanSet, StepStats, TrainSettings, prefetch, train_step,
    validation_pairs, validation_repeatability, write_loss_curves,
};

/// A training run's inputs besides its settings.
#[derive(Debug, Clone)]
pub struct TrainRun {
    pub settings: TrainSettings,
    /// KITTI-layout roots, mixed.
    pub data: Vec<PathBuf>,
    pub validation_sequences: Vec<String>,
    pub out: PathBuf,
    pub resume: bool,
    /// Start from this model's weights (fine-tuning) instead of a random initialisation.
    pub init: Option<PathBuf>,
    pub checkpoint_every: Duration,
    /// The command line, recorded in the manifest.
    pub command: String,
    pub model_name: String,
}

/// Trains, checkpointing every few minutes; writes `log.jsonl` and finally the model
/// (`manifest.json` + `weights.bpk`) into `run.out`.
pub fn train(run: &TrainRun) -> anyhow::Result<ModelManifest> {
    let scans = ScanSet::open_all(&run.data, &run.validation_sequences)?;
    let device = Device::default().autodiff();
    let checkpoint = Checkpoint::new(&run.out);
    let optim = AdamConfig::new().init();
    let (mut fpn, mut optim, start, elapsed) = if run.resume && checkpoint.exists() {
        let (fpn, optim, state) = checkpoint.load(
            |st: &CheckpointState| Fpn::new(&st.settings.fpn, &device),
            optim,
        )?;
        // Only the step count may change on resume (to extend a finished run).
        let mut expected = state.settings.clone();
        expected.steps = run.settings.steps;
        if expected != run.settings {
            bail!(
                "--resume with other settings than the checkpoint's:\n checkpoint {}\n now        {}",
                serde_json::to_string(&expected)?,
                serde_json::to_string(&run.settings)?
            );
        }
        // --steps equal to the checkpoint's step exports that checkpoint as the model.
        if state.step > run.settings.steps {
            bail!(
                "the checkpoint is already at step {}; pass --steps {} or more",
                state.step,
                state.step
            );
        }
        (fpn, optim, state.step, state.elapsed)
    } else {
        if checkpoint.exists() {
            bail!(
                "{} holds a checkpoint; pass --resume or choose another --out",
                run.out.display()
            );
        }
        device.seed(run.settings.seed);
        let fpn = match &run.init {
            Some(dir) => {
                let (fpn, manifest) = ModelFiles::new(dir)
                    .load(&device)
                    .with_context(|| format!("--init {}", dir.display()))?;
                if manifest.config != run.settings.fpn {
                    bail!(
                        "--init {} is a {} model; this run trains {}",
                        dir.display(),
                        manifest.config.name,
                        run.settings.fpn.name
                    );
                }
                fpn
            }
            None => Fpn::new(&run.settings.fpn, &device),
        };
        (fpn, optim, 0, 0.0)
    };
    std::fs::create_dir_all(&run.out)?;
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run.out.join("log.jsonl"))
        .context("opening log.jsonl")?;

    let s = &run.settings;
    let val_scans: Vec<cloud::PointCloud> = scans
        .validation
        .iter()
        .step_by((scans.validation.len() / 24).max(1))
        .map(|p| cloud::read(p))
        .collect::<Result<_, _>>()?;
    let val_pairs = validation_pairs(&val_scans, s.seed ^ 0xfeed);

    let bar = ProgressBar::new(s.steps).with_position(start);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
        )
        .unwrap()
        .progress_chars("=> "),
    );
    let batches = prefetch(
        scans.train.clone(),
        s.fpn.clone(),
        s.augment.clone(),
        s.batch,
        s.seed,
        start..s.steps,
        2,
    );
    let mut cadence = Cadence::new(run.checkpoint_every, elapsed);
    let mut recent = StepStats::default();
    let mut last_val = None;
    for (step, pairs) in batches {
        let pairs = pairs?;
        let lr = s.lr.at(step);
        let (next, stats) = train_step(fpn, &mut optim, &pairs, lr, s.lambda, &device);
        fpn = next;
        if !stats.loss.is_finite() {
            bail!(
                "loss became {} at step {step}; last checkpoint kept",
                stats.loss
            );
        }
        recent = ema(recent, stats, step == start);
        let done = step + 1;
        let mut record = serde_json::json!({
            "step": done, "lr": lr, "loss": stats.loss, "chamfer": stats.chamfer,
            "point_to_point": stats.point_to_point, "mean_sigma": stats.mean_sigma,
            "elapsed": cadence.elapsed(),
        });
        if (s.validate_every > 0 && done % s.validate_every == 0) || done == s.steps {
            let detector = detector_of(&fpn, run);
            let r = validation_repeatability(
                &detector,
                &val_pairs,
                s.validate_keypoints,
                s.validate_epsilon,
            );
            record["val_repeatability"] = r.into();
            last_val = Some(r);
        }
        writeln!(log, "{record}")?;
        bar.set_message(format!(
            "loss {:.3} chamfer {:.3} p2p {:.3} sigma {:.3}{}",
            recent.loss,
            recent.chamfer,
            recent.point_to_point,
            recent.mean_sigma,
            last_val.map(|r| format!(" val {r:.3}")).unwrap_or_default()
        ));
        bar.inc(1);
        if cadence.due(done, s.steps) {
            checkpoint.save(&fpn, &optim, &cadence.state(done, s.clone()))?;
            log.flush()?;
            // a plotting failure (no font, odd values) must not stop a training run
            if let Err(e) = write_loss_curves(&run.out) {
                bar.println(format!("loss curves not drawn: {e:#}"));
            }
        }
    }
    bar.finish();
    if last_val.is_none() {
        let detector = detector_of(&fpn, run);
        last_val = Some(validation_repeatability(
            &detector,
            &val_pairs,
            s.validate_keypoints,
            s.validate_epsilon,
        ));
    }
    if let Err(e) = write_loss_curves(&run.out) {
        eprintln!("loss curves not drawn: {e:#}");
    }
    let provenance = Provenance {
        command: run.command.clone(),
        data: run
            .data
            .iter()
            .map(|d| dataset_description(d))
            .collect::<Vec<_>>()
            .join("; "),
        data_seed: s.seed,
        steps: s.steps,
        wall_seconds: cadence.elapsed(),
        metrics: serde_json::json!({
            "final_loss_ema": recent.loss, "final_chamfer_ema": recent.chamfer,
            "final_point_to_point_ema": recent.point_to_point, "final_mean_sigma_ema": recent.mean_sigma,
            "validation_repeatability": last_val, "settings": s,
        }),
        lineage: None,
    };
    let manifest = ModelFiles::new(&run.out).save(
        &fpn.valid(),
        &run.model_name,
        env!("CARGO_PKG_VERSION"),
        &s.fpn,
        provenance,
    )?;
    Ok(manifest)
}

fn detector_of(fpn: &Fpn, run: &TrainRun) -> UsipDetector {
    let valid = fpn.valid();
    let device = Device::default();
    let manifest = ModelManifest {
        format: MANIFEST_FORMAT,
        name: run.model_name.clone(),
        version: "training".into(),
        config: run.settings.fpn.clone(),
        provenance: Provenance::default(),
        weights_sha256: String::new(),
        descriptor: None,
    };
    UsipDetector::from_parts(valid, manifest, device)
}

/// The data path, with the command that made it when the dataset's README records one
/// (`usip simulate` writes "Made by `...`").
fn dataset_description(root: &std::path::Path) -> String {
    let made_by = std::fs::read_to_string(root.join("README.md"))
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("Made by"))
                .map(str::to_owned)
        });
    match made_by {
        Some(line) => format!(
            "{} ({})",
            crate::paths::relative(root).display(),
            line.trim_end_matches('.')
        ),
        None => crate::paths::relative(root).display().to_string(),
    }
}

/// Exponential moving average of the step statistics, for a steady progress line.
fn ema(prev: StepStats, s: StepStats, first: bool) -> StepStats {
    if first {
        return s;
    }
    let a = 0.05;
    StepStats {
        loss: prev.loss * (1.0 - a) + s.loss * a,
        chamfer: prev.chamfer * (1.0 - a) + s.chamfer * a,
        point_to_point: prev.point_to_point * (1.0 - a) + s.point_to_point * a,
        mean_sigma: prev.mean_sigma * (1.0 - a) + s.mean_sigma * a,
    }
}
