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

/// The server's retry pushback (`grpc-retry-pushback-ms`, gRPC A6): usip sends it when shedding
/// (overload, an unreachable deadline) or draining, never on a request too big to ever succeed.
pub fn pushback(status: &tonic::Status) -> Option<Duration> {
    let ms = status.metadata().get("grpc-retry-pushback-ms")?;
    // A6: a malformed or negative pushback means "do not retry", the same as none.
    ms.to_str()
        .ok()?
        .trim()
        .parse::<u64>()
        .ok()
        .map(Duration::from_millis)
}

/// The pushback of one failed cloud of a stream or batch, which carries no metadata of its own:
/// the reasons the server sheds with come with its Retry-After of 1 s.
pub fn item_pushback(reason: &str) -> Option<Duration> {
    matches!(reason, "overloaded" | "deadline_unreachable")
        .then(|| Duration::from_secs(crate::serve::error::RETRY_AFTER_S))
}

/// The documented client policy for one failed gRPC call or streamed cloud: `None` fails it;
/// `Some(d)` retries it (on any replica) no sooner than `d`, the server's pushback.
/// UNAVAILABLE and the server's own DEADLINE_EXCEEDED always, at once (the replica that said
/// it is set aside, another takes the retry); RESOURCE_EXHAUSTED only with pushback, since
/// without it (a message over a size limit) every retry would fail the same.
pub fn retry_after(code: tonic::Code, pushback: Option<Duration>) -> Option<Duration> {
    match code {
        tonic::Code::Unavailable | tonic::Code::DeadlineExceeded => Some(Duration::ZERO),
        tonic::Code::ResourceExhausted => pushback,
        _ => None,
    }
}

/// The same policy for HTTP: 502, 503 and 504 (a balancer's "no replica answered", a draining
/// replica) and 429 (shed), each no sooner than the Retry-After seconds when one is given.
pub fn http_retry_after(status: u16, retry_after: Option<&str>) -> Option<Duration> {
    let wait = retry_after
        .and_then(|v| v.trim().parse::<u64>().ok())
        .map(Duration::from_secs)
        .unwrap_or(Duration::ZERO);
    matches!(status, 429 | 502 | 503 | 504).then_some(wait)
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
    fn resource_exhausted_is_retried_only_with_pushback() {
        let mut shed = tonic::Status::resource_exhausted("at the limit");
        shed.metadata_mut()
            .insert("grpc-retry-pushback-ms", "1000".parse().unwrap());
        let wait = retry_after(shed.code(), pushback(&shed));
        assert_eq!(wait, Some(Duration::from_secs(1)));
        // tonic's own refusal of an oversized message: no pushback, so no retry.
        let big = tonic::Status::resource_exhausted("message too large");
        assert_eq!(retry_after(big.code(), pushback(&big)), None);
        let mut bad = tonic::Status::resource_exhausted("x");
        bad.metadata_mut()
            .insert("grpc-retry-pushback-ms", "-1".parse().unwrap());
        assert_eq!(retry_after(bad.code(), pushback(&bad)), None);
        let down = tonic::Status::unavailable("draining");
        assert_eq!(
            retry_after(down.code(), pushback(&down)),
            Some(Duration::ZERO)
        );
        assert_eq!(retry_after(tonic::Code::InvalidArgument, None), None);
        assert_eq!(
            retry_after(tonic::Code::ResourceExhausted, item_pushback("overloaded")),
            Some(Duration::from_secs(1))
        );
        assert_eq!(
            retry_after(
                tonic::Code::InvalidArgument,
                item_pushback("too_many_points")
            ),
            None
        );
    }

    #[test]
    fn http_retries_balancer_errors_and_shedding_after_retry_after() {
        assert_eq!(http_retry_after(502, None), Some(Duration::ZERO));
        assert_eq!(
            http_retry_after(503, Some("1")),
            Some(Duration::from_secs(1))
        );
        assert_eq!(http_retry_after(504, None), Some(Duration::ZERO));
        assert_eq!(
            http_retry_after(429, Some("2")),
            Some(Duration::from_secs(2))
        );
        for refused in [400, 401, 413, 422, 500] {
            assert_eq!(http_retry_after(refused, Some("1")), None, "{refused}");
        }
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
