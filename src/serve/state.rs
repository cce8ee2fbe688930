//! What both transports share: the models and their engines, the admission gate, limits and metrics.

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
use super::models::{Models, ServedModel};
use super::shutdown::Stop;

/// The server's shared state; transports only translate to and from it.
pub struct AppState {
    pub admission: Admission,
    pub readiness: Arc<Readiness>,
    pub limits: Limits,
    pub batching: BatchingConfig,
    /// Every served model; admission and the limits are the process's, shared by all.
    pub models: Models,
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
        let model = &self.default_model().info;
        super::request::checked_job(&self.limits, model, cloud, options, cloud_field)
    }

    /// Runs the valid clouds of one batch request under `permit` (grown to cover them) and
    /// returns one outcome per input, in order; a refused input keeps its own error, named by
    /// its index. Both transports' batch endpoints go through here.
    pub async fn detect_batch(
        &self,
        permit: Permit,
        inputs: Vec<Result<Job, ServeError>>,
        deadline: Deadline,
    ) -> Result<Vec<Result<Detection, ServeError>>, ServeError> {
        self.detect_batch_on(&self.default_model().engine, permit, inputs, deadline)
            .await
    }

    /// [`AppState::detect_batch`] on one model's engine: a batch never mixes models.
    pub async fn detect_batch_on(
        &self,
        engine: &Engine,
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
            outcomes = engine.detect_many(permit, jobs, deadline).await.into_iter();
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

    /// The model a request names (`field` in messages); absent or empty = the default one.
    pub fn served(&self, name: Option<&str>, field: &str) -> Result<&ServedModel, ServeError> {
        self.models.get(name, field)
    }

    /// The model of requests that name none (RegisterFeatures, which detects nothing, answers
    /// with its version).
    pub fn default_model(&self) -> &ServedModel {
        self.models.default_model()
    }

    /// The default model's description.
    pub fn model_body(&self) -> ModelBody {
        self.body_of(&self.default_model().info)
    }

    /// What GetModel and `/v1/model` say of `model`: its identity and the limits it runs under.
    pub fn body_of(&self, model: &ModelInfo) -> ModelBody {
        ModelBody::new(
            model,
            &self.limits,
            self.batching.max_batch_clouds,
            self.batching.max_batch_points,
        )
    }
}
