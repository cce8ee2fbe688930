//! A deterministic test-only detector and a running server around it.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use tonic::transport::Channel;

use crate::cloud::PointCloud;
use crate::detect::{DetectError, DetectOptions, Detector, Keypoint, Keypoints, StageTimings};
use crate::geometry::greedy_nms;
use crate::serve::engine::EngineStats;
use crate::serve::proto as pb;
use crate::serve::proto::keypoint_detector_client::KeypointDetectorClient;
use crate::serve::wire::{Layout, encode_cloud};
use crate::serve::{ModelInfo, ServeConfig, Server};

pub const MIN_POINTS: usize = 8;
pub const MAX_KEYPOINTS: usize = 256;

/// Keypoints derived from the cloud alone: every point is a proposal (up to M, evenly strided),
/// its sigma a hash of its coordinates and the seed. Counts passes and can block or slow them.
pub struct EchoDetector {
    pub delay: Duration,
    pub passes: AtomicUsize,
    /// Passes that have begun (before the gate), finished or not.
    pub entered: AtomicUsize,
    pub clouds: AtomicUsize,
    pub ran_on_runtime_thread: AtomicBool,
    /// Parallel work a pass fans out on its pool (32 rayon tasks sleeping this long each).
    pub fan_out: Duration,
    /// Passes that began on a thread already inside another pass (rayon nesting).
    pub nested: AtomicUsize,
    /// The niceness of the thread that ran the latest pass.
    pub nice: std::sync::atomic::AtomicI32,
    gate: (Mutex<bool>, Condvar),
}

thread_local! {
    static IN_PASS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

impl EchoDetector {
    pub fn new(delay: Duration) -> Self {
        Self {
            delay,
            passes: AtomicUsize::new(0),
            entered: AtomicUsize::new(0),
            clouds: AtomicUsize::new(0),
            ran_on_runtime_thread: AtomicBool::new(false),
            fan_out: Duration::ZERO,
            nested: AtomicUsize::new(0),
            nice: std::sync::atomic::AtomicI32::new(0),
            gate: (Mutex::new(true), Condvar::new()),
        }
    }

    /// Passes block until [`EchoDetector::open`].
    pub fn closed(delay: Duration) -> Self {
        let d = Self::new(delay);
        *d.gate.0.lock().unwrap() = false;
        d
    }

    pub fn close(&self) {
        *self.gate.0.lock().unwrap() = false;
    }

    pub fn open(&self) {
        *self.gate.0.lock().unwrap() = true;
        self.gate.1.notify_all();
    }

    pub fn passes(&self) -> usize {
        self.passes.load(Ordering::SeqCst)
    }
}

fn sigma_of(p: &[f32; 3], seed: u64) -> f32 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for c in p {
        h = (h ^ u64::from(c.to_bits())).wrapping_mul(0x0100_0000_01b3);
    }
    0.01 + (h >> 40) as f32 / (1u64 << 24) as f32
}

impl Detector for EchoDetector {
    fn name(&self) -> &str {
        "echo"
    }

    fn max_keypoints(&self) -> usize {
        MAX_KEYPOINTS
    }

    fn detect(&self, cloud: &PointCloud, o: &DetectOptions) -> Result<Keypoints, DetectError> {
        o.validate(MAX_KEYPOINTS)?;
        let stride = cloud.len().div_ceil(MAX_KEYPOINTS).max(1);
        let mut proposals: Vec<Keypoint> = cloud
            .points
            .iter()
            .step_by(stride)
            .map(|p| Keypoint {
                position: *p,
                sigma: sigma_of(p, o.seed),
            })
            .collect();
        let n = proposals.len();
        proposals.sort_by(|a, b| a.sigma.total_cmp(&b.sigma));
        if let Some(t) = o.sigma_threshold {
            proposals.retain(|k| k.sigma < t);
        }
        let mut points = greedy_nms(&proposals, o.nms_radius);
        points.truncate(o.keypoint_count);
        Ok(Keypoints {
            points,
            proposals: n,
            descriptors: None,
            support: None,
            timings: StageTimings {
                network: self.delay.as_secs_f64(),
                ..StageTimings::default()
            },
        })
    }

    fn detect_batch(
        &self,
        clouds: &[&PointCloud],
        options: &[DetectOptions],
    ) -> Vec<Result<Keypoints, DetectError>> {
        if tokio::runtime::Handle::try_current().is_ok() {
            self.ran_on_runtime_thread.store(true, Ordering::SeqCst);
        }
        self.entered.fetch_add(1, Ordering::SeqCst);
        // SAFETY: getpriority reads this thread's niceness and touches no memory of ours.
        let nice = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        self.nice.store(nice, Ordering::SeqCst);
        {
            let mut open = self.gate.0.lock().unwrap();
            while !*open {
                open = self.gate.1.wait(open).unwrap();
            }
        }
        if IN_PASS.with(|p| p.replace(true)) {
            self.nested.fetch_add(1, Ordering::SeqCst);
        }
        std::thread::sleep(self.delay);
        if !self.fan_out.is_zero() {
            use rayon::prelude::*;
            (0..32)
                .into_par_iter()
                .for_each(|_| std::thread::sleep(self.fan_out));
        }
        IN_PASS.with(|p| p.set(false));
        self.passes.fetch_add(1, Ordering::SeqCst);
        self.clouds.fetch_add(clouds.len(), Ordering::SeqCst);
        clouds
            .iter()
            .zip(options)
            .map(|(c, o)| self.detect(c, o))
            .collect()
    }
}

/// Polls `cond` every 5 ms until it holds or `limit` has passed; the caller asserts afterwards.
pub async fn wait_until(limit: Duration, mut cond: impl FnMut() -> bool) {
    let end = std::time::Instant::now() + limit;
    while !cond() && std::time::Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// The engine's counters once it has booked `clouds` clouds (or after 5 s): a reply reaches
/// its client before the engine actor books the pass that computed it.
pub async fn settled_stats(server: &Server, clouds: u64) -> EngineStats {
    let end = std::time::Instant::now() + Duration::from_secs(5);
    loop {
        let stats = server.engine_stats().await.expect("engine running");
        if stats.clouds >= clouds || std::time::Instant::now() >= end {
            return stats;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// A cloud of `n` points in a 20 m box with intensities; equal seeds give equal clouds.
/// GETs `url` and decodes its JSON body (the server's answers are all JSON).
pub async fn get_json<T: serde::de::DeserializeOwned>(http: &reqwest::Client, url: &str) -> T {
    http.get(url).send().await.unwrap().json().await.unwrap()
}

pub fn cloud(n: usize, seed: u64) -> PointCloud {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let points = (0..n)
        .map(|_| {
            [
                rng.random_range(-10.0f32..10.0),
                rng.random_range(-10.0f32..10.0),
                rng.random_range(-2.0f32..2.0),
            ]
        })
        .collect();
    let intensity = (0..n).map(|_| rng.random_range(0.0f32..1.0)).collect();
    PointCloud::with_intensity(points, intensity).unwrap()
}

pub fn request(
    id: &str,
    cloud: &PointCloud,
    options: Option<pb::DetectOptions>,
) -> pb::DetectRequest {
    pb::DetectRequest {
        id: id.to_string(),
        cloud: Some(pb::Cloud {
            layout: pb::Layout::Xyzi as i32,
            data: encode_cloud(cloud, Layout::Xyzi).into(),
            ..Default::default()
        }),
        options,
        ..Default::default()
    }
}

/// A small configuration the tests tighten further.
pub fn config() -> ServeConfig {
    let mut c = ServeConfig::local();
    c.limits.max_points = 1000;
    c.limits.max_body_bytes = 64 * 1024;
    c.limits.max_batch = 4;
    c.limits.max_concurrent = 16;
    c.limits.max_stream_in_flight = 2;
    c.drain_timeout_s = 5;
    // one pass at a time, so tests can hold the model with one request (two-pass tests set 2)
    c.batching.max_passes = 1;
    c
}

pub struct Fixture {
    pub server: Server,
    pub detector: Arc<EchoDetector>,
    pub http: reqwest::Client,
    pub base: String,
}

impl Fixture {
    /// Starts a server; does not wait for readiness.
    pub async fn start_unready(config: ServeConfig, detector: EchoDetector) -> Self {
        let detector = Arc::new(detector);
        let server = Server::start(
            &config,
            detector.clone(),
            ModelInfo::for_tests(MIN_POINTS, MAX_KEYPOINTS),
        )
        .await
        .expect("server starts");
        let base = format!("http://{}", server.http_addr);
        Self {
            server,
            detector,
            http: reqwest::Client::new(),
            base,
        }
    }

    pub async fn start(config: ServeConfig, detector: EchoDetector) -> Self {
        let mut f = Self::start_unready(config, detector).await;
        f.server.wait_ready().await.expect("warm-up passes");
        f
    }

    pub async fn grpc(&self) -> KeypointDetectorClient<Channel> {
        let channel = Channel::from_shared(format!("http://{}", self.server.grpc_addr))
            .unwrap()
            .connect()
            .await
            .expect("gRPC connects");
        KeypointDetectorClient::new(channel)
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// Forward passes excluding the warm-up.
    pub fn passes_after_warm_up(&self) -> usize {
        self.detector.passes() - 1
    }
}
