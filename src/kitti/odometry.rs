//! A KITTI odometry root: `sequences/NN/{velodyne/*.bin, calib.txt, times.txt}` and optional
//! `poses/NN.txt`.

use std::path::{Path, PathBuf};

use super::calib::Calib;
use super::error::KittiError;
use super::poses::{read_poses, read_times, velodyne_poses};
use crate::cloud::{self, CloudError, PointCloud};
use crate::geometry::Rigid;

/// An opened odometry root.
#[derive(Debug, Clone, PartialEq)]
pub struct OdometryRoot {
    pub root: PathBuf,
}

/// One sequence: its scans in frame order and what is known about them.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub id: String,
    pub dir: PathBuf,
    pub scans: Vec<PathBuf>,
    pub calib: Option<Calib>,
    pub times: Option<Vec<f64>>,
    /// Velodyne-frame poses (Tr^-1 P Tr) when both poses and calib are present.
    pub poses: Option<Vec<Rigid>>,
}

impl OdometryRoot {
    /// Opens a root that holds a `sequences` folder.
    pub fn open(root: &Path) -> Result<Self, KittiError> {
        let seq = root.join("sequences");
        if !seq.is_dir() {
            return Err(KittiError::Invalid {
                path: root.display().to_string(),
                detail: "no sequences/ folder".into(),
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    /// Sequence ids (folder names under `sequences/`), sorted.
    pub fn sequence_ids(&self) -> Result<Vec<String>, KittiError> {
        let dir = self.root.join("sequences");
        let mut ids: Vec<String> = std::fs::read_dir(&dir)
            .map_err(|e| KittiError::io(&dir, e))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join("velodyne").is_dir())
            .filter_map(|e| e.file_name().to_str().map(str::to_string))
            .collect();
        ids.sort();
        Ok(ids)
    }

    /// Loads a sequence's listing, calibration, times and poses (scans are read on demand).
    pub fn sequence(&self, id: &str) -> Result<Sequence, KittiError> {
        let dir = self.root.join("sequences").join(id);
        let vel = dir.join("velodyne");
        let mut scans: Vec<PathBuf> = std::fs::read_dir(&vel)
            .map_err(|e| KittiError::io(&vel, e))?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("bin"))
            .collect();
        scans.sort();
        let calib_path = dir.join("calib.txt");
        let calib = calib_path
            .is_file()
            .then(|| Calib::read(&calib_path))
            .transpose()?;
        let times_path = dir.join("times.txt");
        let times = times_path
            .is_file()
            .then(|| read_times(&times_path))
            .transpose()?;
        let pose_path = self.root.join("poses").join(format!("{id}.txt"));
        let poses = match (&calib, pose_path.is_file()) {
            (Some(c), true) => {
                let cam = read_poses(&pose_path)?;
                if cam.len() != scans.len() {
                    return Err(KittiError::Invalid {
                        path: pose_path.display().to_string(),
                        detail: format!("{} poses for {} scans", cam.len(), scans.len()),
                    });
                }
                Some(velodyne_poses(&cam, c))
            }
            (None, true) => {
                return Err(KittiError::Invalid {
                    path: calib_path.display().to_string(),
                    detail: "poses present but no calib.txt to convert them".into(),
                });
            }
            _ => None,
        };
        Ok(Sequence {
            id: id.to_string(),
            dir,
            scans,
            calib,
            times,
            poses,
        })
    }
}

impl Sequence {
    pub fn len(&self) -> usize {
        self.scans.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scans.is_empty()
    }

    /// Reads scan `index`.
    pub fn scan(&self, index: usize) -> Result<PointCloud, CloudError> {
        let path = self.scans.get(index).ok_or_else(|| CloudError::Io {
            path: self.dir.display().to_string(),
            reason: format!("no scan {index} (sequence has {})", self.scans.len()),
        })?;
        cloud::read(path)
    }
}
