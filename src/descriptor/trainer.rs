//! `usip train-descriptor`: the descriptor trained on simulated pairs with their true poses,
//! resumable from checkpoints, with a log, a loss curve and a progress bar like `usip train`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::cluster::{CLUSTER_POINTS, POINT_FEATURES};
use super::dataset::{DetectedSequence, PairIndex, detect_sequences, pairs_within};
use super::loss::{Triplet, TripletSettings, select_triplets, triplet_loss};
use super::network::DescriptorNet;
use super::{DESCRIPTOR_DIM, DESCRIPTOR_RADIUS, LearnedDescriptor, save_descriptor};
use crate::detect::UsipDetector;
use crate::model::{ModelFiles, ModelManifest, Provenance};
use crate::register::MatchOptions;
use crate::register::matching::match_descriptors;
use crate::train::{Cadence, Checkpoint, CheckpointState, LrSchedule};

/// Everything that defines a descriptor training run (checked again on resume).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DescriptorSettings {
    pub triplets: TripletSettings,
    /// Scan pairs a step.
    pub batch: usize,
    pub steps: u64,
    pub lr: LrSchedule,
    pub seed: u64,
    /// Sensors of a training pair lie this many metres apart (the evaluation's pairs: under 10).
    pub pair_distance: (f64, f64),
    /// Every this many scans of a sequence are detected.
    pub stride: usize,
    pub validate_every: u64,
}

/// A run's inputs besides its settings.
#[derive(Debug, Clone)]
pub struct DescriptorRun {
    pub settings: DescriptorSettings,
    pub data: PathBuf,
    pub validation_sequences: Vec<String>,
    /// The USIP model whose keypoints are described; copied into `out` with the descriptor.
    pub detector: PathBuf,
    pub out: PathBuf,
    pub resume: bool,
    pub checkpoint_every: Duration,
    pub command: String,
}

/// Trains, checkpointing every few minutes; writes `log.jsonl`, `loss.svg` and finally the model
/// folder (the detector's files and `descriptor.bpk`) into `run.out`.
pub fn train_descriptor(run: &DescriptorRun) -> anyhow::Result<ModelManifest> {
    let s = &run.settings;
    let detector = UsipDetector::load(&run.detector)
        .with_context(|| format!("--detector {}", run.detector.display()))?;
    let device = Device::default().autodiff();
    let checkpoint = Checkpoint::new(&run.out);
    let optim = AdamConfig::new().init();
    let (mut net, mut optim, start, elapsed) = if run.resume && checkpoint.exists() {
        let (net, optim, state): (_, _, CheckpointState<DescriptorSettings>) =
            checkpoint.load(|_| DescriptorNet::new(&device), optim)?;
        let mut expected = state.settings.clone();
        expected.steps = s.steps;
        if expected != *s {
            bail!(
                "--resume with other settings than the checkpoint's:\n checkpoint {}\n now        {}",
                serde_json::to_string(&expected)?,
                serde_json::to_string(s)?
            );
        }
        (net, optim, state.step, state.elapsed)
    } else {
        if checkpoint.exists() {
            bail!(
                "{} holds a checkpoint; pass --resume or choose another --out",
                run.out.display()
            );
        }
        device.seed(s.seed);
        (DescriptorNet::new(&device), optim, 0, 0.0)
    };
    std::fs::create_dir_all(&run.out)?;

    let all = crate::kitti::OdometryRoot::open(&run.data)?.sequence_ids()?;
    let training: Vec<String> = all
        .iter()
        .filter(|id| !run.validation_sequences.contains(id))
        .cloned()
        .collect();
    let train_seqs =
        detect_sequences(&run.data, &training, s.stride, &detector, DESCRIPTOR_RADIUS)?;
    let val_seqs = detect_sequences(
        &run.data,
        &run.validation_sequences,
        s.stride,
        &detector,
        DESCRIPTOR_RADIUS,
    )?;
    let train_pairs = pairs_within(&train_seqs, s.pair_distance.0, s.pair_distance.1);
    let mut val_pairs = pairs_within(&val_seqs, s.pair_distance.0, s.pair_distance.1);
    // a fixed spread of 40 validation pairs
    let keep = (val_pairs.len() / 40).max(1);
    val_pairs = val_pairs.into_iter().step_by(keep).take(40).collect();
    anyhow::ensure!(
        !train_pairs.is_empty(),
        "no training pairs {:?} m apart",
        s.pair_distance
    );

    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run.out.join("log.jsonl"))
        .context("opening log.jsonl")?;
    let bar = ProgressBar::new(s.steps).with_position(start);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
        )
        .unwrap()
        .progress_chars("=> "),
    );
    let mut cadence = Cadence::new(run.checkpoint_every, elapsed);
    let mut loss_ema = None::<f64>;
    let mut last_val = None;
    for step in start..s.steps {
        let (rows, triplets) = batch(&train_seqs, &train_pairs, s, step);
        if triplets.is_empty() {
            bar.inc(1);
            continue;
        }
        let n = rows.len() / (CLUSTER_POINTS * POINT_FEATURES);
        let x = Tensor::<2>::from_data(
            TensorData::new(rows, [n * CLUSTER_POINTS, POINT_FEATURES]),
            &device,
        );
        let loss = triplet_loss(net.forward(x), &triplets, s.triplets.margin, &device);
        let value = loss
            .clone()
            .detach()
            .into_data()
            .convert::<f64>()
            .try_into_vec::<f64>()
            .expect("scalar")[0];
        if !value.is_finite() {
            bail!("loss became {value} at step {step}; last checkpoint kept");
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(s.lr.at(step), net, grads);
        let ema = loss_ema.map_or(value, |e| 0.95 * e + 0.05 * value);
        loss_ema = Some(ema);
        let done = step + 1;
        let mut record = serde_json::json!({
            "step": done, "lr": s.lr.at(step), "loss": value, "triplets": triplets.len(),
            "elapsed": cadence.elapsed(),
        });
        if (s.validate_every > 0 && done % s.validate_every == 0) || done == s.steps {
            let ratio = inlier_ratio(
                &LearnedDescriptor::from_net(&net.valid(), DESCRIPTOR_RADIUS),
                &val_seqs,
                &val_pairs,
            );
            record["val_inlier_ratio"] = ratio.into();
            last_val = Some(ratio);
        }
        writeln!(log, "{record}")?;
        bar.set_message(format!(
            "loss {ema:.4}{}",
            last_val
                .map(|r| format!(" val inliers {r:.3}"))
                .unwrap_or_default()
        ));
        bar.inc(1);
        if cadence.due(done, s.steps) {
            checkpoint.save(&net, &optim, &cadence.state(done, s.clone()))?;
            log.flush()?;
            if let Err(e) = curves(&run.out) {
                bar.println(format!("loss curve not drawn: {e:#}"));
            }
        }
    }
    bar.finish();
    let valid = net.valid();
    let final_val = last_val.unwrap_or_else(|| {
        inlier_ratio(
            &LearnedDescriptor::from_net(&valid, DESCRIPTOR_RADIUS),
            &val_seqs,
            &val_pairs,
        )
    });
    if let Err(e) = curves(&run.out) {
        eprintln!("loss curve not drawn: {e:#}");
    }
    // the detector's own files, unchanged, then the descriptor beside them
    let source = ModelFiles::new(&run.detector);
    let target = ModelFiles::new(&run.out);
    if source.dir != target.dir {
        std::fs::copy(source.weights_path(), target.weights_path())?;
        let mut manifest = source.read_manifest()?;
        manifest.descriptor = None;
        crate::atomic_file::write_atomic(
            &target.manifest_path(),
            &serde_json::to_vec_pretty(&manifest)?,
        )?;
    }
    let provenance = Provenance {
        command: run.command.clone(),
        data: crate::paths::relative(&run.data).display().to_string(),
        data_seed: s.seed,
        steps: s.steps,
        wall_seconds: cadence.elapsed(),
        metrics: serde_json::json!({
            "final_loss_ema": loss_ema, "validation_inlier_ratio": final_val,
            "validation_pairs": val_pairs.len(), "training_pairs": train_pairs.len(),
            "settings": s,
        }),
        lineage: None,
    };
    Ok(save_descriptor(
        &run.out,
        &valid,
        DESCRIPTOR_RADIUS,
        provenance,
    )?)
}

/// The clusters of a step's scans, and the triplets between them (both directions of each
/// pair). The batch is a pure function of (seed, step), so a resumed run sees the same batches.
fn batch(
    seqs: &[DetectedSequence],
    pairs: &[PairIndex],
    s: &DescriptorSettings,
    step: u64,
) -> (Vec<f32>, Vec<Triplet>) {
    let mut rng = Pcg64Mcg::seed_from_u64(s.seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut rows = Vec::new();
    let mut triplets = Vec::new();
    let mut next_row = 0;
    for _ in 0..s.batch {
        let p = pairs[rng.random_range(0..pairs.len())];
        let seq = &seqs[p.sequence];
        let (a, b) = (&seq.scans[p.first], &seq.scans[p.second]);
        let (ra, rb) = (next_row, next_row + a.positions.len());
        next_row = rb + b.positions.len();
        rows.extend_from_slice(&a.features);
        rows.extend_from_slice(&b.features);
        let ab = seq.first_to_second(p.first, p.second);
        let a_in_b = ab.apply_all(&a.positions);
        let b_in_a = ab.inverse().apply_all(&b.positions);
        triplets.extend(select_triplets(
            &a_in_b,
            &a.sigmas,
            &b.positions,
            (ra, rb),
            &s.triplets,
            &mut rng,
        ));
        triplets.extend(select_triplets(
            &b_in_a,
            &b.sigmas,
            &a.positions,
            (rb, ra),
            &s.triplets,
            &mut rng,
        ));
    }
    (rows, triplets)
}

/// The evaluation's inlier ratio on validation pairs: each proposal of the first scan matched to
/// its nearest descriptor of the second, an inlier when the two lie within 1 m under the true
/// pose; the mean over pairs.
pub fn inlier_ratio(
    descriptor: &LearnedDescriptor,
    seqs: &[DetectedSequence],
    pairs: &[PairIndex],
) -> f64 {
    if pairs.is_empty() {
        return 0.0;
    }
    let rows = |scan: &super::dataset::DetectedScan| -> Vec<[f32; DESCRIPTOR_DIM]> {
        descriptor
            .forward_features(&scan.features, scan.positions.len())
            .chunks_exact(DESCRIPTOR_DIM)
            .map(|r| r.try_into().expect("a row"))
            .collect()
    };
    let mut sum = 0.0;
    for p in pairs {
        let seq = &seqs[p.sequence];
        let (a, b) = (&seq.scans[p.first], &seq.scans[p.second]);
        let a_in_b = seq
            .first_to_second(p.first, p.second)
            .apply_all(&a.positions);
        // the evaluation's matching: one-way nearest neighbour, no ratio test
        let inliers = match_descriptors(&rows(a), &rows(b), &MatchOptions::default())
            .iter()
            .filter(|c| crate::geometry::dist2(&a_in_b[c.source], &b.positions[c.target]) < 1.0)
            .count();
        sum += inliers as f64 / a.positions.len().max(1) as f64;
    }
    sum / pairs.len() as f64
}

fn curves(out: &Path) -> anyhow::Result<()> {
    crate::train::write_curves(
        out,
        &[("loss", "triplet loss")],
        ("val_inlier_ratio", "validation inlier ratio"),
    )
}
