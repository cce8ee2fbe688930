//! `usip loadgen`: drives a running server with real KITTI scans over gRPC unary, gRPC stream
//! and HTTP, beside in-process detection of the same scans, and reports throughput and latency.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::ValueEnum;
use http_body_util::{BodyExt, Full};
use hyper_util::client::legacy::Client;
use hyper_util::rt::TokioExecutor;
use prost::bytes::Bytes;
use serde::Serialize;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;

use usip::cloud::PointCloud;
use usip::detect::{DetectOptions, Detector};
use usip::serve::proto as pb;
use usip::serve::proto::keypoint_detector_client::KeypointDetectorClient;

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
    /// gRPC endpoint of the server.
    #[arg(
        long,
        env = "USIP_LOADGEN_GRPC",
        default_value = "http://127.0.0.1:50051"
    )]
    pub grpc: String,
    /// HTTP base URL of the server.
    #[arg(
        long,
        env = "USIP_LOADGEN_HTTP",
        default_value = "http://127.0.0.1:8080"
    )]
    pub http: String,
    /// Folder of KITTI Velodyne `.bin` scans, sent as is (XYZI).
    #[arg(long, default_value = "../shared/data/kitti-real")]
    pub scans: PathBuf,
    /// Concurrency levels: requests in flight at once (one stream each for grpc-stream).
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    pub concurrency: Vec<usize>,
    /// Timed requests per mode and level.
    #[arg(long, default_value_t = 64)]
    pub requests: usize,
    /// Untimed requests per mode and level first.
    #[arg(long, default_value_t = 4)]
    pub warmup: usize,
    /// Keypoints per scan.
    #[arg(long, default_value_t = 128)]
    pub keypoints: u32,
    /// Seed of the detector's subsampling (the same for every mode).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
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
    /// API key of the server, if it requires one.
    #[arg(long, env = "USIP_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// Pid of a server on this machine whose resident memory to sample from /proc.
    #[arg(long)]
    pub server_pid: Option<u32>,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

struct Scan {
    name: String,
    bytes: Bytes,
    cloud: PointCloud,
}

/// The KITTI `.bin` scans of a folder, in name order; none is an error.
pub fn bin_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read scans folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no .bin scans in {}", dir.display());
    }
    Ok(paths)
}

fn load_scans(dir: &Path) -> anyhow::Result<Vec<Scan>> {
    bin_files(dir)?
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
            let cloud = usip::cloud::from_bytes(&bytes, usip::cloud::CloudFormat::KittiBin)
                .with_context(|| format!("parsing {}", p.display()))?;
            Ok(Scan {
                name: p
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned(),
                bytes: Bytes::from(bytes),
                cloud,
            })
        })
        .collect()
}

/// One mode at one concurrency level.
#[derive(Debug, Clone, Serialize)]
pub struct RunStats {
    pub mode: Mode,
    pub concurrency: usize,
    pub requests: usize,
    pub errors: usize,
    pub first_error: Option<String>,
    pub seconds: f64,
    pub throughput: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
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
        let q = |p: f64| {
            if l.is_empty() {
                f64::NAN
            } else {
                l[((l.len() as f64 * p).ceil() as usize).clamp(1, l.len()) - 1]
            }
        };
        RunStats {
            mode,
            concurrency,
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
        }
    }
}

struct Target {
    scans: Arc<Vec<Scan>>,
    options: DetectOptions,
    grpc: Option<KeypointDetectorClient<Channel>>,
    http: String,
    http_client: Client<hyper_util::client::legacy::connect::HttpConnector, Full<Bytes>>,
    api_key: Option<String>,
    detector: Option<Arc<dyn Detector>>,
}

impl Target {
    fn proto_request(&self, i: usize) -> pb::DetectRequest {
        let scan = &self.scans[i % self.scans.len()];
        pb::DetectRequest {
            id: format!("{i}:{}", scan.name),
            cloud: Some(pb::Cloud {
                layout: pb::Layout::Xyzi as i32,
                data: scan.bytes.clone(),
            }),
            options: Some(pb::DetectOptions {
                keypoint_count: Some(self.options.keypoint_count as u32),
                sigma_threshold: None,
                nms_radius: Some(0.0),
                seed: Some(self.options.seed),
            }),
        }
    }

    fn authorize<T>(&self, mut r: tonic::Request<T>) -> tonic::Request<T> {
        if let Some(key) = &self.api_key
            && let Ok(v) = format!("Bearer {key}").parse()
        {
            r.metadata_mut().insert("authorization", v);
        }
        r
    }

    fn check(&self, r: &pb::DetectResponse) -> Result<(), String> {
        if let Some(e) = &r.error {
            return Err(e.message.clone());
        }
        if r.keypoints.len() != self.options.keypoint_count {
            return Err(format!(
                "{} keypoints, asked {}",
                r.keypoints.len(),
                self.options.keypoint_count
            ));
        }
        Ok(())
    }

    async fn grpc_unary(&self, rec: &Recorder) -> Result<(), String> {
        let mut client = self.grpc.clone().ok_or("no gRPC endpoint")?;
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let result = client
                .detect(self.authorize(tonic::Request::new(self.proto_request(i))))
                .await
                .map_err(|s| format!("{:?}: {}", s.code(), s.message()))
                .and_then(|r| self.check(r.get_ref()));
            rec.record(started, result);
        }
        Ok(())
    }

    async fn grpc_stream(&self, rec: &Recorder) -> Result<(), String> {
        let mut client = self.grpc.clone().ok_or("no gRPC endpoint")?;
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let mut responses = client
            .detect_stream(self.authorize(tonic::Request::new(ReceiverStream::new(rx))))
            .await
            .map_err(|s| s.to_string())?
            .into_inner();
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let result = async {
                tx.send(self.proto_request(i))
                    .await
                    .map_err(|e| e.to_string())?;
                match responses.message().await {
                    Ok(Some(r)) => self.check(&r),
                    Ok(None) => Err("stream ended".to_string()),
                    Err(s) => Err(format!("{:?}: {}", s.code(), s.message())),
                }
            }
            .await;
            rec.record(started, result);
        }
        Ok(())
    }

    async fn http_once(&self, i: usize) -> Result<(), String> {
        let scan = &self.scans[i % self.scans.len()];
        let uri = format!(
            "{}/v1/detect?keypoints={}&seed={}&layout=xyzi",
            self.http.trim_end_matches('/'),
            self.options.keypoint_count,
            self.options.seed
        );
        let mut req = http::Request::post(uri).header("content-type", "application/octet-stream");
        if let Some(key) = &self.api_key {
            req = req.header("authorization", format!("Bearer {key}"));
        }
        let req = req
            .body(Full::new(scan.bytes.clone()))
            .map_err(|e| e.to_string())?;
        let resp = self
            .http_client
            .request(req)
            .await
            .map_err(|e| e.to_string())?;
        let status = resp.status();
        let body = resp
            .into_body()
            .collect()
            .await
            .map_err(|e| e.to_string())?
            .to_bytes();
        if !status.is_success() {
            return Err(format!("{status}: {}", String::from_utf8_lossy(&body)));
        }
        let parsed: usip::serve::json::DetectResponse =
            serde_json::from_slice(&body).map_err(|e| e.to_string())?;
        if parsed.keypoints.len() != self.options.keypoint_count {
            return Err(format!("{} keypoints", parsed.keypoints.len()));
        }
        Ok(())
    }

    async fn http(&self, rec: &Recorder) -> Result<(), String> {
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let result = self.http_once(i).await;
            rec.record(started, result);
        }
        Ok(())
    }

    fn in_process(&self, rec: &Recorder) {
        let Some(detector) = &self.detector else {
            return;
        };
        while let Some(i) = rec.take() {
            let started = Instant::now();
            let scan = &self.scans[i % self.scans.len()];
            let result = detector
                .detect(&scan.cloud, &self.options)
                .map_err(|e| e.to_string())
                .and_then(|k| {
                    (k.points.len() == self.options.keypoint_count)
                        .then_some(())
                        .ok_or_else(|| format!("{} keypoints", k.points.len()))
                });
            rec.record(started, result);
        }
    }
}

async fn run_mode(target: &Arc<Target>, mode: Mode, concurrency: usize, total: usize) -> RunStats {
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

/// Resident and peak resident memory of a process, in MiB, from /proc.
pub fn rss_mib(pid: u32) -> Option<(f64, f64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map(|kb| kb / 1024.0)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

#[derive(Debug, Serialize)]
struct Report {
    scans: Vec<String>,
    points_per_scan: Vec<usize>,
    keypoints: usize,
    runs: Vec<RunStats>,
    server_rss_max_mib: Option<f64>,
    server_rss_peak_mib: Option<f64>,
}

pub fn run(args: LoadgenArgs) -> anyhow::Result<()> {
    let scans = load_scans(&args.scans)?;
    if args.concurrency.contains(&0) {
        bail!("--concurrency levels must be at least 1");
    }
    let detector = if args.modes.contains(&Mode::InProcess) {
        Some(super::serve::load_model(args.model.as_deref(), args.random_config.as_deref())?.0)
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
            let channel = Channel::from_shared(args.grpc.clone())?
                .tcp_nodelay(true)
                .connect()
                .await
                .with_context(|| format!("cannot connect to {}", args.grpc))?;
            Some(KeypointDetectorClient::new(channel).max_decoding_message_size(64 << 20))
        } else {
            None
        };
        let mut connector = hyper_util::client::legacy::connect::HttpConnector::new();
        connector.set_nodelay(true);
        let http_client = Client::builder(TokioExecutor::new())
            .pool_max_idle_per_host(usize::MAX)
            .build(connector);
        let target = Arc::new(Target {
            options: DetectOptions {
                keypoint_count: args.keypoints as usize,
                seed: args.seed,
                ..DetectOptions::default()
            },
            scans: Arc::new(scans),
            grpc,
            http: args.http.clone(),
            http_client,
            api_key: args.api_key.clone(),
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
            target.scans.len(),
            target.scans.iter().map(|s| s.cloud.len()).sum::<usize>() / target.scans.len(),
            args.keypoints,
            args.requests
        );
        println!(
            "{:<12} {:>5} {:>8} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "mode",
            "conc",
            "requests",
            "errors",
            "req/s",
            "p50 ms",
            "p95 ms",
            "p99 ms",
            "vs local",
            "p50 +ms"
        );
        let mut runs = Vec::new();
        for &c in &args.concurrency {
            let mut baseline: Option<RunStats> = None;
            for &mode in &args.modes {
                if args.warmup > 0 {
                    run_mode(&target, mode, c.min(args.warmup), args.warmup).await;
                }
                let s = run_mode(&target, mode, c, args.requests).await;
                let (ratio, delta) = match &baseline {
                    Some(b) if mode != Mode::InProcess => (
                        format!("{:.1}%", 100.0 * s.throughput / b.throughput),
                        format!("{:+.2}", s.p50_ms - b.p50_ms),
                    ),
                    _ => ("-".into(), "-".into()),
                };
                println!(
                    "{:<12} {:>5} {:>8} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9} {:>9}",
                    format!("{mode:?}"),
                    c,
                    s.requests,
                    s.errors,
                    s.throughput,
                    s.p50_ms,
                    s.p95_ms,
                    s.p99_ms,
                    ratio,
                    delta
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
            scans: target.scans.iter().map(|s| s.name.clone()).collect(),
            points_per_scan: target.scans.iter().map(|s| s.cloud.len()).collect(),
            keypoints: args.keypoints as usize,
            runs,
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

    #[test]
    fn reads_rss_of_this_process() {
        let (rss, peak) = rss_mib(std::process::id()).unwrap();
        assert!(rss > 0.0 && peak >= rss);
    }
}
