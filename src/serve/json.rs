//! The HTTP API's JSON bodies (described in `openapi.yaml`).

use serde::{Deserialize, Serialize};

use crate::detect::{DetectOptions, Keypoints};
use crate::register::DescriptorKind;

use super::engine::Detection;
use super::error::ErrorBody;
use super::limits::Limits;
use super::model_info::ModelInfo;

/// `POST /v1/detect` with `application/json`, and one item of a batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectRequest {
    /// Echoed in the response.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// x, y, z in metres.
    pub points: Vec<[f32; 3]>,
    #[serde(default)]
    pub options: DetectOptions,
    /// The served model to run (`GET /v1/models`); absent = the default model. In a batch,
    /// the batch's own `model` rules and an item may only repeat it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

/// A cloud as points, x, y, z in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointsBody {
    pub points: Vec<[f32; 3]>,
}

/// `POST /v1/detect/batch`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectBatchRequest {
    pub requests: Vec<DetectRequest>,
    /// The served model for the whole batch; absent = the default model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

/// Seconds spent in each stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    pub queue: f64,
    pub preprocess: f64,
    pub normals: f64,
    pub sampling: f64,
    pub grouping: f64,
    pub network: f64,
    pub select: f64,
    #[serde(default)]
    pub describe: f64,
}

/// One keypoint of an answer: its position, its sigma and, when asked for, its descriptor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointBody {
    pub position: [f32; 3],
    pub sigma: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub descriptor: Option<Vec<f32>>,
}

/// Which descriptor the keypoints carry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DescriptorInfo {
    pub kind: DescriptorKind,
    pub dim: usize,
    pub radius: f32,
}

/// Keypoints of one cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectResponse {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// Sorted by ascending sigma.
    pub keypoints: Vec<KeypointBody>,
    /// Candidates before the sigma threshold, NMS and the count cut.
    pub proposals: usize,
    pub timings: Timings,
    pub model_version: String,
    /// Set when the options asked for a descriptor; each keypoint then carries one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub descriptor: Option<DescriptorInfo>,
    /// The classical detector that answered, when `detector=` named one; absent for USIP.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector: Option<String>,
}

impl DetectResponse {
    pub fn new(id: Option<String>, d: Detection, model_version: &str) -> Self {
        Self::from_keypoints(id, &d.keypoints, d.queue_seconds, model_version)
    }

    /// The one JSON form of a detection, for the HTTP API and `usip detect --format json` alike.
    pub fn from_keypoints(
        id: Option<String>,
        kps: &Keypoints,
        queue_seconds: f64,
        model_version: &str,
    ) -> Self {
        let t = kps.timings;
        let descriptors = kps.descriptors.as_ref();
        let keypoints = kps
            .points
            .iter()
            .enumerate()
            .map(|(i, k)| KeypointBody {
                position: k.position,
                sigma: k.sigma,
                descriptor: descriptors.map(|ds| ds.row(i).to_vec()),
            })
            .collect();
        Self {
            id,
            proposals: kps.proposals,
            keypoints,
            descriptor: descriptors.map(|ds| DescriptorInfo {
                kind: ds.kind,
                dim: ds.dim,
                radius: ds.radius,
            }),
            timings: Timings {
                queue: queue_seconds,
                preprocess: t.preprocess,
                normals: t.normals,
                sampling: t.sampling,
                grouping: t.grouping,
                network: t.network,
                select: t.select,
                describe: t.describe,
            },
            model_version: model_version.to_string(),
            detector: None,
        }
    }
}

/// One cloud's outcome in a batch: `response` or `error`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchItem {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub response: Option<DetectResponse>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorBody>,
}

/// `POST /v1/detect/batch` answer: one item per request, in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectBatchResponse {
    pub results: Vec<BatchItem>,
}

/// The limits a client must respect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LimitsBody {
    pub max_points: usize,
    pub min_points: usize,
    pub max_keypoints: usize,
    pub max_batch: usize,
    pub max_batch_clouds: usize,
    pub max_batch_points: usize,
    pub max_body_bytes: usize,
    pub max_concurrent: usize,
    pub max_stream_in_flight: usize,
}

/// One entry of `GET /v1/models`: what `GET /v1/model?name=` says of it, and more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServedModelBody {
    #[serde(flatten)]
    pub model: ModelBody,
    /// Whether requests that name no model run on this one.
    pub default: bool,
    /// Bytes of its weights (the size of its weights file).
    pub memory_bytes: u64,
}

/// `GET /v1/models`: every served model, in name order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelsBody {
    pub models: Vec<ServedModelBody>,
}

/// `GET /v1/model`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelBody {
    pub name: String,
    pub version: String,
    pub config: serde_json::Value,
    pub sha256: String,
    pub limits: LimitsBody,
    /// The descriptors requests may ask of this model, by name.
    #[serde(default)]
    pub descriptors: Vec<String>,
}

impl ModelBody {
    pub fn new(
        model: &ModelInfo,
        limits: &Limits,
        max_batch_clouds: usize,
        max_batch_points: usize,
    ) -> Self {
        Self {
            name: model.name.clone(),
            version: model.version.clone(),
            config: model.config.clone(),
            sha256: model.sha256.clone(),
            limits: LimitsBody {
                max_points: limits.max_points,
                min_points: model.min_points,
                max_keypoints: model.max_keypoints,
                max_batch: limits.max_batch,
                max_batch_clouds,
                max_batch_points,
                max_body_bytes: limits.max_body_bytes,
                max_concurrent: limits.max_concurrent,
                max_stream_in_flight: limits.max_stream_in_flight,
            },
            descriptors: model.descriptors.clone(),
        }
    }
}

/// `GET /health/live` and `/health/ready`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HealthBody {
    pub status: String,
}

/// `POST /v1/detect` with `application/vnd.ros.pointcloud2+json`: a ROS PointCloud2 (its
/// fields as ROS names them, `data` in base64) and the options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCloud2Request {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    pub cloud: PointCloud2Body,
    #[serde(default)]
    pub options: DetectOptions,
    /// The served model to run; absent = the default model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

/// ROS's sensor_msgs/PointCloud2 without its header, `data` as standard base64.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCloud2Body {
    pub height: u32,
    pub width: u32,
    pub fields: Vec<crate::cloud::PointField>,
    #[serde(default)]
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: String,
    #[serde(default)]
    pub is_dense: bool,
}

impl PointCloud2Body {
    /// The message with its data decoded; bad base64 names `cloud.data`.
    pub fn decode(self) -> Result<crate::cloud::PointCloud2, super::ServeError> {
        use base64::Engine;
        let data = base64::engine::general_purpose::STANDARD
            .decode(self.data.as_bytes())
            .map_err(|e| super::ServeError::Malformed {
                field: "cloud.data".into(),
                detail: format!("not standard base64: {e}"),
            })?;
        Ok(crate::cloud::PointCloud2 {
            height: self.height,
            width: self.width,
            fields: self.fields,
            is_bigendian: self.is_bigendian,
            point_step: self.point_step,
            row_step: self.row_step,
            data,
            is_dense: self.is_dense,
        })
    }

    /// The body of a message (for clients and tests).
    pub fn encode(m: &crate::cloud::PointCloud2) -> Self {
        use base64::Engine;
        Self {
            height: m.height,
            width: m.width,
            fields: m.fields.clone(),
            is_bigendian: m.is_bigendian,
            point_step: m.point_step,
            row_step: m.row_step,
            data: base64::engine::general_purpose::STANDARD.encode(&m.data),
            is_dense: m.is_dense,
        }
    }
}
