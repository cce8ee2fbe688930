//! Graceful shutdown: on SIGTERM or SIGINT stop admitting, drain, then stop the listeners.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;
use tokio::time::Instant;

use super::state::AppState;

/// Resolves on the first SIGTERM or SIGINT, naming it.
pub async fn signal() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match (
            signal(SignalKind::terminate()),
            signal(SignalKind::interrupt()),
        ) {
            (Ok(mut term), Ok(mut int)) => tokio::select! {
                _ = term.recv() => "SIGTERM",
                _ = int.recv() => "SIGINT",
            },
            _ => {
                tokio::signal::ctrl_c().await.ok();
                "SIGINT"
            }
        }
    }
    #[cfg(not(unix))]
    {
        tokio::signal::ctrl_c().await.ok();
        "SIGINT"
    }
}

/// Tells the listeners and open streams to stop; cheap to clone.
#[derive(Clone)]
pub struct Stop {
    tx: Arc<watch::Sender<bool>>,
}

impl Default for Stop {
    fn default() -> Self {
        Self::new()
    }
}

impl Stop {
    pub fn new() -> Self {
        Self {
            tx: Arc::new(watch::channel(false).0),
        }
    }

    pub fn trigger(&self) {
        self.tx.send_replace(true);
    }

    pub fn is_triggered(&self) -> bool {
        *self.tx.borrow()
    }

    /// Resolves once [`Stop::trigger`] has been called.
    pub fn wait(&self) -> impl Future<Output = ()> + Send + 'static {
        let mut rx = self.tx.subscribe();
        async move {
            while !*rx.borrow_and_update() {
                if rx.changed().await.is_err() {
                    return;
                }
            }
        }
    }
}

/// What a drain did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrainReport {
    /// Clouds in flight when draining began.
    pub in_flight_at_start: usize,
    /// Clouds still in flight when the drain ended (0 unless the timeout cut it short).
    pub left_over: usize,
    pub seconds: f64,
}

/// NOT_SERVING at once, refuse new work, wait for in-flight work up to `timeout`, then stop the listeners.
pub async fn drain(state: &AppState, timeout: Duration) -> DrainReport {
    let started = Instant::now();
    state.readiness.set_draining().await;
    let in_flight_at_start = state.admission.in_flight();
    tracing::info!(in_flight = in_flight_at_start, "draining");
    if tokio::time::timeout(timeout, state.admission.drained())
        .await
        .is_err()
    {
        tracing::warn!(
            left_over = state.admission.in_flight(),
            "drain timeout reached"
        );
    }
    let report = DrainReport {
        in_flight_at_start,
        left_over: state.admission.in_flight(),
        seconds: started.elapsed().as_secs_f64(),
    };
    state.stop.trigger();
    report
}
