//! The balancer configurations of deploy/ in front of three real `usip serve` replicas: nginx
//! and HAProxy, each rendered from the shipped template and run on free loopback ports, carry 8
//! gRPC streams and HTTP loops of real scans while every replica is restarted in turn
//! (SIGTERM, drain, start, ready), one is killed (SIGKILL) and one is stopped for 5 s (SIGSTOP,
//! SIGCONT). A client with the documented retry policy (`usip::client::backoff`) counts what it
//! sees: requests failed, answered twice, resent after a cut stream; the balancers' own logs
//! say when each stopped sending to a lost replica. Counts are asserted, times printed.
//!
//! `cargo test --release --test load_balancer -- --ignored` is the full-size run: 10 minutes,
//! 64 streams, a rolling restart every minute (`USIP_LB_MINUTES`, `USIP_LB_BALANCERS`).

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rand::SeedableRng;
use tokio_stream::wrappers::ReceiverStream;
use tonic::codegen::Bytes;
use tonic::transport::Channel;
use usip::client::backoff::{
    Backoff, http_retry_after, is_transport_failure, item_pushback, pushback, retry_after,
};
use usip::client::probe::http_ok;
use usip::serve::proto::keypoint_detector_client::KeypointDetectorClient;
use usip::serve::proto::{Cloud, DetectOptions, DetectRequest, Layout};

const KEYPOINTS: u32 = 32;
/// Scans a stream carries before it is closed and a new one opened: each opening is a routing
/// decision of the balancer, so its removal of a lost replica shows within a second.
const STREAM_LEN: usize = 8;
/// The client's own patience for one answer; the balancers' 3 s read timeouts act first.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);
/// Tries of one request, not counting those shed with pushback, before the client gives up.
const MAX_ATTEMPTS: u32 = 20;
/// A request still unanswered this long after its first try has failed, shed or not: the
/// client's own deadline (pushback says when to come back, not that it ever succeeds).
const REQUEST_BUDGET: Duration = Duration::from_secs(60);
/// Replicas' own deadline, below the balancers' 3 s read timeout (see the templates).
const DEADLINE_MS: &str = "2500";
const STOP_FOR: Duration = Duration::from_secs(5);

fn epoch() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn have(tool: &str) -> bool {
    Command::new(tool)
        .arg("-v")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok, "kill {sig} {pid}");
}

/// Children get SIGTERM when the test process dies, even killed: no replica or balancer is
/// left behind (SIGTERM, not SIGKILL, so that nginx's master takes its workers down).
fn dies_with_test(cmd: &mut Command) -> &mut Command {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        })
    }
}

/// A child process killed (after a SIGCONT, in case it is stopped) if the test ends first.
struct Proc(Option<Child>);

impl Proc {
    fn pid(&self) -> u32 {
        self.0.as_ref().map(Child::id).expect("running")
    }

    /// Waits for the exit; None if it outlives `limit`.
    fn wait(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let child = self.0.as_mut()?;
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Ok(Some(s)) = child.try_wait() {
                self.0 = None;
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = Command::new("kill")
                .args(["-CONT", &c.id().to_string()])
                .status();
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One `usip serve` on fixed ports, so that it comes back where the balancer expects it.
struct Replica {
    grpc: SocketAddr,
    http: SocketAddr,
    model: PathBuf,
    log: PathBuf,
    proc: Proc,
    starts: usize,
}

impl Replica {
    fn new(model: &Path, log: PathBuf) -> Self {
        Self {
            grpc: SocketAddr::from(([127, 0, 0, 1], free_port())),
            http: SocketAddr::from(([127, 0, 0, 1], free_port())),
            model: model.to_path_buf(),
            log,
            proc: Proc(None),
            starts: 0,
        }
    }

    fn start(&mut self) {
        self.starts += 1;
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .expect("replica log");
        let child = dies_with_test(&mut Command::new(env!("CARGO_BIN_EXE_usip")))
            .args(["serve", "--grpc-addr", &self.grpc.to_string()])
            .args(["--http-addr", &self.http.to_string()])
            .arg("--model")
            .arg(&self.model)
            // Two cores shared by three replicas: one compute thread each.
            .args(["--compute-threads", "1", "--drain-timeout-s", "10"])
            .args(["--default-deadline-ms", DEADLINE_MS])
            .env_remove("USIP_API_KEY")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start usip serve");
        self.proc = Proc(Some(child));
    }

    fn wait_ready(&self, limit: Duration) {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let until = Instant::now() + limit;
        while Instant::now() < until {
            let ready = http_ok(self.http, "/health/ready", Duration::from_secs(1));
            if rt.block_on(ready).is_ok() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("replica {} not ready within {limit:?}", self.grpc);
    }
}

fn model_dir(tmp: &Path) -> PathBuf {
    use usip::model::{Fpn, FpnConfig, ModelFiles, Provenance};
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    if shipped.join("manifest.json").is_file() {
        return shipped;
    }
    let config = FpnConfig::tiny();
    let fpn = Fpn::new(&config, &burn::tensor::Device::flex());
    let dir = tmp.join("model");
    ModelFiles::new(&dir)
        .save(&fpn, "lb-test", "0.0.1", &config, Provenance::default())
        .expect("write a random model");
    dir
}

/// The real KITTI scans where the shared data has them, else simulated ones (XYZI .bin each).
fn scan_files(tmp: &Path) -> Vec<PathBuf> {
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&real)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "bin"))
        .collect();
    if found.is_empty() {
        println!("no scans in {}; simulating 6", real.display());
        use usip::sim::sensor::SensorModel;
        use usip::sim::writer::{DatasetSpec, write_dataset};
        let root = tmp.join("sim");
        let spec = DatasetSpec {
            sequences: 1,
            frames: 6,
            seed: 5,
        };
        write_dataset(&root, &spec, &SensorModel::hdl64e(), &|| {}).expect("simulate");
        let mut dirs = vec![root];
        while let Some(d) = dirs.pop() {
            for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    dirs.push(p);
                } else if p.extension().is_some_and(|e| e == "bin") {
                    found.push(p);
                }
            }
        }
    }
    found.sort();
    assert!(!found.is_empty(), "no scans");
    found
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Nginx,
    Haproxy,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Nginx => "nginx",
            Kind::Haproxy => "haproxy",
        }
    }
}

/// Fills the `${NAME}` placeholders of a shipped template; any left over is a test bug.
fn render(template: &Path, vars: &[(String, String)]) -> String {
    let mut text =
        std::fs::read_to_string(template).unwrap_or_else(|e| panic!("{}: {e}", template.display()));
    for (k, v) in vars {
        text = text.replace(&format!("${{{k}}}"), v);
    }
    // Comments may name placeholders (the render instructions); directives must not keep one.
    for line in text.lines().filter(|l| !l.trim_start().starts_with('#')) {
        assert!(!line.contains("${USIP_"), "unrendered: {line}");
    }
    text
}

/// A balancer process, its ports, and what it logged (time received, line).
struct Balancer {
    kind: Kind,
    grpc: SocketAddr,
    http: SocketAddr,
    dir: PathBuf,
    proc: Proc,
    lines: Arc<Mutex<Vec<(f64, String)>>>,
}

impl Balancer {
    fn start(kind: Kind, dir: &Path, replicas: &[Replica]) -> Self {
        std::fs::create_dir_all(dir).unwrap();
        let grpc = SocketAddr::from(([127, 0, 0, 1], free_port()));
        let http = SocketAddr::from(([127, 0, 0, 1], free_port()));
        let mut vars = vec![
            ("USIP_LB_DIR".to_string(), dir.display().to_string()),
            ("USIP_LB_GRPC".into(), grpc.to_string()),
            ("USIP_LB_HTTP".into(), http.to_string()),
        ];
        for (k, r) in replicas.iter().enumerate() {
            vars.push((format!("USIP_GRPC_{}", k + 1), r.grpc.to_string()));
            vars.push((format!("USIP_HTTP_{}", k + 1), r.http.to_string()));
            vars.push((
                format!("USIP_HTTP_PORT_{}", k + 1),
                r.http.port().to_string(),
            ));
        }
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut cmd = match kind {
            Kind::Nginx => {
                let conf = dir.join("nginx.conf");
                let text = render(&root.join("deploy/nginx/usip.conf.template"), &vars);
                std::fs::write(&conf, text).unwrap();
                let mut c = Command::new("nginx");
                c.arg("-p").arg(dir).arg("-e").arg(dir.join("error.log"));
                c.arg("-c").arg(&conf).args(["-g", "daemon off;"]);
                c
            }
            Kind::Haproxy => {
                let conf = dir.join("haproxy.cfg");
                let text = render(&root.join("deploy/haproxy/usip.cfg.template"), &vars);
                std::fs::write(&conf, text).unwrap();
                let mut c = Command::new("haproxy");
                c.arg("-db").arg("-f").arg(&conf);
                c
            }
        };
        let mut child = dies_with_test(&mut cmd)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("start {}: {e}", kind.name()));
        let lines = Arc::new(Mutex::new(Vec::new()));
        for out in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let lines = Arc::clone(&lines);
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push((epoch(), line));
                }
            });
        }
        let b = Self {
            kind,
            grpc,
            http,
            dir: dir.to_path_buf(),
            proc: Proc(Some(child)),
            lines,
        };
        b.wait_up();
        b
    }

    fn wait_up(&self) {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let until = Instant::now() + Duration::from_secs(20);
        while Instant::now() < until {
            let ready = http_ok(self.http, "/health/ready", Duration::from_secs(1));
            if rt.block_on(ready).is_ok() && std::net::TcpStream::connect(self.grpc).is_ok() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!(
            "{} did not come up: {:?}",
            self.kind.name(),
            self.lines.lock().unwrap()
        );
    }

    /// Every attempt the balancer made, from its access log: (start, replica, gRPC or HTTP).
    fn attempts(&self, replicas: &[Replica]) -> Vec<Attempt> {
        match self.kind {
            Kind::Nginx => {
                let log = std::fs::read_to_string(self.dir.join("access.log")).unwrap_or_default();
                log.lines()
                    .flat_map(|l| nginx_attempts(l, replicas))
                    .collect()
            }
            Kind::Haproxy => self
                .lines
                .lock()
                .unwrap()
                .iter()
                .filter_map(|(_, l)| haproxy_attempt(l))
                .collect(),
        }
    }

    /// When HAProxy logged replica `k` DOWN in the gRPC or the HTTP backend, after `since`.
    fn marked_down(&self, k: usize, grpc: bool, since: f64) -> Option<f64> {
        let needle = format!(
            "Server usip_{}/r{} is DOWN",
            if grpc { "grpc" } else { "http" },
            k + 1
        );
        self.lines
            .lock()
            .unwrap()
            .iter()
            .find(|(t, l)| *t >= since && l.contains(&needle))
            .map(|(t, _)| *t)
    }
}

impl Drop for Balancer {
    fn drop(&mut self) {
        // SIGTERM, not SIGKILL: nginx's master takes its workers down with it only then.
        if self.proc.0.is_some() {
            signal(self.proc.pid(), "-TERM");
            if self.proc.wait(Duration::from_secs(5)).is_none() {
                signal(self.proc.pid(), "-KILL");
                self.proc.wait(Duration::from_secs(5));
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Attempt {
    start: f64,
    replica: usize,
    grpc: bool,
}

/// `$msec $request_time $status "$upstream_addr" "$upstream_status" "$upstream_response_time" ...`:
/// one attempt per upstream tried, each starting when the one before it ended.
fn nginx_attempts(line: &str, replicas: &[Replica]) -> Vec<Attempt> {
    let parts: Vec<&str> = line.split('"').collect();
    if parts.len() < 7 {
        return Vec::new();
    }
    let head: Vec<f64> = parts[0]
        .split_whitespace()
        .take(2)
        .filter_map(|s| s.parse().ok())
        .collect();
    let [msec, took] = head[..] else {
        return Vec::new();
    };
    let grpc = parts[6].contains("/usip.v1.") || parts[6].contains("/grpc.");
    let times: Vec<f64> = parts[5]
        .split([',', ':'])
        .map(|s| s.trim().parse().unwrap_or(0.0))
        .collect();
    let mut start = msec - took;
    let mut out = Vec::new();
    let addrs: Vec<&str> = parts[1].split(", ").collect();
    for (i, addr) in addrs.iter().enumerate() {
        let addr = addr.trim();
        if let Some(k) = replicas
            .iter()
            .position(|r| r.grpc.to_string() == addr || r.http.to_string() == addr)
        {
            out.push(Attempt {
                start,
                replica: k,
                grpc,
            });
        }
        start += times.get(i).copied().unwrap_or(0.0);
    }
    out
}

/// `%Ts.%ms %Ta %b/%s ...`: the accept time and the server the request or stream went to.
fn haproxy_attempt(line: &str) -> Option<Attempt> {
    let mut f = line.split_whitespace();
    let start: f64 = f.next()?.parse().ok()?;
    let _active = f.next()?;
    let (backend, server) = f.next()?.split_once('/')?;
    let replica = server
        .strip_prefix('r')?
        .parse::<usize>()
        .ok()?
        .checked_sub(1)?;
    Some(Attempt {
        start,
        replica,
        grpc: backend == "usip_grpc",
    })
}

/// What the client saw.
#[derive(Default)]
struct Tally {
    issued: AtomicU64,
    /// Refused with a retryable answer (UNAVAILABLE, shed with pushback, 429, 502-504) and sent again.
    retried: AtomicU64,
    /// Unanswered when their stream broke or ended: resent on a new stream.
    resumed: AtomicU64,
    answers: Mutex<HashMap<String, u32>>,
    failed: Mutex<Vec<(String, String)>>,
    /// Status codes and errors seen, by name.
    seen: Mutex<HashMap<String, u64>>,
    /// (completed at, latency from the first try, gRPC or HTTP)
    samples: Mutex<Vec<(f64, f64, bool)>>,
    /// (latency, id, why each earlier try did not do) of answers slower than 2 s.
    slow: Mutex<Vec<(f64, String, Vec<String>)>>,
}

impl Tally {
    /// Counts a kind of trouble: `what` up to its first colon (the detail is in the history).
    fn saw(&self, what: String) {
        let kind = what.split(": ").next().unwrap_or_default().to_string();
        *self.seen.lock().unwrap().entry(kind).or_default() += 1;
    }

    fn answer(&self, id: &str, issued: Instant, grpc: bool, history: &[String]) {
        *self
            .answers
            .lock()
            .unwrap()
            .entry(id.to_string())
            .or_default() += 1;
        let latency = issued.elapsed().as_secs_f64();
        if latency > 2.0 {
            let slow = (latency, id.to_string(), history.to_vec());
            self.slow.lock().unwrap().push(slow);
        }
        self.samples.lock().unwrap().push((epoch(), latency, grpc));
    }

    fn fail(&self, id: &str, why: String) {
        self.failed.lock().unwrap().push((id.to_string(), why));
    }
}

struct Req {
    id: String,
    scan: usize,
    attempts: u32,
    issued: Instant,
    not_before: Instant,
    /// Why each try before this one did not do, at what time since the first.
    history: Vec<String>,
}

/// What the load shares.
struct Load {
    /// Shared, so that each send copies no 2 MB buffer.
    scans: Vec<Bytes>,
    tally: Tally,
    stop: AtomicBool,
    backoff: Backoff,
    /// Scans in flight on one stream.
    window: usize,
    /// A new request on each stream this often (a sensor's rate), or as fast as answered.
    pace: Option<Duration>,
}

impl Load {
    /// Puts a request back to be sent again no sooner than `wait` (and its backoff), or fails it.
    fn again(&self, pending: &mut VecDeque<Req>, mut r: Req, wait: Duration, why: &str) {
        // Shedding with pushback is the server pacing the client, not a failed try.
        if wait.is_zero() {
            r.attempts += 1;
        }
        let at = r.issued.elapsed().as_secs_f64();
        r.history.push(format!("{at:.2} s {why}"));
        if r.attempts >= MAX_ATTEMPTS || r.issued.elapsed() > REQUEST_BUDGET {
            self.tally.fail(
                &r.id,
                format!("{why} (after {} tries, {at:.0} s)", r.history.len()),
            );
            return;
        }
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(r.attempts as u64 ^ r.scan as u64);
        let backoff = self.backoff.delay(r.attempts.saturating_sub(1), &mut rng);
        r.not_before = Instant::now() + wait.max(backoff);
        pending.push_back(r);
    }
}

/// A retry that is due, else a new request (unless stopping).
/// Where a stream worker is in its sequence of new requests.
struct Issuer {
    worker: usize,
    seq: u64,
    /// With a pace: no new request before this.
    next_new: Instant,
}

fn next_request(load: &Load, pending: &mut VecDeque<Req>, issuer: &mut Issuer) -> Option<Req> {
    let now = Instant::now();
    if let Some(i) = pending.iter().position(|r| r.not_before <= now) {
        return pending.remove(i);
    }
    if load.stop.load(Ordering::Relaxed) {
        return None;
    }
    if let Some(every) = load.pace {
        if now < issuer.next_new {
            return None;
        }
        // A fixed rate, as a sensor's: a late request does not push the next ones back.
        issuer.next_new = (issuer.next_new + every).max(now.checked_sub(every).unwrap_or(now));
    }
    issuer.seq += 1;
    let (worker, seq) = (issuer.worker, issuer.seq);
    load.tally.issued.fetch_add(1, Ordering::Relaxed);
    Some(Req {
        id: format!("g{worker}-{seq}"),
        scan: (worker + seq as usize) % load.scans.len(),
        attempts: 0,
        issued: now,
        not_before: now,
        history: Vec::new(),
    })
}

fn message(load: &Load, r: &Req) -> DetectRequest {
    DetectRequest {
        id: r.id.clone(),
        cloud: Some(Cloud {
            layout: Layout::Xyzi as i32,
            data: load.scans[r.scan].clone(),
            ..Default::default()
        }),
        options: Some(DetectOptions {
            keypoint_count: Some(KEYPOINTS),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// One gRPC stream worker: STREAM_LEN scans a stream, `window` in flight; what a broken stream
/// leaves unanswered is resent on the next one (as `usip client` does, src/client/stream.rs).
async fn grpc_worker(load: Arc<Load>, channel: Channel, worker: usize) {
    let mut pending: VecDeque<Req> = VecDeque::new();
    let mut issuer = Issuer {
        worker,
        seq: 0,
        // Spreads the paced workers' first requests over one period.
        next_new: Instant::now() + load.pace.unwrap_or_default() * worker as u32 / 64,
    };
    let mut failures = 0u32;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(worker as u64);
    loop {
        if load.stop.load(Ordering::Relaxed) && pending.is_empty() {
            return;
        }
        let Some(first) = next_request(&load, &mut pending, &mut issuer) else {
            tokio::time::sleep(Duration::from_millis(20)).await;
            continue;
        };
        if session(&load, &channel, first, &mut pending, &mut issuer).await {
            failures = 0;
        } else {
            // Spaces reconnects so that 8 streams do not hammer a balancer with no replica left.
            tokio::time::sleep(load.backoff.delay(failures, &mut rng)).await;
            failures += 1;
        }
    }
}

/// One stream; true if it got any answer.
async fn session(
    load: &Load,
    channel: &Channel,
    first: Req,
    pending: &mut VecDeque<Req>,
    issuer: &mut Issuer,
) -> bool {
    let tally = &load.tally;
    let (tx, rx) = tokio::sync::mpsc::channel::<DetectRequest>(STREAM_LEN);
    let mut in_flight: VecDeque<(Req, Instant)> = VecDeque::new();
    tx.send(message(load, &first)).await.unwrap();
    in_flight.push_back((first, Instant::now()));
    let mut sent = 1;
    let mut client = KeypointDetectorClient::new(channel.clone())
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let call = client.detect_stream(tonic::Request::new(ReceiverStream::new(rx)));
    let mut responses = match tokio::time::timeout(REQUEST_TIMEOUT, call).await {
        Ok(Ok(r)) => r.into_inner(),
        Ok(Err(status)) => {
            tally.saw(format!("open {:?}", status.code()));
            // Refused at the door: the documented policy decides (no pushback, no retry); a
            // call the connection lost before any answer (a GOAWAY race: CANCELLED "connection
            // closed") never reached a replica and is resent, as `usip client` does.
            let lost = is_transport_failure(status.code()).then_some(Duration::ZERO);
            let wait = retry_after(status.code(), pushback(&status)).or(lost);
            for (r, _) in in_flight.drain(..) {
                match wait {
                    Some(w) => {
                        tally.retried.fetch_add(1, Ordering::Relaxed);
                        load.again(pending, r, w, &status.to_string());
                    }
                    None => tally.fail(&r.id, status.to_string()),
                }
            }
            return false;
        }
        Err(_) => {
            tally.saw("open timeout".into());
            for (r, _) in in_flight.drain(..) {
                tally.resumed.fetch_add(1, Ordering::Relaxed);
                load.again(pending, r, Duration::ZERO, "open timed out");
            }
            return false;
        }
    };
    let mut tx = Some(tx);
    let mut progressed = false;
    loop {
        while in_flight.len() < load.window && sent < STREAM_LEN {
            let Some(sender) = tx.as_ref() else { break };
            let Some(r) = next_request(load, pending, issuer) else {
                break;
            };
            if sender.send(message(load, &r)).await.is_err() {
                pending.push_front(r);
                break;
            }
            in_flight.push_back((r, Instant::now()));
            sent += 1;
        }
        if sent >= STREAM_LEN || in_flight.is_empty() {
            // Half-closes: the server ends the stream once the last answer is out.
            tx = None;
        }
        let deadline = match in_flight.front() {
            Some((_, sent_at)) => tokio::time::Instant::from_std(*sent_at + REQUEST_TIMEOUT),
            None => tokio::time::Instant::now() + Duration::from_secs(2),
        };
        let cut =
            |why: String, in_flight: &mut VecDeque<(Req, Instant)>, pending: &mut VecDeque<Req>| {
                tally.saw(why.clone());
                for (r, _) in in_flight.drain(..) {
                    tally.resumed.fetch_add(1, Ordering::Relaxed);
                    load.again(pending, r, Duration::ZERO, &why);
                }
            };
        tokio::select! {
            m = responses.message() => match m {
                Ok(Some(resp)) => {
                    let Some((r, _)) = in_flight.pop_front() else {
                        tally.fail(&resp.id, "an answer nobody asked for".into());
                        continue;
                    };
                    if resp.id != r.id {
                        tally.fail(&r.id, format!("answered out of order by {:?}", resp.id));
                        cut("out of order".into(), &mut in_flight, pending);
                        return progressed;
                    }
                    match &resp.error {
                        Some(e) => {
                            let code = tonic::Code::from(e.code);
                            tally.saw(format!("item {code:?} {}", e.reason));
                            // A shed cloud's reason stands for the pushback it cannot carry.
                            match retry_after(code, item_pushback(&e.reason)) {
                                Some(w) => {
                                    tally.retried.fetch_add(1, Ordering::Relaxed);
                                    load.again(pending, r, w, &e.message);
                                }
                                None => tally.fail(&r.id, format!("{code:?}: {}", e.message)),
                            }
                        }
                        None if resp.keypoints.len() == KEYPOINTS as usize => {
                            progressed = true;
                            tally.answer(&r.id, r.issued, true, &r.history);
                        }
                        None => tally.fail(&r.id, format!("{} keypoints", resp.keypoints.len())),
                    }
                }
                Ok(None) => {
                    if !in_flight.is_empty() {
                        cut("stream ended early".into(), &mut in_flight, pending);
                    }
                    return progressed;
                }
                Err(status) => {
                    let why = format!("stream {:?}: {}", status.code(), status.message());
                    cut(why, &mut in_flight, pending);
                    return progressed;
                }
            },
            _ = tokio::time::sleep_until(deadline) => {
                if in_flight.is_empty() {
                    return progressed;
                }
                cut("no answer in time".into(), &mut in_flight, pending);
                return progressed;
            }
        }
    }
}

/// One HTTP loop: POST /v1/detect of a raw scan, retried by the documented HTTP policy.
async fn http_worker(load: Arc<Load>, client: reqwest::Client, url: String, worker: usize) {
    let tally = &load.tally;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(100 + worker as u64);
    let mut n = 0usize;
    while !load.stop.load(Ordering::Relaxed) {
        n += 1;
        let id = format!("h{worker}-{n}");
        let scan = (worker + n) % load.scans.len();
        tally.issued.fetch_add(1, Ordering::Relaxed);
        let issued = Instant::now();
        let mut attempt = 0u32;
        let mut history = Vec::new();
        loop {
            let sent = client
                .post(&url)
                .header("content-type", "application/octet-stream")
                .body(load.scans[scan].clone())
                .timeout(REQUEST_TIMEOUT)
                .send()
                .await;
            let wait = match sent {
                Ok(resp) if resp.status() == 200 => {
                    let body: serde_json::Value = resp.json().await.unwrap_or_default();
                    let got = body["keypoints"].as_array().map_or(0, Vec::len);
                    if got == KEYPOINTS as usize {
                        tally.answer(&id, issued, false, &history);
                    } else {
                        tally.fail(&id, format!("200 with {got} keypoints"));
                    }
                    break;
                }
                Ok(resp) => {
                    let status = resp.status().as_u16();
                    tally.saw(format!("http {status}"));
                    let at = issued.elapsed().as_secs_f64();
                    history.push(format!("{at:.2} s http {status}"));
                    let after = resp
                        .headers()
                        .get("retry-after")
                        .and_then(|v| v.to_str().ok())
                        .map(str::to_string);
                    match http_retry_after(status, after.as_deref()) {
                        Some(w) => w,
                        None => {
                            let text = resp.text().await.unwrap_or_default();
                            tally.fail(&id, format!("{status}: {text}"));
                            break;
                        }
                    }
                }
                // A reset or a timeout: detection is idempotent, so it is simply sent again.
                Err(e) => {
                    let kind = if e.is_timeout() { "timeout" } else { "error" };
                    tally.saw(format!("http {kind}"));
                    let at = issued.elapsed().as_secs_f64();
                    history.push(format!("{at:.2} s http {kind}: {e}"));
                    Duration::ZERO
                }
            };
            attempt += 1;
            tally.retried.fetch_add(1, Ordering::Relaxed);
            if attempt >= MAX_ATTEMPTS || issued.elapsed() > REQUEST_BUDGET {
                tally.fail(&id, format!("after {MAX_ATTEMPTS} tries"));
                break;
            }
            tokio::time::sleep(wait.max(load.backoff.delay(attempt - 1, &mut rng))).await;
        }
    }
}

/// Scans of each `usip client` job.
const CLIENT_SCANS: usize = 24;

/// `usip client` through the balancer's gRPC port, as one endpoint.
struct UsipClient {
    proc: Proc,
    summary: PathBuf,
}

impl UsipClient {
    fn start(tmp: &Path, lb: &Balancer, files: &[PathBuf], n: usize) -> Self {
        let dir = tmp.join(format!("client-{}-{n}", lb.kind.name()));
        let scans = dir.join("scans");
        std::fs::create_dir_all(&scans).unwrap();
        // Distinct names for the same few scans: one result file each.
        let inputs: Vec<PathBuf> = (0..CLIENT_SCANS)
            .map(|i| {
                let link = scans.join(format!("s{i:03}.bin"));
                std::os::unix::fs::symlink(&files[i % files.len()], &link).unwrap();
                link
            })
            .collect();
        let summary = dir.join("summary.json");
        let child = dies_with_test(&mut Command::new(env!("CARGO_BIN_EXE_usip")))
            .args(["client", "--server", &lb.grpc.to_string()])
            .arg("--out")
            .arg(dir.join("out"))
            .args(["--keypoints", &KEYPOINTS.to_string()])
            .args(["--concurrency", "2", "--window", "2", "--quiet"])
            .args(["--backoff-ms", "50", "--backoff-max-ms", "1000"])
            .args(["--timeout-s", "20", "--retries", "10"])
            .arg("--summary")
            .arg(&summary)
            .args(&inputs)
            .env_remove("JOB_COMPLETION_INDEX")
            .env_remove("USIP_API_KEY")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start usip client");
        Self {
            proc: Proc(Some(child)),
            summary,
        }
    }

    fn finish(mut self) -> serde_json::Value {
        let status = self.proc.wait(Duration::from_secs(120));
        assert!(status.is_some(), "usip client did not finish");
        serde_json::from_slice(&std::fs::read(&self.summary).expect("client summary"))
            .expect("summary JSON")
    }
}

#[derive(Debug, Clone, Copy)]
enum Event {
    /// Every replica in turn: SIGTERM, drain, exit, start, ready.
    RollingRestart,
    Kill(usize),
    Stop(usize),
}

/// How much load and which events, when.
struct Plan {
    streams: usize,
    /// Scans in flight on each stream.
    window: usize,
    /// Each stream's rate of new requests; None: closed loop.
    pace: Option<Duration>,
    http_loops: usize,
    /// (not before this many seconds from the start, event); 2 s settle after each.
    events: Vec<(f64, Event)>,
    /// Load lasts at least this long.
    seconds: f64,
}

/// A time window the figures are cut by.
struct Window {
    name: String,
    from: f64,
    to: f64,
}

/// What one run through one balancer found.
struct Outcome {
    issued: u64,
    answered_once: u64,
    answered_twice: u64,
    unanswered: u64,
    failed: Vec<(String, String)>,
    retried: u64,
    resumed: u64,
    /// (event, seconds until the balancer last sent a new call to the lost replica, calls it got).
    removal: Vec<String>,
    haproxy_down_after_stop: Vec<Option<f64>>,
    windows: Vec<(String, usize, f64, f64)>,
    /// The slowest answers: (latency, id, why the tries before failed).
    slowest: Vec<(f64, String, Vec<String>)>,
    /// The summaries of the `usip client` jobs run through the balancer during each SIGKILL.
    clients: Vec<serde_json::Value>,
    steady_p99: f64,
    restart_p99: f64,
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn run_through(kind: Kind, tmp: &Path, replicas: &mut [Replica], plan: &Plan) -> Outcome {
    let lb = Balancer::start(kind, &tmp.join(kind.name()), replicas);
    println!(
        "{}: gRPC {} HTTP {} in front of {:?}",
        kind.name(),
        lb.grpc,
        lb.http,
        replicas.iter().map(|r| r.grpc).collect::<Vec<_>>()
    );
    let files = scan_files(tmp);
    let load = Arc::new(Load {
        scans: files
            .iter()
            .map(|f| Bytes::from(std::fs::read(f).unwrap()))
            .collect(),
        tally: Tally::default(),
        stop: AtomicBool::new(false),
        window: plan.window,
        pace: plan.pace,
        backoff: Backoff {
            base: Duration::from_millis(50),
            max: Duration::from_secs(1),
        },
    });
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    // One HTTP/2 connection for every stream, as a real client has: the balancer spreads streams.
    let channel = {
        let _guard = rt.enter();
        Channel::from_shared(format!("http://{}", lb.grpc))
            .unwrap()
            .connect_timeout(Duration::from_secs(2))
            .tcp_nodelay(true)
            .connect_lazy()
    };
    let http = reqwest::Client::builder()
        .pool_max_idle_per_host(plan.http_loops)
        .build()
        .unwrap();
    let url = format!(
        "http://{}/v1/detect?layout=xyzi&keypoints={KEYPOINTS}",
        lb.http
    );
    let t0 = epoch();
    let mut tasks = Vec::new();
    for w in 0..plan.streams {
        tasks.push(rt.spawn(grpc_worker(Arc::clone(&load), channel.clone(), w)));
    }
    for w in 0..plan.http_loops {
        tasks.push(rt.spawn(http_worker(Arc::clone(&load), http.clone(), url.clone(), w)));
    }

    let mut windows: Vec<Window> = Vec::new();
    // (event name, replica, lost from, back at)
    let mut losses: Vec<(String, usize, f64, f64)> = Vec::new();
    let mut stops: Vec<(usize, f64, f64)> = Vec::new();
    let mut clients: Vec<serde_json::Value> = Vec::new();
    let sleep_until = |at: f64| {
        let now = epoch() - t0;
        if at > now {
            std::thread::sleep(Duration::from_secs_f64(at - now));
        }
    };
    let first_event = plan.events.first().map_or(plan.seconds, |e| e.0);
    sleep_until(first_event);
    windows.push(Window {
        name: "steady".into(),
        from: t0 + 1.0,
        to: t0 + first_event,
    });
    for (n, (at, event)) in plan.events.iter().enumerate() {
        sleep_until(*at);
        let from = epoch();
        let name = match event {
            Event::RollingRestart => {
                for (k, r) in replicas.iter_mut().enumerate() {
                    let term = epoch();
                    signal(r.proc.pid(), "-TERM");
                    let status = r.proc.wait(Duration::from_secs(20)).expect("drained exit");
                    assert!(status.success(), "replica {k} after SIGTERM: {status}");
                    let exited = epoch();
                    r.start();
                    r.wait_ready(Duration::from_secs(60));
                    losses.push((
                        format!("restart {n} replica {k} (drained {:.1} s)", exited - term),
                        k,
                        term,
                        exited,
                    ));
                    // As a rollout's minReadySeconds: the balancers take the new replica back
                    // (HAProxy: rise 2 x inter 1 s; nginx: fail_timeout 2 s) before the next goes.
                    std::thread::sleep(Duration::from_millis(2500));
                }
                format!("rolling restart {n}")
            }
            Event::Kill(k) => {
                // The shipped client rides through the kill too, on its own scans.
                let job = UsipClient::start(tmp, &lb, &files, n);
                let r = &mut replicas[*k];
                let killed = epoch();
                r.proc.0.as_mut().unwrap().kill().unwrap();
                r.proc.wait(Duration::from_secs(5));
                std::thread::sleep(Duration::from_secs(3));
                let back = epoch();
                r.start();
                r.wait_ready(Duration::from_secs(60));
                losses.push((format!("SIGKILL {n} replica {k}"), *k, killed, back));
                clients.push(job.finish());
                format!("SIGKILL {n}")
            }
            Event::Stop(k) => {
                let r = &replicas[*k];
                let stopped = epoch();
                signal(r.proc.pid(), "-STOP");
                std::thread::sleep(STOP_FOR);
                let cont = epoch();
                signal(r.proc.pid(), "-CONT");
                losses.push((format!("SIGSTOP {n} replica {k}"), *k, stopped, cont));
                stops.push((*k, stopped, cont));
                format!("SIGSTOP {n}")
            }
        };
        std::thread::sleep(Duration::from_secs(2));
        windows.push(Window {
            name,
            from,
            to: epoch(),
        });
    }
    sleep_until(plan.seconds);
    load.stop.store(true, Ordering::Relaxed);
    // Workers finish what they hold (retries included), then end.
    rt.block_on(async {
        for t in tasks {
            let _ = tokio::time::timeout(Duration::from_secs(60), t).await;
        }
    });
    let t_end = epoch();
    drop(channel);
    rt.shutdown_timeout(Duration::from_secs(2));

    let tally = &load.tally;
    let answers = tally.answers.lock().unwrap();
    let failed = tally.failed.lock().unwrap().clone();
    let issued = tally.issued.load(Ordering::Relaxed);
    let answered_once = answers.values().filter(|n| **n == 1).count() as u64;
    let answered_twice = answers.values().filter(|n| **n > 1).count() as u64;
    let unanswered = issued.saturating_sub(answers.len() as u64 + failed.len() as u64);
    println!(
        "{}: {:.0} s, seen {:?}",
        kind.name(),
        t_end - t0,
        tally.seen.lock().unwrap()
    );

    if kind == Kind::Nginx {
        // What nginx itself complained of, by kind (the upstream failures behind its 502s).
        let log = std::fs::read_to_string(lb.dir.join("error.log")).unwrap_or_default();
        let mut kinds: HashMap<String, u64> = HashMap::new();
        for l in log.lines() {
            let what = l
                .split(") ")
                .nth(1)
                .unwrap_or(l)
                .split(", client")
                .next()
                .unwrap_or(l);
            *kinds.entry(what.to_string()).or_default() += 1;
        }
        println!("nginx error.log: {kinds:?}");
    }
    let attempts = lb.attempts(replicas);
    let mut removal = Vec::new();
    for (name, k, from, to) in &losses {
        for grpc in [true, false] {
            let to_lost: Vec<f64> = attempts
                .iter()
                .filter(|a| a.replica == *k && a.grpc == grpc && a.start >= *from && a.start < *to)
                .map(|a| a.start)
                .collect();
            let last = to_lost.iter().copied().fold(f64::NAN, f64::max);
            removal.push(format!(
                "{name}, {}: {} new calls sent to it in {:.1} s, the last {}",
                if grpc { "gRPC" } else { "HTTP" },
                to_lost.len(),
                to - from,
                if last.is_nan() {
                    "none".to_string()
                } else {
                    format!("{:.2} s after", last - from)
                }
            ));
        }
    }
    let mut haproxy_down_after_stop = Vec::new();
    if kind == Kind::Haproxy {
        for (k, from, to) in &stops {
            for grpc in [true, false] {
                let down = lb.marked_down(*k, grpc, *from).filter(|t| *t < *to + 1.0);
                haproxy_down_after_stop.push(down.map(|t| t - from));
            }
        }
    }

    let samples = tally.samples.lock().unwrap();
    let in_window = |w: &Window| -> Vec<f64> {
        samples
            .iter()
            .filter(|(t, _, _)| *t >= w.from && *t < w.to)
            .map(|s| s.1)
            .collect()
    };
    let figures: Vec<(String, usize, f64, f64)> = windows
        .iter()
        .map(|w| {
            let v = in_window(w);
            (
                w.name.clone(),
                v.len(),
                percentile(v.clone(), 0.5),
                percentile(v, 0.99),
            )
        })
        .collect();
    let steady_p99 = figures[0].3;
    let restarts: Vec<f64> = windows
        .iter()
        .filter(|w| w.name.starts_with("rolling"))
        .flat_map(in_window)
        .collect();
    let restart_p99 = percentile(restarts, 0.99);
    Outcome {
        issued,
        answered_once,
        answered_twice,
        unanswered,
        failed,
        retried: tally.retried.load(Ordering::Relaxed),
        resumed: tally.resumed.load(Ordering::Relaxed),
        removal,
        haproxy_down_after_stop,
        windows: figures,
        slowest: {
            let mut slow = tally.slow.lock().unwrap().clone();
            slow.sort_by(|a, b| b.0.total_cmp(&a.0));
            slow
        },
        clients,
        steady_p99,
        restart_p99,
    }
}

fn report(kind: Kind, o: &Outcome) {
    println!(
        "{}: {} requests: {} answered once, {} answered twice, {} failed, {} unanswered; \
         {} retried after a refusal, {} resent on a new stream",
        kind.name(),
        o.issued,
        o.answered_once,
        o.answered_twice,
        o.failed.len(),
        o.unanswered,
        o.retried,
        o.resumed
    );
    for (name, n, p50, p99) in &o.windows {
        println!(
            "  {name:<20} {n:>5} answers  p50 {:>6.0} ms  p99 {:>6.0} ms",
            p50 * 1e3,
            p99 * 1e3
        );
    }
    println!(
        "  rolling restarts p99 {:.0} ms = {:.2}x the steady p99",
        o.restart_p99 * 1e3,
        o.restart_p99 / o.steady_p99
    );
    for r in &o.removal {
        println!("  {r}");
    }
    if kind == Kind::Haproxy {
        println!(
            "  stopped replica marked DOWN (gRPC, HTTP backends) after {:?} s",
            o.haproxy_down_after_stop
        );
    }
    for c in &o.clients {
        println!(
            "  usip client through it during the SIGKILL: {} done, {} failed, {} retries, {:.1} s",
            c["done"],
            c["failed"],
            c["retries"],
            c["seconds"].as_f64().unwrap_or(0.0)
        );
    }
    for (latency, id, history) in o.slowest.iter().take(4) {
        println!("  slow {id} {latency:.1} s: {}", history.join("; "));
    }
    for (id, why) in o.failed.iter().take(10) {
        println!("  failed {id}: {why}");
    }
}

fn check(kind: Kind, o: &Outcome) {
    assert!(
        o.failed.is_empty(),
        "{}: failed {:?}",
        kind.name(),
        &o.failed[..o.failed.len().min(10)]
    );
    assert_eq!(o.answered_twice, 0, "{}: answered twice", kind.name());
    assert_eq!(o.unanswered, 0, "{}: never answered", kind.name());
    assert_eq!(o.answered_once, o.issued, "{}: exactly once", kind.name());
    // Drains end streams and the SIGKILL cuts them: the resume path must have run.
    assert!(o.resumed > 0, "{}: no stream was ever resumed", kind.name());
    for c in &o.clients {
        assert_eq!(c["done"], CLIENT_SCANS, "{}: usip client {c}", kind.name());
        assert_eq!(c["failed"], 0, "{}: usip client {c}", kind.name());
    }
    for (name, n, _, _) in &o.windows {
        assert!(*n > 0, "{}: nothing answered during {name}", kind.name());
    }
    if kind == Kind::Haproxy {
        // Active checks must find a stopped replica before it resumes (config: inter 1s, fall 2).
        for d in &o.haproxy_down_after_stop {
            assert!(d.is_some(), "HAProxy never marked the stopped replica DOWN");
        }
    }
}

fn balancers_from_env() -> Vec<Kind> {
    let wanted = std::env::var("USIP_LB_BALANCERS").unwrap_or_else(|_| "nginx,haproxy".into());
    let mut kinds = Vec::new();
    for (kind, tool) in [(Kind::Nginx, "nginx"), (Kind::Haproxy, "haproxy")] {
        if !wanted.contains(tool) {
            continue;
        }
        if have(tool) {
            kinds.push(kind);
        } else {
            usip::require::skip(
                tool,
                &format!("{tool} is not installed (apt-get install {tool})"),
            );
        }
    }
    kinds
}

fn run(plan: &Plan) -> Vec<(Kind, Outcome)> {
    let kinds = balancers_from_env();
    if kinds.is_empty() {
        return Vec::new();
    }
    let tmp = tempfile::tempdir().unwrap();
    // nginx workers run as nobody: they must reach their temp directories under it.
    std::fs::set_permissions(
        tmp.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o755),
    )
    .unwrap();
    let model = model_dir(tmp.path());
    let mut replicas: Vec<Replica> = (0..3)
        .map(|k| Replica::new(&model, tmp.path().join(format!("serve{k}.log"))))
        .collect();
    let started = Instant::now();
    for r in replicas.iter_mut() {
        r.start();
    }
    for r in &replicas {
        r.wait_ready(Duration::from_secs(120));
    }
    println!(
        "3 replicas ready in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let mut outcomes = Vec::new();
    for kind in kinds {
        let o = run_through(kind, tmp.path(), &mut replicas, plan);
        report(kind, &o);
        outcomes.push((kind, o));
    }
    for r in replicas.iter_mut() {
        if r.proc.0.is_some() {
            signal(r.proc.pid(), "-TERM");
            r.proc.wait(Duration::from_secs(15));
        }
    }
    outcomes
}

#[test]
fn balancers_carry_restarts_a_kill_and_a_stop_without_failing_a_request() {
    let plan = Plan {
        streams: 8,
        window: 2,
        pace: None,
        http_loops: 2,
        events: vec![
            (5.0, Event::RollingRestart),
            (0.0, Event::Kill(0)),
            (0.0, Event::Stop(1)),
        ],
        seconds: 0.0,
    };
    for (kind, o) in run(&plan) {
        check(kind, &o);
    }
}

/// The full-size run: `USIP_LB_MINUTES` (10) of 64 paced streams and 2 HTTP loops, a rolling restart
/// every minute, a SIGKILL and a SIGSTOP between them; p99 during the restarts within 2x steady.
#[test]
#[ignore]
fn full_size_balancer_soak() {
    let minutes: f64 = std::env::var("USIP_LB_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(10.0);
    let mut events = Vec::new();
    let mut m = 1.0;
    while m < minutes {
        events.push((m * 60.0, Event::RollingRestart));
        if (m - (minutes / 2.0).floor()).abs() < 0.5 {
            events.push((m * 60.0 + 30.0, Event::Kill(0)));
        }
        if (m - (minutes - 2.0).max(1.0)).abs() < 0.5 {
            events.push((m * 60.0 + 30.0, Event::Stop(1)));
        }
        m += 1.0;
    }
    let plan = Plan {
        streams: 64,
        window: 1,
        // Closed loop, 64 streams queue past the replicas' 2.5 s deadline on 2 cores and most
        // traffic is shedding (tried: 45,855 sheds, 285 failed in 4 min); a scan every 3 s a
        // stream (21/s) plus 2 HTTP loops stays below the 38-53 scans/s of the CI run, as a
        // fleet sized by deploy/README.md would.
        pace: Some(Duration::from_secs(3)),
        http_loops: 2,
        events,
        seconds: minutes * 60.0,
    };
    for (kind, o) in run(&plan) {
        check(kind, &o);
        assert!(
            o.restart_p99 <= 2.0 * o.steady_p99,
            "{}: p99 during restarts {:.0} ms, steady {:.0} ms",
            kind.name(),
            o.restart_p99 * 1e3,
            o.steady_p99 * 1e3
        );
    }
}
