//! `usip serve` settings: each a `--long` flag with a `USIP_...` environment variable.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use super::auth::ApiKey;
use super::limits::Limits;
use crate::affinity::Pinning;
use crate::detect::Precision;
use crate::inference::Matmul;

/// How the dynamic batcher groups requests into forward passes.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct BatchingConfig {
    /// Most clouds in one forward pass.
    #[arg(long, env = "USIP_MAX_BATCH_CLOUDS", default_value_t = 8)]
    pub max_batch_clouds: usize,
    /// Most points in one forward pass, summed over its clouds as received (a larger single cloud runs alone).
    #[arg(long, env = "USIP_MAX_BATCH_POINTS", default_value_t = 2_000_000)]
    pub max_batch_points: usize,
    /// Longest an idle model waits, in microseconds, for more requests to share a pass; 0 runs at once
    /// (requests that arrive while the model computes are batched either way).
    #[arg(long, env = "USIP_MAX_QUEUE_DELAY_US", default_value_t = 0)]
    pub max_queue_delay_us: u64,
    /// Threads of each pass slot's compute pool (see --max-passes); 0 = one per core.
    #[arg(long, env = "USIP_COMPUTE_THREADS", default_value_t = 0)]
    pub compute_threads: usize,
    /// Forward passes at once, each on its own compute pool: with two, one pass's serial
    /// stages (voxel grid, selection) overlap another's parallel ones.
    #[arg(long, env = "USIP_MAX_PASSES", default_value_t = DEFAULT_MAX_PASSES)]
    pub max_passes: usize,
    /// Niceness the compute threads add to the server's own (0-19, capped at 19), so under load
    /// the threads that answer the network (shedding, health, metrics) run ahead of the model.
    #[arg(long, env = "USIP_COMPUTE_NICE", default_value_t = DEFAULT_COMPUTE_NICE,
          value_parser = clap::value_parser!(i32).range(0..=19))]
    pub compute_nice: i32,
    /// Pin each compute pool's workers to distinct CPUs: auto does where the pool has a worker
    /// for every CPU the process may use (on, off force it).
    #[arg(long, env = "USIP_PIN_COMPUTE_THREADS", value_enum, default_value_t = Pinning::Auto)]
    pub pin_compute_threads: Pinning,
}

/// Measured with `usip overload`: at nice 5 a shed answer's p99 fell from 22-40 ms to 9-10 ms,
/// with the same throughput and no admitted request expiring (docs/hardening.md).
pub const DEFAULT_COMPUTE_NICE: i32 = 5;

/// Passes in flight by default (chosen by `usip loadgen`, see docs/performance.md).
pub const DEFAULT_MAX_PASSES: usize = 2;

impl Default for BatchingConfig {
    /// The flags' own defaults, so there is no second copy to drift from them.
    fn default() -> Self {
        flag_defaults()
    }
}

/// The values an option struct takes with no flags and no environment: its `default_value`s.
pub fn flag_defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let command = T::augment_args(clap::Command::new("defaults")).mut_args(|a| a.env(None));
    let matches = command
        .try_get_matches_from(["defaults"])
        .expect("every option has a default");
    T::from_arg_matches(&matches).expect("defaults parse into their own struct")
}

/// A setting under which the server could never serve, named by its option.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    #[error("{option} must be at least {min}, got {got}")]
    TooSmall {
        option: &'static str,
        min: u64,
        got: u64,
    },
    #[error("{option} must be in {min}..={max}, got {got}")]
    OutOfRange {
        option: &'static str,
        min: i64,
        max: i64,
        got: i64,
    },
    #[error(
        "--max-batch ({batch}) must not exceed --max-concurrent ({concurrent}): such a batch could never be admitted"
    )]
    BatchOverConcurrency { batch: usize, concurrent: usize },
    #[error("{option}: {reason}")]
    Tls {
        option: &'static str,
        reason: String,
    },
    #[error(transparent)]
    Kernels(#[from] crate::kernels::UnknownKernels),
}

impl BatchingConfig {
    pub fn max_queue_delay(&self) -> Duration {
        Duration::from_micros(self.max_queue_delay_us)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        for (option, got) in [
            ("--max-batch-clouds", self.max_batch_clouds),
            ("--max-batch-points", self.max_batch_points),
        ] {
            if got == 0 {
                return Err(ConfigError::TooSmall {
                    option,
                    min: 1,
                    got: 0,
                });
            }
        }
        if !(0..=19).contains(&self.compute_nice) {
            return Err(ConfigError::OutOfRange {
                option: "--compute-nice",
                min: 0,
                max: 19,
                got: self.compute_nice.into(),
            });
        }
        Ok(())
    }
}

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

/// Everything `usip serve` needs besides the model itself.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeConfig {
    /// gRPC listen address.
    #[arg(long, env = "USIP_GRPC_ADDR", default_value = "0.0.0.0:50051")]
    pub grpc_addr: SocketAddr,
    /// HTTP listen address (REST API, /metrics, /health/*).
    #[arg(long, env = "USIP_HTTP_ADDR", default_value = "0.0.0.0:8080")]
    pub http_addr: SocketAddr,
    /// Model directory (manifest.json + weights.bpk) to serve; default: the shipped model.
    #[arg(long, env = "USIP_MODEL")]
    pub model: Option<PathBuf>,
    /// A directory of models served at once: each subfolder holding a manifest.json is a model
    /// named by its folder (beside --model's, when both are given); requests pick one by name.
    #[arg(long, env = "USIP_MODELS")]
    pub models: Option<PathBuf>,
    /// The model of requests that name none: default --model's, else the first of --models by name.
    #[arg(long, env = "USIP_DEFAULT_MODEL")]
    pub default_model: Option<String>,
    /// Matrix-product kernel: auto runs on AMX tiles where the CPU has them and a check at load
    /// finds this model's proposals on them within 2 mm of f32's; f32 and tiles force one or the other.
    #[arg(long, env = "USIP_MATMUL", value_enum, default_value_t = Matmul::Auto)]
    pub matmul: Matmul,
    /// Network precision: f32; int16 (16-bit integer products, 99.8% of the shipped model's
    /// proposals within 2 cm of f32's on the real scans); int8 (experimental, reads the model
    /// folder's int8.json); auto runs int16 where no AMX tiles run the model and a check at load
    /// keeps 95% of a calibration scene's proposals within 2 cm of f32's.
    #[arg(long, env = "USIP_PRECISION", value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
    #[command(flatten)]
    pub limits: Limits,
    #[command(flatten)]
    pub batching: BatchingConfig,
    #[command(flatten)]
    pub tls: super::tls::TlsArgs,
    /// Log format: text for people, json for log collectors.
    #[arg(long, env = "USIP_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// API key required as `authorization: Bearer <key>` on detection and model calls
    /// (health, metrics and /openapi.yaml stay open); unset = no authentication.
    #[arg(long, env = "USIP_API_KEY", hide_env_values = true)]
    pub api_key: Option<ApiKey>,
    /// Seconds allowed after SIGTERM/SIGINT for queued and running requests to finish.
    #[arg(long, env = "USIP_DRAIN_TIMEOUT_S", default_value_t = 30)]
    pub drain_timeout_s: u64,
    /// Seconds with no request, after work, before the server hands the heap memory it keeps
    /// for the next detection back to the kernel (that detection then faults its scratch in
    /// again, a few milliseconds); 0 = never.
    #[arg(long, env = "USIP_TRIM_AFTER_IDLE_S", default_value_t = 30)]
    pub trim_after_idle_s: u64,
}

impl ServeConfig {
    /// Settings for in-process use: loopback on free ports, defaults elsewhere.
    pub fn local() -> Self {
        let any = SocketAddr::from(([127, 0, 0, 1], 0));
        Self {
            grpc_addr: any,
            http_addr: any,
            ..flag_defaults()
        }
    }

    pub fn drain_timeout(&self) -> Duration {
        Duration::from_secs(self.drain_timeout_s)
    }

    /// None where the heap is never trimmed.
    pub fn trim_after_idle(&self) -> Option<Duration> {
        (self.trim_after_idle_s > 0).then(|| Duration::from_secs(self.trim_after_idle_s))
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.limits.validate()?;
        self.batching.validate()?;
        crate::kernels::check_env()?;
        Ok(())
    }
}
