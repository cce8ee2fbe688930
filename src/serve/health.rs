//! Readiness: one state read by the admission gate, `/health/ready` and gRPC health.

use std::sync::atomic::{AtomicU8, Ordering};

use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

/// The gRPC service name whose health tracks readiness.
pub const SERVICE_NAME: &str = "usip.v1.KeypointDetector";

/// Where the server is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Loading or warming the model: nothing is admitted.
    Starting = 0,
    Serving = 1,
    /// After SIGTERM: in-flight work finishes, nothing new is admitted.
    Draining = 2,
}

impl Phase {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Serving => "serving",
            Self::Draining => "draining",
        }
    }
}

/// The readiness state and the gRPC health reporter that mirrors it.
pub struct Readiness {
    phase: AtomicU8,
    reporter: HealthReporter,
}

impl Readiness {
    /// Starts NOT_SERVING, both for [`SERVICE_NAME`] and for the whole server ("").
    pub async fn new() -> Self {
        let this = Self {
            phase: AtomicU8::new(Phase::Starting as u8),
            reporter: HealthReporter::new(),
        };
        this.publish(ServingStatus::NotServing).await;
        this
    }

    /// The reporter behind the gRPC health service.
    pub fn reporter(&self) -> HealthReporter {
        self.reporter.clone()
    }

    pub fn phase(&self) -> Phase {
        match self.phase.load(Ordering::Acquire) {
            0 => Phase::Starting,
            1 => Phase::Serving,
            _ => Phase::Draining,
        }
    }

    /// Loaded and warmed; a server that already drains stays draining.
    pub async fn set_serving(&self) {
        if self
            .phase
            .compare_exchange(
                Phase::Starting as u8,
                Phase::Serving as u8,
                Ordering::AcqRel,
                Ordering::Acquire,
            )
            .is_ok()
        {
            self.publish(ServingStatus::Serving).await;
        }
    }

    pub async fn set_draining(&self) {
        self.phase.store(Phase::Draining as u8, Ordering::Release);
        self.publish(ServingStatus::NotServing).await;
    }

    async fn publish(&self, status: ServingStatus) {
        self.reporter.set_service_status(SERVICE_NAME, status).await;
        self.reporter.set_service_status("", status).await;
    }
}
