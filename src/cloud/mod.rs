//! Point clouds and the forms they travel in: KITTI `.bin`, PCD (ascii, binary and PCL's LZF
//! binary_compressed; [`pcd::viewpoint`] reads the sensor origin), PLY (ascii and binary in
//! either byte order) and ROS `sensor_msgs/PointCloud2` ([`pointcloud2`], a struct rather than a
//! file format, so not a [`CloudFormat`]).
//!
//! Every parser bounds its allocations by the bytes it was given, never by a header's counts,
//! and refuses malformed input with a [`CloudError`] rather than a panic.

mod error;
pub mod kitti_bin;
mod layout;
mod lzf;
pub mod pcd;
pub mod ply;
mod point_cloud;
pub mod pointcloud2;
#[cfg(test)]
mod test_clouds;

pub use error::CloudError;
pub use point_cloud::PointCloud;
pub use pointcloud2::{PointCloud2, PointField};

use std::path::Path;

/// File formats a cloud can be read from or written to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudFormat {
    KittiBin,
    Pcd,
    Ply,
}

impl CloudFormat {
    pub fn from_path(path: &Path) -> Result<Self, CloudError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("bin") => Ok(Self::KittiBin),
            Some("pcd") => Ok(Self::Pcd),
            Some("ply") => Ok(Self::Ply),
            _ => Err(CloudError::UnknownExtension {
                path: path.display().to_string(),
            }),
        }
    }
}

/// Parses a cloud from bytes in the given format; coordinates are checked to be finite.
pub fn from_bytes(bytes: &[u8], format: CloudFormat) -> Result<PointCloud, CloudError> {
    let cloud = match format {
        CloudFormat::KittiBin => kitti_bin::from_bytes(bytes)?,
        CloudFormat::Pcd => pcd::from_bytes(bytes)?,
        CloudFormat::Ply => ply::from_bytes(bytes)?,
    };
    cloud.check_finite()?;
    Ok(cloud)
}

/// Reads a cloud, choosing the format by file extension.
pub fn read(path: &Path) -> Result<PointCloud, CloudError> {
    let format = CloudFormat::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|e| CloudError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    from_bytes(&bytes, format)
}

/// Encodes a cloud in the given format (PCD and PLY as binary).
pub fn to_bytes(cloud: &PointCloud, format: CloudFormat) -> Vec<u8> {
    match format {
        CloudFormat::KittiBin => kitti_bin::to_bytes(cloud),
        CloudFormat::Pcd => pcd::to_bytes(cloud, pcd::PcdEncoding::Binary),
        CloudFormat::Ply => ply::to_bytes(cloud, ply::PlyEncoding::BinaryLittleEndian),
    }
}

/// Writes a cloud, choosing the format by file extension.
pub fn write(cloud: &PointCloud, path: &Path) -> Result<(), CloudError> {
    let format = CloudFormat::from_path(path)?;
    std::fs::write(path, to_bytes(cloud, format)).map_err(|e| CloudError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_coordinate_is_named_by_index() {
        let ascii = b"FIELDS x y z\nPOINTS 3\nDATA ascii\n1 2 3\n4 5 6\n7 nan 9\n";
        assert_eq!(
            from_bytes(ascii, CloudFormat::Pcd),
            Err(CloudError::NonFinite { index: 2 })
        );
        let mut cloud = PointCloud::new(vec![[0.0; 3]; 4]);
        cloud.points[1][2] = f32::NEG_INFINITY;
        for format in [CloudFormat::KittiBin, CloudFormat::Pcd, CloudFormat::Ply] {
            let bytes = to_bytes(&cloud, format);
            assert_eq!(
                from_bytes(&bytes, format),
                Err(CloudError::NonFinite { index: 1 })
            );
        }
    }

    #[test]
    fn the_first_non_finite_point_is_found_in_any_block() {
        // Blocks of 1024 coordinates: a point straddling two blocks, the last point, and two
        // bad points of which the earlier one must be named.
        for (bad, want) in [(vec![341], 341), (vec![4999], 4999), (vec![3000, 700], 700)] {
            let mut cloud = PointCloud::new(vec![[1.0; 3]; 5000]);
            assert_eq!(cloud.check_finite(), Ok(()));
            for (n, &i) in bad.iter().enumerate() {
                cloud.points[i][n % 3] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][n % 3];
            }
            assert_eq!(
                cloud.check_finite(),
                Err(CloudError::NonFinite { index: want })
            );
        }
    }

    #[test]
    fn a_kitti_bin_of_17_bytes_is_a_record_length_error() {
        assert_eq!(
            from_bytes(&[0u8; 17], CloudFormat::KittiBin),
            Err(CloudError::RecordLength {
                len: 17,
                record: 16
            })
        );
    }

    #[test]
    fn a_real_kitti_scan_survives_pcd_and_ply() {
        let scan =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real/000000.bin");
        if !scan.exists() {
            return crate::require::skip("kitti-real", &format!("{} is absent", scan.display()));
        }
        let cloud = read(&scan).unwrap();
        assert!(cloud.len() > 100_000, "{} points", cloud.len());
        let dir = tempfile::tempdir().unwrap();
        for name in ["scan.pcd", "scan.ply"] {
            let path = dir.path().join(name);
            write(&cloud, &path).unwrap();
            assert_eq!(read(&path).unwrap(), cloud, "{name} (binary)");
        }
        let others = [
            ("ascii.pcd", pcd::to_bytes(&cloud, pcd::PcdEncoding::Ascii)),
            (
                "compressed.pcd",
                pcd::to_bytes(&cloud, pcd::PcdEncoding::BinaryCompressed),
            ),
            ("ascii.ply", ply::to_bytes(&cloud, ply::PlyEncoding::Ascii)),
            (
                "big_endian.ply",
                ply::to_bytes(&cloud, ply::PlyEncoding::BinaryBigEndian),
            ),
        ];
        for (name, bytes) in others {
            let path = dir.path().join(name);
            std::fs::write(&path, bytes).unwrap();
            assert_eq!(read(&path).unwrap(), cloud, "{name}");
        }
        let msg = pointcloud2::from_cloud(&cloud);
        assert_eq!(pointcloud2::to_cloud(&msg, cloud.len()).unwrap(), cloud);
    }
}
