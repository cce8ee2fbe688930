//! Starts the real `usip serve` binary on free loopback ports, waits for gRPC health, stops it on drop.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use usip::serve::health::SERVICE_NAME;
use usip::serve::proto as pb;
use usip::serve::proto::keypoint_detector_client::KeypointDetectorClient;

/// Longest wait for the server to bind and then report SERVING (a loaded CI machine is slow).
const READY_TIMEOUT: Duration = Duration::from_secs(90);

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Appends each line of `pipe` to `log`; sends the addresses of the "listening" line to `addrs`.
fn capture(
    pipe: impl std::io::Read + Send + 'static,
    log: Arc<Mutex<String>>,
    addrs: Option<mpsc::Sender<(SocketAddr, SocketAddr)>>,
) {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines().map_while(Result::ok) {
            if let (Some(tx), Some(a)) = (&addrs, listening_addrs(&line)) {
                let _ = tx.send(a);
            }
            let mut l = log.lock().unwrap();
            l.push_str(&line);
            l.push('\n');
        }
    });
}

/// Resident memory of process `pid` in KiB (VmRSS of /proc/PID/status).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

/// A running `usip serve` child process; killed on drop, its output (log and stderr) printed when a test fails.
pub struct ServerProcess {
    child: Child,
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    output: Arc<Mutex<String>>,
}

/// The bound addresses from the server's JSON "listening" log line.
fn listening_addrs(line: &str) -> Option<(SocketAddr, SocketAddr)> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    let f = v.get("fields")?;
    if f.get("message")?.as_str()? != "listening" {
        return None;
    }
    let addr = |k: &str| f.get(k)?.as_str()?.parse().ok();
    Some((addr("grpc_addr")?, addr("http_addr")?))
}

impl ServerProcess {
    /// Starts the server with the shipped model on port 0 of loopback (the kernel picks free
    /// ports; the server logs what it bound), plus `extra` flags, and waits until SERVING.
    pub async fn start(extra: &[&str]) -> Self {
        let any = "127.0.0.1:0";
        let mut child = Command::new(env!("CARGO_BIN_EXE_usip"))
            .current_dir(repo())
            .args(["serve", "--model", "models/default", "--log-format", "json"])
            .args(["--grpc-addr", any, "--http-addr", any])
            .args(extra)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn usip serve");
        // the log goes to stdout, panics and early errors to stderr: keep both, in arrival order
        let output = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = mpsc::channel();
        let out = child.stdout.take().expect("piped stdout");
        let err = child.stderr.take().expect("piped stderr");
        capture(out, output.clone(), Some(tx));
        capture(err, output.clone(), None);
        let started = Instant::now();
        let addrs = tokio::task::block_in_place(|| rx.recv_timeout(READY_TIMEOUT));
        let (grpc_addr, http_addr) = match addrs {
            Ok(a) => a,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!(
                    "usip serve did not report its addresses within {READY_TIMEOUT:?}; output:\n{}",
                    output.lock().unwrap()
                );
            }
        };
        let server = Self {
            child,
            grpc_addr,
            http_addr,
            output,
        };
        loop {
            if server.health().await == Some(ServingStatus::Serving as i32) {
                break;
            }
            assert!(
                started.elapsed() < READY_TIMEOUT,
                "usip serve not SERVING within {READY_TIMEOUT:?}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        println!(
            "usip serve (pid {}) ready in {:.2} s on gRPC {grpc_addr}, HTTP {http_addr}",
            server.pid(),
            started.elapsed().as_secs_f64()
        );
        server
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc_addr)
    }

    pub fn http_url(&self, path: &str) -> String {
        format!("http://{}{}", self.http_addr, path)
    }

    pub async fn channel(&self) -> Channel {
        Channel::from_shared(self.grpc_url())
            .unwrap()
            .connect()
            .await
            .expect("gRPC connects")
    }

    pub async fn client(&self) -> KeypointDetectorClient<Channel> {
        KeypointDetectorClient::new(self.channel().await).max_decoding_message_size(64 << 20)
    }
}

/// Sends `requests` over one DetectStream of `client` and returns every answer.
pub async fn stream_all(
    mut client: KeypointDetectorClient<Channel>,
    requests: Vec<pb::DetectRequest>,
) -> Vec<pb::DetectResponse> {
    let mut rx = client
        .detect_stream(tokio_stream::iter(requests))
        .await
        .expect("DetectStream opens")
        .into_inner();
    let mut out = Vec::new();
    while let Some(r) = rx.message().await.expect("stream stays healthy") {
        out.push(r);
    }
    out
}

impl ServerProcess {
    /// The gRPC health status of the detector service, or None when the call fails.
    pub async fn health(&self) -> Option<i32> {
        let channel = Channel::from_shared(self.grpc_url())
            .unwrap()
            .connect()
            .await
            .ok()?;
        HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: SERVICE_NAME.into(),
            })
            .await
            .ok()
            .map(|r| r.into_inner().status)
    }

    /// Resident memory of the server process in KiB.
    pub fn rss_kib(&self) -> Option<u64> {
        rss_kib(self.pid())
    }

    /// Whether the process is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    pub fn output(&self) -> String {
        self.output.lock().unwrap().clone()
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if std::thread::panicking() {
            let log = self.output();
            // The tail is what explains a failure; a long run's access log is not.
            let tail: Vec<&str> = log.lines().rev().take(60).collect();
            eprintln!("--- usip serve output (last {} lines) ---", tail.len());
            for l in tail.iter().rev() {
                eprintln!("{l}");
            }
        }
    }
}
