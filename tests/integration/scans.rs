//! The scans the suite sends: a held-out simulated sequence and the real KITTI scans, each as
//! the exact KITTI `.bin` bytes that go on the wire, with the ground-truth motion between frames.

use std::path::PathBuf;

use usip::cloud::{PointCloud, kitti_bin};
use usip::detect::DetectOptions;
use usip::geometry::Rigid;
use usip::serve::proto as pb;
use usip::sim::SimSequence;
use usip::sim::sensor::SensorModel;

/// A sequence seed no training run used.
pub const SIM_SEED: u64 = 0xC0FFEE;

/// One scan: its wire bytes (KITTI .bin, XYZI float32) and the cloud they decode to.
pub struct Scan {
    pub id: String,
    pub bytes: prost::bytes::Bytes,
    pub cloud: PointCloud,
}

impl Scan {
    fn from_bytes(id: String, bytes: Vec<u8>) -> Self {
        let cloud = kitti_bin::from_bytes(&bytes).expect("valid KITTI .bin bytes");
        Self {
            id,
            bytes: bytes.into(),
            cloud,
        }
    }
}

/// Scans in order and, for each consecutive pair k, k+1, the map of frame k into frame k+1.
pub struct Sequence {
    pub name: &'static str,
    pub scans: Vec<Scan>,
    pub next: Vec<Rigid>,
}

impl Sequence {
    /// Writes each scan as `ID.bin` (its wire bytes) into `dir`, for clients that read files.
    pub fn write_bins(&self, dir: &std::path::Path) -> Vec<PathBuf> {
        self.scans
            .iter()
            .map(|s| {
                let f = dir.join(format!("{}.bin", s.id));
                std::fs::write(&f, &s.bytes).unwrap();
                f
            })
            .collect()
    }
}

/// `frames` consecutive simulated HDL-64E scans of [`SIM_SEED`] with their true poses.
pub fn simulated(frames: usize) -> Sequence {
    let seq = SimSequence::plan(SIM_SEED, frames);
    let sensor = SensorModel::hdl64e();
    let scans = (0..frames)
        .map(|k| {
            let cloud = seq.scan(&sensor, k).cloud;
            Scan::from_bytes(format!("sim-{k}"), kitti_bin::to_bytes(&cloud))
        })
        .collect();
    // poses are sensor-to-world: frame k into frame k+1 is P(k+1)^-1 P(k)
    let p = &seq.trajectory.poses;
    let next = (0..frames - 1)
        .map(|k| p[k + 1].inverse().compose(&p[k]))
        .collect();
    Sequence {
        name: "simulated",
        scans,
        next,
    }
}

/// The real KITTI scans folder, or None with the reason printed.
pub fn kitti_dir() -> Option<PathBuf> {
    let dir = super::harness::repo().join("../shared/data/kitti-real");
    if dir.join("relative_poses_icp.txt").is_file() {
        Some(dir)
    } else {
        println!(
            "skipping the real KITTI scans: {} has no relative_poses_icp.txt",
            dir.display()
        );
        None
    }
}

/// The real KITTI scans chained by the consecutive pairs of `relative_poses_icp.txt`.
pub fn kitti() -> Option<Sequence> {
    let dir = kitti_dir()?;
    let pairs = usip::kitti::read_pairs_file(&dir.join("relative_poses_icp.txt"), 0)
        .expect("readable relative_poses_icp.txt");
    let mut files = vec![pairs[0].first.clone()];
    let mut next = Vec::new();
    // follow i -> i+1 links from the first scan
    while let Some(p) = pairs
        .iter()
        .find(|p| p.first == *files.last().unwrap() && !files.contains(&p.second))
    {
        if !consecutive(&p.first, &p.second) {
            break;
        }
        files.push(p.second.clone());
        next.push(p.first_to_second);
    }
    assert!(
        files.len() >= 2,
        "no consecutive pairs in {}",
        dir.display()
    );
    let scans = files
        .iter()
        .map(|f| {
            let name = f.file_stem().unwrap().to_string_lossy();
            Scan::from_bytes(
                format!("kitti-{name}"),
                std::fs::read(f).expect("readable scan"),
            )
        })
        .collect();
    Some(Sequence {
        name: "real KITTI",
        scans,
        next,
    })
}

fn consecutive(a: &std::path::Path, b: &std::path::Path) -> bool {
    let n = |p: &std::path::Path| p.file_stem()?.to_str()?.parse::<u64>().ok();
    matches!((n(a), n(b)), (Some(i), Some(j)) if j == i + 1)
}

/// Options as the gRPC message.
pub fn pb_options(o: &DetectOptions) -> pb::DetectOptions {
    pb::DetectOptions {
        keypoint_count: Some(o.keypoint_count as u32),
        sigma_threshold: o.sigma_threshold,
        nms_radius: Some(o.nms_radius),
        seed: Some(o.seed),
        ..Default::default()
    }
}

/// A request carrying the scan's bytes as they are (XYZI = KITTI .bin).
pub fn request(id: &str, scan: &Scan, o: &DetectOptions) -> pb::DetectRequest {
    pb::DetectRequest {
        id: id.to_string(),
        cloud: Some(pb::Cloud {
            layout: pb::Layout::Xyzi as i32,
            data: scan.bytes.clone(),
            ..Default::default()
        }),
        options: Some(pb_options(o)),
        ..Default::default()
    }
}

/// The shipped model, loaded in this process the way the server loads it.
pub fn in_process_detector() -> usip::detect::UsipDetector {
    usip::detect::UsipDetector::load(&super::harness::repo().join("models/default"))
        .expect("the shipped model loads")
}
