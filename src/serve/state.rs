//! What both transports share: the engine, the admission gate, limits, model and metrics.

use std::sync::Arc;
use std::time::Duration;

use tokio::time::Instant;

use crate::cloud::PointCloud;
use crate::detect::DetectOptions;

use super::ServeError;
use super::admission::{Admission, Permit};
use super::auth::Auth;
use super::config::BatchingConfig;
use super::deadline::Deadline;
use super::engine::{Detection, Engine, Job};
use super::health::Readiness;
use super::json::ModelBody;
use super::limits::Limits;
use super::metrics::Metrics;
use super::model_info::ModelInfo;
use super::shutdown::Stop;

/// The server's shared state; transports only translate to and from it.
pub struct AppState {
    pub engine: Engine,
    pub admission: Admission,
    pub readiness: Arc<Readiness>,
    pub limits: Limits,
    pub batching: BatchingConfig,
    pub model: ModelInfo,
    pub metrics: Metrics,
    pub auth: Auth,
    pub stop: Stop,
}

impl AppState {
    /// Checks a decoded cloud and its options; `cloud_field` names the cloud in messages.
    pub fn job(
        &self,
        cloud: PointCloud,
        options: DetectOptions,
        cloud_field: &str,
    ) -> Result<Job, ServeError> {
        super::request::checked_job(&self.limits, &self.model, cloud, options, cloud_field)
    }

    /// Runs the valid clouds of one batch request under `permit` (grown to cover them) and
    /// returns one outcome per input, in order; a refused input keeps its own error, named by
    /// its index. Both transports' batch endpoints go through here.
    pub async fn detect_batch(
        &self,
        mut permit: Permit,
        inputs: Vec<Result<Job, ServeError>>,
        deadline: Deadline,
    ) -> Result<Vec<Result<Detection, ServeError>>, ServeError> {
        let mut jobs = Vec::with_capacity(inputs.len());
        let mut refused = Vec::with_capacity(inputs.len());
        for (i, input) in inputs.into_iter().enumerate() {
            match input {
                Ok(job) => {
                    jobs.push(job);
                    refused.push(None);
                }
                Err(e) => refused.push(Some(e.within(&format!("requests[{i}].")))),
            }
        }
        let mut outcomes = Vec::new().into_iter();
        if !jobs.is_empty() {
            self.admission
                .grow(&mut permit, jobs.len() - 1, &deadline)?;
            outcomes = self
                .engine
                .detect_many(permit, jobs, deadline)
                .await
                .into_iter();
        }
        Ok(refused
            .into_iter()
            .map(|refusal| match refusal {
                Some(e) => Err(e),
                None => outcomes
                    .next()
                    .unwrap_or_else(|| Err(ServeError::Internal("missing batch result".into()))),
            })
            .collect())
    }

    /// The caller's deadline, or the default one when it set none.
    pub fn deadline(&self, arrived: Instant, requested: Option<Duration>) -> Deadline {
        Deadline::after(
            arrived,
            requested.unwrap_or_else(|| self.limits.default_deadline()),
        )
    }

    pub fn model_body(&self) -> ModelBody {
        ModelBody::new(
            &self.model,
            &self.limits,
            self.batching.max_batch_clouds,
            self.batching.max_batch_points,
        )
    }
}
