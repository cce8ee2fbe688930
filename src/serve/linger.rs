//! Lingering reads: a request refused before its body was read (413, 401, 429, ...) has the rest
//! of its body read and discarded, up to a bound, before the answer goes out. Closing a socket
//! with unread bytes makes the kernel send a reset, which can destroy the answer in flight, so
//! without this a client uploading a scan may see "connection reset" instead of its 413.

use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::middleware::Next;
use axum::response::Response;
use futures::stream::{BoxStream, Stream, StreamExt};

use super::state::AppState;

/// Bytes of an unread body drained after a refusal, at least (a refused upload of a scan or
/// two completes; a flood past this is cut off with the connection).
const LINGER_BYTES: usize = 64 << 20;

type Shared = Arc<Mutex<Option<BoxStream<'static, Result<Bytes, axum::Error>>>>>;

/// The request body as the handler sees it; the middleware keeps a second handle.
struct SharedBody(Shared);

impl Stream for SharedBody {
    type Item = Result<Bytes, axum::Error>;

    fn poll_next(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        // Only one of the two handles polls at a time (the handler, then the middleware).
        let mut guard = self.0.lock().unwrap_or_else(|p| p.into_inner());
        match guard.as_mut() {
            Some(stream) => stream.poll_next_unpin(cx),
            None => Poll::Ready(None),
        }
    }
}

/// Middleware: after the handler answers, reads what is left of the body (at most the body
/// limit or [`LINGER_BYTES`] more bytes, whichever is larger, within the body timeout) so the answer reaches the client.
pub async fn linger(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let (parts, body) = request.into_parts();
    let shared: Shared = Arc::new(Mutex::new(Some(body.into_data_stream().boxed())));
    let forwarded = Body::from_stream(SharedBody(shared.clone()));
    let response = next.run(Request::from_parts(parts, forwarded)).await;
    let budget = state.limits.max_body_bytes.max(LINGER_BYTES);
    let timeout = Duration::from_millis(state.limits.body_timeout_ms);
    let _ = tokio::time::timeout(timeout, discard(SharedBody(shared), budget)).await;
    response
}

/// Reads and drops chunks until the body ends, fails, or `budget` bytes have gone.
async fn discard(mut body: SharedBody, budget: usize) {
    let mut seen = 0usize;
    while let Some(Ok(chunk)) = body.next().await {
        seen += chunk.len();
        if seen > budget {
            break;
        }
    }
}
