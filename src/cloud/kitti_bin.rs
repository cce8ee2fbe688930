//! KITTI Velodyne `.bin`: little-endian float32 records (x, y, z, reflectance), 16 bytes a point.

use super::{CloudError, PointCloud};

pub const RECORD_BYTES: usize = 16;

pub fn from_bytes(bytes: &[u8]) -> Result<PointCloud, CloudError> {
    if !bytes.len().is_multiple_of(RECORD_BYTES) {
        return Err(CloudError::RecordLength {
            len: bytes.len(),
            record: RECORD_BYTES,
        });
    }
    let field =
        |rec: &[u8], i: usize| f32::from_le_bytes(rec[4 * i..4 * i + 4].try_into().unwrap());
    // Two exact-length passes rather than one loop of pushes: each compiles to plain copies,
    // without a capacity check a point.
    let records = || bytes.chunks_exact(RECORD_BYTES);
    let points = records()
        .map(|r| [field(r, 0), field(r, 1), field(r, 2)])
        .collect();
    let intensity = records().map(|r| field(r, 3)).collect();
    Ok(PointCloud {
        points,
        intensity: Some(intensity),
    })
}

/// Writes reflectance 0 where the cloud has no intensity.
pub fn to_bytes(cloud: &PointCloud) -> Vec<u8> {
    let mut out = Vec::with_capacity(cloud.len() * RECORD_BYTES);
    for (i, p) in cloud.points.iter().enumerate() {
        let r = cloud.intensity.as_ref().map_or(0.0, |v| v[i]);
        for v in [p[0], p[1], p[2], r] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}
