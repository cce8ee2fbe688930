//! Fault test of the deployment story on one machine: three `usip serve` replicas, `usip client`
//! over all three on a simulated sequence; mid-run one replica is killed (SIGKILL) and another
//! drained (SIGTERM). Every scan must come out exactly once, and the load must have been spread.

use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use usip::client::output::StoredResult;
use usip::client::probe::http_ok;
use usip::model::{Fpn, FpnConfig, ModelFiles, Provenance};
use usip::sim::sensor::SensorModel;
use usip::sim::writer::{DatasetSpec, write_dataset};

const SCANS: usize = 300;
const KEYPOINTS: usize = 32;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A child process that is killed if the test fails before it ends.
struct Proc(Option<Child>);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

struct Replica {
    grpc: SocketAddr,
    http: SocketAddr,
    proc: Proc,
}

impl Replica {
    fn start(model: &Path, log: &Path) -> Self {
        let grpc = SocketAddr::from(([127, 0, 0, 1], free_port()));
        let http = SocketAddr::from(([127, 0, 0, 1], free_port()));
        let child = Command::new(env!("CARGO_BIN_EXE_usip"))
            .args(["serve", "--grpc-addr", &grpc.to_string()])
            .args(["--http-addr", &http.to_string()])
            .arg("--model")
            .arg(model)
            // Two cores shared by three replicas: one compute thread each.
            .args(["--compute-threads", "1", "--drain-timeout-s", "10"])
            .env_remove("USIP_API_KEY")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).expect("log file"))
            .spawn()
            .expect("start usip serve");
        Self {
            grpc,
            http,
            proc: Proc(Some(child)),
        }
    }

    fn pid(&self) -> u32 {
        self.proc.0.as_ref().map(Child::id).unwrap_or(0)
    }

    fn wait(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let child = self.proc.0.as_mut()?;
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Ok(Some(s)) = child.try_wait() {
                self.proc.0 = None;
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn wait_ready(r: &Replica, limit: Duration) {
    let rt = runtime();
    let until = Instant::now() + limit;
    while Instant::now() < until {
        if rt
            .block_on(http_ok(r.http, "/health/ready", Duration::from_secs(1)))
            .is_ok()
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("replica {} not ready within {limit:?}", r.grpc);
}

/// GET /metrics as text.
fn metrics(http: SocketAddr) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(http).expect("connect for /metrics");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: {http}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut body = String::new();
    let _ = s.read_to_string(&mut body);
    body
}

/// Streamed scans a replica answered successfully, from its request-duration histogram.
fn stream_ok(metrics: &str) -> u64 {
    metrics
        .lines()
        .filter(|l| l.starts_with("usip_request_duration_seconds_count{"))
        .filter(|l| {
            l.contains("method=\"DetectStream\"") && l.to_ascii_lowercase().contains("code=\"ok\"")
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum::<f64>() as u64
}

fn results(out: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut dirs = vec![out.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else {
                found.push(p);
            }
        }
    }
    found
}

fn model_dir(tmp: &Path) -> PathBuf {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    if shipped.join("manifest.json").is_file() {
        return shipped;
    }
    let config = FpnConfig::tiny();
    let fpn = Fpn::new(&config, &burn::tensor::Device::flex());
    let dir = tmp.join("model");
    ModelFiles::new(&dir)
        .save(&fpn, "fault-test", "0.0.1", &config, Provenance::default())
        .expect("write a random model");
    dir
}

fn kill_term(pid: u32) {
    let ok = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok, "kill -TERM {pid}");
}

#[test]
fn client_survives_a_killed_and_a_drained_replica() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    let t = Instant::now();
    // Reduced scans (a quarter of KITTI's firings) keep the run short.
    let sensor = SensorModel::hdl64e().with_azimuths(500);
    let spec = DatasetSpec {
        sequences: 1,
        frames: SCANS,
        seed: 11,
    };
    write_dataset(&data, &spec, &sensor, &|| {}).expect("simulate scans");
    println!(
        "simulated {SCANS} scans in {:.1} s",
        t.elapsed().as_secs_f64()
    );

    let model = model_dir(tmp.path());
    let mut replicas: Vec<Replica> = (0..3)
        .map(|k| Replica::start(&model, &tmp.path().join(format!("serve{k}.log"))))
        .collect();
    for r in &replicas {
        wait_ready(r, Duration::from_secs(120));
    }

    let out = tmp.path().join("out");
    let summary_path = tmp.path().join("summary.json");
    let servers: Vec<String> = replicas.iter().map(|r| r.grpc.to_string()).collect();
    let client_cmd = |summary: &Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_usip"));
        c.args(["client", "--server", &servers.join(",")])
            .arg("--kitti")
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .args(["--keypoints", &KEYPOINTS.to_string()])
            .args(["--concurrency", "6", "--window", "2", "--quiet"])
            .args(["--backoff-ms", "50", "--backoff-max-ms", "1000"])
            .args(["--timeout-s", "60", "--retries", "10"])
            .arg("--summary")
            .arg(summary)
            .env_remove("JOB_COMPLETION_INDEX")
            .env_remove("USIP_API_KEY")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        c
    };
    let t = Instant::now();
    let mut client = Proc(Some(
        client_cmd(&summary_path).spawn().expect("start client"),
    ));

    let wait_for = |n: usize| {
        let until = Instant::now() + Duration::from_secs(300);
        while results(&out).len() < n {
            assert!(Instant::now() < until, "stalled below {n} results");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // A quarter in: SIGKILL replica 0 (no drain; its in-flight scans are lost to the client).
    wait_for(SCANS / 4);
    let before_kill = stream_ok(&metrics(replicas[0].http));
    replicas[0].proc.0.as_mut().unwrap().kill().unwrap();
    replicas[0].wait(Duration::from_secs(5));
    // Half way: SIGTERM replica 1, which must drain and exit 0.
    wait_for(SCANS / 2);
    let before_term = stream_ok(&metrics(replicas[1].http));
    kill_term(replicas[1].pid());
    let drained = replicas[1]
        .wait(Duration::from_secs(30))
        .expect("drained replica exits");
    assert!(drained.success(), "SIGTERM exit status {drained}");

    let child = client.0.take().unwrap();
    let output = child.wait_with_output().expect("client runs");
    let seconds = t.elapsed().as_secs_f64();
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!(
        "client ({seconds:.1} s):\n{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(output.status.success(), "client failed: {}", output.status);
    let survivor = stream_ok(&metrics(replicas[2].http));

    // Exactly once: one result per scan, each whole, for the right scan, with the asked count.
    let files = results(&out);
    assert_eq!(files.len(), SCANS, "one result a scan, no temporaries left");
    for f in &files {
        let r: StoredResult = serde_json::from_slice(&std::fs::read(f).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let name = f.strip_prefix(&out).unwrap().with_extension("");
        assert_eq!(Path::new(&r.id), name);
        assert_eq!(r.keypoints.len(), KEYPOINTS, "{}", f.display());
        assert!(r.keypoints.windows(2).all(|w| w[0].sigma <= w[1].sigma));
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&summary_path).unwrap()).unwrap();
    assert_eq!(summary["done"], SCANS, "each scan written once");
    assert_eq!(summary["failed"], 0);
    assert!(
        summary["retries"].as_u64().unwrap() > 0,
        "the kill cost in-flight scans"
    );
    let endpoint_ok = |k: usize| -> u64 {
        summary["endpoints"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["address"] == replicas[k].grpc.to_string())
            .and_then(|e| e["ok"].as_u64())
            .unwrap()
    };
    let per: Vec<u64> = (0..3).map(endpoint_ok).collect();
    println!(
        "client per replica {per:?}; server metrics: killed {before_kill} before the kill, \
         drained {before_term} before SIGTERM, survivor {survivor}"
    );
    assert_eq!(per.iter().sum::<u64>(), SCANS as u64);
    // Spread: every replica carried a real share while it was up (round robin over 6 streams).
    for (k, n) in per.iter().enumerate() {
        assert!(*n as usize >= SCANS / 20, "replica {k} served only {n}");
    }
    // The servers' own counts agree with the client's (a replica counts no more than it answered
    // for the killed one, whose last answers may not have arrived).
    assert!(
        before_kill > 0 && before_kill <= per[0] + 12,
        "{before_kill} vs {}",
        per[0]
    );
    assert!(before_term > 0 && before_term <= per[1]);
    assert_eq!(survivor, per[2]);

    // Resumable: a second run finds every result and does nothing.
    let again = client_cmd(&tmp.path().join("again.json"))
        .output()
        .expect("client reruns");
    assert!(again.status.success());
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("again.json")).unwrap()).unwrap();
    assert_eq!(again["skipped"], SCANS);
    assert_eq!(again["done"], 0);
}
