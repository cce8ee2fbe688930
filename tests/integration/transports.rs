//! DetectBatch and HTTP `POST /v1/detect` (octet-stream) give the same keypoints for the same scans.

use usip::detect::DetectOptions;
use usip::serve::json;
use usip::serve::proto as pb;

use super::checks::{assert_same, from_json, from_pb};
use super::harness::ServerProcess;
use super::scans::{self, Scan, request};

/// NMS on, so a query parameter the HTTP path dropped would change the answer.
fn options(k: usize) -> DetectOptions {
    DetectOptions {
        keypoint_count: 32,
        nms_radius: 0.5,
        seed: 7 + k as u64,
        ..DetectOptions::default()
    }
}

/// The HTTP query string of `o` for an octet-stream body.
pub fn query(o: &DetectOptions) -> String {
    let mut q = format!(
        "keypoints={}&nms_radius={}&seed={}",
        o.keypoint_count, o.nms_radius, o.seed
    );
    if let Some(t) = o.sigma_threshold {
        q.push_str(&format!("&sigma_threshold={t}"));
    }
    q
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detect_batch_and_http_octet_stream_agree() {
    let mut all: Vec<Scan> = scans::simulated(2).scans;
    if let Some(k) = scans::kitti() {
        all.extend(k.scans.into_iter().take(2));
    }
    let server = ServerProcess::start(&[]).await;
    let batch = server
        .client()
        .await
        .detect_batch(pb::DetectBatchRequest {
            requests: all
                .iter()
                .enumerate()
                .map(|(k, s)| request(&s.id, s, &options(k)))
                .collect(),
            ..Default::default()
        })
        .await
        .expect("DetectBatch succeeds")
        .into_inner()
        .results;
    assert_eq!(batch.len(), all.len());
    let http = reqwest::Client::new();
    for (k, (s, b)) in all.iter().zip(&batch).enumerate() {
        assert_eq!(b.id, s.id);
        assert!(b.error.is_none(), "{}: {:?}", s.id, b.error);
        assert_eq!(b.keypoints.len(), 32, "{}", s.id);
        let r = http
            .post(server.http_url(&format!("/v1/detect?{}", query(&options(k)))))
            .header("content-type", "application/octet-stream")
            .body(s.bytes.to_vec())
            .send()
            .await
            .expect("HTTP request");
        assert_eq!(r.status(), 200, "{}: {:?}", s.id, r.text().await);
        let body: json::DetectResponse = r.json().await.expect("a DetectResponse body");
        assert_same(
            &format!("{}: HTTP vs DetectBatch", s.id),
            &from_json(&body.keypoints),
            &from_pb(&b.keypoints),
        );
        assert_eq!(body.proposals, b.proposals as usize);
    }
}

/// The server's text log goes to a pipe here, so it must carry no terminal colour codes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_piped_server_log_has_no_colour_codes() {
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    client
        .get_model(pb::GetModelRequest::default())
        .await
        .expect("GetModel answers");
    let log = server.output();
    assert!(log.contains("INFO"), "the log was captured: {log}");
    assert!(
        !log.contains('\u{1b}'),
        "colour codes in a piped log: {log:?}"
    );
}

/// A caller's mistake is logged once, below ERROR, with the message it was answered; tower's
/// trace layer used to log every non-OK gRPC code at ERROR with no message at all.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_errors_are_logged_below_error_with_their_message() {
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let scan = &scans::simulated(1).scans[0];
    let bad = request(
        "too-many",
        scan,
        &DetectOptions {
            keypoint_count: 100_000,
            ..Default::default()
        },
    );
    let status = client.detect(bad).await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    let http = reqwest::Client::new()
        .post(server.http_url("/v1/detect?keypoints=-1"))
        .header("content-type", "application/octet-stream")
        .body(vec![0u8; 160])
        .send()
        .await
        .unwrap();
    assert_eq!(http.status(), 400);
    // the log line follows the answer; give the writer a moment
    let wanted = |log: &str| log.matches("request refused").count() >= 2;
    for _ in 0..50 {
        if wanted(&server.output()) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    let log = server.output();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let refused: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|v| v["fields"]["message"] == "request refused")
        .collect();
    let line_for = |transport: &str| {
        refused
            .iter()
            .find(|v| v["fields"]["transport"] == transport)
            .unwrap_or_else(|| panic!("no refusal logged for {transport}:\n{log}"))
    };
    let grpc = line_for("grpc");
    assert_eq!(grpc["level"], "INFO", "{grpc}");
    assert_eq!(grpc["fields"]["method"], "Detect", "{grpc}");
    assert_eq!(grpc["fields"]["reason"], "keypoint_count", "{grpc}");
    assert_eq!(grpc["fields"]["error"], status.message(), "{grpc}");
    let http = line_for("http");
    assert_eq!(http["level"], "INFO", "{http}");
    assert_eq!(http["fields"]["reason"], "malformed", "{http}");
    assert!(
        http["fields"]["error"]
            .as_str()
            .is_some_and(|e| e.starts_with("query.keypoints:")),
        "{http}"
    );
    assert!(
        !lines.iter().any(|v| v["level"] == "ERROR"),
        "an ERROR line for a caller's mistake:\n{log}"
    );
}

/// `--precision int16` serves the 16-bit integer network: the answers are those of the same
/// network in this process, and not f32's; an int8 server without the model folder's int8.json
/// refuses to start, naming the command that makes one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn precision_int16_serves_the_in_process_int16_answers() {
    use super::checks::from_detect;
    use usip::detect::{Detector, Precision};
    let scan = match scans::kitti() {
        Some(k) => k.scans.into_iter().next().unwrap(),
        None => scans::simulated(1).scans.remove(0),
    };
    let o = DetectOptions {
        keypoint_count: 64,
        ..DetectOptions::default()
    };
    let server = ServerProcess::start(&["--precision", "int16", "--matmul", "f32"]).await;
    let log = server.output();
    assert!(log.contains("\"int16_layers\":14"), "{log}");
    let got = server
        .client()
        .await
        .detect(request(&scan.id, &scan, &o))
        .await
        .expect("Detect succeeds")
        .into_inner()
        .keypoints;
    let mut local = scans::in_process_detector();
    local.set_matmul(usip::inference::Matmul::F32);
    let f32_points = local.detect(&scan.cloud, &o).unwrap().points;
    local.set_precision(Precision::Int16, None).unwrap();
    let want = local.detect(&scan.cloud, &o).unwrap().points;
    assert_same(
        "--precision int16 server against int16 in process",
        &from_pb(&got),
        &from_detect(&want),
    );
    assert_ne!(from_pb(&got), from_detect(&f32_points), "int16 ran");

    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_usip"))
        .current_dir(super::harness::repo())
        .args(["serve", "--model", "models/default", "--precision", "int8"])
        .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{text}");
    assert!(text.contains("usip quantize"), "{text}");
}
