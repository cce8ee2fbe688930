//! The inference engine: an actor that owns the detector, groups queued clouds into forward
//! passes (dynamic batching) and runs each pass on a compute pool of its own, never on tokio's threads.

use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::cloud::PointCloud;
use crate::detect::{DetectOptions, Detector, Keypoints};

use super::ServeError;
use super::admission::Permit;
use super::config::BatchingConfig;
use super::deadline::Deadline;
use super::metrics::Metrics;
use super::pace::Pace;

/// One cloud to detect, already checked against the limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    pub cloud: PointCloud,
    pub options: DetectOptions,
}

/// The engine's answer for one cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub keypoints: Keypoints,
    /// Seconds between submission and the start of the forward pass.
    pub queue_seconds: f64,
    /// Clouds that shared the forward pass.
    pub batch_clouds: usize,
}

/// Counters the engine keeps about its own work.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EngineStats {
    /// Forward passes run.
    pub passes: u64,
    /// Clouds that went through a forward pass.
    pub clouds: u64,
    /// Largest pass so far.
    pub largest_pass: usize,
    /// Dropped before compute because the caller went away.
    pub cancelled: u64,
    /// Answered DEADLINE_EXCEEDED before compute.
    pub expired: u64,
}

/// What the compute pool reports when a pass ends.
struct PassDone {
    clouds: usize,
    seconds: f64,
    pool: Arc<rayon::ThreadPool>,
}

/// How the compute pools' threads are named (`usip loadgen` tells their CPU from the rest).
pub const COMPUTE_THREAD_PREFIX: &str = "usip-compute-";

/// Weight of the newest pass in the running mean of seconds a cloud.
const COMPUTE_EMA_WEIGHT: f64 = 0.2;

struct Entry {
    job: Job,
    permit: Permit,
    enqueued: Instant,
    deadline: Deadline,
    reply: oneshot::Sender<Result<Detection, ServeError>>,
    span: tracing::Span,
}

enum Command {
    Detect(Box<Entry>),
    Stats(oneshot::Sender<EngineStats>),
}

/// A handle to the engine actor; cheap to clone.
#[derive(Clone)]
pub struct Engine {
    tx: mpsc::Sender<Command>,
}

impl Engine {
    /// Starts the actor of the model named `model` (its metrics' label) on the current tokio
    /// runtime and its compute pool; it publishes the seconds a cloud it measures to `pace`. `queue_capacity` should exceed the admission
    /// limit, so a submit never waits.
    pub fn start(
        model: &str,
        detector: Arc<dyn Detector>,
        batching: &BatchingConfig,
        queue_capacity: usize,
        metrics: Metrics,
        pace: Arc<Pace>,
    ) -> Result<(Self, JoinHandle<()>), String> {
        let threads = match batching.compute_threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        // A pool per pass slot: rayon's join steals any queued job, so passes sharing one pool
        // nest, and a pass stolen into an older one holds that older pass until it ends.
        let max_passes = batching.max_passes.max(1);
        let nice = batching.compute_nice;
        let cpus = crate::affinity::allowed_cpus();
        let pin = batching.pin_compute_threads.pins(threads, &cpus);
        tracing::info!(
            threads,
            passes = max_passes,
            pinned = pin,
            allowed_cpus = cpus.len(),
            "compute pools"
        );
        let pools = (0..max_passes)
            .map(|slot| {
                let cpus = cpus.clone();
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(move |i| format!("{COMPUTE_THREAD_PREFIX}{slot}-{i}"))
                    .start_handler(move |i| {
                        lower_priority(nice);
                        if pin {
                            pin_to_cpu(&cpus, i);
                        }
                    })
                    .build()
                    .map(Arc::new)
                    .map_err(|e| format!("cannot start the compute pool: {e}"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (tx, rx) = mpsc::channel(queue_capacity.max(1));
        let (done_tx, done_rx) = mpsc::unbounded_channel();
        let batcher = Batcher {
            model: model.into(),
            detector,
            idle_pools: pools,
            max_clouds: batching.max_batch_clouds.max(1),
            max_points: batching.max_batch_points.max(1),
            max_delay: batching.max_queue_delay(),
            max_passes,
            metrics,
            stats: EngineStats::default(),
            done_tx,
            seconds_per_cloud: None,
            pace,
        };
        let handle = tokio::spawn(batcher.run(rx, done_rx));
        Ok((Self { tx }, handle))
    }

    /// Queues one cloud and waits for its keypoints, or for the deadline.
    pub async fn detect(
        &self,
        permit: Permit,
        job: Job,
        deadline: Deadline,
    ) -> Result<Detection, ServeError> {
        let (reply, rx) = oneshot::channel();
        let entry = Entry {
            job,
            permit,
            enqueued: Instant::now(),
            deadline,
            reply,
            span: tracing::Span::current(),
        };
        self.tx
            .send(Command::Detect(Box::new(entry)))
            .await
            .map_err(|_| ServeError::Unavailable("the inference engine has stopped"))?;
        match tokio::time::timeout_at(deadline.reply_by(), rx).await {
            Ok(Ok(result)) => result,
            Ok(Err(_)) => Err(ServeError::Internal(
                "the inference engine dropped the request".into(),
            )),
            // Dropping `rx` here tells the batcher not to compute this cloud.
            Err(_) => Err(ServeError::DeadlineExceeded {
                budget_ms: deadline.budget_ms(),
                stage: "waiting for the model",
            }),
        }
    }

    /// Queues several clouds under one permit that covers them all; one result per job, in order.
    pub async fn detect_many(
        &self,
        permit: Permit,
        jobs: Vec<Job>,
        deadline: Deadline,
    ) -> Vec<Result<Detection, ServeError>> {
        let n = jobs.len();
        let mut rest = Some(permit);
        let futures = jobs.into_iter().enumerate().map(|(i, job)| {
            let own = if i + 1 < n {
                rest.as_mut().and_then(Permit::split_one)
            } else {
                rest.take()
            };
            async move {
                match own {
                    Some(p) => self.detect(p, job, deadline).await,
                    None => Err(ServeError::Internal(
                        "batch submitted with fewer permits than clouds".into(),
                    )),
                }
            }
        });
        let futures: Vec<_> = futures.collect();
        futures::future::join_all(futures).await
    }

    pub async fn stats(&self) -> Option<EngineStats> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(Command::Stats(tx)).await.ok()?;
        rx.await.ok()
    }
}

struct Batcher {
    /// The served model's name, labelling its stage metrics.
    model: Arc<str>,
    detector: Arc<dyn Detector>,
    /// The pass slots' pools not running a pass; a pass takes one and gives it back when done.
    idle_pools: Vec<Arc<rayon::ThreadPool>>,
    max_clouds: usize,
    max_points: usize,
    max_delay: Duration,
    max_passes: usize,
    metrics: Metrics,
    stats: EngineStats,
    done_tx: mpsc::UnboundedSender<PassDone>,
    /// Running mean of a pass's seconds per cloud; None until a pass after the first (warm-up) one.
    seconds_per_cloud: Option<f64>,
    /// Where admission reads the pace it reckons with.
    pace: Arc<Pace>,
}

impl Batcher {
    async fn run(
        mut self,
        mut rx: mpsc::Receiver<Command>,
        mut done_rx: mpsc::UnboundedReceiver<PassDone>,
    ) {
        let mut queue: VecDeque<Entry> = VecDeque::new();
        let mut open = true;
        loop {
            let slot_free = !self.idle_pools.is_empty();
            if slot_free && !queue.is_empty() {
                let now = Instant::now();
                let oldest = queue.front().map_or(now, |e| e.enqueued);
                if !open || oldest + self.max_delay <= now || self.batch_full(&queue) {
                    self.prune(&mut queue, now);
                    if !queue.is_empty() {
                        self.dispatch(&mut queue, now);
                    }
                    continue;
                }
            }
            let busy = self.idle_pools.len() < self.max_passes;
            if !open && queue.is_empty() && !busy {
                break;
            }
            // With a pass slot free and a partial batch, wake when its oldest cloud has waited long enough.
            let wake = queue
                .front()
                .filter(|_| slot_free)
                .map(|e| e.enqueued + self.max_delay);
            tokio::select! {
                command = rx.recv(), if open => match command {
                    Some(Command::Detect(entry)) => {
                        self.metrics.queue_depth.inc();
                        queue.push_back(*entry);
                    }
                    Some(Command::Stats(reply)) => {
                        reply.send(self.stats).ok();
                    }
                    None => open = false,
                },
                done = done_rx.recv(), if busy => {
                    if let Some(PassDone { clouds, seconds, pool }) = done {
                        self.idle_pools.push(pool);
                        // The first pass (the warm-up) pays one-off costs, so it sets no estimate.
                        if self.stats.passes > 0 {
                            let per_cloud = seconds / clouds.max(1) as f64;
                            let mean = self.seconds_per_cloud.map_or(per_cloud, |m| {
                                m + COMPUTE_EMA_WEIGHT * (per_cloud - m)
                            });
                            self.seconds_per_cloud = Some(mean);
                            // Admission takes the slower of the mean and the newest pass, so it
                            // tightens at once when the machine slows (a burst's own traffic).
                            self.pace.record(mean.max(per_cloud));
                        }
                        self.stats.passes += 1;
                        self.stats.clouds += clouds as u64;
                        self.stats.largest_pass = self.stats.largest_pass.max(clouds);
                    }
                },
                () = tokio::time::sleep_until(wake.unwrap_or_else(Instant::now)), if wake.is_some() => {}
            }
        }
    }

    fn batch_full(&self, queue: &VecDeque<Entry>) -> bool {
        let mut points = 0;
        for (i, e) in queue.iter().enumerate() {
            points += e.job.cloud.len();
            if i + 1 >= self.max_clouds || points >= self.max_points {
                return true;
            }
        }
        false
    }

    /// Drops clouds nobody waits for, and answers those past their deadline, before any compute;
    /// also those the next pass would finish after their deadline, so no pass computes a cloud
    /// whose caller has been told DEADLINE_EXCEEDED (under overload that waste starves the rest).
    fn prune(&mut self, queue: &mut VecDeque<Entry>, now: Instant) {
        let before = queue.len();
        let pass = self.seconds_per_cloud.and_then(|per_cloud| {
            Duration::try_from_secs_f64(per_cloud * before.min(self.max_clouds) as f64).ok()
        });
        let mut kept = VecDeque::with_capacity(before);
        for e in queue.drain(..) {
            let too_late = now >= e.deadline.at;
            let cannot_finish = pass.is_some_and(|p| now + p > e.deadline.reply_by());
            if e.reply.is_closed() {
                self.stats.cancelled += 1;
                self.metrics.fail("engine", "cancelled");
                e.span
                    .in_scope(|| tracing::debug!("dropped before compute: the caller went away"));
            } else if too_late || cannot_finish {
                self.stats.expired += 1;
                self.metrics.fail("engine", "deadline_exceeded");
                let budget_ms = e.deadline.budget_ms();
                drop(e.permit);
                let stage = if too_late {
                    "in the queue"
                } else {
                    "in the queue (the next pass would end after it)"
                };
                e.reply
                    .send(Err(ServeError::DeadlineExceeded { budget_ms, stage }))
                    .ok();
            } else {
                kept.push_back(e);
            }
        }
        *queue = kept;
        self.metrics.queue_depth.sub((before - queue.len()) as i64);
    }

    /// Takes the longest prefix of the queue within the batch limits (at least one cloud) to the pool.
    fn dispatch(&mut self, queue: &mut VecDeque<Entry>, now: Instant) {
        let Some(pool) = self.idle_pools.pop() else {
            return;
        };
        let mut points = 0;
        let mut take = 0;
        for e in queue.iter() {
            let n = e.job.cloud.len();
            if take > 0 && (take >= self.max_clouds || points + n > self.max_points) {
                break;
            }
            points += n;
            take += 1;
        }
        let batch: Vec<Entry> = queue.drain(..take).collect();
        self.metrics.queue_depth.sub(take as i64);
        // the warm-up is the server's own cloud: no request's latency, size or batch
        let requested = batch.iter().any(|e| !e.permit.is_internal());
        if requested {
            self.metrics.batch_clouds.observe(take as f64);
        }
        for e in batch.iter().filter(|e| !e.permit.is_internal()) {
            self.metrics
                .queue_duration
                .observe((now - e.enqueued).as_secs_f64());
            self.metrics.cloud_points.observe(e.job.cloud.len() as f64);
        }
        let (model, detector) = (self.model.clone(), self.detector.clone());
        let metrics = self.metrics.clone();
        let done = self.done_tx.clone();
        pool.clone().spawn(move || {
            let clouds = batch.len();
            let started = std::time::Instant::now();
            run_pass(&model, detector.as_ref(), batch, now, &metrics);
            let seconds = started.elapsed().as_secs_f64();
            done.send(PassDone {
                clouds,
                seconds,
                pool,
            })
            .ok();
        });
    }
}

/// Adds `nice` to the calling thread's niceness (Linux keeps one per thread); raising it needs
/// no privilege, and a failure only costs the priority, so it is logged, not fatal.
fn lower_priority(nice: i32) {
    if nice == 0 {
        return;
    }
    // SAFETY: getpriority and setpriority take plain integers and touch no memory of ours;
    // who = 0 is this thread.
    let rc = unsafe {
        let own = libc::getpriority(libc::PRIO_PROCESS, 0);
        libc::setpriority(libc::PRIO_PROCESS, 0, (own + nice).min(19))
    };
    if rc != 0 {
        tracing::warn!(nice, error = %std::io::Error::last_os_error(), "cannot lower the compute threads' priority");
    }
}

/// Pins compute worker `index` to its CPU (see [`crate::affinity`]); a failure only costs the
/// placement, so it is logged, not fatal.
fn pin_to_cpu(cpus: &[usize], index: usize) {
    if let Err(error) = crate::affinity::pin_current_thread(cpus, index) {
        tracing::warn!(index, %error, "cannot pin a compute thread");
    }
}

/// One forward pass on a compute thread; every entry gets an answer, even if the detector panics.
fn run_pass(
    model: &str,
    detector: &dyn Detector,
    batch: Vec<Entry>,
    dispatched: Instant,
    metrics: &Metrics,
) {
    let started = std::time::Instant::now();
    let clouds: Vec<&PointCloud> = batch.iter().map(|e| &e.job.cloud).collect();
    let options: Vec<DetectOptions> = batch.iter().map(|e| e.job.options).collect();
    let results = catch_unwind(AssertUnwindSafe(|| {
        detector.detect_batch(&clouds, &options)
    }));
    if batch.iter().any(|e| !e.permit.is_internal()) {
        metrics
            .inference_duration
            .with_label_values(&[model, "batch"])
            .observe(started.elapsed().as_secs_f64());
    }
    let n = batch.len();
    let results: Vec<Result<Keypoints, ServeError>> = match results {
        Ok(r) if r.len() == n => r
            .into_iter()
            .map(|r| r.map_err(|e| ServeError::from_detect(e, "cloud")))
            .collect(),
        Ok(r) => vec![
            Err(ServeError::Internal(format!(
                "the detector returned {} results for {n} clouds",
                r.len()
            )));
            n
        ],
        Err(_) => vec![Err(ServeError::Internal("the detector panicked".into())); n],
    };
    for (entry, result) in batch.into_iter().zip(results) {
        let internal = entry.permit.is_internal();
        let result = result.map(|keypoints| {
            if !internal {
                metrics.observe_stages(model, &keypoints.timings);
            }
            Detection {
                keypoints,
                queue_seconds: (dispatched - entry.enqueued).as_secs_f64(),
                batch_clouds: n,
            }
        });
        if let Err(e) = &result {
            entry
                .span
                .in_scope(|| tracing::warn!(error = %e, "detection failed"));
        }
        // Free the slot before answering, so a caller that sees its answer also sees the slot free.
        drop(entry.permit);
        entry.reply.send(result).ok();
    }
}
