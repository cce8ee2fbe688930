//! DetectStream: in-order answers echoing ids, per-scan errors, a bounded number in flight.

use std::time::Duration;

use tokio_stream::wrappers::ReceiverStream;

use super::fixture::{EchoDetector, Fixture, cloud, config, request, wait_until};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stream_answers_in_order_with_bounded_in_flight() {
    let mut cfg = config();
    cfg.limits.max_stream_in_flight = 2;
    cfg.batching.max_batch_clouds = 1;
    let f = Fixture::start(cfg, EchoDetector::new(Duration::ZERO)).await;
    f.detector.close();
    let mut c = f.grpc().await;
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    let ids: Vec<String> = (0..6).map(|i| format!("scan-{i}")).collect();
    for (i, id) in ids.iter().enumerate() {
        // Scan 3 is too small: it gets its own error and the stream goes on.
        let n = if i == 3 { 2 } else { 30 + i * 7 };
        tx.send(request(id, &cloud(n, i as u64), None))
            .await
            .unwrap();
    }
    let mut responses = c
        .detect_stream(ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    // With the model blocked, the server holds at most 2 of this stream's scans.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(f.server.metrics().in_flight.get(), 2);
    f.detector.open();
    let mut got = Vec::new();
    for _ in 0..6 {
        got.push(responses.message().await.unwrap().unwrap());
    }
    drop(tx);
    assert!(responses.message().await.unwrap().is_none());
    assert_eq!(got.iter().map(|r| r.id.clone()).collect::<Vec<_>>(), ids);
    for (i, r) in got.iter().enumerate() {
        if i == 3 {
            let e = r.error.as_ref().unwrap();
            assert_eq!(e.reason, "too_few_points");
            assert!(r.keypoints.is_empty());
        } else {
            assert!(r.error.is_none(), "{r:?}");
            assert_eq!(r.keypoints.len(), 30 + i * 7);
            assert_eq!(r.model_version, "0.0.0-test");
        }
    }
    assert_eq!(f.server.metrics().in_flight.get(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_cancelling_mid_stream_frees_its_slots() {
    let f = Fixture::start(config(), EchoDetector::new(Duration::ZERO)).await;
    f.detector.close();
    let mut c = f.grpc().await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    for i in 0..4 {
        tx.send(request(&i.to_string(), &cloud(30, i), None))
            .await
            .unwrap();
    }
    let responses = c.detect_stream(ReceiverStream::new(rx)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(f.server.metrics().in_flight.get(), 2);
    drop(responses);
    drop(tx);
    f.detector.open();
    wait_until(Duration::from_secs(1), || {
        f.server.metrics().in_flight.get() == 0
    })
    .await;
    assert_eq!(f.server.metrics().in_flight.get(), 0);
    // The server is healthy afterwards.
    let ok = c
        .detect(request("after", &cloud(30, 1), None))
        .await
        .unwrap();
    assert_eq!(ok.into_inner().id, "after");
}
