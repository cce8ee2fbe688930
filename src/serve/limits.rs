//! What the server accepts: sizes, counts and times, each a `USIP_...` option.

use std::time::Duration;

use crate::cloud::PointCloud;
use crate::detect::DetectOptions;

use super::ServeError;
use super::config::ConfigError;
use super::model_info::ModelInfo;

pub const DEFAULT_MAX_POINTS: usize = 200_000;
pub const DEFAULT_MAX_BODY_BYTES: usize = 32 << 20;
pub const DEFAULT_MAX_BATCH: usize = 16;
pub const DEFAULT_MAX_CONCURRENT: usize = 64;
pub const DEFAULT_MAX_STREAM_IN_FLIGHT: usize = 4;
pub const DEFAULT_MAX_CONCURRENT_STREAMS: u32 = 128;
pub const DEFAULT_DEADLINE_MS: u64 = 30_000;
pub const DEFAULT_BODY_TIMEOUT_MS: u64 = 10_000;
pub const DEFAULT_HEADER_TIMEOUT_MS: u64 = 10_000;

/// Request limits, shared by both transports.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Limits {
    /// Most points accepted in one cloud (as sent, before the model subsamples).
    #[arg(long, env = "USIP_MAX_POINTS", default_value_t = DEFAULT_MAX_POINTS)]
    pub max_points: usize,
    /// Largest request body in bytes: an HTTP body or a decoded gRPC message.
    #[arg(long, env = "USIP_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Most clouds in one DetectBatch / POST /v1/detect/batch request.
    #[arg(long, env = "USIP_MAX_BATCH", default_value_t = DEFAULT_MAX_BATCH)]
    pub max_batch: usize,
    /// Most clouds admitted at once, queued or computing; past it requests get 429 / RESOURCE_EXHAUSTED.
    #[arg(long, env = "USIP_MAX_CONCURRENT", default_value_t = DEFAULT_MAX_CONCURRENT)]
    pub max_concurrent: usize,
    /// Most scans of one DetectStream in flight at once; the stream reads no further until one is answered.
    #[arg(long, env = "USIP_MAX_STREAM_IN_FLIGHT", default_value_t = DEFAULT_MAX_STREAM_IN_FLIGHT)]
    pub max_stream_in_flight: usize,
    /// Most concurrent HTTP/2 streams on one gRPC connection.
    #[arg(long, env = "USIP_MAX_CONCURRENT_STREAMS", default_value_t = DEFAULT_MAX_CONCURRENT_STREAMS)]
    pub max_concurrent_streams: u32,
    /// Deadline in milliseconds for requests that set none (grpc-timeout or x-request-timeout-ms).
    #[arg(long, env = "USIP_DEFAULT_DEADLINE_MS", default_value_t = DEFAULT_DEADLINE_MS)]
    pub default_deadline_ms: u64,
    /// Longest time in milliseconds to receive an HTTP request body (slow clients are cut off).
    #[arg(long, env = "USIP_BODY_TIMEOUT_MS", default_value_t = DEFAULT_BODY_TIMEOUT_MS)]
    pub body_timeout_ms: u64,
    /// Longest time in milliseconds to receive an HTTP/1 request's headers (trickling clients are
    /// disconnected, so they cannot hold connections open).
    #[arg(long, env = "USIP_HEADER_TIMEOUT_MS", default_value_t = DEFAULT_HEADER_TIMEOUT_MS)]
    pub header_timeout_ms: u64,
    /// Seconds after which a gRPC connection is closed gracefully, so clients behind a plain
    /// (connection-pinning) load balancer reconnect and spread again; 0 = never.
    #[arg(long, env = "USIP_MAX_CONNECTION_AGE_S", default_value_t = 0)]
    pub max_connection_age_s: u64,
    /// Most RANSAC trials one registration may ask for (a request asking more is refused).
    #[arg(long, env = "USIP_MAX_RANSAC_ITERATIONS", default_value_t = 10_000)]
    pub max_ransac_iterations: usize,
}

impl Default for Limits {
    /// The flags' own defaults, so there is no second copy to drift from them.
    fn default() -> Self {
        super::config::flag_defaults()
    }
}

impl Limits {
    /// Rejects settings under which no request could ever be served.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("--max-points", self.max_points as u64),
            ("--max-body-bytes", self.max_body_bytes as u64),
            ("--max-batch", self.max_batch as u64),
            ("--max-concurrent", self.max_concurrent as u64),
            ("--max-stream-in-flight", self.max_stream_in_flight as u64),
            (
                "--max-concurrent-streams",
                self.max_concurrent_streams as u64,
            ),
            ("--default-deadline-ms", self.default_deadline_ms),
            ("--body-timeout-ms", self.body_timeout_ms),
            ("--header-timeout-ms", self.header_timeout_ms),
            ("--max-ransac-iterations", self.max_ransac_iterations as u64),
        ];
        if let Some(&(option, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(ConfigError::TooSmall {
                option,
                min: 1,
                got: 0,
            });
        }
        if self.max_batch > self.max_concurrent {
            return Err(ConfigError::BatchOverConcurrency {
                batch: self.max_batch,
                concurrent: self.max_concurrent,
            });
        }
        Ok(())
    }

    pub fn default_deadline(&self) -> Duration {
        Duration::from_millis(self.default_deadline_ms)
    }

    /// Checks a decoded cloud and its options against these limits and the model's.
    pub fn check(
        &self,
        cloud: &PointCloud,
        options: &DetectOptions,
        model: &ModelInfo,
        cloud_field: &str,
    ) -> Result<(), ServeError> {
        if cloud.is_empty() {
            return Err(ServeError::EmptyCloud {
                field: cloud_field.to_string(),
                min: model.min_points,
            });
        }
        cloud
            .check_size(model.min_points, self.max_points)
            .and_then(|()| cloud.check_finite())
            .map_err(|source| ServeError::Cloud {
                field: cloud_field.to_string(),
                source,
            })?;
        options
            .validate(model.max_keypoints)
            .map_err(|source| ServeError::Options {
                field: "options".to_string(),
                source,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::CloudError;
    use crate::detect::DetectError;

    fn model() -> ModelInfo {
        ModelInfo::for_tests(4, 16)
    }

    #[test]
    fn check_names_each_limit() {
        let limits = Limits {
            max_points: 6,
            ..Limits::default()
        };
        let ok = DetectOptions::default();
        let opts = DetectOptions {
            keypoint_count: 8,
            ..ok
        };
        let cloud = |n: usize| PointCloud::new(vec![[1.0, 2.0, 3.0]; n]);
        assert_eq!(
            limits.check(&cloud(0), &opts, &model(), "points"),
            Err(ServeError::EmptyCloud {
                field: "points".into(),
                min: 4
            })
        );
        assert_eq!(
            limits.check(&cloud(3), &opts, &model(), "points"),
            Err(ServeError::Cloud {
                field: "points".into(),
                source: CloudError::TooFewPoints { got: 3, min: 4 }
            })
        );
        assert_eq!(
            limits.check(&cloud(7), &opts, &model(), "points"),
            Err(ServeError::Cloud {
                field: "points".into(),
                source: CloudError::TooManyPoints { got: 7, max: 6 }
            })
        );
        let mut nan = cloud(5);
        nan.points[2][1] = f32::NAN;
        assert_eq!(
            limits
                .check(&nan, &opts, &model(), "points")
                .unwrap_err()
                .reason(),
            "non_finite"
        );
        let too_many = DetectOptions {
            keypoint_count: 17,
            ..ok
        };
        assert_eq!(
            limits.check(&cloud(5), &too_many, &model(), "points"),
            Err(ServeError::Options {
                field: "options".into(),
                source: DetectError::KeypointCount { got: 17, max: 16 }
            })
        );
        assert!(limits.check(&cloud(5), &opts, &model(), "points").is_ok());
    }

    #[test]
    fn validate_refuses_unservable_settings() {
        assert!(Limits::default().validate().is_ok());
        let l = Limits {
            max_batch: 65,
            ..Limits::default()
        };
        assert!(
            l.validate()
                .unwrap_err()
                .to_string()
                .contains("--max-batch")
        );
        let l = Limits {
            max_points: 0,
            ..Limits::default()
        };
        assert!(
            l.validate()
                .unwrap_err()
                .to_string()
                .contains("--max-points")
        );
    }
}
