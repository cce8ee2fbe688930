//! Admission control: a permit per cloud, taken before any other work, or a fast refusal.

use std::sync::Arc;

use prometheus::IntGauge;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, TryAcquireError};

use super::ServeError;
use super::health::{Phase, Readiness};

/// Bounds the clouds in flight (queued or computing) across both transports.
#[derive(Clone)]
pub struct Admission {
    semaphore: Arc<Semaphore>,
    limit: usize,
    readiness: Arc<Readiness>,
    in_flight: IntGauge,
}

/// The right to have some clouds in flight; freed when dropped. Only [`Admission`] makes one,
/// and the engine's submit API takes it by value, so no request path can skip admission.
#[derive(Debug)]
pub struct Permit {
    inner: OwnedSemaphorePermit,
    in_flight: IntGauge,
}

impl Permit {
    pub fn clouds(&self) -> usize {
        self.inner.num_permits()
    }

    /// Splits off a permit for one cloud; None when this one holds a single cloud or none.
    pub fn split_one(&mut self) -> Option<Permit> {
        if self.clouds() < 2 {
            return None;
        }
        self.inner.split(1).map(|inner| Permit {
            inner,
            in_flight: self.in_flight.clone(),
        })
    }
}

impl Drop for Permit {
    fn drop(&mut self) {
        self.in_flight.sub(self.inner.num_permits() as i64);
    }
}

impl Admission {
    pub fn new(limit: usize, readiness: Arc<Readiness>, in_flight: IntGauge) -> Self {
        Self {
            semaphore: Arc::new(Semaphore::new(limit)),
            limit,
            readiness,
            in_flight,
        }
    }

    /// A permit for `clouds` clouds, or UNAVAILABLE (not serving) / RESOURCE_EXHAUSTED (full) at once.
    pub fn try_acquire(&self, clouds: usize) -> Result<Permit, ServeError> {
        self.check_open()?;
        self.acquire_now(clouds)
    }

    /// UNAVAILABLE unless the server is serving (a stream checks this once before its scans).
    pub fn check_open(&self) -> Result<(), ServeError> {
        match self.readiness.phase() {
            Phase::Serving => Ok(()),
            Phase::Starting => Err(ServeError::Unavailable("the model is still loading")),
            Phase::Draining => Err(ServeError::Unavailable("the server is shutting down")),
        }
    }

    /// Adds permits for `more` clouds to `permit` (a batch learns its size after admission).
    pub fn grow(&self, permit: &mut Permit, more: usize) -> Result<(), ServeError> {
        if more > 0 {
            permit.inner.merge(self.raw(more)?);
            self.in_flight.add(more as i64);
        }
        Ok(())
    }

    /// For the server's own warm-up, which runs before the server is ready.
    pub(crate) fn acquire_internal(&self) -> Result<Permit, ServeError> {
        self.acquire_now(1)
    }

    fn acquire_now(&self, clouds: usize) -> Result<Permit, ServeError> {
        let inner = self.raw(clouds)?;
        self.in_flight.add(clouds as i64);
        Ok(Permit {
            inner,
            in_flight: self.in_flight.clone(),
        })
    }

    fn raw(&self, clouds: usize) -> Result<OwnedSemaphorePermit, ServeError> {
        let n = u32::try_from(clouds).map_err(|_| ServeError::Overloaded { limit: self.limit })?;
        self.semaphore
            .clone()
            .try_acquire_many_owned(n)
            .map_err(|e| match e {
                TryAcquireError::NoPermits => ServeError::Overloaded { limit: self.limit },
                TryAcquireError::Closed => ServeError::Unavailable("the server is shutting down"),
            })
    }

    pub fn limit(&self) -> usize {
        self.limit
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
