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
        .get_model(pb::GetModelRequest {})
        .await
        .expect("GetModel answers");
    let log = server.output();
    assert!(log.contains("INFO"), "the log was captured: {log}");
    assert!(
        !log.contains('\u{1b}'),
        "colour codes in a piped log: {log:?}"
    );
}
