//! Clouds on the wire: packed little-endian float32 records, checked against the limits before allocating.

use std::str::FromStr;

use crate::cloud::{CloudError, PointCloud, kitti_bin};

use super::ServeError;

/// How the floats of one point are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// x, y, z.
    Xyz,
    /// x, y, z, intensity: a KITTI Velodyne `.bin` as is.
    Xyzi,
}

impl Layout {
    pub fn record_bytes(self) -> usize {
        match self {
            Self::Xyz => 12,
            Self::Xyzi => kitti_bin::RECORD_BYTES,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Xyz => "xyz",
            Self::Xyzi => "xyzi",
        }
    }

    /// Parses a name (`xyz`, `xyzi`, any case), naming `field` when it is unknown.
    pub fn parse(s: &str, field: &str) -> Result<Self, ServeError> {
        s.parse().map_err(|()| ServeError::UnknownLayout {
            field: field.to_string(),
            got: s.to_string(),
        })
    }

    /// Checks a byte length: whole records, and no more points than `max_points`. Returns the point count.
    pub fn check_len(
        self,
        len: usize,
        max_points: usize,
        field: &str,
    ) -> Result<usize, ServeError> {
        let record = self.record_bytes();
        if !len.is_multiple_of(record) {
            return Err(ServeError::Cloud {
                field: field.to_string(),
                source: CloudError::RecordLength { len, record },
            });
        }
        let n = len / record;
        if n > max_points {
            return Err(ServeError::Cloud {
                field: field.to_string(),
                source: CloudError::TooManyPoints {
                    got: n,
                    max: max_points,
                },
            });
        }
        Ok(n)
    }
}

impl FromStr for Layout {
    type Err = ();

    fn from_str(s: &str) -> Result<Self, ()> {
        match s.to_ascii_lowercase().as_str() {
            "xyz" => Ok(Self::Xyz),
            "xyzi" => Ok(Self::Xyzi),
            _ => Err(()),
        }
    }
}

/// Cloud files the transports take besides packed records, each named explicitly by the caller
/// (gRPC `Cloud.format`, HTTP Content-Type): bytes are never guessed into a format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileFormat {
    Pcd,
    Ply,
}

impl FileFormat {
    pub fn name(self) -> &'static str {
        match self {
            Self::Pcd => "PCD",
            Self::Ply => "PLY",
        }
    }

    pub fn grpc(self) -> &'static str {
        match self {
            Self::Pcd => "CLOUD_FORMAT_PCD",
            Self::Ply => "CLOUD_FORMAT_PLY",
        }
    }

    pub fn mime(self) -> &'static str {
        match self {
            Self::Pcd => "application/x-pcd",
            Self::Ply => "application/x-ply",
        }
    }

    /// The refusal of this format's bytes sent as packed records in `field`.
    pub fn sent_as_records(self, field: &str) -> ServeError {
        ServeError::WrongFormat {
            field: field.to_string(),
            found: self.name(),
            grpc: self.grpc(),
            mime: self.mime(),
        }
    }

    /// The format whose header `bytes` open with. The signatures are 6 to 11 ASCII bytes,
    /// which packed lidar floats do not spell (`# .P` alone is x = 832.7 m, and `CD v`
    /// would have to follow).
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        let starts = |sig: &[u8]| bytes.starts_with(sig);
        if starts(b"ply\nformat ") || starts(b"ply\r\nformat ") {
            Some(Self::Ply)
        } else if starts(b"# .PCD") || starts(b"VERSION ") || starts(b"FIELDS ") {
            Some(Self::Pcd)
        } else {
            None
        }
    }
}

fn checked(cloud: PointCloud, max_points: usize, field: &str) -> Result<PointCloud, ServeError> {
    let at = |source| ServeError::Cloud {
        field: field.to_string(),
        source,
    };
    if cloud.len() > max_points {
        return Err(at(CloudError::TooManyPoints {
            got: cloud.len(),
            max: max_points,
        }));
    }
    cloud.check_finite().map_err(at)?;
    Ok(cloud)
}

/// Decodes a PCD or PLY file (its parsers bound every allocation by the bytes received), with
/// the sensor position its header names (a PCD's VIEWPOINT).
pub fn decode_file(
    bytes: &[u8],
    format: FileFormat,
    max_points: usize,
    field: &str,
) -> Result<(PointCloud, Option<[f32; 3]>), ServeError> {
    let refused = |source| ServeError::Cloud {
        field: field.to_string(),
        source,
    };
    let (parsed, viewpoint) = match format {
        FileFormat::Pcd => (
            crate::cloud::pcd::from_bytes(bytes),
            crate::cloud::pcd::viewpoint(bytes).map_err(refused)?,
        ),
        FileFormat::Ply => (crate::cloud::ply::from_bytes(bytes), None),
    };
    let cloud = parsed.map_err(refused)?;
    Ok((checked(cloud, max_points, field)?, viewpoint))
}

/// Decodes a ROS `sensor_msgs/PointCloud2` as the API mirrors it.
pub fn decode_pointcloud2(
    message: &crate::cloud::PointCloud2,
    max_points: usize,
    field: &str,
) -> Result<PointCloud, ServeError> {
    let cloud = crate::cloud::pointcloud2::to_cloud(message, max_points).map_err(|source| {
        ServeError::Cloud {
            field: field.to_string(),
            source,
        }
    })?;
    checked(cloud, max_points, field)
}

/// Decodes packed records into a cloud; sizes are checked before any allocation. Coordinates
/// are not: every decoded cloud goes through `Limits::check`, which refuses NaN and infinite
/// ones naming `field` (a check here as well was a second pass over the cloud a request).
/// A PCD or PLY file sent as records is refused, naming the format to send it as.
pub fn decode_cloud(
    bytes: &[u8],
    layout: Layout,
    max_points: usize,
    field: &str,
) -> Result<PointCloud, ServeError> {
    if let Some(found) = FileFormat::sniff(bytes) {
        return Err(found.sent_as_records(field));
    }
    layout.check_len(bytes.len(), max_points, field)?;
    Ok(match layout {
        Layout::Xyzi => kitti_bin::from_bytes(bytes).map_err(|source| ServeError::Cloud {
            field: field.to_string(),
            source,
        })?,
        Layout::Xyz => PointCloud::new(kitti_bin::split_records::<12, 0>(bytes).0),
    })
}

/// Encodes a cloud as packed records; XYZI writes intensity 0 where the cloud has none.
pub fn encode_cloud(cloud: &PointCloud, layout: Layout) -> Vec<u8> {
    match layout {
        Layout::Xyzi => kitti_bin::to_bytes(cloud),
        Layout::Xyz => {
            let mut out = Vec::with_capacity(cloud.len() * 12);
            for p in &cloud.points {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            out
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_both_layouts() {
        let cloud =
            PointCloud::with_intensity(vec![[1.0, -2.5, 3.25], [0.0, 1e-3, -7.0]], vec![0.5, 0.25])
                .unwrap();
        let xyzi = encode_cloud(&cloud, Layout::Xyzi);
        assert_eq!(xyzi.len(), 32);
        assert_eq!(decode_cloud(&xyzi, Layout::Xyzi, 2, "b").unwrap(), cloud);
        let xyz = encode_cloud(&cloud, Layout::Xyz);
        assert_eq!(xyz.len(), 24);
        // Hand-computed: 1.0f32 little-endian is 00 00 80 3f.
        assert_eq!(&xyz[0..4], &[0, 0, 0x80, 0x3f]);
        let back = decode_cloud(&xyz, Layout::Xyz, 2, "b").unwrap();
        assert_eq!(back.points, cloud.points);
        assert_eq!(back.intensity, None);
    }

    #[test]
    fn refuses_bad_sizes_before_allocating() {
        assert_eq!(
            decode_cloud(&[0; 13], Layout::Xyz, 10, "body").unwrap_err(),
            ServeError::Cloud {
                field: "body".into(),
                source: CloudError::RecordLength {
                    len: 13,
                    record: 12
                }
            }
        );
        // A claimed length far past the limit is refused from the length alone.
        assert_eq!(
            Layout::Xyzi
                .check_len(16 << 30, 200_000, "body")
                .unwrap_err()
                .reason(),
            "too_many_points"
        );
        assert_eq!(
            decode_cloud(&[0; 48], Layout::Xyzi, 2, "body")
                .unwrap_err()
                .reason(),
            "too_many_points"
        );
        assert!(decode_cloud(&[], Layout::Xyz, 2, "b").unwrap().is_empty());
    }

    #[test]
    fn non_finite_records_are_refused_by_the_limits_and_layouts_by_name() {
        let mut bytes = encode_cloud(&PointCloud::new(vec![[0.0; 3]; 3]), Layout::Xyz);
        bytes[12 + 4..12 + 8].copy_from_slice(&f32::INFINITY.to_le_bytes());
        // decoded as sent; the limits, which every decoded cloud passes, refuse it
        let decoded = decode_cloud(&bytes, Layout::Xyz, 10, "cloud.data").unwrap();
        assert_eq!(decoded.points[1], [0.0, f32::INFINITY, 0.0]);
        let cloud = super::super::proto::Cloud {
            layout: super::super::proto::Layout::Xyz as i32,
            data: bytes.into(),
            ..Default::default()
        };
        let model = super::super::model_info::ModelInfo::for_tests(1, 16);
        let limits = super::super::limits::Limits::default();
        let e =
            super::super::request::job_from_proto(&limits, &model, Some(cloud), None).unwrap_err();
        assert_eq!(
            e.to_string(),
            "cloud.data: point 1 has a non-finite coordinate (NaN or Inf)"
        );
        assert_eq!(Layout::parse("XYZI", "layout").unwrap(), Layout::Xyzi);
        assert_eq!(
            Layout::parse("rgb", "layout").unwrap_err().reason(),
            "unknown_layout"
        );
    }
}
