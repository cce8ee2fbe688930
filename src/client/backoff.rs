//! Exponential backoff with full jitter, and which gRPC codes are worth retrying.

use std::time::Duration;

use rand::Rng;

/// Delays grow as `base * 2^attempt`, capped at `max`; each is drawn uniformly from `[0, cap]`
/// ("full jitter") so that clients failed together do not come back together.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backoff {
    pub base: Duration,
    pub max: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            base: Duration::from_millis(100),
            max: Duration::from_secs(5),
        }
    }
}

impl Backoff {
    /// The cap of the delay before retry number `attempt` (0 = the first retry).
    pub fn ceiling(&self, attempt: u32) -> Duration {
        let factor = 1u32.checked_shl(attempt.min(30)).unwrap_or(u32::MAX);
        self.base.saturating_mul(factor).min(self.max)
    }

    /// A jittered delay in `[0, ceiling(attempt)]`.
    pub fn delay(&self, attempt: u32, rng: &mut impl Rng) -> Duration {
        let cap = self.ceiling(attempt).as_secs_f64();
        Duration::from_secs_f64(rng.random_range(0.0..=cap))
    }
}

/// Transient codes: the server is down or draining, overloaded, or ran out of time.
pub fn is_retryable(code: tonic::Code) -> bool {
    matches!(
        code,
        tonic::Code::Unavailable | tonic::Code::ResourceExhausted | tonic::Code::DeadlineExceeded
    )
}

/// Codes that say the connection or the server broke, not the request: another replica may do.
pub fn is_transport_failure(code: tonic::Code) -> bool {
    matches!(
        code,
        tonic::Code::Unavailable | tonic::Code::Unknown | tonic::Code::Cancelled
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ceiling_doubles_then_caps() {
        let b = Backoff {
            base: Duration::from_millis(100),
            max: Duration::from_secs(1),
        };
        assert_eq!(b.ceiling(0), Duration::from_millis(100));
        assert_eq!(b.ceiling(1), Duration::from_millis(200));
        assert_eq!(b.ceiling(3), Duration::from_millis(800));
        assert_eq!(b.ceiling(4), Duration::from_secs(1));
        assert_eq!(b.ceiling(1000), Duration::from_secs(1));
    }

    #[test]
    fn delays_stay_under_the_ceiling_and_spread() {
        let b = Backoff::default();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let delays: Vec<Duration> = (0..200).map(|_| b.delay(2, &mut rng)).collect();
        assert!(delays.iter().all(|d| *d <= b.ceiling(2)));
        let mean = delays.iter().map(Duration::as_secs_f64).sum::<f64>() / 200.0;
        // Uniform on [0, 0.4 s]: the mean is near 0.2 s, not at either end.
        assert!((0.15..0.25).contains(&mean), "mean {mean}");
    }

    #[test]
    fn retries_only_transient_codes() {
        assert!(is_retryable(tonic::Code::Unavailable));
        assert!(is_retryable(tonic::Code::ResourceExhausted));
        assert!(is_retryable(tonic::Code::DeadlineExceeded));
        assert!(!is_retryable(tonic::Code::InvalidArgument));
        assert!(!is_retryable(tonic::Code::Unauthenticated));
        assert!(!is_retryable(tonic::Code::Internal));
    }
}
