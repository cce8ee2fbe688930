//! Graceful shutdown: stop admitting, let the work in flight finish, then stop the listeners.

use std::time::Duration;

use tokio::time::Instant;

use super::state::AppState;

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
