//! Admission control: a permit per cloud, taken before any other work (for gRPC unary calls,
//! before the message is even read), or a fast refusal.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use prometheus::IntGauge;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, TryAcquireError};
use tokio::time::Instant;

use super::ServeError;
use super::deadline::Deadline;
use super::health::{Phase, Readiness};
use super::pace::Pace;

/// Bounds the clouds in flight (queued or computing) across both transports.
#[derive(Clone)]
pub struct Admission {
    semaphore: Arc<Semaphore>,
    limit: usize,
    readiness: Arc<Readiness>,
    in_flight: IntGauge,
    pace: Arc<Pace>,
    /// When an idle server last computed a request whose deadline looked too short anyway.
    last_probe: Arc<std::sync::Mutex<Option<Instant>>>,
    /// Admissions so far, batches' growth included: whether any work came in between two looks.
    admitted: Arc<AtomicU64>,
}

/// How often an idle server computes a request that looks too short anyway, so a fastest pace
/// measured only across a stall (a SIGSTOP during the first passes) cannot refuse for good.
const PROBE_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The right to have some clouds in flight; freed when dropped. Only [`Admission`] makes one,
/// and the engine's submit API takes it by value, so no request path can skip admission.
#[derive(Debug)]
pub struct Permit {
    inner: OwnedSemaphorePermit,
    in_flight: IntGauge,
    /// The server's own work (the warm-up), which the request metrics leave out.
    internal: bool,
}

impl Permit {
    pub fn clouds(&self) -> usize {
        self.inner.num_permits()
    }

    pub fn is_internal(&self) -> bool {
        self.internal
    }

    /// Splits off a permit for one cloud; None when this one holds a single cloud or none.
    pub fn split_one(&mut self) -> Option<Permit> {
        if self.clouds() < 2 {
            return None;
        }
        self.inner.split(1).map(|inner| Permit {
            inner,
            in_flight: self.in_flight.clone(),
            internal: self.internal,
        })
    }
}

impl Drop for Permit {
    fn drop(&mut self) {
        self.in_flight.sub(self.inner.num_permits() as i64);
    }
}

impl Admission {
    pub fn new(
        limit: usize,
        readiness: Arc<Readiness>,
        in_flight: IntGauge,
        pace: Arc<Pace>,
    ) -> Self {
        Self {
            semaphore: Arc::new(Semaphore::new(limit)),
            limit,
            readiness,
            in_flight,
            pace,
            last_probe: Arc::new(std::sync::Mutex::new(None)),
            admitted: Arc::new(AtomicU64::new(0)),
        }
    }

    /// True at most once a [`PROBE_EVERY`].
    fn probe_due(&self) -> bool {
        let mut last = self.last_probe.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        let due = last.is_none_or(|t| now.duration_since(t) >= PROBE_EVERY);
        if due {
            *last = Some(now);
        }
        due
    }

    /// A permit for `clouds` clouds, or at once UNAVAILABLE (not serving), RESOURCE_EXHAUSTED
    /// (full), or RESOURCE_EXHAUSTED `deadline_unreachable` when the clouds admitted before
    /// these would, at the engine's measured pace, outlast `deadline`: an early refusal beats
    /// a DEADLINE_EXCEEDED after a wasted wait.
    pub fn try_acquire(&self, clouds: usize, deadline: &Deadline) -> Result<Permit, ServeError> {
        self.check_open()?;
        let permit = self.acquire_now(clouds)?;
        self.check_reachable(&permit, deadline)?;
        Ok(permit)
    }

    /// UNAVAILABLE unless the server is serving (a stream checks this once before its scans).
    pub fn check_open(&self) -> Result<(), ServeError> {
        match self.readiness.phase() {
            Phase::Serving => Ok(()),
            Phase::Starting => Err(ServeError::Unavailable("the model is still loading")),
            Phase::Draining => Err(ServeError::Unavailable("the server is shutting down")),
        }
    }

    /// Adds permits for `more` clouds to `permit` (a batch learns its size after admission),
    /// and checks again that all of them can meet `deadline`.
    pub fn grow(
        &self,
        permit: &mut Permit,
        more: usize,
        deadline: &Deadline,
    ) -> Result<(), ServeError> {
        if more > 0 {
            permit.inner.merge(self.raw(more)?);
            self.in_flight.add(more as i64);
            self.check_reachable(permit, deadline)?;
        }
        Ok(())
    }

    fn check_reachable(&self, permit: &Permit, deadline: &Deadline) -> Result<(), ServeError> {
        let own = permit.clouds();
        let ahead = self.in_flight().saturating_sub(own);
        // The work alone, at the fastest pace seen, cannot fit: no queue is to blame and a
        // retry fails the same way, so DEADLINE_EXCEEDED at once rather than overload.
        if let Some(need) = self.pace.least_work(own)
            && Instant::now() + need > deadline.reply_by()
            && !(ahead == 0 && self.probe_due())
        {
            return Err(ServeError::DeadlineTooShort {
                budget_ms: deadline.budget_ms(),
                // rounded up: "1 ms is less than at least 0 ms" would contradict itself
                need_ms: need
                    .as_micros()
                    .div_ceil(1000)
                    .try_into()
                    .unwrap_or(u64::MAX),
            });
        }
        // Nothing ahead, so the queue is not why it would be late; and a pace measured across a
        // stall (SIGSTOP, a paused VM) would otherwise refuse every arrival, with no pass left
        // to measure a better one.
        if ahead == 0 {
            return Ok(());
        }
        match self.pace.expected_wait(ahead, own) {
            Some(wait) if Instant::now() + wait > deadline.reply_by() => {
                Err(ServeError::DeadlineUnreachable {
                    budget_ms: deadline.budget_ms(),
                    wait_ms: wait.as_millis().try_into().unwrap_or(u64::MAX),
                })
            }
            _ => Ok(()),
        }
    }

    /// For the server's own warm-up, which runs before the server is ready.
    pub(crate) fn acquire_internal(&self) -> Result<Permit, ServeError> {
        let mut permit = self.acquire_now(1)?;
        permit.internal = true;
        Ok(permit)
    }

    fn acquire_now(&self, clouds: usize) -> Result<Permit, ServeError> {
        let inner = self.raw(clouds)?;
        self.in_flight.add(clouds as i64);
        Ok(Permit {
            inner,
            in_flight: self.in_flight.clone(),
            internal: false,
        })
    }

    fn raw(&self, clouds: usize) -> Result<OwnedSemaphorePermit, ServeError> {
        let n = u32::try_from(clouds).map_err(|_| ServeError::Overloaded { limit: self.limit })?;
        let permit = self
            .semaphore
            .clone()
            .try_acquire_many_owned(n)
            .map_err(|e| match e {
                TryAcquireError::NoPermits => ServeError::Overloaded { limit: self.limit },
                TryAcquireError::Closed => ServeError::Unavailable("the server is shutting down"),
            })?;
        self.admitted.fetch_add(1, Ordering::Relaxed);
        Ok(permit)
    }

    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Admissions so far (a batch's growth counts as one more): it moves whenever work comes in.
    pub fn admitted(&self) -> u64 {
        self.admitted.load(Ordering::Relaxed)
    }

    /// Clouds admitted and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.limit - self.semaphore.available_permits()
    }

    /// Resolves once every permit is back.
    pub async fn drained(&self) {
        let n = u32::try_from(self.limit).unwrap_or(u32::MAX);
        // Taking all permits at once waits for every in-flight cloud; they are given back at once.
        if let Ok(all) = self.semaphore.acquire_many(n).await {
            drop(all);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn admission(pace: &Arc<Pace>) -> Admission {
        let readiness = Arc::new(Readiness::new().await);
        readiness.set_serving().await;
        let gauge = IntGauge::new("in_flight", "test").unwrap();
        Admission::new(4, readiness, gauge, pace.clone())
    }

    #[tokio::test]
    async fn a_stale_pace_never_refuses_an_arrival_with_nothing_ahead() {
        let pace = Arc::new(Pace::new(1));
        pace.record(0.03);
        // A pass that spanned a 5 s stall: by the last pace no 1 s deadline is reachable, but
        // the work itself (30 ms at the fastest) fits.
        pace.record(5.0);
        let admission = admission(&pace).await;
        let deadline = Deadline::after(Instant::now(), std::time::Duration::from_secs(1));
        let first = admission
            .try_acquire(1, &deadline)
            .expect("an empty queue admits");
        // With one cloud ahead the same deadline is unreachable, as before.
        let e = admission.try_acquire(1, &deadline).unwrap_err();
        assert_eq!(e.reason(), "deadline_unreachable");
        drop(first);
        assert!(admission.try_acquire(1, &deadline).is_ok());
    }

    #[tokio::test]
    async fn a_deadline_under_the_work_itself_is_too_short_with_a_probe_a_second() {
        let pace = Arc::new(Pace::new(1));
        let admission = admission(&pace).await;
        let short = || Deadline::after(Instant::now(), std::time::Duration::from_millis(100));
        assert!(
            admission.try_acquire(1, &short()).is_ok(),
            "nothing measured yet"
        );
        pace.record(0.4);
        // The first too-short arrival at an idle server is computed anyway (it re-measures a
        // pace that may be a stall's); the next within the second are refused at once.
        let probe = admission.try_acquire(1, &short()).expect("the probe");
        let e = admission.try_acquire(1, &short()).unwrap_err();
        assert_eq!(e.reason(), "deadline_too_short");
        assert_eq!(e.grpc_code(), tonic::Code::DeadlineExceeded);
        assert!(e.to_string().contains("at least 400 ms"), "{e}");
        drop(probe);
        let e = admission.try_acquire(1, &short()).unwrap_err();
        assert_eq!(e.reason(), "deadline_too_short");
        // a deadline the work fits is admitted
        let long = Deadline::after(Instant::now(), std::time::Duration::from_secs(2));
        assert!(admission.try_acquire(1, &long).is_ok());
    }
}
