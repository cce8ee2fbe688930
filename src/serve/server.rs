//! Wiring: builds the shared state, binds both listeners, warms the models, runs until drained.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::cloud::PointCloud;
use crate::detect::{DetectOptions, Detector};

use super::ServeError;
use super::admission::Admission;
use super::auth::Auth;
use super::config::ServeConfig;
use super::deadline::Deadline;
use super::drain::{DrainReport, drain};
use super::engine::{Engine, EngineStats, Job};
use super::health::Readiness;
use super::metrics::Metrics;
use super::model_info::ModelInfo;
use super::models::{Models, ServedModel};
use super::pace::Pace;
use super::shutdown::Stop;
use super::state::AppState;
use super::{grpc, http};

/// Why the server could not start.
#[derive(Debug, Error)]
pub enum StartError {
    #[error("invalid configuration: {0}")]
    Config(#[from] super::config::ConfigError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("the model failed its warm-up detection: {0}")]
    WarmUp(ServeError),
    #[error("models: {0}")]
    Models(String),
    #[error("{0}")]
    Task(String),
}

/// Points in the warm-up cloud: a full-size input, so the first real request pays no first-use cost.
const WARM_UP_POINTS: usize = 16_384;

/// A running server.
pub struct Server {
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    state: Arc<AppState>,
    warm_up: Option<JoinHandle<Result<(), ServeError>>>,
    listeners: Vec<JoinHandle<Result<(), String>>>,
    drain_timeout: Duration,
}

impl Server {
    /// Binds both listeners and starts serving at once (health NOT_SERVING); the model warms up
    /// in the background and readiness turns SERVING when it has passed ([`Server::wait_ready`]).
    pub async fn start(
        config: &ServeConfig,
        detector: Arc<dyn Detector>,
        model: ModelInfo,
    ) -> Result<Self, StartError> {
        Self::start_models(config, vec![(detector, model)], None).await
    }

    /// [`Server::start`] for several models, each on an engine of its own (so a batch never
    /// mixes models) behind the one admission gate; `default` names the model of requests that
    /// name none (None: the first in name order). Readiness waits for every model's warm-up.
    pub async fn start_models(
        config: &ServeConfig,
        models: Vec<(Arc<dyn Detector>, ModelInfo)>,
        default: Option<&str>,
    ) -> Result<Self, StartError> {
        config.validate().map_err(StartError::Config)?;
        let tls = config.tls.load().map_err(StartError::Config)?;
        let http_tls = tls
            .as_ref()
            .map(|t| t.acceptor())
            .transpose()
            .map_err(StartError::Config)?;
        let metrics = Metrics::new();
        let readiness = Arc::new(Readiness::new().await);
        let pace = Arc::new(Pace::new(config.batching.max_passes));
        let admission = Admission::new(
            config.limits.max_concurrent,
            readiness.clone(),
            metrics.in_flight.clone(),
            pace.clone(),
        );
        let mut served = Vec::with_capacity(models.len());
        for (detector, info) in models {
            metrics.set_model(&info);
            let (engine, _engine_task) = Engine::start(
                &info.name,
                detector,
                &config.batching,
                config.limits.max_concurrent + 1,
                metrics.clone(),
                pace.clone(),
            )
            .map_err(StartError::Task)?;
            served.push(ServedModel { info, engine });
        }
        let first = served.iter().map(|m| m.info.name.clone()).min();
        let default = default
            .map(str::to_string)
            .or(first)
            .ok_or_else(|| StartError::Models("no model to serve".into()))?;
        let models = Models::new(served, &default).map_err(StartError::Models)?;
        let state = Arc::new(AppState {
            admission,
            readiness,
            limits: config.limits.clone(),
            batching: config.batching.clone(),
            models,
            metrics,
            auth: Auth::new(config.api_key.as_ref()),
            stop: Stop::new(),
        });
        let bind = |addr: SocketAddr| async move {
            TcpListener::bind(addr)
                .await
                .map_err(|source| StartError::Bind { addr, source })
        };
        let grpc_listener = bind(config.grpc_addr).await?;
        let http_listener = bind(config.http_addr).await?;
        let local = |l: &TcpListener, addr: SocketAddr| {
            l.local_addr()
                .map_err(|source| StartError::Bind { addr, source })
        };
        let grpc_addr = local(&grpc_listener, config.grpc_addr)?;
        let http_addr = local(&http_listener, config.http_addr)?;
        let listeners = vec![
            tokio::spawn(grpc::serve(
                state.clone(),
                grpc_listener,
                tls.as_ref().map(|t| t.tonic_config()),
            )),
            tokio::spawn(http::serve(state.clone(), http_listener, http_tls)),
        ];
        tracing::info!(%grpc_addr, %http_addr, tls = tls.is_some(), models = ?state.models.names(), default = %state.default_model().info.name, version = %state.default_model().info.version, "listening");
        let warm_up = tokio::spawn(warm_up(state.clone()));
        if let Some(idle) = config.trim_after_idle() {
            tokio::spawn(super::idle_trim::run(
                state.admission.clone(),
                idle,
                state.metrics.heap_trims.clone(),
                state.stop.clone(),
            ));
        }
        Ok(Self {
            grpc_addr,
            http_addr,
            state,
            warm_up: Some(warm_up),
            listeners,
            drain_timeout: config.drain_timeout(),
        })
    }

    /// Waits for every model's warm-up detection; on success the server reports SERVING.
    pub async fn wait_ready(&mut self) -> Result<(), StartError> {
        if let Some(task) = self.warm_up.take() {
            task.await
                .map_err(|e| StartError::Task(format!("warm-up task: {e}")))?
                .map_err(StartError::WarmUp)?;
        }
        Ok(())
    }

    pub fn metrics(&self) -> &Metrics {
        &self.state.metrics
    }

    pub async fn engine_stats(&self) -> Option<EngineStats> {
        self.state.default_model().engine.stats().await
    }

    /// Drains (NOT_SERVING, refuse new work, finish in-flight work within the drain timeout),
    /// then stops both listeners.
    pub async fn shutdown(mut self) -> Result<DrainReport, StartError> {
        if let Some(task) = self.warm_up.take() {
            task.abort();
        }
        let report = drain(&self.state, self.drain_timeout).await;
        // Open connections get a short grace period to see their last answers out.
        let grace = Duration::from_secs(5);
        for task in self.listeners.drain(..) {
            match tokio::time::timeout(grace, task).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(e))) => return Err(StartError::Task(e)),
                Ok(Err(e)) => return Err(StartError::Task(e.to_string())),
                Err(_) => tracing::warn!("a listener did not stop within {grace:?}"),
            }
        }
        tracing::info!(
            in_flight_at_start = report.in_flight_at_start,
            left_over = report.left_over,
            seconds = report.seconds,
            "stopped"
        );
        Ok(report)
    }

    /// Serves until SIGTERM or SIGINT, then drains and stops.
    pub async fn run_until_signal(mut self) -> Result<DrainReport, StartError> {
        tokio::select! {
            ready = self.wait_ready() => ready?,
            name = super::shutdown::signal() => {
                tracing::info!(signal = name, "signal before ready");
                return self.shutdown().await;
            }
        }
        tracing::info!("ready");
        let name = super::shutdown::signal().await;
        tracing::info!(signal = name, "shutting down");
        self.shutdown().await
    }
}

/// A deterministic synthetic scan: a ground plane with scattered obstacles, inside a 40 m box.
fn warm_up_cloud(n: usize) -> PointCloud {
    let mut rng = Pcg64Mcg::seed_from_u64(0x5eed);
    let points = (0..n)
        .map(|i| {
            let x = rng.random_range(-20.0f32..20.0);
            let y = rng.random_range(-20.0f32..20.0);
            let z = if i % 3 == 0 {
                rng.random_range(0.0f32..3.0)
            } else {
                -1.73 + rng.random_range(-0.02f32..0.02)
            };
            [x, y, z]
        })
        .collect();
    PointCloud::new(points)
}

/// Warms every model in turn, then turns readiness SERVING.
async fn warm_up(state: Arc<AppState>) -> Result<(), ServeError> {
    for model in state.models.iter() {
        let started = Instant::now();
        let n = WARM_UP_POINTS
            .max(model.info.min_points)
            .min(state.limits.max_points);
        let options = DetectOptions {
            keypoint_count: DetectOptions::default()
                .keypoint_count
                .min(model.info.max_keypoints),
            ..DetectOptions::default()
        };
        let job = Job {
            cloud: warm_up_cloud(n),
            options,
        };
        let permit = state.admission.acquire_internal()?;
        let deadline = Deadline::after(started, Duration::from_secs(600));
        model.engine.detect(permit, job, deadline).await?;
        tracing::info!(model = %model.info.name, seconds = started.elapsed().as_secs_f64(), "model warmed up");
    }
    state.readiness.set_serving().await;
    Ok(())
}
