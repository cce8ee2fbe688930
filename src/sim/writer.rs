//! Writes simulated sequences in KITTI's odometry layout: `sequences/NN/velodyne/%06d.bin`,
//! `sequences/NN/calib.txt`, `sequences/NN/times.txt`, `poses/NN.txt`, plus a README. Spinning
//! profiles write one scan a frame; the pushbroom writes one submap a frame, posed at its frame.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use thiserror::Error;

use super::pushbroom::{Pushbroom, PushbroomSequence};
use super::readme::{pushbroom_readme, spinning_readme};
use super::sensor::SensorModel;
use super::{SimSequence, sequence_seed};
use crate::cloud::kitti_bin;
use crate::geometry::Rigid;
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

/// Writes a sequence's `calib.txt`, `times.txt` and `poses/NN.txt` (from sensor-to-world
/// `poses`) and returns its (created) `velodyne` folder.
fn write_sequence_meta(
    root: &Path,
    id: &str,
    poses: &[Rigid],
    times: &[f64],
) -> Result<PathBuf, SimError> {
    let dir = root.join("sequences").join(id);
    let vel = dir.join("velodyne");
    mkdir(&vel)?;
    mkdir(&root.join("poses"))?;
    let calib = Calib::kitti_like();
    write(&dir.join("calib.txt"), calib.to_text().as_bytes())?;
    write(&dir.join("times.txt"), format_times(times).as_bytes())?;
    write(
        &root.join("poses").join(format!("{id}.txt")),
        format_poses(&camera_poses(poses, &calib)).as_bytes(),
    )?;
    Ok(vel)
}

/// Length of the polyline through the poses' origins.
fn path_length(poses: &[Rigid]) -> f64 {
    poses
        .windows(2)
        .map(|w| (w[1].translation - w[0].translation).norm())
        .sum()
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
    let vel = write_sequence_meta(root, id, &seq.trajectory.poses, &seq.trajectory.times)?;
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
    Ok(SequenceSummary {
        id: id.to_string(),
        frames: seq.frames(),
        points,
        primitives: seq.world.scene.primitives.len(),
        path_length: path_length(&seq.trajectory.poses),
    })
}

/// Writes one planned pushbroom drive under `root`: one submap a frame, `poses/NN.txt` holding
/// each submap frame's pose and `times.txt` the time of its middle line scan.
pub fn write_pushbroom_sequence(
    root: &Path,
    id: &str,
    seq: &PushbroomSequence,
    pushbroom: &Pushbroom,
    on_frame: &(dyn Fn() + Sync),
) -> Result<SequenceSummary, SimError> {
    let dir = root.join("sequences").join(id);
    let vel = dir.join("velodyne");
    mkdir(&vel)?;
    let mut poses = Vec::with_capacity(seq.submaps);
    let mut times = Vec::with_capacity(seq.submaps);
    let mut points = 0;
    seq.for_each_submap(pushbroom, |k, submap, time| {
        write(
            &vel.join(format!("{k:06}.bin")),
            &kitti_bin::to_bytes(&submap.cloud),
        )?;
        points += submap.cloud.len();
        poses.push(submap.pose);
        times.push(time);
        on_frame();
        Ok::<(), SimError>(())
    })?;
    write_sequence_meta(root, id, &poses, &times)?;
    let vehicle: Vec<Rigid> = seq.lines.iter().map(|l| l.pose).collect();
    Ok(SequenceSummary {
        id: id.to_string(),
        frames: seq.submaps,
        points,
        primitives: seq.drive.world.scene.primitives.len(),
        path_length: path_length(&vehicle),
    })
}

/// Plans and writes every pushbroom sequence of `spec` (`frames` = submaps a sequence) under
/// `root`, then the README.
pub fn write_pushbroom_dataset(
    root: &Path,
    spec: &DatasetSpec,
    pushbroom: &Pushbroom,
    on_frame: &(dyn Fn() + Sync),
) -> Result<Vec<SequenceSummary>, SimError> {
    mkdir(root)?;
    let mut out = Vec::new();
    for i in 0..spec.sequences {
        let seq = PushbroomSequence::plan(sequence_seed(spec.seed, i), spec.frames, pushbroom);
        out.push(write_pushbroom_sequence(
            root,
            &sequence_id(i),
            &seq,
            pushbroom,
            on_frame,
        )?);
    }
    write(
        &root.join("README.md"),
        pushbroom_readme(spec, pushbroom, &out).as_bytes(),
    )?;
    Ok(out)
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
        spinning_readme(spec, sensor, &out).as_bytes(),
    )?;
    Ok(out)
}
