//! The short, CI-sized versions of `usip soak` and `usip overload` against the real server
//! binary over loopback. A separate test binary, so its minute of full load does not run beside
//! the integration suite's tests. It checks what must hold on any machine: every request answered
//! exactly once, nothing but explicit shedding refused, descriptors and memory flat, throughput
//! back after the burst. The timing figures (shed p99, recovery seconds) are printed; the
//! documented 10-minute commands in docs/hardening.md hold them to their targets.

#[allow(dead_code)]
#[path = "integration/harness.rs"]
mod harness;
#[allow(dead_code)]
#[path = "integration/scans.rs"]
mod scans;

use std::path::Path;
use std::process::Command;

use harness::ServerProcess;
use serde_json::Value;

/// Runs a `usip` load command to the end; returns its JSON report. Its verdict is checked here.
fn run_load(server: &ServerProcess, command: &str, args: &[&str], json: &Path) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_usip"))
        .arg(command)
        .args(["--grpc", &server.grpc_url()])
        .args(["--http", server.http_url("").trim_end_matches('/')])
        .args(["--server-pid", &server.pid().to_string()])
        .args(["--json", json.to_str().unwrap()])
        .args(args)
        .output()
        .expect("run the usip load command");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!(
        "usip {command}:\n{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = std::fs::read_to_string(json).unwrap_or_else(|e| {
        panic!(
            "usip {command} wrote no report ({e}); server log:\n{}",
            server.output()
        )
    });
    serde_json::from_str(&report).expect("a JSON report")
}

fn count(v: &Value, path: &str) -> u64 {
    v.pointer(path)
        .and_then(Value::as_u64)
        .unwrap_or_else(|| panic!("{path} missing in {v}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_short_soak_and_a_4x_burst_answer_every_request_and_leak_nothing() {
    let dir = tempfile::tempdir().unwrap();
    scans::simulated(4).write_bins(dir.path());
    let scans_dir = dir.path().to_str().unwrap().to_string();
    // 16 admission slots against 64 streams plus HTTP: shedding is part of the run.
    let mut server = ServerProcess::start(&["--max-concurrent", "16"]).await;

    let soak = tokio::task::block_in_place(|| {
        run_load(
            &server,
            "soak",
            &[
                "--scans",
                &scans_dir,
                "--streams",
                "64",
                "--connections",
                "8",
                "--http-concurrency",
                "4",
                "--duration-s",
                "40",
                "--warmup-s",
                "15",
                // wide enough for a shared CI machine; a leak of one 2 MB scan a request is far past it
                "--max-rss-growth-mib",
                "128",
            ],
            &dir.path().join("soak.json"),
        )
    });
    assert_eq!(
        count(&soak, "/all/errors"),
        0,
        "{}",
        soak["after_warmup"]["first_error"]
    );
    assert_eq!(count(&soak, "/all/deadline"), 0);
    assert!(count(&soak, "/after_warmup/counts/ok") > 0);
    assert!(
        count(&soak, "/fd_growth") <= 4,
        "descriptors: {}",
        soak["fds_after_warmup"]
    );
    let growth = soak["rss_growth_mib"].as_f64().expect("RSS sampled");
    assert!(growth <= 128.0, "RSS grew {growth} MiB after warm-up");
    assert!(
        soak["failures"].as_array().unwrap().is_empty(),
        "{}",
        soak["failures"]
    );

    let overload = tokio::task::block_in_place(|| {
        run_load(
            &server,
            "overload",
            &[
                "--scans",
                &scans_dir,
                "--connections",
                "8",
                "--concurrency",
                "8",
                "--measure-s",
                "6",
                "--burst-s",
                "8",
                "--recover-s",
                "10",
                "--deadline-ms",
                "2000",
                // timing targets are the documented command's; here only that it happens at all
                // (half the rate: a 6 s rate measurement on a shared CI machine drifts by 10-20%)
                "--max-shed-p99-ms",
                "2000",
                "--max-recovery-s",
                "10",
                "--recovered-share",
                "0.5",
            ],
            &dir.path().join("overload.json"),
        )
    });
    let sent = count(&overload, "/burst_sent");
    let b = &overload["burst"]["counts"];
    let answered: u64 = ["ok", "shed", "deadline", "errors"]
        .iter()
        .map(|k| b[k].as_u64().unwrap())
        .sum();
    assert_eq!(
        answered, sent,
        "every burst request gets exactly one answer: {b}"
    );
    assert_eq!(
        count(&overload, "/burst/counts/errors"),
        0,
        "{}",
        overload["burst"]["first_error"]
    );
    assert!(
        count(&overload, "/burst/counts/shed") > 0,
        "a 4x burst must be shed: {b}"
    );
    assert!(
        count(&overload, "/burst/counts/ok") > 0,
        "admitted requests are served: {b}"
    );
    assert_eq!(
        count(&overload, "/burst_ok_late"),
        0,
        "keypoints after the deadline"
    );
    assert!(
        overload["recovery_s"].is_u64(),
        "throughput never came back: {}",
        overload["recovery_ok_per_second"]
    );
    assert!(
        server.running(),
        "the server survived:\n{}",
        server.output()
    );
}
