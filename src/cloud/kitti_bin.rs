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
    let n = bytes.len() / RECORD_BYTES;
    let mut points = Vec::with_capacity(n);
    let mut intensity = Vec::with_capacity(n);
    for rec in bytes.chunks_exact(RECORD_BYTES) {
        let f = |i: usize| f32::from_le_bytes(rec[4 * i..4 * i + 4].try_into().unwrap());
        points.push([f(0), f(1), f(2)]);
        intensity.push(f(3));
    }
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
