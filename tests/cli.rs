//! The `usip` binary's subcommands, run as a user would.

use std::path::PathBuf;
use std::process::Command;

use burn::tensor::Device;
use usip::cloud::{self, CloudFormat, PointCloud};
use usip::model::{Fpn, FpnConfig, ModelFiles, Provenance};

fn usip() -> Command {
    Command::new(env!("CARGO_BIN_EXE_usip"))
}

/// Fails with the command's stderr unless it exited successfully.
fn assert_succeeded(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A scan-like cloud of `n` points: rings of varying radius over a few height levels.
fn spiral_scan(n: usize) -> PointCloud {
    let pts = (0..n)
        .map(|i| {
            let a = i as f32 * 0.37;
            [
                a.cos() * (5.0 + (i % 17) as f32),
                a.sin() * (5.0 + (i % 13) as f32),
                (i % 11) as f32 * 0.2 - 1.7,
            ]
        })
        .collect();
    PointCloud::new(pts)
}

fn tiny_model(dir: &std::path::Path) -> PathBuf {
    let config = FpnConfig::tiny();
    let device = Device::flex();
    device.seed(3);
    let path = dir.join("model");
    ModelFiles::new(&path)
        .save(
            &Fpn::new(&config, &device),
            "tiny-test",
            "0.0.1",
            &config,
            Provenance::default(),
        )
        .unwrap();
    path
}

#[test]
fn detect_writes_every_format_and_reports_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path());
    let scan = spiral_scan(3000);
    let bin = dir.path().join("scan.bin");
    let pcd = dir.path().join("scan.pcd");
    std::fs::write(&bin, cloud::to_bytes(&scan, CloudFormat::KittiBin)).unwrap();
    std::fs::write(&pcd, cloud::to_bytes(&scan, CloudFormat::Pcd)).unwrap();

    let out = usip()
        .args(["detect", "--keypoints", "16", "--model"])
        .arg(&model)
        .arg(&bin)
        .output()
        .unwrap();
    assert_succeeded(&out);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let kps = json["keypoints"].as_array().unwrap();
    assert_eq!(kps.len(), 16);
    let sigmas: Vec<f64> = kps.iter().map(|k| k["sigma"].as_f64().unwrap()).collect();
    assert!(sigmas.windows(2).all(|w| w[0] <= w[1]));
    // the HTTP API's schema: parses as its response, the file as the id
    let body: usip::serve::json::DetectResponse = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(body.keypoints.len(), 16);
    assert_eq!(body.id.as_deref(), bin.to_str());
    assert_eq!(body.keypoints[0].position.len(), 3);

    // the same cloud as PCD gives the same keypoints
    let out_dir = dir.path().join("out");
    for format in ["json", "csv", "ply"] {
        let st = usip()
            .args(["detect", "--keypoints", "16", "--format", format, "--out"])
            .arg(&out_dir)
            .arg("--model")
            .arg(&model)
            .arg(&pcd)
            .status()
            .unwrap();
        assert!(st.success());
    }
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("scan.keypoints.json")).unwrap())
            .unwrap();
    assert_eq!(again["keypoints"], json["keypoints"]);
    let csv = std::fs::read_to_string(out_dir.join("scan.keypoints.csv")).unwrap();
    assert_eq!(csv.lines().count(), 17);
    let ply = cloud::read(&out_dir.join("scan.keypoints.ply")).unwrap();
    assert_eq!(ply.len(), 16);

    // a truncated file fails with a message naming the problem, and a non-zero exit
    let bad = dir.path().join("bad.bin");
    std::fs::write(&bad, [0u8; 17]).unwrap();
    let out = usip()
        .args(["detect", "--keypoints", "16", "--model"])
        .arg(&model)
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not a multiple of the 16-byte record"),
        "{err}"
    );
    // keypoints above M are refused before any file is read
    let out = usip()
        .args(["detect", "--keypoints", "65", "--model"])
        .arg(&model)
        .arg(&bin)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("keypoint_count must be in 1..=64"));
    // a missing model is a clear error
    let out = usip()
        .args([
            "detect",
            "--keypoints",
            "16",
            "--model",
            "/nonexistent/model",
        ])
        .arg(&bin)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not found"));
}

/// A corrupt or missing model stops `usip serve` before it listens: exit non-zero, a message
/// naming the file, and no port ever opened (so no health check can report SERVING).
#[test]
fn serve_refuses_a_corrupt_or_missing_model_before_listening() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path());
    let weights = model.join("weights.bpk");
    let mut bytes = std::fs::read(&weights).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5a;
    std::fs::write(&weights, bytes).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    for (path, needle) in [
        (model.clone(), "corrupt or truncated"),
        (dir.path().join("absent"), "not found"),
    ] {
        let out = usip()
            .args(["serve", "--grpc-addr", "127.0.0.1:0", "--http-addr"])
            .arg(format!("127.0.0.1:{port}"))
            .arg("--model")
            .arg(&path)
            .output()
            .unwrap();
        assert!(!out.status.success(), "serve started on a bad model");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(needle) && err.contains(&*path.to_string_lossy()),
            "{err}"
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(!stdout.contains("listening"), "{stdout}");
        assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_err());
    }
}

/// `usip bench` of the tiny configuration on a 6,000-point spiral scan, with `extra` options;
/// its stdout, once it has exited successfully.
fn bench_on_spiral(extra: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("scan.bin");
    std::fs::write(
        &bin,
        cloud::to_bytes(&spiral_scan(6000), CloudFormat::KittiBin),
    )
    .unwrap();
    let out = usip()
        .args([
            "bench",
            "--config",
            "tiny",
            "--repeat",
            "1",
            "--keypoints",
            "16",
        ])
        .args(extra)
        .arg("--cloud")
        .arg(&bin)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

#[test]
fn bench_prints_stage_times_and_both_bounds() {
    let text = bench_on_spiral(&["--network-only", "--batch", "2"]);
    for line in [
        "| end to end |",
        "| network (folded CPU path) |",
        "end to end / bound = ",
        "against the factored work",
        "clouds/s batched",
        "per alternation median",
        "Int16 (",
        "within 2 cm of f32's, median",
    ] {
        assert!(text.contains(line), "no {line:?} in\n{text}");
    }
    // the int16 peak beside it, wherever a vector kernel runs the int16 products
    assert!(
        text.contains("int16 peak (") || text.contains("portable kernel"),
        "{text}"
    );
    // the timed detector itself at int16, its quantised layers and check named
    let int16 = bench_on_spiral(&["--network-only", "--batch", "0", "--precision", "int16"]);
    assert!(int16.contains("precision Int16: "), "{int16}");
    assert!(int16.contains("within 2 cm of f32's)"), "{int16}");
    // The header says whether the compute threads were pinned; on and off force it.
    assert!(
        text.contains("threads, each pinned to its own CPU") || text.contains("threads, unpinned"),
        "{text}"
    );
    for (pin, says) in [
        ("on", "threads, each pinned to its own CPU"),
        ("off", "threads, unpinned"),
    ] {
        let forced = bench_on_spiral(&[
            "--network-only",
            "--batch",
            "0",
            "--pin-compute-threads",
            pin,
        ]);
        assert!(
            forced.contains(says),
            "--pin-compute-threads {pin}:\n{forced}"
        );
    }
    // Every ratio printed is a finite positive number.
    for part in text.split("bound = ").skip(1) {
        let v: f64 = part.split('x').next().unwrap().parse().unwrap();
        assert!(v.is_finite() && v > 0.0, "{text}");
    }
}

#[test]
fn bench_pairs_usip_with_open3d_scan_by_scan() {
    let python = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_open3d = Command::new(&python)
        .args(["-c", "import open3d"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_open3d {
        return usip::require::skip(
            "open3d",
            &format!(
                "`{python} -c \"import open3d\"` failed (install open3d-cpu or set USIP_PYTHON)"
            ),
        );
    }
    let text = bench_on_spiral(&["--batch", "0", "--python", &python]);
    // Three rounds (the least) of one scan: three pairs, each ratio finite and positive.
    let paired = text
        .lines()
        .find(|l| l.starts_with("Open3D paired: 3 rounds"))
        .unwrap_or_else(|| panic!("no paired line in\n{text}"));
    let median: f64 = paired
        .split("per pair: median ")
        .nth(1)
        .and_then(|r| r.split('x').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no median ratio in {paired:?}"));
    assert!(median.is_finite() && median > 0.0, "{paired}");
    assert!(text.contains("| Open3D ISS (compute_iss_keypoints, detection only) |"));
    assert!(
        text.contains("usip's stages in the pairs (medians, after Open3D): preprocess "),
        "{text}"
    );
    assert!(
        text.contains("memory after the pairs' 300 ms pause (medians of 8, alternated): reading a 2 MiB buffer"),
        "{text}"
    );
}

/// `usip register --format json` writes the HTTP API's register answer, whole and consistent.
#[test]
fn register_writes_the_http_apis_answer() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-real");
    let (a, b) = (data.join("000000.bin"), data.join("000001.bin"));
    if !a.exists() || !b.exists() {
        println!("skipped: {} holds no KITTI scans", data.display());
        return;
    }
    let out = usip()
        .args(["register", "--format", "json"])
        .arg(&a)
        .arg(&b)
        .output()
        .unwrap();
    assert_succeeded(&out);
    let body: usip::serve::register::RegisterResponseBody =
        serde_json::from_slice(&out.stdout).expect("the HTTP API's register answer");
    assert!(body.registration.converged, "{body:?}");
    assert_eq!(body.inlier_points.len(), body.registration.inliers);
    assert!(body.source_keypoints > 0 && body.target_keypoints > 0);
    assert!(!body.model_version.is_empty());
    // consecutive KITTI scans: about a metre forward, nearly no turn
    let t = &body.registration.transform;
    let moved = (t[0][3].powi(2) + t[1][3].powi(2) + t[2][3].powi(2)).sqrt();
    assert!(moved > 0.3 && moved < 3.0, "{t:?}");
}

/// `usip quantize` writes the model folder's int8.json for its weights; `usip eval --precision
/// int8` refuses a model without one, naming the command that makes it, and runs with one.
#[test]
fn quantize_writes_a_calibration_that_eval_reads() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path());
    let data = dir.path().join("sim");
    let out = usip()
        .args([
            "simulate",
            "--sequences",
            "1",
            "--frames",
            "6",
            "--seed",
            "5",
            "--out",
        ])
        .arg(&data)
        .output()
        .unwrap();
    assert_succeeded(&out);
    let eval = |out_dir: &str| {
        usip()
            .args([
                "eval",
                "--precision",
                "int8",
                "--detectors",
                "usip",
                "--model",
            ])
            .arg(&model)
            .arg("--data")
            .arg(&data)
            .args([
                "--sequences",
                "00",
                "--spacing",
                "1",
                "--keypoints",
                "8",
                "--sweep-keypoints",
                "8",
            ])
            .args(["--noise", "0", "--downsample", "1", "--seeds", "0", "--out"])
            .arg(dir.path().join(out_dir))
            .output()
            .unwrap()
    };
    let refused = eval("before");
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("usip quantize"), "{stderr}");

    let out = usip()
        .args(["quantize", "--model"])
        .arg(&model)
        .arg("--data")
        .arg(&data)
        .args(["--sequences", "00", "--clouds", "3"])
        .output()
        .unwrap();
    assert_succeeded(&out);
    let calibration = usip::detect::Int8Calibration::read(&model)
        .unwrap()
        .expect("int8.json written");
    let manifest = ModelFiles::new(&model).read_manifest().unwrap();
    assert_eq!(calibration.weights_sha256, manifest.weights_sha256);
    assert_eq!(calibration.clouds, 3);
    assert!(calibration.ranges.iter().any(|r| r.is_some()));

    let ran = eval("after");
    assert_succeeded(&ran);
    let stderr = String::from_utf8_lossy(&ran.stderr);
    assert!(stderr.contains("int8 layers"), "{stderr}");
}
