//! A whole client job: skip finished scans, resolve and balance, run the streams, summarise.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::balancer::{Balancer, BalancerSettings, EndpointStats};
use super::context::{Context, RunSettings};
use super::endpoint::resolve_all;
use super::output::result_path;
use super::queue::WorkQueue;
use super::stream::worker;
use super::{ClientError, ScanJob};

/// What a job did.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scans selected (after sharding).
    pub scans: usize,
    /// Scans whose result already existed.
    pub skipped: usize,
    pub done: u64,
    pub failed: usize,
    pub retries: u64,
    pub seconds: f64,
    pub scans_per_second: f64,
    pub endpoints: Vec<EndpointStats>,
    /// (scan, last error) of each failed scan.
    pub failures: Vec<(String, String)>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} scans: {} done, {} skipped (already done), {} failed, {} retries; {:.1} s, {:.2} scans/s",
            self.scans,
            self.done,
            self.skipped,
            self.failed,
            self.retries,
            self.seconds,
            self.scans_per_second
        )?;
        for e in &self.endpoints {
            writeln!(
                f,
                "  {:<24} {:>7} ok {:>5} failed {:>3} times down{}",
                e.address,
                e.ok,
                e.failed,
                e.downs,
                if e.up { "" } else { " (down at the end)" }
            )?;
        }
        for (scan, why) in self.failures.iter().take(20) {
            writeln!(f, "  failed {scan}: {why}")?;
        }
        if self.failures.len() > 20 {
            writeln!(f, "  ... and {} more failures", self.failures.len() - 20)?;
        }
        Ok(())
    }
}

/// Runs the job over `jobs`, skipping those whose result exists.
pub async fn run(settings: RunSettings, jobs: Vec<ScanJob>) -> Result<Summary, ClientError> {
    let started = Instant::now();
    let scans = jobs.len();
    let todo: Vec<ScanJob> = jobs
        .into_iter()
        .filter(|j| !result_path(&settings.out, &j.name, settings.format).exists())
        .collect();
    let skipped = scans - todo.len();
    let addrs = resolve_all(&settings.servers).await?;
    let balancer = Balancer::new(&addrs, BalancerSettings::default())?;
    let bar = if settings.progress {
        ProgressBar::new(todo.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} scans {per_sec} eta {eta} {msg}")
    {
        bar.set_style(style);
    }
    let ctx = Arc::new(Context {
        queue: WorkQueue::new(todo),
        balancer,
        bar,
        done: AtomicU64::new(0),
        retries: AtomicU64::new(0),
        failures: Mutex::new(Vec::new()),
        settings,
    });

    let prober = tokio::spawn({
        let ctx = Arc::clone(&ctx);
        async move {
            loop {
                ctx.balancer.probe_due().await;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    });
    let resolver = tokio::spawn({
        let ctx = Arc::clone(&ctx);
        async move {
            loop {
                tokio::time::sleep(ctx.settings.resolve_interval).await;
                // A failed lookup keeps the endpoints we have rather than emptying the pool.
                if let Ok(addrs) = resolve_all(&ctx.settings.servers).await {
                    let _ = ctx.balancer.update(&addrs);
                }
            }
        }
    });
    let workers: Vec<_> = (0..ctx.settings.concurrency.max(1))
        .map(|k| tokio::spawn(worker(Arc::clone(&ctx), k as u64 + 1)))
        .collect();
    for w in workers {
        // A worker that panicked leaves its scans unfinished; they are counted as failed below.
        let _ = w.await;
    }
    prober.abort();
    resolver.abort();
    ctx.bar.finish_and_clear();

    let seconds = started.elapsed().as_secs_f64();
    let done = ctx.done.load(Ordering::Relaxed);
    let mut failures = ctx
        .failures
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    let unfinished = ctx.queue.outstanding();
    if unfinished > 0 {
        failures.push((
            format!("{unfinished} scans"),
            "not finished (job aborted)".into(),
        ));
    }
    Ok(Summary {
        scans,
        skipped,
        done,
        failed: scans - skipped - done as usize,
        retries: ctx.retries.load(Ordering::Relaxed),
        seconds,
        scans_per_second: done as f64 / seconds.max(1e-9),
        endpoints: ctx.balancer.stats(),
        failures,
    })
}
