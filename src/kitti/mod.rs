//! KITTI odometry data: the directory layout, Velodyne-frame poses and evaluation pairs.

pub mod calib;
mod error;
pub mod odometry;
pub mod pairs;
pub mod poses;

use std::path::PathBuf;

use crate::geometry::Rigid;

pub use calib::Calib;
pub use error::KittiError;
pub use odometry::{OdometryRoot, Sequence};
pub use pairs::{protocol_pairs, read_pairs_file};

/// Two scans of the same place and the transform between them.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanPair {
    pub first: PathBuf,
    pub second: PathBuf,
    /// Maps points of the first scan into the second scan's frame: p2 = T p1.
    pub first_to_second: Rigid,
    /// Extra yaw (radians) the evaluation applies to the second scan, seeded per pair.
    pub yaw: f64,
}
