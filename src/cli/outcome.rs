//! How one request of a load command ended, and a thread-safe tally of many such endings with
//! their latencies: shedding and deadlines are answers the server promises, kept apart from errors.

use std::fmt;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::Serialize;

/// Why a request did not get keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// Refused by admission control: RESOURCE_EXHAUSTED or HTTP 429.
    Shed,
    /// Answered DEADLINE_EXCEEDED or HTTP 504: the server gave up on it in time.
    Deadline,
    /// Anything else: a transport error, a wrong answer, no answer.
    Error,
}

/// A request that did not get keypoints, with what the server (or the transport) said.
#[derive(Debug, Clone)]
pub struct Failure {
    pub kind: FailureKind,
    pub message: String,
}

impl Failure {
    pub fn error(message: impl Into<String>) -> Self {
        Self {
            kind: FailureKind::Error,
            message: message.into(),
        }
    }

    /// A gRPC status of a unary call or a stream.
    pub fn from_status(s: &tonic::Status) -> Self {
        Self::from_grpc_code(s.code() as i32, format!("{:?}: {}", s.code(), s.message()))
    }

    /// A google.rpc code, as a stream's per-scan error carries it.
    pub fn from_grpc_code(code: i32, message: String) -> Self {
        let kind = match tonic::Code::from_i32(code) {
            tonic::Code::ResourceExhausted => FailureKind::Shed,
            tonic::Code::DeadlineExceeded => FailureKind::Deadline,
            _ => FailureKind::Error,
        };
        Self { kind, message }
    }

    /// An HTTP answer other than 2xx.
    pub fn from_http(status: http::StatusCode, body: &[u8]) -> Self {
        let kind = match status {
            http::StatusCode::TOO_MANY_REQUESTS => FailureKind::Shed,
            http::StatusCode::GATEWAY_TIMEOUT => FailureKind::Deadline,
            _ => FailureKind::Error,
        };
        Self {
            kind,
            message: format!("{status}: {}", String::from_utf8_lossy(body)),
        }
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

/// How a load command ends: its report written as JSON where asked, then an error naming the
/// failed checks, if any.
pub fn conclude(
    command: &str,
    report: &impl Serialize,
    json: Option<&std::path::Path>,
    failures: &[String],
) -> anyhow::Result<()> {
    use anyhow::Context;
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if !failures.is_empty() {
        anyhow::bail!("{command} failed: {}", failures.join("; "));
    }
    Ok(())
}

/// The p-quantile (0..=1) of sorted values by nearest rank; NaN when empty.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (sorted.len() as f64 * p).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Requests so far, by ending.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counts {
    pub ok: usize,
    pub shed: usize,
    pub deadline: usize,
    pub errors: usize,
}

impl Counts {
    /// Every request that got an answer of any kind.
    pub fn total(&self) -> usize {
        self.ok + self.shed + self.deadline + self.errors
    }
}

/// Latency quantiles of one kind of ending, in milliseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Latency {
    pub count: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    fn of(mut ms: Vec<f64>) -> Self {
        ms.sort_by(f64::total_cmp);
        Self {
            count: ms.len(),
            p50_ms: percentile(&ms, 0.50),
            p99_ms: percentile(&ms, 0.99),
            max_ms: ms.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// What a tally says about the requests that started at or after some instant.
#[derive(Debug, Clone, Serialize)]
pub struct TallySummary {
    pub counts: Counts,
    pub ok: Latency,
    pub shed: Latency,
    pub deadline: Latency,
    pub first_error: Option<String>,
}

/// One ending: when its request started (seconds since the tally's origin), its latency, its kind.
#[derive(Debug, Clone, Copy)]
struct Ending {
    started_s: f64,
    ms: f64,
    kind: Option<FailureKind>,
}

/// Endings of many concurrent requests, recorded from any thread.
pub struct Tally {
    origin: Instant,
    endings: Mutex<Vec<Ending>>,
    counts: [AtomicUsize; 4],
    first_error: Mutex<Option<String>>,
}

impl Tally {
    pub fn new(origin: Instant) -> Self {
        Self {
            origin,
            endings: Mutex::new(Vec::new()),
            counts: Default::default(),
            first_error: Mutex::new(None),
        }
    }

    /// Records the ending of a request that started at `started`.
    pub fn record(&self, started: Instant, result: &Result<(), Failure>) {
        let kind = result.as_ref().err().map(|f| f.kind);
        let slot = match kind {
            None => 0,
            Some(FailureKind::Shed) => 1,
            Some(FailureKind::Deadline) => 2,
            Some(FailureKind::Error) => 3,
        };
        self.counts[slot].fetch_add(1, Ordering::Relaxed);
        if let Err(f) = result
            && f.kind == FailureKind::Error
        {
            self.first_error
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get_or_insert_with(|| f.message.clone());
        }
        let ending = Ending {
            started_s: started.saturating_duration_since(self.origin).as_secs_f64(),
            ms: started.elapsed().as_secs_f64() * 1e3,
            kind,
        };
        self.endings
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(ending);
    }

    /// Counts of every ending so far (cheap; for per-second sampling).
    pub fn counts(&self) -> Counts {
        let c = |i: usize| self.counts[i].load(Ordering::Relaxed);
        Counts {
            ok: c(0),
            shed: c(1),
            deadline: c(2),
            errors: c(3),
        }
    }

    /// Successful endings per whole second since the origin, by the second they ended in.
    pub fn ok_per_second(&self, from_s: f64, seconds: usize) -> Vec<usize> {
        let mut buckets = vec![0; seconds];
        for e in self
            .endings
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let ended = e.started_s + e.ms / 1e3 - from_s;
            if e.kind.is_none() && ended >= 0.0 && (ended as usize) < seconds {
                buckets[ended as usize] += 1;
            }
        }
        buckets
    }

    /// Keypoint answers slower than `ok_ms`, and DEADLINE_EXCEEDED answers slower than `deadline_ms`.
    pub fn late_answers(&self, ok_ms: f64, deadline_ms: f64) -> (usize, usize) {
        let endings = self.endings.lock().unwrap_or_else(|e| e.into_inner());
        let late = |k: Option<FailureKind>, limit: f64| {
            endings
                .iter()
                .filter(|e| e.kind == k && e.ms > limit)
                .count()
        };
        (
            late(None, ok_ms),
            late(Some(FailureKind::Deadline), deadline_ms),
        )
    }

    /// Counts and latencies of the requests that started at or after `from_s` seconds.
    pub fn summary(&self, from_s: f64) -> TallySummary {
        let endings = self.endings.lock().unwrap_or_else(|e| e.into_inner());
        let kept = || endings.iter().filter(|e| e.started_s >= from_s);
        let of = |k: Option<FailureKind>| {
            Latency::of(kept().filter(|e| e.kind == k).map(|e| e.ms).collect())
        };
        let (ok, shed, deadline) = (
            of(None),
            of(Some(FailureKind::Shed)),
            of(Some(FailureKind::Deadline)),
        );
        TallySummary {
            counts: Counts {
                ok: ok.count,
                shed: shed.count,
                deadline: deadline.count,
                errors: kept()
                    .filter(|e| e.kind == Some(FailureKind::Error))
                    .count(),
            },
            ok,
            shed,
            deadline,
            first_error: self
                .first_error
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(
            (
                percentile(&v, 0.5),
                percentile(&v, 0.95),
                percentile(&v, 0.99)
            ),
            (50.0, 95.0, 99.0)
        );
        assert_eq!(percentile(&[7.0], 0.0), 7.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn statuses_are_classified_as_shed_deadline_or_error() {
        let shed = Failure::from_status(&tonic::Status::resource_exhausted("busy"));
        let late = Failure::from_status(&tonic::Status::deadline_exceeded("late"));
        let bad = Failure::from_status(&tonic::Status::invalid_argument("bad"));
        assert_eq!(
            [shed.kind, late.kind, bad.kind],
            [FailureKind::Shed, FailureKind::Deadline, FailureKind::Error]
        );
        assert_eq!(
            Failure::from_grpc_code(8, String::new()).kind,
            FailureKind::Shed
        );
        assert_eq!(
            Failure::from_http(http::StatusCode::TOO_MANY_REQUESTS, b"").kind,
            FailureKind::Shed
        );
        assert_eq!(
            Failure::from_http(http::StatusCode::GATEWAY_TIMEOUT, b"").kind,
            FailureKind::Deadline
        );
        assert_eq!(
            Failure::from_http(http::StatusCode::BAD_REQUEST, b"no").message,
            "400 Bad Request: no"
        );
    }

    #[test]
    fn tally_counts_every_ending_and_filters_by_start() {
        let origin = Instant::now() - Duration::from_secs(10);
        let tally = Tally::new(origin);
        tally.record(origin + Duration::from_secs(1), &Ok(()));
        tally.record(origin + Duration::from_secs(5), &Ok(()));
        tally.record(
            origin + Duration::from_secs(6),
            &Err(Failure::from_status(&tonic::Status::resource_exhausted(
                "x",
            ))),
        );
        tally.record(
            origin + Duration::from_secs(7),
            &Err(Failure::error("broken")),
        );
        assert_eq!(
            tally.counts(),
            Counts {
                ok: 2,
                shed: 1,
                deadline: 0,
                errors: 1
            }
        );
        let late = tally.summary(4.0);
        assert_eq!(late.counts.total(), 3);
        assert_eq!(late.ok.count, 1);
        assert_eq!(late.first_error.as_deref(), Some("broken"));
        // every request ended now, 10 s after the origin
        assert_eq!(tally.ok_per_second(9.5, 3), vec![2, 0, 0]);
        // the first started 9 s ago, the second 5 s ago
        assert_eq!(tally.late_answers(6000.0, 0.0), (1, 0));
    }
}
