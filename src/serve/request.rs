//! Requests as the transports receive them, turned into checked jobs: pure functions of the
//! bytes, the limits and the model, shared by gRPC and HTTP and driven by the fuzz targets.

use serde::Deserialize;

use crate::cloud::PointCloud;
use crate::detect::DetectOptions;
use crate::register::DescriptorKind;

use super::ServeError;
use super::engine::Job;
use super::json;
use super::limits::Limits;
use super::model_info::ModelInfo;
use super::proto as pb;
use super::wire::{self, Layout};

/// Checks a decoded cloud and its options; `cloud_field` names the cloud in messages.
pub fn checked_job(
    limits: &Limits,
    model: &ModelInfo,
    cloud: PointCloud,
    options: DetectOptions,
    cloud_field: &str,
) -> Result<Job, ServeError> {
    limits.check(&cloud, &options, model, cloud_field)?;
    Ok(Job { cloud, options })
}

/// Options of a protobuf request; absent fields take the defaults, present zeros stay zero.
pub fn options_from_proto(o: Option<pb::DetectOptions>) -> DetectOptions {
    let d = DetectOptions::default();
    match o {
        None => d,
        Some(o) => DetectOptions {
            keypoint_count: o.keypoint_count.map_or(d.keypoint_count, |k| k as usize),
            sigma_threshold: o.sigma_threshold,
            nms_radius: o.nms_radius.unwrap_or(d.nms_radius),
            seed: o.seed.unwrap_or(d.seed),
            descriptor: descriptor_from_proto(o.descriptor()),
            descriptor_radius: o.descriptor_radius,
        },
    }
}

/// The descriptor a protobuf enum names; NONE is no descriptor.
pub fn descriptor_from_proto(d: pb::Descriptor) -> Option<DescriptorKind> {
    match d {
        pb::Descriptor::None => None,
        pb::Descriptor::Fpfh => Some(DescriptorKind::Fpfh),
        pb::Descriptor::Shot => Some(DescriptorKind::Shot),
    }
}

/// Decodes and checks one protobuf request's cloud and options.
pub fn job_from_proto(
    limits: &Limits,
    model: &ModelInfo,
    cloud: Option<pb::Cloud>,
    options: Option<pb::DetectOptions>,
) -> Result<Job, ServeError> {
    job_from_proto_cloud(limits, model, cloud, options_from_proto(options))
}

/// [`job_from_proto`] with the options already decoded.
pub fn job_from_proto_cloud(
    limits: &Limits,
    model: &ModelInfo,
    cloud: Option<pb::Cloud>,
    options: DetectOptions,
) -> Result<Job, ServeError> {
    let Some(cloud) = cloud else {
        return Err(ServeError::EmptyCloud {
            field: "cloud".into(),
            min: model.min_points,
        });
    };
    let (decoded, field) = decode_proto_cloud(limits, cloud)?;
    checked_job(limits, model, decoded, options, field)
}

/// A protobuf cloud in its named format, and the field its points came from.
fn decode_proto_cloud(
    limits: &Limits,
    cloud: pb::Cloud,
) -> Result<(PointCloud, &'static str), ServeError> {
    let max = limits.max_points;
    let file = |format| {
        wire::decode_file(&cloud.data, format, max, "cloud.data").map(|c| (c, "cloud.data"))
    };
    match pb::CloudFormat::try_from(cloud.format) {
        Ok(pb::CloudFormat::Records) => {
            let layout = match pb::Layout::try_from(cloud.layout) {
                Ok(pb::Layout::Xyz) => Layout::Xyz,
                Ok(pb::Layout::Xyzi) => Layout::Xyzi,
                _ => {
                    return Err(ServeError::UnknownLayout {
                        field: "cloud.layout".into(),
                        got: cloud.layout.to_string(),
                    });
                }
            };
            let decoded = wire::decode_cloud(&cloud.data, layout, max, "cloud.data")?;
            Ok((decoded, "cloud.data"))
        }
        Ok(pb::CloudFormat::KittiBin) => {
            let decoded = wire::decode_cloud(&cloud.data, Layout::Xyzi, max, "cloud.data")?;
            Ok((decoded, "cloud.data"))
        }
        Ok(pb::CloudFormat::Pcd) => file(wire::FileFormat::Pcd),
        Ok(pb::CloudFormat::Ply) => file(wire::FileFormat::Ply),
        Ok(pb::CloudFormat::Pointcloud2) => {
            let message = cloud.pointcloud2.ok_or_else(|| ServeError::Malformed {
                field: "cloud.pointcloud2".into(),
                detail: "missing, but the format is CLOUD_FORMAT_POINTCLOUD2".into(),
            })?;
            let message = pointcloud2_from_proto(message)?;
            let decoded = wire::decode_pointcloud2(&message, max, "cloud.pointcloud2")?;
            Ok((decoded, "cloud.pointcloud2"))
        }
        Err(_) => Err(ServeError::Malformed {
            field: "cloud.format".into(),
            detail: format!(
                "{} is not a format (RECORDS, KITTI_BIN, PCD, PLY, POINTCLOUD2)",
                cloud.format
            ),
        }),
    }
}

/// The protobuf PointCloud2 as the cloud module's, each datatype code checked to fit a byte.
fn pointcloud2_from_proto(m: pb::PointCloud2) -> Result<crate::cloud::PointCloud2, ServeError> {
    let fields = m
        .fields
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            let datatype = u8::try_from(f.datatype).map_err(|_| ServeError::Malformed {
                field: format!("cloud.pointcloud2.fields[{i}].datatype"),
                detail: format!("{} is not a ROS datatype code (1..=8)", f.datatype),
            })?;
            Ok(crate::cloud::PointField {
                name: f.name,
                offset: f.offset,
                datatype,
                count: f.count,
            })
        })
        .collect::<Result<Vec<_>, ServeError>>()?;
    Ok(crate::cloud::PointCloud2 {
        height: m.height,
        width: m.width,
        fields,
        is_bigendian: m.is_bigendian,
        point_step: m.point_step,
        row_step: m.row_step,
        data: m.data,
        is_dense: m.is_dense,
    })
}

/// A JSON body's bytes as a value of `T`, or 400 naming the body.
pub fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ServeError> {
    serde_json::from_slice(bytes).map_err(|e| ServeError::Malformed {
        field: "body".into(),
        detail: format!("invalid JSON: {e}"),
    })
}

/// Checks one JSON request (a `POST /v1/detect` body or one item of a batch).
pub fn job_from_json(
    limits: &Limits,
    model: &ModelInfo,
    request: json::DetectRequest,
) -> Result<Job, ServeError> {
    if request.points.len() > limits.max_points {
        return Err(ServeError::Cloud {
            field: "points".into(),
            source: crate::cloud::CloudError::TooManyPoints {
                got: request.points.len(),
                max: limits.max_points,
            },
        });
    }
    checked_job(
        limits,
        model,
        PointCloud::new(request.points),
        request.options,
        "points",
    )
}

/// Options of `POST /v1/detect` with an octet-stream body, from the query string.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinaryParams {
    pub keypoints: Option<usize>,
    pub sigma_threshold: Option<f32>,
    pub nms_radius: Option<f32>,
    pub layout: Option<String>,
    pub seed: Option<u64>,
    pub descriptor: Option<DescriptorKind>,
    pub descriptor_radius: Option<f32>,
}

impl BinaryParams {
    /// Parses a query string (without the `?`); unknown and malformed parameters are refused.
    pub fn from_query(query: &str) -> Result<Self, ServeError> {
        serde_urlencoded::from_str(query).map_err(|e| ServeError::Malformed {
            field: "query".into(),
            detail: format!("Failed to deserialize query string: {e}"),
        })
    }

    pub fn options(&self) -> DetectOptions {
        let d = DetectOptions::default();
        DetectOptions {
            keypoint_count: self.keypoints.unwrap_or(d.keypoint_count),
            sigma_threshold: self.sigma_threshold,
            nms_radius: self.nms_radius.unwrap_or(d.nms_radius),
            seed: self.seed.unwrap_or(d.seed),
            descriptor: self.descriptor,
            descriptor_radius: self.descriptor_radius,
        }
    }

    pub fn layout(&self) -> Result<Layout, ServeError> {
        match &self.layout {
            Some(name) => Layout::parse(name, "layout"),
            None => Ok(Layout::Xyzi),
        }
    }
}

/// Checks an octet-stream request: its body bytes under the query's layout and options.
pub fn job_from_binary(
    limits: &Limits,
    model: &ModelInfo,
    params: &BinaryParams,
    body: &[u8],
) -> Result<Job, ServeError> {
    let layout = params.layout()?;
    let cloud = wire::decode_cloud(body, layout, limits.max_points, "body")?;
    checked_job(limits, model, cloud, params.options(), "body")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absent_options_take_defaults_and_present_zero_stays_zero() {
        assert_eq!(options_from_proto(None), DetectOptions::default());
        let o = options_from_proto(Some(pb::DetectOptions {
            keypoint_count: Some(0),
            sigma_threshold: Some(0.5),
            nms_radius: None,
            seed: Some(7),
            ..Default::default()
        }));
        assert_eq!(o.keypoint_count, 0);
        assert_eq!(o.sigma_threshold, Some(0.5));
        assert_eq!(o.nms_radius, 0.0);
        assert_eq!(o.seed, 7);
    }

    #[test]
    fn query_strings_parse_or_name_the_query() {
        let p = BinaryParams::from_query("keypoints=5&layout=xyz&sigma_threshold=0.5").unwrap();
        assert_eq!(p.options().keypoint_count, 5);
        assert_eq!(p.layout().unwrap(), Layout::Xyz);
        assert_eq!(
            BinaryParams::from_query("").unwrap().options(),
            DetectOptions::default()
        );
        for bad in ["keypoint=4", "keypoints=many", "seed=-1"] {
            let e = BinaryParams::from_query(bad).unwrap_err();
            assert!(e.to_string().contains("query"), "{bad}: {e}");
        }
    }
}
