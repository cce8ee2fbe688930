//! Training data of the descriptor: every scan of simulated sequences detected once by the USIP
//! model (all its proposals, no NMS, as the paper's protocol takes them), with the network input
//! of each proposal's neighbourhood; pairs of scans of one sequence with their true pose.

use std::path::Path;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use super::cluster::{CLUSTER_POINTS, POINT_FEATURES, cluster_features};
use crate::detect::{DetectOptions, UsipDetector, select_keypoints};
use crate::geometry::Rigid;
use crate::kitti::OdometryRoot;
use crate::register::SupportCloud;
use crate::register::neighbours::CloudTree;

/// One scan's proposals and their clusters.
pub struct DetectedScan {
    pub positions: Vec<[f32; 3]>,
    pub sigmas: Vec<f32>,
    /// `[positions, CLUSTER_POINTS, POINT_FEATURES]`.
    pub features: Vec<f32>,
}

/// One sequence: its detected scans and velodyne poses.
pub struct DetectedSequence {
    pub id: String,
    pub scans: Vec<DetectedScan>,
    pub poses: Vec<Rigid>,
}

/// Two scans of one sequence and the transform taking the first's frame into the second's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairIndex {
    pub sequence: usize,
    pub first: usize,
    pub second: usize,
}

impl DetectedSequence {
    pub fn first_to_second(&self, first: usize, second: usize) -> Rigid {
        self.poses[second].inverse().compose(&self.poses[first])
    }
}

/// Detects every `stride`-th scan of the named sequences (all when `sequences` is empty) with
/// the model, `radius` the descriptor's neighbourhood.
pub fn detect_sequences(
    root: &Path,
    sequences: &[String],
    stride: usize,
    detector: &UsipDetector,
    radius: f32,
) -> anyhow::Result<Vec<DetectedSequence>> {
    let odometry = OdometryRoot::open(root)?;
    let mut out = Vec::new();
    for id in odometry.sequence_ids()? {
        if !sequences.is_empty() && !sequences.contains(&id) {
            continue;
        }
        let seq = odometry.sequence(&id)?;
        let poses = seq
            .poses
            .clone()
            .with_context(|| format!("sequence {id} has no poses (poses/{id}.txt, calib.txt)"))?;
        let picked: Vec<usize> = (0..seq.len()).step_by(stride.max(1)).collect();
        let bar = ProgressBar::new(picked.len() as u64).with_message(format!("detecting {id}"));
        bar.set_style(
            ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} eta {eta}")
                .unwrap()
                .progress_chars("=> "),
        );
        let scans: Vec<DetectedScan> = picked
            .par_iter()
            .map(|&i| {
                let cloud = seq
                    .scan(i)
                    .with_context(|| format!("reading {}", seq.scans[i].display()))?;
                let scan = detect_scan(detector, &cloud, radius)?;
                bar.inc(1);
                Ok(scan)
            })
            .collect::<anyhow::Result<_>>()?;
        bar.finish_and_clear();
        out.push(DetectedSequence {
            id,
            scans,
            poses: picked.iter().map(|&i| poses[i]).collect(),
        });
    }
    anyhow::ensure!(
        !out.is_empty(),
        "no sequences {sequences:?} under {}",
        root.display()
    );
    Ok(out)
}

/// All of a scan's proposals (sorted by sigma) and their clusters on its voxel cloud.
pub fn detect_scan(
    detector: &UsipDetector,
    cloud: &crate::cloud::PointCloud,
    radius: f32,
) -> anyhow::Result<DetectedScan> {
    let options = DetectOptions {
        keypoint_count: detector.config().nodes,
        ..Default::default()
    };
    let (prepared, _, voxels) = detector.prepare_keeping_voxels(cloud, &options)?;
    let proposals = select_keypoints(
        detector
            .propose(&[&prepared])?
            .pop()
            .expect("one proposal set"),
        &options,
    );
    let support = SupportCloud::new(voxels, [0.0; 3]);
    let positions: Vec<[f32; 3]> = proposals.iter().map(|k| k.position).collect();
    let mut features = Vec::with_capacity(positions.len() * CLUSTER_POINTS * POINT_FEATURES);
    cluster_features(
        &CloudTree::new(&support.points),
        support.normals(),
        &positions,
        radius,
        &mut features,
    );
    Ok(DetectedScan {
        sigmas: proposals.iter().map(|k| k.sigma).collect(),
        positions,
        features,
    })
}

/// Every pair of scans of one sequence whose sensors lie `min..max` metres apart.
pub fn pairs_within(sequences: &[DetectedSequence], min: f64, max: f64) -> Vec<PairIndex> {
    let mut out = Vec::new();
    for (s, seq) in sequences.iter().enumerate() {
        for i in 0..seq.poses.len() {
            for j in 0..seq.poses.len() {
                let d = (seq.poses[i].translation - seq.poses[j].translation).norm();
                if i != j && d >= min && d < max {
                    out.push(PairIndex {
                        sequence: s,
                        first: i,
                        second: j,
                    });
                }
            }
        }
    }
    out
}
