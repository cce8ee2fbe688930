use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use anyhow::{Context, bail};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

use crate::cloud;
use crate::model::FpnConfig;

use super::pairs::{Augment, TrainPair, make_pair};

/// Velodyne scans of a KITTI-layout root, split by sequence into training and validation.
#[derive(Debug, Clone)]
pub struct ScanSet {
    pub train: Vec<PathBuf>,
    pub validation: Vec<PathBuf>,
}

impl ScanSet {
    /// [`ScanSet::open`] over several roots (one a sensor profile, say), concatenated: a step
    /// draws its scans uniformly from all of them.
    pub fn open_all(roots: &[PathBuf], validation: &[String]) -> anyhow::Result<Self> {
        let mut all = Self {
            train: Vec::new(),
            validation: Vec::new(),
        };
        for root in roots {
            let set = Self::open(root, validation)?;
            all.train.extend(set.train);
            all.validation.extend(set.validation);
        }
        if all.train.is_empty() {
            bail!("no training data: pass --data at least once");
        }
        Ok(all)
    }

    /// Every `sequences/NN/velodyne/*.bin` under `root`; sequences named in `validation` are
    /// held out.
    pub fn open(root: &Path, validation: &[String]) -> anyhow::Result<Self> {
        let seq_dir = root.join("sequences");
        let mut sequences: Vec<PathBuf> = std::fs::read_dir(&seq_dir)
            .with_context(|| format!("reading {}", seq_dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("velodyne").is_dir())
            .collect();
        sequences.sort();
        let (mut train, mut val) = (Vec::new(), Vec::new());
        for seq in sequences {
            let name = seq.file_name().unwrap().to_string_lossy().to_string();
            let mut scans: Vec<PathBuf> = std::fs::read_dir(seq.join("velodyne"))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "bin"))
                .collect();
            scans.sort();
            if validation.contains(&name) {
                val.extend(scans);
            } else {
                train.extend(scans);
            }
        }
        if train.is_empty() {
            bail!(
                "no training scans under {} (expected sequences/NN/velodyne/*.bin)",
                seq_dir.display()
            );
        }
        Ok(Self {
            train,
            validation: val,
        })
    }
}

/// The batch of step `step` is a pure function of (seed, step), so a resumed run sees exactly
/// the batches the interrupted one would have.
pub fn batch_for_step(
    scans: &[PathBuf],
    config: &FpnConfig,
    aug: &Augment,
    batch: usize,
    seed: u64,
    step: u64,
) -> anyhow::Result<Vec<TrainPair>> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let picks: Vec<(PathBuf, u64)> = (0..batch)
        .map(|_| {
            (
                scans[rng.random_range(0..scans.len())].clone(),
                rng.random(),
            )
        })
        .collect();
    picks
        .par_iter()
        .map(|(path, s)| {
            let scan = cloud::read(path).with_context(|| format!("reading {}", path.display()))?;
            Ok(make_pair(
                &scan,
                config,
                aug,
                &mut Pcg64Mcg::seed_from_u64(*s),
            ))
        })
        .collect()
}

/// Prepares batches on a background thread, `ahead` steps in advance, so data preparation
/// overlaps the network's compute.
pub fn prefetch(
    scans: Vec<PathBuf>,
    config: FpnConfig,
    aug: Augment,
    batch: usize,
    seed: u64,
    steps: std::ops::Range<u64>,
    ahead: usize,
) -> Receiver<(u64, anyhow::Result<Vec<TrainPair>>)> {
    let (tx, rx): (SyncSender<_>, _) = sync_channel(ahead);
    std::thread::Builder::new()
        .name("usip-train-data".into())
        .spawn(move || {
            for step in steps {
                let b = batch_for_step(&scans, &config, &aug, batch, seed, step);
                if tx.send((step, b)).is_err() {
                    return;
                }
            }
        })
        .expect("spawn data thread");
    rx
}
