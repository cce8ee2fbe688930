//! `usip client`: a batch job that streams scans to `usip serve` replicas and stores the results.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use tonic::metadata::AsciiMetadataValue;

use usip::client::backoff::Backoff;
use usip::client::endpoint::parse_servers;
use usip::client::{ResultFormat, RunSettings, Shard, input, run};
use usip::serve::proto::DetectOptions;

/// Detect keypoints in many scans through one or more servers; resumable and shardable.
#[derive(Debug, Args)]
pub struct ClientArgs {
    /// Servers, comma-separated `[http://]host[:port]` (port 50051 by default); a DNS name
    /// stands for all its addresses (a headless Service) and is resolved again periodically.
    #[arg(long, env = "USIP_SERVER", required = true)]
    pub server: String,
    /// A KITTI odometry root (`sequences/NN/velodyne/*.bin`).
    #[arg(long, env = "USIP_KITTI", conflicts_with_all = ["files", "list"])]
    pub kitti: Option<PathBuf>,
    /// Only this sequence of --kitti (default: all).
    #[arg(long, env = "USIP_SEQUENCE", requires = "kitti")]
    pub sequence: Option<String>,
    /// A file naming one scan a line (relative paths are taken from its folder).
    #[arg(long, env = "USIP_LIST", conflicts_with = "files")]
    pub list: Option<PathBuf>,
    /// Scan files (.bin sent as is; .pcd and .ply as XYZ).
    pub files: Vec<PathBuf>,
    /// Output folder: one result file a scan; existing results are skipped.
    #[arg(long, env = "USIP_OUT")]
    pub out: PathBuf,
    /// Result format.
    #[arg(long, env = "USIP_FORMAT", value_enum, default_value_t = ResultFormat::Json)]
    pub format: ResultFormat,
    /// Keypoints a scan.
    #[arg(long, env = "USIP_KEYPOINTS", default_value_t = 128)]
    pub keypoints: u32,
    /// Keep only keypoints with sigma below this.
    #[arg(long, env = "USIP_SIGMA_THRESHOLD")]
    pub sigma_threshold: Option<f32>,
    /// Non-maximum suppression radius in metres (0 = off).
    #[arg(long, env = "USIP_NMS_RADIUS")]
    pub nms_radius: Option<f32>,
    /// Seed of the server's subsampling, for reproducible keypoints.
    #[arg(long, env = "USIP_SEED")]
    pub seed: Option<u64>,
    /// Streams at once (spread round robin over the servers).
    #[arg(long, env = "USIP_CONCURRENCY", default_value_t = 4)]
    pub concurrency: usize,
    /// Scans in flight on one stream (match the server's --max-stream-in-flight).
    #[arg(long, env = "USIP_WINDOW", default_value_t = 4)]
    pub window: usize,
    /// This process's part of the input, INDEX/COUNT; default from JOB_COMPLETION_INDEX and
    /// --shard-count (a Kubernetes Indexed Job), else all of it.
    #[arg(long)]
    pub shard: Option<String>,
    /// The shard count to go with JOB_COMPLETION_INDEX (the Job's `completions`).
    #[arg(long, env = "USIP_SHARD_COUNT")]
    pub shard_count: Option<usize>,
    /// Seconds to wait for one scan's answer before retrying it elsewhere.
    #[arg(long, env = "USIP_TIMEOUT_S", default_value_t = 60.0)]
    pub timeout_s: f64,
    /// Retries of one scan (UNAVAILABLE, RESOURCE_EXHAUSTED, deadline, broken stream).
    #[arg(long, env = "USIP_RETRIES", default_value_t = 8)]
    pub retries: u32,
    /// First retry backoff in milliseconds (doubles each time, with full jitter).
    #[arg(long, env = "USIP_BACKOFF_MS", default_value_t = 100)]
    pub backoff_ms: u64,
    /// Largest retry backoff in milliseconds.
    #[arg(long, env = "USIP_BACKOFF_MAX_MS", default_value_t = 5000)]
    pub backoff_max_ms: u64,
    /// Seconds between DNS resolutions of the server names.
    #[arg(long, env = "USIP_RESOLVE_INTERVAL_S", default_value_t = 15)]
    pub resolve_interval_s: u64,
    /// Seconds to wait with every server down before giving up.
    #[arg(long, env = "USIP_UNAVAILABLE_TIMEOUT_S", default_value_t = 120)]
    pub unavailable_timeout_s: u64,
    /// API key sent as `authorization: Bearer <key>`.
    #[arg(long, env = "USIP_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// Also write the summary as JSON to this file.
    #[arg(long, env = "USIP_SUMMARY")]
    pub summary: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl ClientArgs {
    fn shard(&self) -> anyhow::Result<Shard> {
        if let Some(s) = &self.shard {
            return Ok(s.parse()?);
        }
        match (std::env::var("JOB_COMPLETION_INDEX"), self.shard_count) {
            (Ok(i), Some(n)) => {
                let i = i
                    .trim()
                    .parse()
                    .with_context(|| format!("JOB_COMPLETION_INDEX={i:?} is not a number"))?;
                Ok(Shard::new(i, n)?)
            }
            (Ok(_), None) => {
                bail!(
                    "JOB_COMPLETION_INDEX is set but not the shard count (--shard-count / USIP_SHARD_COUNT)"
                )
            }
            _ => Ok(Shard::default()),
        }
    }

    pub fn run(self) -> anyhow::Result<()> {
        let shard = self.shard()?;
        let jobs = match (&self.kitti, &self.list) {
            (Some(root), _) => input::from_kitti(root, self.sequence.as_deref())?,
            (None, Some(list)) => input::from_list(list)?,
            (None, None) if !self.files.is_empty() => input::from_files(&self.files)?,
            _ => bail!("give scans: --kitti ROOT, --list FILE, or FILES"),
        };
        let jobs = shard.select(jobs);
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0) {
            bail!("--timeout-s must be a positive number of seconds");
        }
        if self.concurrency == 0 || self.window == 0 {
            bail!("--concurrency and --window must be at least 1");
        }
        let authorization = self
            .api_key
            .as_ref()
            .map(|k| AsciiMetadataValue::try_from(format!("Bearer {k}")))
            .transpose()
            .context("the API key must be printable ASCII")?;
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        let settings = RunSettings {
            servers: parse_servers(&self.server)?,
            out: self.out.clone(),
            format: self.format,
            options: DetectOptions {
                keypoint_count: Some(self.keypoints),
                sigma_threshold: self.sigma_threshold,
                nms_radius: self.nms_radius,
                seed: self.seed,
                ..Default::default()
            },
            concurrency: self.concurrency,
            window: self.window,
            timeout: Duration::from_secs_f64(self.timeout_s),
            max_retries: self.retries,
            backoff: Backoff {
                base: Duration::from_millis(self.backoff_ms),
                max: Duration::from_millis(self.backoff_max_ms.max(self.backoff_ms)),
            },
            resolve_interval: Duration::from_secs(self.resolve_interval_s.max(1)),
            unavailable_timeout: Duration::from_secs(self.unavailable_timeout_s),
            authorization,
            progress: !self.quiet,
        };
        eprintln!(
            "shard {}/{}: {} scans to {}",
            shard.index,
            shard.count,
            jobs.len(),
            self.out.display()
        );
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()?;
        let summary = runtime.block_on(run(settings, jobs))?;
        print!("{summary}");
        if let Some(path) = &self.summary {
            let json = serde_json::to_vec_pretty(&summary)?;
            usip::atomic_file::write_atomic(path, &json)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        if summary.failed > 0 {
            bail!("{} of {} scans failed", summary.failed, summary.scans);
        }
        Ok(())
    }
}
