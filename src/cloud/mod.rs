//! Point clouds and the file formats they travel in: KITTI `.bin`, PCD and PLY.

mod error;
pub mod kitti_bin;
pub mod pcd;
pub mod ply;
mod point_cloud;

pub use error::CloudError;
pub use point_cloud::PointCloud;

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
