//! Clients outside Rust: a Python grpcio client with stubs generated from `proto/` at test time,
//! and `curl` posting a `.bin`; both must get the keypoints the Rust client gets.

use std::path::{Path, PathBuf};
use std::process::Command;

use usip::detect::DetectOptions;
use usip::serve::json;
use usip::serve::proto as pb;

use super::checks::{Kp, assert_same, from_json, from_pb};
use super::harness::{ServerProcess, repo};
use super::scans::{self, request};
use super::transports::query;

const KEYPOINTS: usize = 32;

/// Scan i goes with seed i, as `tests/python/stream_client.py` sends it.
fn options(i: usize) -> DetectOptions {
    DetectOptions {
        keypoint_count: KEYPOINTS,
        seed: i as u64,
        ..DetectOptions::default()
    }
}

/// `USIP_PYTHON` or `python3`, when it has grpcio, grpcio-tools and grpcio-health-checking.
fn python() -> Result<String, String> {
    let python = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = Command::new(&python)
        .args([
            "-c",
            "import grpc, grpc_tools.protoc, grpc_health.v1.health_pb2",
        ])
        .output()
        .map_err(|e| format!("{python} does not run: {e}"))?;
    if probe.status.success() {
        Ok(python)
    } else {
        Err(format!(
            "{python} lacks grpcio, grpcio-tools or grpcio-health-checking (pip install -r .ci/requirements.txt): {}",
            String::from_utf8_lossy(&probe.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ))
    }
}

fn curl_available() -> bool {
    Command::new("curl")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

fn python_client(
    python: &str,
    server: &ServerProcess,
    files: &[PathBuf],
) -> Vec<(String, Vec<Kp>)> {
    let out = Command::new(python)
        .arg(repo().join("tests/python/stream_client.py"))
        .arg("--target")
        .arg(server.grpc_addr.to_string())
        .arg("--proto")
        .arg(repo().join("proto"))
        .arg("--keypoints")
        .arg(KEYPOINTS.to_string())
        .args(files)
        .output()
        .expect("the Python client runs");
    assert!(
        out.status.success(),
        "Python client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("the Python client prints JSON");
    assert_eq!(summary["health"], "SERVING", "{summary}");
    assert_eq!(summary["model"]["name"], "usip-kitti-sim");
    summary["responses"]
        .as_array()
        .expect("responses")
        .iter()
        .map(|r| {
            assert!(r["error"].is_null(), "{r}");
            let kps = r["keypoints"]
                .as_array()
                .unwrap()
                .iter()
                .map(|k| std::array::from_fn(|j| k[j].as_f64().unwrap() as f32))
                .collect();
            (r["id"].as_str().unwrap().to_string(), kps)
        })
        .collect()
}

fn curl_detect(server: &ServerProcess, file: &Path, o: &DetectOptions) -> Vec<Kp> {
    let out = Command::new("curl")
        .args([
            "--silent",
            "--show-error",
            "--fail-with-body",
            "--max-time",
            "120",
        ])
        .args([
            "-H",
            "content-type: application/octet-stream",
            "--data-binary",
        ])
        .arg(format!("@{}", file.display()))
        .arg(server.http_url(&format!("/v1/detect?{}", query(o))))
        .output()
        .expect("curl runs");
    assert!(
        out.status.success(),
        "curl failed: {} {}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    let body: json::DetectResponse =
        serde_json::from_slice(&out.stdout).expect("curl gets a DetectResponse");
    from_json(&body.keypoints)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_grpcio_and_curl_get_the_rust_clients_keypoints() {
    let python = python();
    let curl = curl_available();
    if let Err(why) = &python {
        usip::require::skip("grpcio", &format!("the Python client: {why}"));
    }
    if !curl {
        usip::require::skip("curl", "no curl on PATH");
    }
    if python.is_err() && !curl {
        return;
    }
    let seq = scans::simulated(3);
    let dir = tempfile::tempdir().unwrap();
    let files = seq.write_bins(dir.path());
    let server = ServerProcess::start(&[]).await;
    let reference: Vec<Vec<Kp>> = server
        .client()
        .await
        .detect_batch(pb::DetectBatchRequest {
            requests: seq
                .scans
                .iter()
                .enumerate()
                .map(|(i, s)| request(&s.id, s, &options(i)))
                .collect(),
            ..Default::default()
        })
        .await
        .expect("DetectBatch succeeds")
        .into_inner()
        .results
        .iter()
        .map(|r| from_pb(&r.keypoints))
        .collect();
    assert!(reference.iter().all(|r| r.len() == KEYPOINTS));
    if let Ok(python) = &python {
        let got = python_client(python, &server, &files);
        assert_eq!(got.len(), files.len(), "one response per scan");
        for ((id, kps), (s, want)) in got.iter().zip(seq.scans.iter().zip(&reference)) {
            assert_eq!(id, &s.id, "in order, echoing ids");
            assert_same(&format!("{id}: Python vs Rust client"), kps, want);
        }
        println!(
            "Python grpcio client: {} scans streamed, keypoints match",
            got.len()
        );
    }
    if curl {
        for (i, (f, want)) in files.iter().zip(&reference).enumerate() {
            let got = curl_detect(&server, f, &options(i));
            assert_same(&format!("{}: curl vs Rust client", f.display()), &got, want);
        }
        println!("curl: {} .bin files posted, keypoints match", files.len());
    }
}

/// Like grpcurl 1.8: no .proto, only v1alpha server reflection, then a dynamically built call.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reflection_only_client_like_grpcurl_discovers_and_calls_detect() {
    let python = match python() {
        Ok(p) => p,
        Err(why) => return usip::require::skip("grpcio", &format!("the reflection client: {why}")),
    };
    let probe = Command::new(&python)
        .args([
            "-c",
            "import grpc_reflection.v1alpha.proto_reflection_descriptor_database",
        ])
        .output()
        .expect("python runs");
    if !probe.status.success() {
        return usip::require::skip(
            "grpcio",
            &format!("the reflection client: {python} lacks grpcio-reflection"),
        );
    }
    let seq = scans::simulated(2);
    let dir = tempfile::tempdir().unwrap();
    let files = seq.write_bins(dir.path());
    let server = ServerProcess::start(&[]).await;
    let out = Command::new(&python)
        .arg(repo().join("tests/python/reflection_client.py"))
        .arg("--target")
        .arg(server.grpc_addr.to_string())
        .arg("--keypoints")
        .arg(KEYPOINTS.to_string())
        .args(&files)
        .output()
        .expect("the reflection client runs");
    assert!(
        out.status.success(),
        "reflection client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("the reflection client prints JSON");
    let services: Vec<&str> = summary["services"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s.as_str())
        .collect();
    for want in ["usip.v1.KeypointDetector", "grpc.health.v1.Health"] {
        assert!(services.contains(&want), "{want} not listed: {services:?}");
    }
    assert_eq!(summary["request_type"], "usip.v1.DetectRequest");
    assert_eq!(
        summary["methods"],
        serde_json::json!([
            "Detect",
            "DetectBatch",
            "DetectStream",
            "GetModel",
            "ListModels",
            "Register",
            "RegisterFeatures",
            "RegisterCandidates",
            "RegisterStream"
        ])
    );
    let mut client = server.client().await;
    let responses = summary["responses"].as_array().unwrap();
    assert_eq!(responses.len(), files.len());
    for (i, (r, s)) in responses.iter().zip(&seq.scans).enumerate() {
        assert_eq!(r["id"], s.id.as_str());
        let got: Vec<Kp> = r["keypoints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| std::array::from_fn(|j| k[j].as_f64().unwrap() as f32))
            .collect();
        let want = client
            .detect(request(&s.id, s, &options(i)))
            .await
            .expect("Detect succeeds")
            .into_inner();
        assert_same(
            &format!("{}: reflection client vs Rust client", s.id),
            &got,
            &from_pb(&want.keypoints),
        );
    }
    println!(
        "reflection-only client: {} services listed, {} scans detected, keypoints match",
        services.len(),
        responses.len()
    );
}
