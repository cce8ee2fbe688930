//! The one error type of the service, and how it reads on each transport.

use axum::Json;
use axum::response::{IntoResponse, Response};
use http::{HeaderValue, StatusCode, header};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cloud::CloudError;
use crate::detect::DetectError;

/// Seconds a shed or refused client is told to wait before retrying.
pub const RETRY_AFTER_S: u64 = 1;

/// Metadata / header key carrying [`ServeError::reason`], so clients can branch without parsing text.
pub const ERROR_TYPE_HEADER: &str = "x-usip-error-type";

/// Why a request was refused or failed. Every message names the field and, where one applies, the limit.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ServeError {
    #[error("{field}: the cloud is empty; the model needs at least {min} points")]
    EmptyCloud { field: String, min: usize },
    #[error("{field}: {source}")]
    Cloud { field: String, source: CloudError },
    #[error("{field}: {source}")]
    Options { field: String, source: DetectError },
    #[error("{field}: unknown layout {got:?}; expected xyz or xyzi")]
    UnknownLayout { field: String, got: String },
    #[error(
        "{field}: the bytes start with a {found} header, but were sent as packed float32 records; name the format: gRPC Cloud.format {grpc}, HTTP Content-Type {mime}"
    )]
    WrongFormat {
        field: String,
        found: &'static str,
        grpc: &'static str,
        mime: &'static str,
    },
    #[error("{field}: {detail}")]
    Malformed { field: String, detail: String },
    #[error("body: the request body exceeds the limit of {max} bytes (--max-body-bytes)")]
    BodyTooLarge { max: usize },
    #[error("body: not received within the body timeout of {timeout_ms} ms (--body-timeout-ms)")]
    BodyTimeout { timeout_ms: u64 },
    #[error("requests: {got} clouds exceed the batch limit of {max} (--max-batch)")]
    BatchTooLarge { got: usize, max: usize },
    #[error("content-type: {got:?} is not supported here; send {expected}")]
    UnsupportedMediaType { got: String, expected: &'static str },
    #[error("authorization: {0}")]
    Unauthenticated(&'static str),
    #[error(
        "server is at its limit of {limit} clouds in flight (--max-concurrent); retry after {RETRY_AFTER_S} s"
    )]
    Overloaded { limit: usize },
    #[error(
        "deadline: the queue ahead needs about {wait_ms} ms, more than the deadline of {budget_ms} ms allows; retry after {RETRY_AFTER_S} s or with a longer deadline"
    )]
    DeadlineUnreachable { budget_ms: u64, wait_ms: u64 },
    #[error(
        "deadline: {budget_ms} ms is less than the work itself takes here (at least {need_ms} ms with nothing queued); retrying will not help, a longer deadline will"
    )]
    DeadlineTooShort { budget_ms: u64, need_ms: u64 },
    #[error("server unavailable: {0}")]
    Unavailable(&'static str),
    #[error("deadline of {budget_ms} ms exceeded {stage}")]
    DeadlineExceeded { budget_ms: u64, stage: &'static str },
    #[error("{field}: {source}")]
    Register {
        field: String,
        source: crate::register::RegisterError,
    },
    #[error("{field}: no served model is named {got:?}; available: {}", .available.join(", "))]
    UnknownModel {
        field: String,
        got: String,
        available: Vec<String>,
    },
    #[error("inference failed: {0}")]
    Internal(String),
}

impl ServeError {
    /// Stable machine-readable reason: the label of the failure counters and of `error_type`.
    pub fn reason(&self) -> &'static str {
        match self {
            Self::EmptyCloud { .. } => "empty_cloud",
            Self::Cloud { source, .. } => match source {
                CloudError::RecordLength { .. } => "record_length",
                CloudError::NonFinite { .. } => "non_finite",
                CloudError::TooFewPoints { .. } => "too_few_points",
                CloudError::TooManyPoints { .. } => "too_many_points",
                _ => "invalid_cloud",
            },
            Self::Options { source, .. } => match source {
                DetectError::KeypointCount { .. } => "keypoint_count",
                DetectError::SigmaThreshold { .. } => "sigma_threshold",
                DetectError::NmsRadius { .. } => "nms_radius",
                DetectError::Viewpoint { .. } => "viewpoint",
                DetectError::TooFewAfterVoxel { .. } => "too_few_points",
                DetectError::Cloud(_) => "invalid_cloud",
                DetectError::Describe(_) => "descriptor_radius",
                DetectError::Inference(_) => "internal",
            },
            Self::Register { .. } => "registration",
            Self::UnknownLayout { .. } => "unknown_layout",
            Self::WrongFormat { .. } => "wrong_format",
            Self::Malformed { .. } => "malformed",
            Self::BodyTooLarge { .. } => "body_too_large",
            Self::BodyTimeout { .. } => "body_timeout",
            Self::BatchTooLarge { .. } => "batch_too_large",
            Self::UnsupportedMediaType { .. } => "unsupported_media_type",
            Self::Unauthenticated(_) => "unauthenticated",
            Self::Overloaded { .. } => "overloaded",
            Self::DeadlineUnreachable { .. } => "deadline_unreachable",
            Self::Unavailable(_) => "unavailable",
            Self::DeadlineExceeded { .. } => "deadline_exceeded",
            Self::DeadlineTooShort { .. } => "deadline_too_short",
            Self::UnknownModel { .. } => "unknown_model",
            Self::Internal(_) => "internal",
        }
    }

    /// The HTTP status: 400 malformed, 413 over a size limit, 422 well-formed but invalid.
    pub fn http_status(&self) -> StatusCode {
        match self {
            Self::Cloud { source, .. } => match source {
                CloudError::TooManyPoints { .. } => StatusCode::PAYLOAD_TOO_LARGE,
                CloudError::RecordLength { .. }
                | CloudError::Malformed { .. }
                | CloudError::Unsupported { .. } => StatusCode::BAD_REQUEST,
                _ => StatusCode::UNPROCESSABLE_ENTITY,
            },
            Self::Options { source, .. } => match source {
                DetectError::Inference(_) => StatusCode::INTERNAL_SERVER_ERROR,
                _ => StatusCode::UNPROCESSABLE_ENTITY,
            },
            Self::EmptyCloud { .. } | Self::Register { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            Self::UnknownLayout { .. } | Self::Malformed { .. } | Self::WrongFormat { .. } => {
                StatusCode::BAD_REQUEST
            }
            Self::BodyTooLarge { .. } | Self::BatchTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            Self::BodyTimeout { .. } => StatusCode::REQUEST_TIMEOUT,
            Self::UnsupportedMediaType { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
            Self::Overloaded { .. } | Self::DeadlineUnreachable { .. } => {
                StatusCode::TOO_MANY_REQUESTS
            }
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::DeadlineExceeded { .. } | Self::DeadlineTooShort { .. } => {
                StatusCode::GATEWAY_TIMEOUT
            }
            Self::UnknownModel { .. } => StatusCode::NOT_FOUND,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The gRPC code: everything the caller must change is INVALID_ARGUMENT; retryable states keep their own codes.
    pub fn grpc_code(&self) -> tonic::Code {
        match self {
            Self::Options {
                source: DetectError::Inference(_),
                ..
            }
            | Self::Internal(_) => tonic::Code::Internal,
            Self::Unauthenticated(_) => tonic::Code::Unauthenticated,
            Self::Overloaded { .. }
            | Self::DeadlineUnreachable { .. }
            | Self::BodyTooLarge { .. } => tonic::Code::ResourceExhausted,
            Self::Unavailable(_) => tonic::Code::Unavailable,
            Self::UnknownModel { .. } => tonic::Code::NotFound,
            Self::DeadlineExceeded { .. }
            | Self::DeadlineTooShort { .. }
            | Self::BodyTimeout { .. } => tonic::Code::DeadlineExceeded,
            _ => tonic::Code::InvalidArgument,
        }
    }

    /// Logs a refusal with its message: ERROR only for the server's own faults, WARN for load
    /// and deadlines (an operator may act), INFO for what the caller must change.
    pub fn log(&self, transport: &str, method: &str) {
        let reason = self.reason();
        match self.severity() {
            tracing::Level::ERROR => {
                tracing::error!(transport, method, reason, error = %self, "request failed")
            }
            tracing::Level::WARN => {
                tracing::warn!(transport, method, reason, error = %self, "request refused")
            }
            _ => tracing::info!(transport, method, reason, error = %self, "request refused"),
        }
    }

    fn severity(&self) -> tracing::Level {
        match self.grpc_code() {
            tonic::Code::Internal => tracing::Level::ERROR,
            tonic::Code::Unavailable | tonic::Code::DeadlineExceeded => tracing::Level::WARN,
            tonic::Code::ResourceExhausted if !matches!(self, Self::BodyTooLarge { .. }) => {
                tracing::Level::WARN
            }
            _ => tracing::Level::INFO,
        }
    }

    /// Prefixes the field path, e.g. `requests[2].` for one cloud of a batch.
    pub fn within(self, prefix: &str) -> Self {
        let join = |field: String| format!("{prefix}{field}");
        match self {
            Self::EmptyCloud { field, min } => Self::EmptyCloud {
                field: join(field),
                min,
            },
            Self::Cloud { field, source } => Self::Cloud {
                field: join(field),
                source,
            },
            Self::Options { field, source } => Self::Options {
                field: join(field),
                source,
            },
            Self::UnknownLayout { field, got } => Self::UnknownLayout {
                field: join(field),
                got,
            },
            Self::WrongFormat {
                field,
                found,
                grpc,
                mime,
            } => Self::WrongFormat {
                field: join(field),
                found,
                grpc,
                mime,
            },
            Self::Malformed { field, detail } => Self::Malformed {
                field: join(field),
                detail,
            },
            other => other,
        }
    }

    /// Maps a detector's own refusal of one cloud.
    pub fn from_detect(error: DetectError, field: &str) -> Self {
        match error {
            DetectError::Cloud(source) => Self::Cloud {
                field: field.to_string(),
                source,
            },
            DetectError::Inference(reason) => Self::Internal(reason),
            source @ DetectError::TooFewAfterVoxel { .. } => Self::Options {
                field: field.to_string(),
                source,
            },
            source => Self::Options {
                field: "options".to_string(),
                source,
            },
        }
    }
}

/// The JSON body of every HTTP error, and of a failed cloud in a batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// Human-readable; names the field and the limit.
    pub error: String,
    /// [`ServeError::reason`].
    pub error_type: String,
    /// The HTTP status this error maps to.
    pub status: u16,
}

impl From<&ServeError> for ErrorBody {
    fn from(e: &ServeError) -> Self {
        Self {
            error: e.to_string(),
            error_type: e.reason().to_string(),
            status: e.http_status().as_u16(),
        }
    }
}

/// Marks a response with the error it carries, for the request metrics and the log.
#[derive(Debug, Clone)]
pub struct FailureReason {
    pub reason: &'static str,
    error: ServeError,
}

impl FailureReason {
    pub fn log(&self, method: &str) {
        self.error.log("http", method);
    }
}

impl IntoResponse for ServeError {
    fn into_response(self) -> Response {
        let mut response = (self.http_status(), Json(ErrorBody::from(&self))).into_response();
        let headers = response.headers_mut();
        headers.insert(ERROR_TYPE_HEADER, HeaderValue::from_static(self.reason()));
        match &self {
            Self::Overloaded { .. } | Self::DeadlineUnreachable { .. } | Self::Unavailable(_) => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_S));
            }
            Self::Unauthenticated(_) => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            _ => {}
        }
        response.extensions_mut().insert(FailureReason {
            reason: self.reason(),
            error: self,
        });
        response
    }
}

impl From<ServeError> for tonic::Status {
    fn from(e: ServeError) -> Self {
        let mut status = tonic::Status::new(e.grpc_code(), e.to_string());
        let md = status.metadata_mut();
        md.insert(
            ERROR_TYPE_HEADER,
            tonic::metadata::MetadataValue::from_static(e.reason()),
        );
        if matches!(
            e,
            ServeError::Overloaded { .. }
                | ServeError::DeadlineUnreachable { .. }
                | ServeError::Unavailable(_)
        ) {
            // The gRPC retry policy's server pushback: how long a client should wait.
            md.insert(
                "grpc-retry-pushback-ms",
                tonic::metadata::MetadataValue::from(RETRY_AFTER_S * 1000),
            );
        }
        status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_message_names_its_field_and_limit() {
        let e = ServeError::Cloud {
            field: "cloud.data".into(),
            source: CloudError::TooManyPoints { got: 9, max: 5 },
        };
        assert_eq!(
            e.to_string(),
            "cloud.data: cloud has 9 points, more than the limit of 5"
        );
        assert_eq!(e.http_status(), StatusCode::PAYLOAD_TOO_LARGE);
        assert_eq!(e.grpc_code(), tonic::Code::InvalidArgument);
        let e = ServeError::BatchTooLarge { got: 9, max: 4 };
        assert!(e.to_string().contains("9") && e.to_string().contains("4"));
        assert!(e.to_string().starts_with("requests:"));
    }

    #[test]
    fn within_prefixes_only_field_errors() {
        let e = ServeError::EmptyCloud {
            field: "points".into(),
            min: 3,
        }
        .within("requests[2].");
        assert!(e.to_string().starts_with("requests[2].points:"));
        let o = ServeError::Overloaded { limit: 4 }.within("requests[2].");
        assert_eq!(o, ServeError::Overloaded { limit: 4 });
    }

    #[test]
    fn status_carries_reason_and_pushback() {
        let s = tonic::Status::from(ServeError::Overloaded { limit: 4 });
        assert_eq!(s.code(), tonic::Code::ResourceExhausted);
        assert_eq!(s.metadata().get(ERROR_TYPE_HEADER).unwrap(), "overloaded");
        assert_eq!(s.metadata().get("grpc-retry-pushback-ms").unwrap(), "1000");
        let r = ServeError::Overloaded { limit: 4 }.into_response();
        assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(r.headers().get(header::RETRY_AFTER).unwrap(), "1");
    }
}
