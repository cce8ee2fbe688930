//! The Python client package (`clients/python`, import name `usip_client`) against the real
//! server: `tests/python/python_client_check.py` drives it over gRPC, HTTP and asyncio with an
//! API key, and its keypoints and pose must be the Rust client's;
//! `tests/python/python_client_streams.py` drives its streaming and multi-cloud calls
//! (detect_stream, register_stream, register_candidates, register_features) on real scans; the
//! package's offline tests (fake servers for the retries) pass; its committed stubs match `proto/`.
//!
//! The package runs from the checkout (`PYTHONPATH=clients/python/src`), so the code under test
//! is the working tree's; its dependencies (grpcio, protobuf, numpy) come from `USIP_PYTHON`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use usip::serve::proto as pb;

use super::harness::{ServerProcess, repo};
use super::scans;

const API_KEY: &str = "python-client-k3y";
/// The options the check script detects with (its KEYPOINTS and SEED).
const KEYPOINTS: u32 = 32;
const SEED: u64 = 7;

fn package_src() -> PathBuf {
    repo().join("clients/python/src")
}

/// A command of `python` with the checkout's package first on the import path.
fn python_command(python: &str) -> Command {
    let mut cmd = Command::new(python);
    let mut path = package_src().into_os_string();
    if let Some(old) = std::env::var_os("PYTHONPATH") {
        path.push(":");
        path.push(old);
    }
    cmd.env("PYTHONPATH", path).current_dir(repo());
    cmd
}

/// `USIP_PYTHON` or `python3`, when it imports `modules` (with the checkout's package on the path).
fn python_with(modules: &str, what: &str) -> Result<String, String> {
    let python = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = python_command(&python)
        .args(["-c", &format!("import {modules}")])
        .output()
        .map_err(|e| format!("{python} does not run: {e}"))?;
    if probe.status.success() {
        Ok(python)
    } else {
        Err(format!(
            "{python} cannot import {modules} ({what}): {}",
            String::from_utf8_lossy(&probe.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ))
    }
}

/// The client's dependencies and the package itself.
fn python_with_client() -> Result<String, String> {
    python_with(
        "grpc, google.protobuf, numpy, usip_client",
        "pip install ./clients/python, or -r .ci/requirements.txt",
    )
}

fn stdout_and_stderr(out: &Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// The scans to send: the first four real KITTI scans, else three simulated ones in `dir`.
fn scan_files(dir: &Path) -> Vec<PathBuf> {
    if let Some(kitti) = scans::kitti_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&kitti)
            .expect("readable KITTI folder")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "bin"))
            .collect();
        files.sort();
        if files.len() >= 2 {
            files.truncate(4);
            return files;
        }
    }
    scans::simulated(3).write_bins(dir)
}

fn with_key<T>(message: T) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.metadata_mut().insert(
        "authorization",
        format!("Bearer {API_KEY}").parse().expect("ASCII metadata"),
    );
    request
}

fn xyzi(file: &Path) -> Option<pb::Cloud> {
    Some(pb::Cloud {
        layout: pb::Layout::Xyzi as i32,
        data: std::fs::read(file).expect("readable scan").into(),
        ..Default::default()
    })
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("an array: {v}"))
        .iter()
        .flat_map(|x| match x.as_array() {
            Some(row) => row.iter().map(|y| y.as_f64().unwrap()).collect(),
            None => vec![x.as_f64().unwrap()],
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_client_detects_and_registers_like_the_rust_client_on_both_transports() {
    let python = match python_with_client() {
        Ok(p) => p,
        Err(why) => {
            return usip::require::skip("usip_client", &format!("the Python client: {why}"));
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let files = scan_files(dir.path());
    let server = ServerProcess::start(&["--api-key", API_KEY]).await;
    let out = python_command(&python)
        .arg(repo().join("tests/python/python_client_check.py"))
        .arg("--grpc")
        .arg(server.grpc_addr.to_string())
        .arg("--http")
        .arg(server.http_addr.to_string())
        .args(["--api-key", API_KEY])
        .arg("--scans")
        .args(&files)
        .output()
        .expect("the Python client check runs");
    let summary = passed_checks(
        &out,
        "client",
        &[
            "model",
            "detect: same keypoints over gRPC and HTTP",
            "detect: descriptors over gRPC and HTTP",
            "detect_many: input order, both transports",
            "detect_many: a bad cloud fails alone",
            "register: two real scans converge, same pose on both transports",
            "errors: UsipError with the server's reason",
            "auth: a wrong API key is UNAUTHENTICATED",
            "async client (grpc.aio, and HTTP in threads)",
        ],
    );
    assert_eq!(summary["model"]["name"], "usip-kitti-sim", "{summary}");
    assert_eq!(summary["scans"], files.len());
    // the script checked each reason; the messages say what was wrong
    for (reason, says) in [
        ("keypoint_count", "keypoint_count"),
        ("empty_cloud", "empty"),
    ] {
        for transport in ["grpc", "http"] {
            let message = summary["errors"][reason][transport].as_str().unwrap_or("");
            assert!(
                message.contains(says),
                "{transport} {reason}: the message {message:?} does not say {says:?}"
            );
        }
    }

    // The Python client's answers are the Rust client's.
    let mut client = server.client().await;
    let want = client
        .detect(with_key(pb::DetectRequest {
            id: "rust".into(),
            cloud: xyzi(&files[0]),
            options: Some(pb::DetectOptions {
                keypoint_count: Some(KEYPOINTS),
                seed: Some(SEED),
                ..Default::default()
            }),
            ..Default::default()
        }))
        .await
        .expect("Detect succeeds")
        .into_inner();
    let detect = &summary["detect"];
    assert_eq!(detect["keypoints"], KEYPOINTS, "{detect}");
    assert_eq!(detect["proposals"], want.proposals, "{detect}");
    let first = &want.keypoints[0];
    let got = f64s(&detect["first"]);
    assert_eq!(
        [got[0] as f32, got[1] as f32, got[2] as f32],
        [first.x, first.y, first.z],
        "the most stable keypoint: Python vs Rust client"
    );
    assert_eq!(detect["first_sigma"].as_f64().unwrap() as f32, first.sigma);

    let reg = client
        .register(with_key(pb::RegisterRequest {
            id: "rust".into(),
            source: xyzi(&files[0]),
            target: xyzi(&files[1]),
            options: None,
            ..Default::default()
        }))
        .await
        .expect("Register succeeds")
        .into_inner();
    assert!(reg.converged, "Rust client: {}", reg.reason);
    for transport in ["grpc", "http"] {
        let r = &summary["register"][transport];
        assert_eq!(r["converged"], true, "{transport}: {r}");
        let t = f64s(&r["transform"]);
        assert_eq!(t.len(), 16);
        let gap = t
            .iter()
            .zip(&reg.transform)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            gap < 1e-6,
            "{transport}: the Python client's pose is {gap} from the Rust client's: {r}"
        );
        assert_eq!(r["inliers"], reg.inliers, "{transport}: {r}");
    }
    println!(
        "Python client: {} checks passed on {} scans ({}), keypoints and pose match the Rust client",
        summary["checks"].as_array().map_or(0, Vec::len),
        files.len(),
        if scans::kitti_dir().is_some() {
            "real KITTI"
        } else {
            "simulated"
        }
    );
}

/// Four consecutive scans and their reference poses: the real KITTI scans with
/// `relative_poses_icp.txt`, else four simulated ones in `dir` without.
fn stream_scans(dir: &Path) -> (Vec<PathBuf>, Option<PathBuf>) {
    if let Some(kitti) = scans::kitti_dir() {
        let files: Vec<PathBuf> = (0..4).map(|i| kitti.join(format!("{i:06}.bin"))).collect();
        if files.iter().all(|f| f.is_file()) {
            return (files, Some(kitti.join("relative_poses_icp.txt")));
        }
    }
    (scans::simulated(4).write_bins(dir), None)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_client_streams_and_registers_many_clouds_over_grpc() {
    let python = match python_with_client() {
        Ok(p) => p,
        Err(why) => {
            return usip::require::skip("usip_client", &format!("the Python client: {why}"));
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let (files, poses) = stream_scans(dir.path());
    let server = ServerProcess::start(&["--api-key", API_KEY]).await;
    let mut cmd = python_command(&python);
    cmd.arg(repo().join("tests/python/python_client_streams.py"))
        .arg("--grpc")
        .arg(server.grpc_addr.to_string())
        .arg("--http")
        .arg(server.http_addr.to_string())
        .args(["--api-key", API_KEY])
        .arg("--scans")
        .args(&files);
    if let Some(poses) = &poses {
        cmd.arg("--poses").arg(poses);
    }
    let out = cmd.output().expect("the Python streams check runs");
    let summary = passed_checks(
        &out,
        "streams",
        &[
            "detect_stream: each answer is detect's, in order",
            "detect_stream: a refused scan in its place, early stop",
            "register_candidates: the true neighbour first",
            "register_features: Register's pose from stored keypoints and descriptors",
            "register_stream: the poses chain the links",
            "http: the four calls are gRPC only",
            "async client: the same answers",
        ],
    );
    // the neighbour (the second scan) at index 3 of noise, scan 3, four points, scan 1, scan 2
    assert_eq!(summary["candidates"]["best"], 3, "{summary}");
    if poses.is_some() {
        let gaps = summary["register_stream"]["reference_gaps"]
            .as_object()
            .expect("gaps");
        assert_eq!(
            gaps.len(),
            3,
            "every pose compared with the reference: {gaps:?}"
        );
    }

    // The stream's answer for the second scan is the Rust client's Detect of it.
    let mut client = server.client().await;
    let want = client
        .detect(with_key(pb::DetectRequest {
            id: "rust".into(),
            cloud: xyzi(&files[1]),
            options: Some(pb::DetectOptions {
                keypoint_count: Some(KEYPOINTS),
                seed: Some(SEED),
                descriptor: pb::Descriptor::Fpfh as i32,
                ..Default::default()
            }),
            ..Default::default()
        }))
        .await
        .expect("Detect succeeds")
        .into_inner();
    let stream = &summary["detect_stream"];
    assert_eq!(stream["proposals"], want.proposals, "{stream}");
    let got = f64s(&stream["first"]);
    let first = &want.keypoints[0];
    assert_eq!(
        [got[0] as f32, got[1] as f32, got[2] as f32],
        [first.x, first.y, first.z],
        "the stream's most stable keypoint: Python vs Rust client"
    );
    assert_eq!(stream["first_sigma"].as_f64().unwrap() as f32, first.sigma);

    // Registration from the stored features is the Rust client's Register without ICP.
    let ransac = client
        .register(with_key(pb::RegisterRequest {
            id: "rust".into(),
            source: xyzi(&files[0]),
            target: xyzi(&files[1]),
            options: Some(pb::RegisterOptions {
                refine: pb::Refine::None as i32,
                ..Default::default()
            }),
            ..Default::default()
        }))
        .await
        .expect("Register succeeds")
        .into_inner();
    let features = &summary["register_features"];
    assert_eq!(features["inliers"], ransac.inliers, "{features}");
    let t = f64s(&features["transform"]);
    let gap = t
        .iter()
        .zip(&ransac.transform)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        gap < 1e-9,
        "stored features: the pose is {gap} from the Rust client's Register (no ICP)"
    );
    println!(
        "Python client streams: {} checks passed on {} scans ({}); candidate scores {}",
        summary["checks"].as_array().map_or(0, Vec::len),
        files.len(),
        if poses.is_some() {
            "real KITTI, reference poses"
        } else {
            "simulated"
        },
        summary["candidates"]["scores"]
    );
}

#[test]
fn the_python_client_offline_tests_pass() {
    let python = match python_with_client() {
        Ok(p) => p,
        Err(why) => return usip::require::skip("usip_client", &format!("its unit tests: {why}")),
    };
    let out = python_command(&python)
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(repo().join("clients/python/tests"))
        .output()
        .expect("python -m unittest runs");
    assert!(
        out.status.success(),
        "clients/python/tests failed: {}",
        stdout_and_stderr(&out)
    );
    // unittest reports on stderr, e.g. "Ran 24 tests in 1.9s" and "OK (skipped=3)"
    let report = String::from_utf8_lossy(&out.stderr);
    let ran = report.lines().find(|l| l.starts_with("Ran ")).unwrap_or("");
    println!(
        "clients/python/tests: {ran}, {}",
        report.lines().last().unwrap_or("")
    );
}

#[test]
fn the_committed_python_stubs_match_the_proto() {
    let python = match python_with("grpc_tools.protoc, google.protobuf", "grpcio-tools") {
        Ok(p) => p,
        Err(why) => return usip::require::skip("grpcio", &format!("the stubs check: {why}")),
    };
    let out = python_command(&python)
        .arg(repo().join("clients/python/tools/stubs.py"))
        .arg("--check")
        .arg("--proto")
        .arg(repo().join("proto"))
        .output()
        .expect("the stubs check runs");
    assert!(
        out.status.success(),
        "clients/python/src/usip_client/_proto is stale; run clients/python/generate.sh: {}",
        stdout_and_stderr(&out)
    );
    print!("{}", String::from_utf8_lossy(&out.stdout));
}

/// The JSON summary a Python check printed, once it passed and ran every check in `wanted`.
fn passed_checks(out: &Output, what: &str, wanted: &[&str]) -> serde_json::Value {
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "the check prints a JSON summary ({e}); {}",
            stdout_and_stderr(out)
        )
    });
    assert!(
        out.status.success() && summary["ok"] == true,
        "the Python {what} check failed: {}; {}",
        summary["failed"],
        stdout_and_stderr(out)
    );
    let names: Vec<&str> = summary["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    for want in wanted {
        assert!(
            names.contains(want),
            "check {want:?} did not run: {names:?}"
        );
    }
    summary
}
