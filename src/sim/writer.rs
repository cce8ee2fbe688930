//! Writes simulated sequences in KITTI's odometry layout: `sequences/NN/velodyne/%06d.bin`,
//! `sequences/NN/calib.txt`, `sequences/NN/times.txt`, `poses/NN.txt`, plus a README.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use thiserror::Error;

use super::sensor::SensorModel;
use super::{SimSequence, sequence_seed};
use crate::cloud::kitti_bin;
use crate::kitti::calib::Calib;
use crate::kitti::poses::{camera_poses, format_poses, format_times};

/// A failure writing a dataset.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    #[error("cannot write {path}: {reason}")]
    Io { path: String, reason: String },
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    std::fs::write(path, bytes).map_err(|e| SimError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

fn mkdir(path: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(path).map_err(|e| SimError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// What a dataset run should produce.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub sequences: usize,
    pub frames: usize,
    pub seed: u64,
}

/// Per-sequence figures for the README and the caller.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceSummary {
    pub id: String,
    pub frames: usize,
    pub points: usize,
    pub primitives: usize,
    pub path_length: f64,
}

/// Sequence folder name: two digits, as in KITTI.
pub fn sequence_id(index: usize) -> String {
    format!("{index:02}")
}

/// Writes one planned sequence under `root`; frames are scanned in parallel (rayon).
/// `on_frame` is called once per written frame (for a progress bar).
pub fn write_sequence(
    root: &Path,
    id: &str,
    seq: &SimSequence,
    sensor: &SensorModel,
    on_frame: &(dyn Fn() + Sync),
) -> Result<SequenceSummary, SimError> {
    let dir = root.join("sequences").join(id);
    let vel = dir.join("velodyne");
    mkdir(&vel)?;
    mkdir(&root.join("poses"))?;
    let calib = Calib::kitti_like();
    write(&dir.join("calib.txt"), calib.to_text().as_bytes())?;
    write(
        &dir.join("times.txt"),
        format_times(&seq.trajectory.times).as_bytes(),
    )?;
    write(
        &root.join("poses").join(format!("{id}.txt")),
        format_poses(&camera_poses(&seq.trajectory.poses, &calib)).as_bytes(),
    )?;
    let points: Result<Vec<usize>, SimError> = (0..seq.frames())
        .into_par_iter()
        .map(|k| {
            let scan = seq.scan(sensor, k);
            let path: PathBuf = vel.join(format!("{k:06}.bin"));
            write(&path, &kitti_bin::to_bytes(&scan.cloud))?;
            on_frame();
            Ok(scan.cloud.len())
        })
        .collect();
    let points = points?.iter().sum();
    let path_length = seq
        .trajectory
        .poses
        .windows(2)
        .map(|w| (w[1].translation - w[0].translation).norm())
        .sum();
    Ok(SequenceSummary {
        id: id.to_string(),
        frames: seq.frames(),
        points,
        primitives: seq.world.scene.primitives.len(),
        path_length,
    })
}

/// Plans and writes every sequence of `spec` under `root`, then the README.
pub fn write_dataset(
    root: &Path,
    spec: &DatasetSpec,
    sensor: &SensorModel,
    on_frame: &(dyn Fn() + Sync),
) -> Result<Vec<SequenceSummary>, SimError> {
    mkdir(root)?;
    let mut out = Vec::new();
    for i in 0..spec.sequences {
        let seq = SimSequence::plan(sequence_seed(spec.seed, i), spec.frames);
        out.push(write_sequence(
            root,
            &sequence_id(i),
            &seq,
            sensor,
            on_frame,
        )?);
    }
    write(
        &root.join("README.md"),
        readme(spec, sensor, &out).as_bytes(),
    )?;
    Ok(out)
}

fn readme(spec: &DatasetSpec, sensor: &SensorModel, seqs: &[SequenceSummary]) -> String {
    let mut s = format!(
        "# Simulated KITTI-style odometry data\n\n\
         Made by `usip simulate --sequences {} --frames {} --seed {}` (usip {}).\n\
         Same seed, same bytes. Layout and conventions as KITTI odometry: \
         `sequences/NN/velodyne/%06d.bin` (float32 x, y, z, reflectance in the Velodyne frame), \
         `sequences/NN/calib.txt` (P0..P3 and Tr from KITTI sequence 00, Tr made orthonormal), \
         `sequences/NN/times.txt`, `poses/NN.txt` (camera-0 poses; Velodyne pose = Tr^-1 P Tr).\n\n\
         Sensor: HDL-64E model, {} lasers at KITTI's measured elevations, {} firings a revolution, \
         range {}..{} m, range noise {} m, random drop {}, ego bonnet and boot occlusion. \
         Scans are not motion-distorted (each is taken from one pose). No moving objects: \
         pedestrians, cyclists and cars are static.\n\n\
         | sequence | frames | points | mean points/scan | path m | primitives |\n|---|---|---|---|---|---|\n",
        spec.sequences,
        spec.frames,
        spec.seed,
        env!("CARGO_PKG_VERSION"),
        sensor.elevations.len(),
        sensor.azimuths,
        sensor.min_range,
        sensor.max_range,
        sensor.range_noise,
        sensor.drop_rate,
    );
    for q in seqs {
        s.push_str(&format!(
            "| {} | {} | {} | {:.0} | {:.1} | {} |\n",
            q.id,
            q.frames,
            q.points,
            q.points as f64 / q.frames.max(1) as f64,
            q.path_length,
            q.primitives
        ));
    }
    s
}
