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

/// An item of a batch may repeat the batch's model or name none, never another one.
pub fn same_model(item: &str, batch: &str) -> Result<(), ServeError> {
    if item.is_empty() || item == batch {
        return Ok(());
    }
    Err(ServeError::Malformed {
        field: "model".into(),
        detail: format!(
            "{item:?} differs from the batch's model {batch:?}; a batch runs on one model (send one batch a model)"
        ),
    })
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
            viewpoint: o.viewpoint.map(|v| [v.x, v.y, v.z]),
        },
    }
}

/// The descriptor a protobuf enum names; NONE is no descriptor.
pub fn descriptor_from_proto(d: pb::Descriptor) -> Option<DescriptorKind> {
    match d {
        pb::Descriptor::None => None,
        pb::Descriptor::Fpfh => Some(DescriptorKind::Fpfh),
        pb::Descriptor::Shot => Some(DescriptorKind::Shot),
        pb::Descriptor::Learned => Some(DescriptorKind::Learned),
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
    let (decoded, field, file_viewpoint) = decode_proto_cloud(limits, cloud)?;
    let options = DetectOptions {
        viewpoint: options.viewpoint.or(file_viewpoint),
        ..options
    };
    checked_job(limits, model, decoded, options, field)
}

/// A protobuf cloud in its named format, the field its points came from, and the viewpoint
/// its file names (a PCD's VIEWPOINT).
fn decode_proto_cloud(
    limits: &Limits,
    cloud: pb::Cloud,
) -> Result<(PointCloud, &'static str, Option<[f32; 3]>), ServeError> {
    let max = limits.max_points;
    let file = |format| {
        let (c, viewpoint) = wire::decode_file(&cloud.data, format, max, "cloud.data")?;
        Ok((c, "cloud.data", viewpoint))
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
            Ok((decoded, "cloud.data", None))
        }
        Ok(pb::CloudFormat::KittiBin) => {
            let decoded = wire::decode_cloud(&cloud.data, Layout::Xyzi, max, "cloud.data")?;
            Ok((decoded, "cloud.data", None))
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
            Ok((decoded, "cloud.pointcloud2", None))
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

/// A JSON body's bytes as a value of `T`, or 400 naming the field by its path
/// (`requests[1].options.keypoint_count`), `body` when the JSON itself is broken.
pub fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ServeError> {
    let broken = |e: serde_json::Error| ServeError::Malformed {
        field: "body".into(),
        detail: format!("invalid JSON: {e}"),
    };
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = json_field(e.path());
        let inner = e.into_inner();
        match inner.classify() {
            serde_json::error::Category::Data => ServeError::Malformed {
                field,
                detail: strip_position(&inner.to_string()),
            },
            _ => broken(inner),
        }
    })?;
    de.end().map_err(broken)?;
    Ok(value)
}

/// `body` for the document itself, else the path inside it.
fn json_field(path: &serde_path_to_error::Path) -> String {
    let p = path.to_string();
    if p.is_empty() || p == "." {
        "body".into()
    } else {
        p
    }
}

/// serde_json appends "at line 1 column 57" to type errors; the field path says where.
fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) => message[..i].to_string(),
        None => message.to_string(),
    }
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
    /// A classical detector to answer instead of USIP (`iss`, `harris3d`, `sift3d`).
    pub detector: Option<super::classical::DetectorChoice>,
    /// `x,y,z` in metres: where the sensor was, for the normals.
    #[serde(default, deserialize_with = "comma_triple")]
    pub viewpoint: Option<[f32; 3]>,
    /// The served model to run; absent or empty = the default model.
    pub model: Option<String>,
}

/// `x,y,z` as three numbers; the range check is the options' own.
fn comma_triple<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<[f32; 3]>, D::Error> {
    let text = String::deserialize(d)?;
    let parts: Vec<Option<f32>> = text.split(',').map(|p| p.trim().parse().ok()).collect();
    match parts.as_slice() {
        [Some(x), Some(y), Some(z)] => Ok(Some([*x, *y, *z])),
        _ => Err(serde::de::Error::custom(format!(
            "expected three comma-separated numbers x,y,z in metres, got {text:?}"
        ))),
    }
}

impl BinaryParams {
    /// Parses a query string (without the `?`); unknown and malformed parameters are refused.
    pub fn from_query(query: &str) -> Result<Self, ServeError> {
        let pairs = form_urlencoded::parse(query.as_bytes());
        serde_path_to_error::deserialize(serde_urlencoded::Deserializer::new(pairs)).map_err(|e| {
            let path = e.path().to_string();
            let field = if path.is_empty() || path == "." {
                "query".to_string()
            } else {
                format!("query.{path}")
            };
            ServeError::Malformed {
                field,
                detail: e.into_inner().to_string(),
            }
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
            viewpoint: self.viewpoint,
        }
    }

    pub fn layout(&self) -> Result<Layout, ServeError> {
        match &self.layout {
            Some(name) => Layout::parse(name, "layout"),
            None => Ok(Layout::Xyzi),
        }
    }
}

/// Checks an octet-stream request: its body's cloud (decoded under the query's layout, as it
/// arrived) and the query's options.
pub fn job_from_binary(
    limits: &Limits,
    model: &ModelInfo,
    params: &BinaryParams,
    cloud: PointCloud,
) -> Result<Job, ServeError> {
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

    fn field_of(e: ServeError) -> String {
        match e {
            ServeError::Malformed { field, .. } => field,
            other => panic!("not malformed: {other:?}"),
        }
    }

    #[test]
    fn a_bad_query_value_is_named_by_its_parameter() {
        for (query, field) in [
            ("keypoints=-1", "query.keypoints"),
            ("layout=xyz&sigma_threshold=low", "query.sigma_threshold"),
            ("nms_radius=0.5&seed=1e3", "query.seed"),
            ("keypoint=4", "query.keypoint"),
        ] {
            let e = BinaryParams::from_query(query).unwrap_err();
            let text = e.to_string();
            assert_eq!(field_of(e), field, "{query}: {text}");
        }
        let e = BinaryParams::from_query("keypoints=-1").unwrap_err();
        assert!(e.to_string().contains("invalid digit"), "{e}");
    }

    #[test]
    fn a_bad_json_value_is_named_by_its_path() {
        let bad = br#"{"requests": [{"points": [[0,0,0]]}, {"points": [[0,0,0]], "options": {"keypoint_count": -1}}]}"#;
        let e = parse_json::<json::DetectBatchRequest>(bad).unwrap_err();
        let text = e.to_string();
        assert_eq!(field_of(e), "requests[1].options.keypoint_count", "{text}");
        assert!(text.contains("-1"), "{text}");
        assert!(!text.contains("at line"), "{text}");
        let e = parse_json::<json::DetectRequest>(br#"{"points": [[0, 0, "z"]]}"#).unwrap_err();
        assert_eq!(field_of(e), "points[0][2]");
        let e = parse_json::<json::DetectRequest>(br#"{"points": [], "option": {}}"#).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("unknown field `option`"), "{text}");
        for broken in [
            &br#"{"points": [[0,0,0]]"#[..],
            br#"{"points": []} trailing"#,
            b"",
        ] {
            let e = parse_json::<json::DetectRequest>(broken).unwrap_err();
            let text = e.to_string();
            assert_eq!(field_of(e), "body", "{text}");
            assert!(text.contains("invalid JSON"), "{text}");
        }
    }
}
