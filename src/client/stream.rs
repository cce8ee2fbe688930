//! One `DetectStream` worker: keeps up to `window` scans in flight on one endpoint, writes each
//! answer, and hands unanswered scans back to the queue when the stream breaks.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

use super::backoff::{is_transport_failure, item_pushback, pushback, retry_after};
use super::balancer::Endpoint;
use super::context::Context;
use super::input::load_cloud;
use super::output::{encode, result_path, write_result};
use super::queue::{Pending, Take};
use crate::serve::proto::DetectRequest;
use crate::serve::proto::keypoint_detector_client::KeypointDetectorClient;

/// How a stream session ended.
#[derive(Debug, PartialEq, Eq)]
enum SessionEnd {
    /// Nothing left to send; the stream was closed cleanly.
    Finished,
    /// The stream failed; `progressed` says whether any scan was answered first.
    Broken { progressed: bool },
}

/// Runs streams until the queue is finished, reconnecting through the balancer as endpoints fail.
pub async fn worker(ctx: Arc<Context>, seed: u64) {
    use rand::SeedableRng;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut failures: u32 = 0;
    loop {
        let Some(first) = ctx.queue.take().await else {
            return;
        };
        let Some(endpoint) = wait_for_endpoint(&ctx).await else {
            ctx.fail(first, "no server was available");
            ctx.queue.abort();
            return;
        };
        match session(&ctx, &endpoint, first).await {
            SessionEnd::Finished => return,
            SessionEnd::Broken { progressed } => {
                failures = if progressed { 1 } else { failures + 1 };
                // Spaces reconnects so a flapping cluster is not hammered by every stream at once.
                tokio::time::sleep(ctx.settings.backoff.delay(failures - 1, &mut rng)).await;
            }
        }
    }
}

async fn wait_for_endpoint(ctx: &Context) -> Option<Arc<Endpoint>> {
    let since = Instant::now();
    loop {
        if let Some(e) = ctx.balancer.pick() {
            return Some(e);
        }
        if since.elapsed() > ctx.settings.unavailable_timeout {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

struct InFlight {
    pending: Pending,
    sent: Instant,
}

/// One stream on one endpoint, starting with `first`.
async fn session(ctx: &Arc<Context>, endpoint: &Arc<Endpoint>, first: Pending) -> SessionEnd {
    let window = ctx.settings.window.max(1);
    let (tx, rx) = mpsc::channel::<DetectRequest>(window);
    let mut in_flight: VecDeque<InFlight> = VecDeque::with_capacity(window);
    let mut progressed = false;
    let server = endpoint.addr.to_string();

    if !send(ctx, &tx, &mut in_flight, first).await {
        return SessionEnd::Broken { progressed };
    }
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    if let Some(key) = &ctx.settings.authorization {
        request.metadata_mut().insert("authorization", key.clone());
    }
    let mut client = KeypointDetectorClient::new(endpoint.channel.clone())
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let mut responses = match client.detect_stream(request).await {
        Ok(r) => r.into_inner(),
        Err(status) => {
            if is_transport_failure(status.code()) {
                ctx.balancer.mark_down(endpoint);
            }
            // A refusal at the door (bad key, unknown method, RESOURCE_EXHAUSTED without
            // pushback) would refuse every retry too; a shed one waits for the pushback.
            let wait = retry_after(status.code(), pushback(&status));
            let retry = wait.is_some() || is_transport_failure(status.code());
            let why = status.to_string();
            ctx.give_back_all(
                &mut in_flight,
                endpoint,
                &why,
                retry,
                wait.unwrap_or_default(),
            );
            return SessionEnd::Broken { progressed };
        }
    };

    let mut tx = Some(tx);
    loop {
        // Tops up the window with scans that are ready now.
        while in_flight.len() < window {
            let Some(sender) = tx.as_ref() else { break };
            match ctx.queue.try_take() {
                Take::Job(p) => {
                    if !send(ctx, sender, &mut in_flight, p).await {
                        break;
                    }
                }
                Take::Wait => break,
                Take::Done => {
                    tx = None;
                    break;
                }
            }
        }
        let Some(front) = in_flight.front() else {
            // Nothing in flight: wait for a scan (another stream's retry), or finish.
            match (&tx, ctx.queue.take().await) {
                (Some(sender), Some(p)) => {
                    if !send(ctx, sender, &mut in_flight, p).await {
                        return SessionEnd::Broken { progressed };
                    }
                    continue;
                }
                (_, p) => {
                    // Closing our half ends the stream cleanly on the server.
                    if let Some(p) = p {
                        ctx.queue.requeue(p, Duration::ZERO);
                    }
                    return SessionEnd::Finished;
                }
            }
        };
        let deadline = tokio::time::Instant::from_std(front.sent + ctx.settings.timeout);
        tokio::select! {
            message = responses.message() => match message {
                Ok(Some(response)) => {
                    let Some(done) = in_flight.pop_front() else { continue };
                    if response.id != done.pending.job.name {
                        // Answers must come in request order; anything else means a broken peer.
                        let why = format!("answer for {:?} while waiting for {:?}", response.id, done.pending.job.name);
                        in_flight.push_front(done);
                        ctx.give_back_all(&mut in_flight, endpoint, &why, true, Duration::ZERO);
                        return SessionEnd::Broken { progressed };
                    }
                    match &response.error {
                        Some(e) => {
                            let code = Code::from(e.code);
                            if code == Code::Unavailable {
                                ctx.balancer.mark_down(endpoint);
                            }
                            // A shed cloud carries its reason instead of pushback metadata.
                            let wait = retry_after(code, item_pushback(&e.reason));
                            let why = format!("{code:?}: {}", e.message);
                            ctx.give_back(done.pending, endpoint, &why, wait.is_some(), wait.unwrap_or_default());
                        }
                        None => {
                            progressed = true;
                            ctx.store(done.pending, endpoint, &server, &response);
                        }
                    }
                }
                Ok(None) => {
                    // The server ended the stream (draining): the rest go elsewhere.
                    if in_flight.is_empty() && tx.is_none() {
                        return SessionEnd::Finished;
                    }
                    ctx.balancer.mark_down(endpoint);
                    ctx.give_back_all(&mut in_flight, endpoint, "stream ended by the server", true, Duration::ZERO);
                    return SessionEnd::Broken { progressed };
                }
                Err(status) => {
                    // Mid-stream, the unanswered scans were never refused: they go elsewhere.
                    if is_transport_failure(status.code()) || status.code() == Code::Internal {
                        ctx.balancer.mark_down(endpoint);
                    }
                    ctx.give_back_all(&mut in_flight, endpoint, &status.to_string(), true, Duration::ZERO);
                    return SessionEnd::Broken { progressed };
                }
            },
            _ = tokio::time::sleep_until(deadline) => {
                let why = format!("no answer within {:?}", ctx.settings.timeout);
                ctx.give_back_all(&mut in_flight, endpoint, &why, true, Duration::ZERO);
                return SessionEnd::Broken { progressed };
            }
        }
    }
}

/// Reads a scan and sends it; a scan that cannot be read fails at once (no server can help).
async fn send(
    ctx: &Arc<Context>,
    tx: &mpsc::Sender<DetectRequest>,
    in_flight: &mut VecDeque<InFlight>,
    pending: Pending,
) -> bool {
    let path = pending.job.path.clone();
    let cloud = match tokio::task::spawn_blocking(move || load_cloud(&path)).await {
        Ok(Ok(c)) => c,
        Ok(Err(e)) => {
            ctx.fail(pending, &e.to_string());
            return true;
        }
        Err(e) => {
            ctx.fail(pending, &format!("reader task: {e}"));
            return true;
        }
    };
    let request = DetectRequest {
        id: pending.job.name.clone(),
        cloud: Some(cloud),
        options: Some(ctx.settings.options),
        ..Default::default()
    };
    if tx.send(request).await.is_err() {
        // The stream is gone; the scan goes back untried.
        ctx.queue.requeue(pending, Duration::ZERO);
        return false;
    }
    in_flight.push_back(InFlight {
        pending,
        sent: Instant::now(),
    });
    true
}

impl Context {
    /// Writes a result and counts it.
    fn store(
        &self,
        pending: Pending,
        endpoint: &Endpoint,
        server: &str,
        response: &crate::serve::proto::DetectResponse,
    ) {
        let job = &pending.job;
        let path = result_path(&self.settings.out, &job.name, self.settings.format);
        let bytes = encode(response, &job.path, server, self.settings.format);
        match write_result(&path, &bytes) {
            Ok(()) => {
                endpoint.ok.fetch_add(1, Ordering::Relaxed);
                self.done.fetch_add(1, Ordering::Relaxed);
                self.queue.finish();
                self.bar.inc(1);
            }
            Err(e) => self.fail(pending, &e.to_string()),
        }
    }

    /// Retries a scan that came back failed or unanswered, no sooner than `at_least` (the
    /// server's pushback), or fails it for good.
    fn give_back(
        &self,
        mut pending: Pending,
        endpoint: &Endpoint,
        why: &str,
        retry: bool,
        at_least: Duration,
    ) {
        endpoint.failed.fetch_add(1, Ordering::Relaxed);
        if !retry {
            self.fail(pending, why);
            return;
        }
        if pending.attempts >= self.settings.max_retries {
            self.fail(
                pending,
                &format!("{why} (after {} retries)", self.settings.max_retries),
            );
            return;
        }
        let delay = {
            use rand::SeedableRng;
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(
                self.retries.fetch_add(1, Ordering::Relaxed) ^ 0x5EED,
            );
            self.settings
                .backoff
                .delay(pending.attempts, &mut rng)
                .max(at_least)
        };
        pending.attempts += 1;
        self.bar
            .set_message(format!("retries {}", self.retries.load(Ordering::Relaxed)));
        self.queue.requeue(pending, delay);
    }

    fn give_back_all(
        &self,
        in_flight: &mut VecDeque<InFlight>,
        endpoint: &Endpoint,
        why: &str,
        retry: bool,
        at_least: Duration,
    ) {
        for f in in_flight.drain(..) {
            self.give_back(f.pending, endpoint, why, retry, at_least);
        }
    }

    /// A scan failed for good.
    pub(crate) fn fail(&self, pending: Pending, why: &str) {
        self.bar
            .println(format!("failed {}: {why}", pending.job.name));
        self.failures
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((pending.job.name.clone(), why.to_string()));
        self.queue.finish();
        self.bar.inc(1);
    }
}
