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
    let (points, intensity) = split_records::<RECORD_BYTES, 1>(bytes);
    Ok(PointCloud {
        points,
        intensity: Some(intensity.into_iter().map(|[v]| v).collect()),
    })
}

/// Packed little-endian float32 records of `R` bytes: the first three floats of each as a
/// point, the `E` floats after them apart.
pub fn split_records<const R: usize, const E: usize>(
    bytes: &[u8],
) -> (Vec<[f32; 3]>, Vec<[f32; E]>) {
    let (mut points, mut extra) = (Vec::new(), Vec::new());
    extend_records::<R, E>(bytes, &mut points, &mut extra);
    (points, extra)
}

/// [`split_records`] appended to `points` and `extra`; a partial record at the end is ignored.
/// One pass over the bytes, each output written once: a scan arrives cold from the socket, and
/// a pass a field read its 2 MB from memory again.
pub fn extend_records<const R: usize, const E: usize>(
    bytes: &[u8],
    points: &mut Vec<[f32; 3]>,
    extra: &mut Vec<[f32; E]>,
) {
    debug_assert_eq!(R, 4 * (3 + E));
    let n = bytes.len() / R;
    points.reserve(n);
    extra.reserve(n);
    let float = |r: &[u8], i: usize| f32::from_le_bytes(r[4 * i..4 * i + 4].try_into().unwrap());
    for ((r, p), e) in bytes
        .chunks_exact(R)
        .zip(&mut points.spare_capacity_mut()[..n])
        .zip(&mut extra.spare_capacity_mut()[..n])
    {
        p.write([float(r, 0), float(r, 1), float(r, 2)]);
        e.write(std::array::from_fn(|i| float(r, 3 + i)));
    }
    // SAFETY: the loop wrote the `n` slots past each length (`chunks_exact` yields exactly `n`
    // records, and both have room for `n` more).
    unsafe {
        points.set_len(points.len() + n);
        extra.set_len(extra.len() + n);
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_split_into_points_and_the_floats_after_them() {
        // Hand-written little-endian bytes: 1.0 is 00 00 80 3f, -2.0 is 00 00 00 c0.
        let one = [0, 0, 0x80, 0x3f];
        let minus_two = [0, 0, 0, 0xc0];
        let zero = [0; 4];
        let mut bytes = Vec::new();
        for f in [one, minus_two, zero, one, zero, zero, minus_two, minus_two] {
            bytes.extend_from_slice(&f);
        }
        let cloud = from_bytes(&bytes).unwrap();
        assert_eq!(cloud.points, vec![[1.0, -2.0, 0.0], [0.0, 0.0, -2.0]]);
        assert_eq!(cloud.intensity, Some(vec![1.0, -2.0]));
        assert_eq!(to_bytes(&cloud), bytes);
        let (xyz, none) = split_records::<12, 0>(&bytes[..24]);
        assert_eq!(xyz, vec![[1.0, -2.0, 0.0], [1.0, 0.0, 0.0]]);
        assert_eq!(none.len(), 2);
        assert!(split_records::<16, 1>(&[]).0.is_empty());
        assert_eq!(
            from_bytes(&bytes[..20]).unwrap_err(),
            CloudError::RecordLength {
                len: 20,
                record: 16
            }
        );
    }
}
