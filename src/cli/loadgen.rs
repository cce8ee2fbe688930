//! `usip loadgen`: drives a running server with real KITTI scans over gRPC unary, gRPC stream
//! and HTTP, beside in-process detection of the same scans, and reports throughput and latency.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::ValueEnum;
use serde::Serialize;

use usip::detect::Detector;

use super::outcome::percentile;
use super::proc_stats::{cpu_seconds, rss_mib, threads_cpu_seconds};
use super::wire::{GrpcClient, Wire, WireArgs};

/// What drives the load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The detector called directly in this process (the baseline).
    InProcess,
    GrpcUnary,
    GrpcStream,
    Http,
}

/// Measure the server against in-process detection of the same scans.
#[derive(Debug, clap::Args)]
pub struct LoadgenArgs {
    #[command(flatten)]
    pub wire: WireArgs,
    /// Concurrency levels: requests in flight at once (one stream each for grpc-stream).
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    pub concurrency: Vec<usize>,
    /// Timed requests per mode and level.
    #[arg(long, default_value_t = 64)]
    pub requests: usize,
    /// Untimed requests per mode and level first.
    #[arg(long, default_value_t = 4)]
    pub warmup: usize,
    /// Times to run every mode at each level, interleaved (in-process, then each transport,
    /// then again), so a machine whose speed drifts compares each transport with the baseline
    /// run just before it; the summary takes the median over rounds.
    #[arg(long, default_value_t = 1)]
    pub rounds: usize,
    /// Modes to run, in this order at each level.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "in-process,grpc-unary,grpc-stream,http"
    )]
    pub modes: Vec<Mode>,
    /// Model directory for the in-process baseline (the server's model); default: the shipped model.
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// Random network of this built-in configuration for the baseline, as `usip serve --random-config`.
    #[arg(long, conflicts_with = "model")]
    pub random_config: Option<String>,
    /// Matrix-product kernel of the in-process baseline, as the server's `--matmul`.
    #[arg(long, env = "USIP_MATMUL", value_enum, default_value_t = usip::inference::Matmul::Auto)]
    pub matmul: usip::inference::Matmul,
    /// Network precision of the in-process baseline, as the server's `--precision`.
    #[arg(long, env = "USIP_PRECISION", value_enum, default_value_t = usip::detect::Precision::F32)]
    pub precision: usip::detect::Precision,
    /// Pid of a server on this machine whose resident memory to sample, and whose CPU time per
    /// request to report beside this process's own, from /proc.
    #[arg(long)]
    pub server_pid: Option<u32>,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One mode at one concurrency level.
#[derive(Debug, Clone, Serialize)]
pub struct RunStats {
    pub mode: Mode,
    pub concurrency: usize,
    pub round: usize,
    pub requests: usize,
    pub errors: usize,
    pub first_error: Option<String>,
    pub seconds: f64,
    pub throughput: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    /// This process's CPU milliseconds per request over the run (the detection itself in
    /// process; the client's encoding, decoding and I/O otherwise).
    pub client_cpu_ms: Option<f64>,
    /// The server's CPU milliseconds per request over the run, with `--server-pid`.
    pub server_cpu_ms: Option<f64>,
    /// Of `server_cpu_ms`, what the threads outside the compute pools spent: the transport,
    /// the decoding and the queue, the detection excluded.
    pub server_io_cpu_ms: Option<f64>,
}

/// Hands out request indices and collects latencies; shared by the workers of one run.
struct Recorder {
    next: AtomicUsize,
    total: usize,
    latencies: Mutex<Vec<f64>>,
    errors: AtomicUsize,
    first_error: Mutex<Option<String>>,
}

impl Recorder {
    fn new(total: usize) -> Self {
        Self {
            next: AtomicUsize::new(0),
            total,
            latencies: Mutex::new(Vec::with_capacity(total)),
            errors: AtomicUsize::new(0),
            first_error: Mutex::new(None),
        }
    }

    fn take(&self) -> Option<usize> {
        let i = self.next.fetch_add(1, Ordering::Relaxed);
        (i < self.total).then_some(i)
    }

    fn record(&self, started: Instant, result: Result<(), String>) {
        let ms = started.elapsed().as_secs_f64() * 1e3;
        match result {
            Ok(()) => self
                .latencies
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(ms),
            Err(e) => {
                self.errors.fetch_add(1, Ordering::Relaxed);
                self.first_error
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_or_insert(e);
            }
        }
    }

    fn finish(self, mode: Mode, concurrency: usize, seconds: f64) -> RunStats {
        let mut l = self
            .latencies
            .into_inner()
            .unwrap_or_else(|e| e.into_inner());
        l.sort_by(f64::total_cmp);
        let q = |p: f64| percentile(&l, p);
        RunStats {
            mode,
            concurrency,
            round: 0,
            requests: self.total,
            errors: self.errors.into_inner(),
            first_error: self
                .first_error
                .into_inner()
                .unwrap_or_else(|e| e.into_inner()),
            seconds,
            throughput: l.len() as f64 / seconds,
            p50_ms: q(0.50),
            p95_ms: q(0.95),
            p99_ms: q(0.99),
            client_cpu_ms: None,
            server_cpu_ms: None,
            server_io_cpu_ms: None,
        }
    }
}

struct Target {
    wire: Wire,
    grpc: Option<GrpcClient>,
    detector: Option<Arc<dyn Detector>>,
}

impl Target {
    async fn grpc_unary(&self, rec: &Recorder) -> Result<(), String> {
        let mut client = self.grpc.clone().ok_or("no gRPC endpoint")?;
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let result = self.wire.grpc_once(&mut client, i, None).await;
            rec.record(started, result.map_err(|f| f.message));
        }
        Ok(())
    }

    async fn grpc_stream(&self, rec: &Recorder) -> Result<(), String> {
        let mut client = self.grpc.clone().ok_or("no gRPC endpoint")?;
        let mut stream = self
            .wire
            .open_stream(&mut client)
            .await
            .map_err(|f| f.message)?;
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let result = self.wire.stream_once(&mut stream, i).await;
            rec.record(started, result.map_err(|f| f.message));
        }
        Ok(())
    }

    async fn http(&self, rec: &Recorder) -> Result<(), String> {
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let result = self.wire.http_once(i, None).await;
            rec.record(started, result.map_err(|f| f.message));
        }
        Ok(())
    }

    fn in_process(&self, rec: &Recorder) {
        let Some(detector) = &self.detector else {
            return;
        };
        let options = &self.wire.options;
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let scan = &self.wire.scans[i % self.wire.scans.len()];
            let result = detector
                .detect(&scan.cloud, options)
                .map_err(|e| e.to_string())
                .and_then(|k| {
                    (k.points.len() == options.keypoint_count)
                        .then_some(())
                        .ok_or_else(|| format!("{} keypoints", k.points.len()))
                });
            rec.record(started, result);
        }
    }
}

/// One timed run, with the CPU this process and the server spent on it.
async fn run_mode(
    target: &Arc<Target>,
    mode: Mode,
    concurrency: usize,
    total: usize,
    server_pid: Option<u32>,
) -> RunStats {
    let own = std::process::id();
    let server = |pid: Option<u32>| {
        let pid = pid?;
        let compute = threads_cpu_seconds(pid, usip::serve::engine::COMPUTE_THREAD_PREFIX)?;
        Some((cpu_seconds(pid)?, compute))
    };
    let before = (cpu_seconds(own), server(server_pid));
    let mut s = run_requests(target, mode, concurrency, total).await;
    let per_request = |before: Option<f64>, after: Option<f64>| {
        Some(1e3 * (after? - before?) / s.requests.max(1) as f64)
    };
    s.client_cpu_ms = per_request(before.0, cpu_seconds(own));
    if mode != Mode::InProcess {
        let (b, a) = (before.1, server(server_pid));
        let io = |(total, compute): (f64, f64)| total - compute;
        s.server_cpu_ms = per_request(b.map(|b| b.0), a.map(|a| a.0));
        s.server_io_cpu_ms = per_request(b.map(io), a.map(io));
    }
    s
}

async fn run_requests(
    target: &Arc<Target>,
    mode: Mode,
    concurrency: usize,
    total: usize,
) -> RunStats {
    let rec = Arc::new(Recorder::new(total));
    let started = Instant::now();
    if mode == Mode::InProcess {
        let (t, r) = (target.clone(), rec.clone());
        tokio::task::spawn_blocking(move || {
            std::thread::scope(|s| {
                for _ in 0..concurrency {
                    s.spawn(|| t.in_process(&r));
                }
            })
        })
        .await
        .ok();
    } else {
        let workers: Vec<_> = (0..concurrency)
            .map(|_| {
                let (t, r) = (target.clone(), rec.clone());
                tokio::spawn(async move {
                    let outcome = match mode {
                        Mode::GrpcUnary => t.grpc_unary(&r).await,
                        Mode::GrpcStream => t.grpc_stream(&r).await,
                        Mode::Http => t.http(&r).await,
                        Mode::InProcess => Ok(()),
                    };
                    if let Err(e) = outcome {
                        r.record(Instant::now(), Err(e));
                    }
                })
            })
            .collect();
        for w in workers {
            w.await.ok();
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    match Arc::try_unwrap(rec) {
        Ok(rec) => rec.finish(mode, concurrency, seconds),
        Err(_) => unreachable!("every worker has finished"),
    }
}

/// One transport at one level over all rounds: medians, and the median of each round's share
/// of the in-process throughput measured just before it.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub mode: Mode,
    pub concurrency: usize,
    pub rounds: usize,
    pub throughput: f64,
    pub p50_ms: f64,
    pub share_of_in_process: Option<f64>,
    pub p50_overhead_ms: Option<f64>,
    pub client_cpu_ms: Option<f64>,
    pub server_cpu_ms: Option<f64>,
    /// The server's CPU per request less in-process detection's (the baseline's own CPU per
    /// request), each round against its own baseline.
    pub server_cpu_over_in_process_ms: Option<f64>,
    pub server_io_cpu_ms: Option<f64>,
}

fn ms_or_dash(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// The median of the values present, if any are.
fn median_of(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = v.flatten().collect();
    (!v.is_empty()).then(|| median(v))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Medians over rounds per (level, mode), each transport's share taken against the baseline of
/// its own round.
fn summarize(runs: &[RunStats]) -> Vec<Summary> {
    let mut out: Vec<Summary> = Vec::new();
    for r in runs {
        if out
            .iter()
            .any(|s| s.mode == r.mode && s.concurrency == r.concurrency)
        {
            continue;
        }
        let same: Vec<&RunStats> = runs
            .iter()
            .filter(|x| x.mode == r.mode && x.concurrency == r.concurrency)
            .collect();
        let baseline = |x: &RunStats| {
            runs.iter().find(|b| {
                b.mode == Mode::InProcess && b.concurrency == x.concurrency && b.round == x.round
            })
        };
        let paired: Vec<(&RunStats, &RunStats)> = same
            .iter()
            .filter(|x| x.mode != Mode::InProcess)
            .filter_map(|x| baseline(x).map(|b| (*x, b)))
            .collect();
        out.push(Summary {
            mode: r.mode,
            concurrency: r.concurrency,
            rounds: same.len(),
            throughput: median(same.iter().map(|x| x.throughput).collect()),
            p50_ms: median(same.iter().map(|x| x.p50_ms).collect()),
            share_of_in_process: (!paired.is_empty()).then(|| {
                median(
                    paired
                        .iter()
                        .map(|(x, b)| x.throughput / b.throughput)
                        .collect(),
                )
            }),
            p50_overhead_ms: (!paired.is_empty())
                .then(|| median(paired.iter().map(|(x, b)| x.p50_ms - b.p50_ms).collect())),
            client_cpu_ms: median_of(same.iter().map(|x| x.client_cpu_ms)),
            server_cpu_ms: median_of(same.iter().map(|x| x.server_cpu_ms)),
            server_cpu_over_in_process_ms: median_of(
                paired
                    .iter()
                    .map(|(x, b)| Some(x.server_cpu_ms? - b.client_cpu_ms?)),
            ),
            server_io_cpu_ms: median_of(same.iter().map(|x| x.server_io_cpu_ms)),
        });
    }
    out
}

#[derive(Debug, Serialize)]
struct Report {
    scans: Vec<String>,
    points_per_scan: Vec<usize>,
    keypoints: usize,
    runs: Vec<RunStats>,
    summary: Vec<Summary>,
    server_rss_max_mib: Option<f64>,
    server_rss_peak_mib: Option<f64>,
}

pub fn run(args: LoadgenArgs) -> anyhow::Result<()> {
    let wire = Wire::new(&args.wire)?;
    if args.concurrency.contains(&0) || args.rounds == 0 {
        bail!("--concurrency levels and --rounds must be at least 1");
    }
    let detector = if args.modes.contains(&Mode::InProcess) {
        let (model, random) = (args.model.as_deref(), args.random_config.as_deref());
        Some(super::serve::load_model(model, random, args.matmul, args.precision)?.0)
    } else {
        None
    };
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async move {
        let grpc = if args
            .modes
            .iter()
            .any(|m| matches!(m, Mode::GrpcUnary | Mode::GrpcStream))
        {
            Some(wire.connect().await?)
        } else {
            None
        };
        let target = Arc::new(Target {
            wire,
            grpc,
            detector,
        });
        // Sample the server's memory all along.
        let sampling = Arc::new(AtomicBool::new(true));
        let max_rss = Arc::new(Mutex::new(None::<f64>));
        let sampler = args.server_pid.map(|pid| {
            let (on, max) = (sampling.clone(), max_rss.clone());
            std::thread::spawn(move || {
                while on.load(Ordering::Relaxed) {
                    if let Some((rss, _)) = rss_mib(pid) {
                        let mut m = max.lock().unwrap_or_else(|e| e.into_inner());
                        *m = Some(m.map_or(rss, |v: f64| v.max(rss)));
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        });
        println!(
            "{} scans ({} points on average), {} keypoints, {} timed requests per run",
            target.wire.scans.len(),
            target.wire.mean_points(),
            args.wire.keypoints,
            args.requests
        );
        println!(
            "{:<12} {:>5} {:>8} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "mode",
            "conc",
            "requests",
            "errors",
            "req/s",
            "p50 ms",
            "p95 ms",
            "p99 ms",
            "vs local",
            "p50 +ms",
            "cli cpu",
            "srv cpu",
            "srv io"
        );
        let mut runs = Vec::new();
        for &c in &args.concurrency {
            for round in 0..args.rounds {
                let mut baseline: Option<RunStats> = None;
                for &mode in &args.modes {
                    if args.warmup > 0 && round == 0 {
                        run_requests(&target, mode, c.min(args.warmup), args.warmup).await;
                    }
                    let mut s = run_mode(&target, mode, c, args.requests, args.server_pid).await;
                    s.round = round;
                    let (ratio, delta) = match &baseline {
                        Some(b) if mode != Mode::InProcess => (
                            format!("{:.1}%", 100.0 * s.throughput / b.throughput),
                            format!("{:+.2}", s.p50_ms - b.p50_ms),
                        ),
                        _ => ("-".into(), "-".into()),
                    };
                    println!(
                        "{:<12} {:>5} {:>8} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9} {:>9} {:>9} {:>9} {:>9}",
                        format!("{mode:?}"),
                        c,
                        s.requests,
                        s.errors,
                        s.throughput,
                        s.p50_ms,
                        s.p95_ms,
                        s.p99_ms,
                        ratio,
                        delta,
                        ms_or_dash(s.client_cpu_ms),
                        ms_or_dash(s.server_cpu_ms),
                        ms_or_dash(s.server_io_cpu_ms)
                    );
                    if let Some(e) = &s.first_error {
                        println!("    first error: {e}");
                    }
                    if mode == Mode::InProcess {
                        baseline = Some(s.clone());
                    }
                    runs.push(s);
                }
            }
        }
        let summary = summarize(&runs);
        if args.rounds > 1 {
            println!(
                "\nmedians over {} rounds (share: each round's against its own in-process run)",
                args.rounds
            );
            println!(
                "{:<12} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
                "mode",
                "conc",
                "req/s",
                "p50 ms",
                "vs local",
                "p50 +ms",
                "cli cpu",
                "srv cpu",
                "srv +cpu",
                "srv io"
            );
            for s in &summary {
                println!(
                    "{:<12} {:>5} {:>9.2} {:>9.2} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
                    format!("{:?}", s.mode),
                    s.concurrency,
                    s.throughput,
                    s.p50_ms,
                    s.share_of_in_process
                        .map_or("-".into(), |r| format!("{:.1}%", 100.0 * r)),
                    s.p50_overhead_ms.map_or("-".into(), |d| format!("{d:+.2}")),
                    ms_or_dash(s.client_cpu_ms),
                    ms_or_dash(s.server_cpu_ms),
                    s.server_cpu_over_in_process_ms
                        .map_or("-".into(), |d| format!("{d:+.2}")),
                    ms_or_dash(s.server_io_cpu_ms),
                );
            }
            println!(
                "cpu: milliseconds of CPU per request (user + system, all threads, from /proc at \
                 10 ms resolution); srv +cpu: the server's less in-process detection's; srv io: \
                 the server's outside its compute pools (transport, decoding, queue)"
            );
        }
        sampling.store(false, Ordering::Relaxed);
        if let Some(t) = sampler {
            t.join().ok();
        }
        let peak = args.server_pid.and_then(rss_mib).map(|(_, hwm)| hwm);
        let max = *max_rss.lock().unwrap_or_else(|e| e.into_inner());
        if let (Some(pid), Some(max)) = (args.server_pid, max) {
            println!(
                "server pid {pid}: RSS max sampled {max:.1} MiB, peak (VmHWM) {:.1} MiB",
                peak.unwrap_or(f64::NAN)
            );
        }
        let report = Report {
            scans: target.wire.scans.iter().map(|s| s.name.clone()).collect(),
            points_per_scan: target.wire.scans.iter().map(|s| s.cloud.len()).collect(),
            keypoints: args.wire.keypoints as usize,
            runs,
            summary,
            server_rss_max_mib: max,
            server_rss_peak_mib: peak,
        };
        if let Some(path) = &args.json {
            std::fs::write(path, serde_json::to_string_pretty(&report)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        anyhow::Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let rec = Recorder::new(100);
        for ms in 1..=100 {
            rec.latencies.lock().unwrap().push(ms as f64);
        }
        let s = rec.finish(Mode::Http, 1, 2.0);
        assert_eq!((s.p50_ms, s.p95_ms, s.p99_ms), (50.0, 95.0, 99.0));
        assert_eq!(s.throughput, 50.0);
    }

    fn run(mode: Mode, round: usize, throughput: f64, p50_ms: f64) -> RunStats {
        RunStats {
            mode,
            concurrency: 8,
            round,
            requests: 10,
            errors: 0,
            first_error: None,
            seconds: 1.0,
            throughput,
            p50_ms,
            p95_ms: p50_ms,
            p99_ms: p50_ms,
            client_cpu_ms: None,
            server_cpu_ms: None,
            server_io_cpu_ms: None,
        }
    }

    #[test]
    fn the_server_cpu_over_in_process_pairs_each_round_with_its_own_baseline() {
        let cpu = |mut r: RunStats, client: f64, server: Option<f64>| {
            r.client_cpu_ms = Some(client);
            r.server_cpu_ms = server;
            // a tenth of the server's outside its compute pools: 1.0, 2.1, 0.95, median 1.0
            r.server_io_cpu_ms = server.map(|s| s / 10.0);
            r
        };
        // in-process detection costs 9, 18 (a slow round) and 9 ms of CPU a request; the
        // server 10, 21 and 9.5: its own cost over detection is 1, 3 and 0.5, median 1
        let runs = vec![
            cpu(run(Mode::InProcess, 0, 40.0, 100.0), 9.0, None),
            cpu(run(Mode::Http, 0, 36.0, 110.0), 2.0, Some(10.0)),
            cpu(run(Mode::InProcess, 1, 20.0, 200.0), 18.0, None),
            cpu(run(Mode::Http, 1, 18.0, 230.0), 4.0, Some(21.0)),
            cpu(run(Mode::InProcess, 2, 40.0, 100.0), 9.0, None),
            cpu(run(Mode::Http, 2, 36.0, 104.0), 1.0, Some(9.5)),
        ];
        let s = summarize(&runs);
        let http = s.iter().find(|s| s.mode == Mode::Http).unwrap();
        assert_eq!(http.server_cpu_over_in_process_ms, Some(1.0));
        assert_eq!(http.server_cpu_ms, Some(10.0));
        assert_eq!(http.client_cpu_ms, Some(2.0));
        assert_eq!(http.server_io_cpu_ms, Some(1.0));
        let local = s.iter().find(|s| s.mode == Mode::InProcess).unwrap();
        assert_eq!(
            (local.server_cpu_ms, local.client_cpu_ms),
            (None, Some(9.0))
        );
        assert_eq!(local.server_cpu_over_in_process_ms, None);
        assert_eq!(local.server_io_cpu_ms, None);
    }

    #[test]
    fn each_round_is_compared_with_its_own_baseline() {
        // The machine halves its speed in round 1: pooled medians would say 75%, pairs say 90%.
        let runs = vec![
            run(Mode::InProcess, 0, 40.0, 100.0),
            run(Mode::GrpcUnary, 0, 36.0, 110.0),
            run(Mode::InProcess, 1, 20.0, 200.0),
            run(Mode::GrpcUnary, 1, 18.0, 230.0),
            run(Mode::InProcess, 2, 40.0, 100.0),
            run(Mode::GrpcUnary, 2, 36.0, 104.0),
        ];
        let s = summarize(&runs);
        assert_eq!(s.len(), 2);
        let unary = s.iter().find(|s| s.mode == Mode::GrpcUnary).unwrap();
        assert_eq!(unary.rounds, 3);
        assert!((unary.share_of_in_process.unwrap() - 0.9).abs() < 1e-12);
        assert_eq!(unary.p50_overhead_ms, Some(10.0));
        assert_eq!(unary.throughput, 36.0);
        let local = s.iter().find(|s| s.mode == Mode::InProcess).unwrap();
        assert_eq!(local.share_of_in_process, None);
        assert_eq!(median(vec![3.0, 1.0, 2.0, 10.0]), 2.5);
    }
}
