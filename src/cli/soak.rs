//! `usip soak`: a long mixed load against a running server (many gRPC streams plus HTTP posts of
//! real scans) with the server's memory and open descriptors sampled every second. It fails on
//! any answer but keypoints or explicit shedding, on memory growth after warm-up, and on
//! descriptor growth.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::bail;
use serde::Serialize;

use super::outcome::{Counts, FailureKind, Tally, TallySummary, conclude};
use super::proc_stats::{Drift, ProcSample, ProcSampler};
use super::wire::{GrpcClient, Wire, WireArgs};

/// Drive a server with many streams plus HTTP for a while; check that its memory and descriptors stay flat.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    #[command(flatten)]
    pub wire: WireArgs,
    /// Concurrent gRPC DetectStream calls, one scan in flight each.
    #[arg(long, default_value_t = 64)]
    pub streams: usize,
    /// gRPC connections the streams are spread over.
    #[arg(long, default_value_t = 8)]
    pub connections: usize,
    /// Concurrent loops of HTTP `POST /v1/detect` beside the streams.
    #[arg(long, default_value_t = 4)]
    pub http_concurrency: usize,
    /// Length of the run in seconds, warm-up included.
    #[arg(long, default_value_t = 600)]
    pub duration_s: u64,
    /// Seconds before memory and descriptors are held to flatness (allocator arenas and caches settle).
    #[arg(long, default_value_t = 60)]
    pub warmup_s: u64,
    /// Pause after a shed answer, as a client honouring Retry-After would.
    #[arg(long, default_value_t = 100)]
    pub backoff_ms: u64,
    /// Pid of the server on this machine, whose memory and descriptors to sample from /proc.
    #[arg(long)]
    pub server_pid: Option<u32>,
    /// Most the server's RSS may rise after warm-up (max of the last tenth over the first tenth), MiB.
    #[arg(long, default_value_t = 64.0)]
    pub max_rss_growth_mib: f64,
    /// Most the server's open descriptors may rise after warm-up.
    #[arg(long, default_value_t = 4)]
    pub max_fd_growth: usize,
    /// Write the report, with the per-second samples, as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct SoakReport {
    streams: usize,
    connections: usize,
    http_concurrency: usize,
    duration_s: u64,
    warmup_s: u64,
    mean_points: usize,
    /// Every request of the run, warm-up included.
    all: Counts,
    /// Requests started after warm-up, with their latencies.
    after_warmup: TallySummary,
    throughput_after_warmup: f64,
    rss_after_warmup: Option<Drift>,
    rss_growth_mib: Option<f64>,
    fds_after_warmup: Option<Drift>,
    fd_growth: Option<usize>,
    failures: Vec<String>,
    samples: Vec<ProcSample<Counts>>,
}

async fn stream_loop(
    wire: Arc<Wire>,
    mut client: GrpcClient,
    tally: Arc<Tally>,
    next: Arc<AtomicUsize>,
    end: Instant,
    backoff: Duration,
) {
    let mut stream = None;
    while Instant::now() < end {
        let open = match &mut stream {
            Some(s) => s,
            None => match wire.open_stream(&mut client).await {
                Ok(s) => stream.insert(s),
                Err(f) => {
                    tally.record(Instant::now(), &Err(f));
                    tokio::time::sleep(backoff).await;
                    continue;
                }
            },
        };
        let started = Instant::now();
        let result = wire
            .stream_once(open, next.fetch_add(1, Ordering::Relaxed))
            .await;
        tally.record(started, &result);
        match result.err().map(|f| f.kind) {
            Some(FailureKind::Shed) => tokio::time::sleep(backoff).await,
            // a broken stream is opened again, as a client would
            Some(FailureKind::Error) => {
                stream = None;
                tokio::time::sleep(backoff).await;
            }
            _ => {}
        }
    }
}

async fn http_loop(
    wire: Arc<Wire>,
    tally: Arc<Tally>,
    next: Arc<AtomicUsize>,
    end: Instant,
    backoff: Duration,
) {
    while Instant::now() < end {
        let started = Instant::now();
        let result = wire
            .http_once(next.fetch_add(1, Ordering::Relaxed), None)
            .await;
        tally.record(started, &result);
        if result.is_err() {
            tokio::time::sleep(backoff).await;
        }
    }
}

/// The samples' `(t, value)` points after warm-up.
fn after(
    samples: &[ProcSample<Counts>],
    warmup_s: f64,
    value: impl Fn(&ProcSample<Counts>) -> Option<f64>,
) -> Vec<(f64, f64)> {
    samples
        .iter()
        .filter(|s| s.t_s >= warmup_s)
        .filter_map(|s| Some((s.t_s, value(s)?)))
        .collect()
}

/// Max of the last tenth of a series less the mean of its first tenth.
fn growth(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 2 {
        return None;
    }
    let tenth = (points.len() / 10).max(1);
    let head = &points[..tenth];
    let first = head.iter().map(|p| p.1).sum::<f64>() / head.len() as f64;
    let last = points[points.len() - tenth..]
        .iter()
        .map(|p| p.1)
        .fold(f64::NEG_INFINITY, f64::max);
    Some(last - first)
}

pub fn run(args: SoakArgs) -> anyhow::Result<()> {
    if args.streams + args.http_concurrency == 0 || args.connections == 0 {
        bail!("--streams plus --http-concurrency, and --connections, must be at least 1");
    }
    if args.warmup_s >= args.duration_s {
        bail!("--warmup-s must be shorter than --duration-s");
    }
    let wire = Arc::new(Wire::new(&args.wire)?);
    let runtime = tokio::runtime::Runtime::new()?;
    let report = runtime.block_on(async {
        let mut clients = Vec::new();
        for _ in 0..args.connections.min(args.streams.max(1)) {
            clients.push(wire.connect().await?);
        }
        println!(
            "soak: {} gRPC streams over {} connections + {} HTTP loops, {} s ({} s warm-up), {} scans of {} points",
            args.streams,
            clients.len(),
            args.http_concurrency,
            args.duration_s,
            args.warmup_s,
            wire.scans.len(),
            wire.mean_points()
        );
        let origin = Instant::now();
        let tally = Arc::new(Tally::new(origin));
        let counter = tally.clone();
        let sampler = ProcSampler::start(args.server_pid, Duration::from_secs(1), move || {
            counter.counts()
        });
        let end = origin + Duration::from_secs(args.duration_s);
        let backoff = Duration::from_millis(args.backoff_ms);
        let next = Arc::new(AtomicUsize::new(0));
        let mut tasks = tokio::task::JoinSet::new();
        for s in 0..args.streams {
            let client = clients[s % clients.len()].clone();
            tasks.spawn(stream_loop(wire.clone(), client, tally.clone(), next.clone(), end, backoff));
        }
        for _ in 0..args.http_concurrency {
            tasks.spawn(http_loop(wire.clone(), tally.clone(), next.clone(), end, backoff));
        }
        let progress = indicatif::ProgressBar::new(args.duration_s);
        progress.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} s {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        while Instant::now() < end {
            tokio::time::sleep(Duration::from_secs(1)).await;
            let c = tally.counts();
            progress.set_position(origin.elapsed().as_secs().min(args.duration_s));
            progress.set_message(format!("ok {} shed {} errors {}", c.ok, c.shed, c.errors));
        }
        progress.finish_and_clear();
        while tasks.join_next().await.is_some() {}
        let samples = sampler.stop();
        anyhow::Ok(build_report(&args, &wire, &tally, samples))
    })?;
    print_report(&report);
    conclude("soak", &report, args.json.as_deref(), &report.failures)
}

fn build_report(
    args: &SoakArgs,
    wire: &Wire,
    tally: &Tally,
    samples: Vec<ProcSample<Counts>>,
) -> SoakReport {
    let warmup = args.warmup_s as f64;
    let after_warmup = tally.summary(warmup);
    let rss = after(&samples, warmup, |s| s.rss_mib);
    let fds = after(&samples, warmup, |s| s.fds.map(|f| f as f64));
    let fd_drift = Drift::of(&fds);
    let fd_growth = fd_drift.map(|d| (d.max - d.first).max(0.0) as usize);
    let rss_growth = growth(&rss);
    let all = tally.counts();
    let mut failures = Vec::new();
    if all.errors > 0 || all.deadline > 0 {
        failures.push(format!(
            "{} errors and {} deadline answers besides shedding (first: {})",
            all.errors,
            all.deadline,
            after_warmup.first_error.as_deref().unwrap_or("-")
        ));
    }
    if after_warmup.counts.ok == 0 {
        failures.push("no keypoints after warm-up".into());
    }
    if let Some(g) = rss_growth
        && g > args.max_rss_growth_mib
    {
        failures.push(format!(
            "RSS grew {g:.1} MiB after warm-up (limit {} MiB)",
            args.max_rss_growth_mib
        ));
    }
    if let Some(g) = fd_growth
        && g > args.max_fd_growth
    {
        failures.push(format!(
            "open descriptors grew by {g} after warm-up (limit {})",
            args.max_fd_growth
        ));
    }
    SoakReport {
        streams: args.streams,
        connections: args.connections,
        http_concurrency: args.http_concurrency,
        duration_s: args.duration_s,
        warmup_s: args.warmup_s,
        mean_points: wire.mean_points(),
        all,
        throughput_after_warmup: after_warmup.counts.ok as f64
            / (args.duration_s - args.warmup_s) as f64,
        after_warmup,
        rss_after_warmup: Drift::of(&rss),
        rss_growth_mib: rss_growth,
        fds_after_warmup: fd_drift,
        fd_growth,
        failures,
        samples,
    }
}

fn print_report(r: &SoakReport) {
    let a = &r.after_warmup;
    println!(
        "all requests: {} ok, {} shed, {} deadline, {} errors",
        r.all.ok, r.all.shed, r.all.deadline, r.all.errors
    );
    println!(
        "after warm-up: {:.2} scans/s; ok p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms; shed {} (p99 {:.1} ms)",
        r.throughput_after_warmup,
        a.ok.p50_ms,
        a.ok.p99_ms,
        a.ok.max_ms,
        a.shed.count,
        a.shed.p99_ms
    );
    if let (Some(d), Some(g)) = (r.rss_after_warmup, r.rss_growth_mib) {
        println!(
            "server RSS after warm-up: {:.1} -> {:.1} MiB (min {:.1}, max {:.1}), growth {g:+.1} MiB, slope {:+.2} MiB/min",
            d.first, d.last, d.min, d.max, d.slope_per_min
        );
    }
    if let (Some(d), Some(g)) = (r.fds_after_warmup, r.fd_growth) {
        println!(
            "server open descriptors after warm-up: {} -> {} (min {}, max {}), growth {g}",
            d.first, d.last, d.min, d.max
        );
    }
    match r.failures.is_empty() {
        true => println!("soak passed"),
        false => println!("soak FAILED: {}", r.failures.join("; ")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growth_is_the_last_tenths_max_over_the_first_tenths_mean() {
        let mut points: Vec<(f64, f64)> = (0..20).map(|i| (i as f64, 100.0)).collect();
        points[0].1 = 98.0;
        points[1].1 = 102.0;
        points[19].1 = 110.0;
        assert_eq!(growth(&points), Some(10.0));
        assert_eq!(growth(&points[..1]), None);
    }
}
