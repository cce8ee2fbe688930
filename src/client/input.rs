//! The scans of a job: from a KITTI odometry root, from files named on the command line, or from
//! a list file; each with the name of the result it writes.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use prost::bytes::Bytes;

use super::ClientError;
use crate::cloud::{self, CloudFormat};
use crate::kitti::OdometryRoot;
use crate::serve::proto::{Cloud, Layout};

/// One scan to detect, and where its result goes (relative to `--out`, without extension).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanJob {
    /// Result name: `SEQ/FRAME` for KITTI, the file stem otherwise; also the request id.
    pub name: String,
    pub path: PathBuf,
}

/// Every scan of the given sequences (default: all) of a KITTI odometry root, in frame order.
pub fn from_kitti(root: &Path, sequence: Option<&str>) -> Result<Vec<ScanJob>, ClientError> {
    let root = OdometryRoot::open(root)?;
    let ids = match sequence {
        Some(s) => vec![s.to_string()],
        None => root.sequence_ids()?,
    };
    let mut jobs = Vec::new();
    for id in ids {
        let seq = root.sequence(&id)?;
        for path in seq.scans {
            let stem = stem(&path)?;
            jobs.push(ScanJob {
                name: format!("{id}/{stem}"),
                path,
            });
        }
    }
    Ok(jobs)
}

/// Scans named one a line in `list` (blank lines and `#` comments skipped); relative paths are
/// taken from the list's folder, so a list travels with its data.
pub fn from_list(list: &Path) -> Result<Vec<ScanJob>, ClientError> {
    let text = std::fs::read_to_string(list).map_err(|e| ClientError::io(list, e))?;
    let base = list.parent().unwrap_or(Path::new("."));
    let paths = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| base.join(l))
        .collect::<Vec<_>>();
    from_files(&paths)
}

/// Scans given as paths; each result is named by the file stem, which must be unique.
pub fn from_files(paths: &[PathBuf]) -> Result<Vec<ScanJob>, ClientError> {
    let mut seen: HashMap<String, PathBuf> = HashMap::new();
    let mut jobs = Vec::with_capacity(paths.len());
    for path in paths {
        let name = stem(path)?;
        if let Some(first) = seen.insert(name.clone(), path.clone()) {
            return Err(ClientError::DuplicateName {
                name,
                first: first.display().to_string(),
                second: path.display().to_string(),
            });
        }
        jobs.push(ScanJob {
            name,
            path: path.clone(),
        });
    }
    Ok(jobs)
}

fn stem(path: &Path) -> Result<String, ClientError> {
    path.file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .ok_or_else(|| ClientError::io(path, "no usable file name"))
}

/// Reads a scan as it goes on the wire: a KITTI `.bin` as is (XYZI), PCD and PLY as XYZ.
pub fn load_cloud(path: &Path) -> Result<Cloud, ClientError> {
    let format = CloudFormat::from_path(path).map_err(|e| ClientError::io(path, e))?;
    let (layout, data) = match format {
        CloudFormat::KittiBin => {
            let bytes = std::fs::read(path).map_err(|e| ClientError::io(path, e))?;
            (Layout::Xyzi, Bytes::from(bytes))
        }
        CloudFormat::Pcd | CloudFormat::Ply => {
            let c = cloud::read(path).map_err(|e| ClientError::io(path, e))?;
            let floats: Vec<f32> = c.points.iter().flatten().copied().collect();
            let bytes: Vec<u8> = floats.iter().flat_map(|f| f.to_le_bytes()).collect();
            (Layout::Xyz, Bytes::from(bytes))
        }
    };
    Ok(Cloud {
        layout: layout as i32,
        data,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::PointCloud;

    #[test]
    fn kitti_root_names_results_by_sequence_and_frame() {
        let dir = tempfile::tempdir().unwrap();
        for (seq, frames) in [("00", 3), ("01", 2)] {
            let vel = dir.path().join("sequences").join(seq).join("velodyne");
            std::fs::create_dir_all(&vel).unwrap();
            for f in 0..frames {
                std::fs::write(vel.join(format!("{f:06}.bin")), [0u8; 16]).unwrap();
            }
        }
        let all = from_kitti(dir.path(), None).unwrap();
        let names: Vec<&str> = all.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "00/000000",
                "00/000001",
                "00/000002",
                "01/000000",
                "01/000001"
            ]
        );
        assert_eq!(from_kitti(dir.path(), Some("01")).unwrap().len(), 2);
        assert!(from_kitti(dir.path(), Some("02")).is_err());
    }

    #[test]
    fn lists_resolve_beside_themselves_and_names_must_be_unique() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("l.txt"), "# scans\na/x.bin\n\n b/y.bin \n").unwrap();
        let jobs = from_list(&dir.path().join("l.txt")).unwrap();
        assert_eq!(jobs[0].path, dir.path().join("a/x.bin"));
        assert_eq!(jobs[1].name, "y");
        let dup = from_files(&["a/x.bin".into(), "b/x.pcd".into()]);
        assert!(matches!(dup, Err(ClientError::DuplicateName { .. })));
    }

    #[test]
    fn bin_goes_as_is_and_ply_as_xyz() {
        let dir = tempfile::tempdir().unwrap();
        let c = PointCloud::with_intensity(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], vec![0.5, 0.25])
            .unwrap();
        let bin = dir.path().join("s.bin");
        let ply = dir.path().join("s.ply");
        cloud::write(&c, &bin).unwrap();
        cloud::write(&c, &ply).unwrap();
        let b = load_cloud(&bin).unwrap();
        assert_eq!(b.layout, Layout::Xyzi as i32);
        assert_eq!(&b.data[..], &std::fs::read(&bin).unwrap()[..]);
        let p = load_cloud(&ply).unwrap();
        assert_eq!(p.layout, Layout::Xyz as i32);
        assert_eq!(p.data.len(), 2 * 12);
        assert_eq!(&p.data[12..16], &4.0f32.to_le_bytes());
    }
}
