//! The detector service's front gate on gRPC: the API key, then, for unary calls, admission
//! and the deadline, all from the headers before tonic reads and decodes a message of up to
//! the body limit. Under overload a shed call so costs no decoding, and the client is told to
//! stop sending its cloud.

use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use futures::FutureExt;
use futures::future::BoxFuture;
use http::{HeaderMap, Request, Response};
use tokio::time::Instant;
use tonic::Status;
use tonic::body::Body;
use tower::{Layer, Service};

use super::ServeError;
use super::admission::Permit;
use super::deadline::Deadline;
use super::state::AppState;

/// When a request reached the server, stamped before anything else looks at it.
#[derive(Debug, Clone, Copy)]
pub struct Arrival(pub Instant);

/// What the gate decided for a unary call, handed to its handler through the request's
/// extensions (which must be Clone, hence the shared slot for the permit).
#[derive(Debug, Clone)]
pub struct Admitted {
    permit: Arc<Mutex<Option<Permit>>>,
    pub deadline: Deadline,
}

impl Admitted {
    /// The permit, once; it is freed with the request if no handler takes it (a message that
    /// fails to decode).
    pub fn take_permit(&self) -> Result<Permit, ServeError> {
        self.permit
            .lock()
            .ok()
            .and_then(|mut slot| slot.take())
            .ok_or_else(|| ServeError::Internal("the admission permit was already taken".into()))
    }
}

/// The admission a unary call was given at the gate; a request that did not pass the gate has
/// none, and no handler runs without one.
pub fn admitted<T>(request: &tonic::Request<T>) -> Result<Admitted, ServeError> {
    request
        .extensions()
        .get::<Admitted>()
        .cloned()
        .ok_or_else(|| ServeError::Internal("the request did not pass the admission gate".into()))
}

/// Parses a `grpc-timeout` value (`<= 8 digits><H|M|S|m|u|n>`).
pub fn parse_grpc_timeout(value: &str) -> Option<Duration> {
    if value.len() < 2 || value.len() > 9 || !value.is_ascii() {
        return None;
    }
    let (digits, unit) = value.split_at(value.len() - 1);
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

pub fn grpc_timeout(headers: &HeaderMap) -> Option<Duration> {
    headers
        .get("grpc-timeout")
        .and_then(|v| v.to_str().ok())
        .and_then(parse_grpc_timeout)
}

/// Unary methods, admitted at the gate; a stream admits each of its scans as it reads them.
fn is_unary_detection(method: &str) -> bool {
    matches!(
        method,
        "Detect" | "DetectBatch" | "Register" | "RegisterFeatures" | "RegisterCandidates"
    )
}

#[derive(Clone)]
pub struct GateLayer {
    state: Arc<AppState>,
}

impl GateLayer {
    pub fn new(state: Arc<AppState>) -> Self {
        Self { state }
    }
}

impl<S> Layer<S> for GateLayer {
    type Service = Gate<S>;

    fn layer(&self, inner: S) -> Gate<S> {
        Gate {
            inner,
            state: self.state.clone(),
        }
    }
}

#[derive(Clone)]
pub struct Gate<S> {
    inner: S,
    state: Arc<AppState>,
}

impl<S> Gate<S> {
    /// The API key, then for a unary call a permit and its deadline into the extensions.
    fn admit<B>(&self, method: &str, request: &mut Request<B>) -> Result<(), ServeError> {
        self.state
            .auth
            .check(request.headers().get("authorization").map(|v| v.as_bytes()))?;
        if is_unary_detection(method) {
            let arrived = request
                .extensions()
                .get::<Arrival>()
                .map_or_else(Instant::now, |a| a.0);
            let deadline = self
                .state
                .deadline(arrived, grpc_timeout(request.headers()));
            let permit = self.state.admission.try_acquire(1, &deadline)?;
            request.extensions_mut().insert(Admitted {
                permit: Arc::new(Mutex::new(Some(permit))),
                deadline,
            });
        }
        Ok(())
    }

    fn refuse(&self, method: &str, started: Instant, e: &ServeError) -> Response<Body> {
        self.state.metrics.fail("grpc", e.reason());
        e.log("grpc", method);
        // refused before the message (and so its model) is read: no model label
        self.state
            .metrics
            .observe_grpc(method, "", e.grpc_code(), started.elapsed().as_secs_f64());
        Status::from(e.clone()).into_http()
    }
}

/// What tonic's codec answers before a handler runs, in the service's own taxonomy: prost's
/// decode failure is INTERNAL there and an oversized message OUT_OF_RANGE, both without a reason
/// and uncounted; the caller sent a bad or too large message, so INVALID_ARGUMENT `malformed`
/// and RESOURCE_EXHAUSTED `body_too_large` (no pushback: a retry would fail the same way).
pub fn codec_refusal(status: &Status, max_body_bytes: usize) -> Option<ServeError> {
    let message = status.message();
    match status.code() {
        tonic::Code::Internal if message.starts_with("failed to decode Protobuf message") => {
            Some(ServeError::Malformed {
                field: "message".into(),
                detail: format!("not a valid protobuf message of this method ({message})"),
            })
        }
        tonic::Code::OutOfRange if message.contains("decoded message length too large") => {
            Some(ServeError::BodyTooLarge {
                max: max_body_bytes,
            })
        }
        _ => None,
    }
}

impl<S> Gate<S> {
    /// A trailers-only answer of the codec's, re-expressed by [`codec_refusal`] and counted.
    fn remap_codec_refusal(
        &self,
        method: &str,
        started: Instant,
        response: Response<Body>,
    ) -> Response<Body> {
        match Status::from_header_map(response.headers())
            .and_then(|s| codec_refusal(&s, self.state.limits.max_body_bytes))
        {
            Some(e) => self.refuse(method, started, &e),
            None => response,
        }
    }
}

impl<S, B> Service<Request<B>> for Gate<S>
where
    S: Service<Request<B>, Response = Response<Body>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    B: Send + 'static,
{
    type Response = Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<'static, Result<Response<Body>, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: Request<B>) -> Self::Future {
        let started = Instant::now();
        let method = request
            .uri()
            .path()
            .rsplit('/')
            .next()
            .unwrap_or_default()
            .to_string();
        if let Err(e) = self.admit(&method, &mut request) {
            let refusal = self.refuse(&method, started, &e);
            return futures::future::ready(Ok(refusal)).boxed();
        }
        let deadline = request.extensions().get::<Admitted>().map(|a| a.deadline);
        let call = self.inner.call(request);
        let gate = self.clone();
        async move {
            let Some(deadline) = deadline else {
                return call
                    .await
                    .map(|r| gate.remap_codec_refusal(&method, started, r));
            };
            // The handler answers by its deadline once it runs; this bounds reading the message
            // too, so a client trickling its cloud cannot hold a permit past the deadline.
            match tokio::time::timeout_at(deadline.cut_off(), call).await {
                Ok(response) => response.map(|r| gate.remap_codec_refusal(&method, started, r)),
                Err(_) => {
                    let e = ServeError::DeadlineExceeded {
                        budget_ms: deadline.budget_ms(),
                        stage: "reading the request",
                    };
                    Ok(gate.refuse(&method, started, &e))
                }
            }
        }
        .boxed()
    }
}

impl<S: tonic::server::NamedService> tonic::server::NamedService for Gate<S> {
    const NAME: &'static str = S::NAME;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_grpc_timeouts_like_the_spec() {
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("2S"), Some(Duration::from_secs(2)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(
            parse_grpc_timeout("99999999n"),
            Some(Duration::from_nanos(99_999_999))
        );
        assert_eq!(parse_grpc_timeout("123456789m"), None);
        assert_eq!(parse_grpc_timeout("5x"), None);
        assert_eq!(parse_grpc_timeout("m"), None);
        assert_eq!(parse_grpc_timeout("-5m"), None);
        assert_eq!(parse_grpc_timeout("+5m"), None);
    }
}
