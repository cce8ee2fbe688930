//! What one client job is given and what its streams share.

use std::path::PathBuf;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use indicatif::ProgressBar;
use tonic::metadata::AsciiMetadataValue;

use super::backoff::Backoff;
use super::balancer::Balancer;
use super::endpoint::ServerName;
use super::output::ResultFormat;
use super::queue::WorkQueue;
use crate::serve::proto::DetectOptions;

/// Everything a job needs besides its scans.
#[derive(Debug, Clone)]
pub struct RunSettings {
    pub servers: Vec<ServerName>,
    pub out: PathBuf,
    pub format: ResultFormat,
    pub options: DetectOptions,
    /// Streams at once, spread over the endpoints.
    pub concurrency: usize,
    /// Scans in flight on one stream.
    pub window: usize,
    /// Longest wait for one scan's answer before the stream is dropped and the scan retried.
    pub timeout: Duration,
    /// Retries of one scan after its first try.
    pub max_retries: u32,
    pub backoff: Backoff,
    /// How often DNS names are resolved again (new pods join, gone ones leave).
    pub resolve_interval: Duration,
    /// Longest time to wait with every endpoint down before giving up the job.
    pub unavailable_timeout: Duration,
    /// `Bearer <key>` for servers that require an API key.
    pub authorization: Option<AsciiMetadataValue>,
    pub progress: bool,
}

/// Shared by the streams of one job.
#[derive(Debug)]
pub struct Context {
    pub settings: RunSettings,
    pub balancer: Balancer,
    pub queue: Arc<WorkQueue>,
    pub bar: ProgressBar,
    pub done: AtomicU64,
    pub retries: AtomicU64,
    pub failures: Mutex<Vec<(String, String)>>,
}
