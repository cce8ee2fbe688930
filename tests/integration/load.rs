//! Concurrency and misbehaving clients: 8 streams at once, a client that cancels mid-stream,
//! a client that reads its responses slowly.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use futures::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;
use tonic_health::pb::health_check_response::ServingStatus;
use usip::detect::DetectOptions;
use usip::serve::proto as pb;
use usip::serve::proto::keypoint_detector_client::KeypointDetectorClient;

use super::checks::{Kp, assert_same, from_pb};
use super::harness::{ServerProcess, rss_kib, stream_all};
use super::scans::{self, request};

fn options(k: usize, count: usize) -> DetectOptions {
    DetectOptions {
        keypoint_count: count,
        seed: k as u64,
        ..DetectOptions::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eight_concurrent_streams_each_get_their_own_answers() {
    const STREAMS: usize = 8;
    let seq = Arc::new(scans::simulated(3));
    let n = seq.scans.len();
    let server = ServerProcess::start(&[]).await;
    // stream s sends the scans rotated by s, so answers delivered to the wrong stream or
    // slot would not match the same scan's answer elsewhere
    let mut tasks = Vec::new();
    for s in 0..STREAMS {
        let seq = seq.clone();
        // each stream a client of its own, on its own connection
        let client = server.client().await;
        tasks.push(tokio::spawn(async move {
            let order: Vec<usize> = (0..n).map(|j| (s + j) % n).collect();
            let requests: Vec<pb::DetectRequest> = order
                .iter()
                .map(|&k| request(&format!("s{s}-{k}"), &seq.scans[k], &options(k, 32)))
                .collect();
            (order, stream_all(client, requests).await)
        }));
    }
    let mut per_scan: Vec<Vec<Vec<Kp>>> = vec![Vec::new(); n];
    for (s, t) in tasks.into_iter().enumerate() {
        let (order, out) = t.await.expect("stream task");
        assert_eq!(out.len(), n, "stream {s}: one response per scan");
        for (&k, r) in order.iter().zip(&out) {
            assert_eq!(r.id, format!("s{s}-{k}"));
            assert!(r.error.is_none(), "{}: {:?}", r.id, r.error);
            assert_eq!(r.keypoints.len(), 32);
            per_scan[k].push(from_pb(&r.keypoints));
        }
    }
    for (k, answers) in per_scan.iter().enumerate() {
        for (s, a) in answers.iter().enumerate().skip(1) {
            assert_same(&format!("scan {k}, answer {s} vs 0"), a, &answers[0]);
        }
    }
    assert_ne!(per_scan[0][0][0], per_scan[1][0][0], "scans differ");
}

/// The unlabelled series `name` from /metrics.
async fn metric(server: &ServerProcess, name: &str) -> Option<f64> {
    let text = reqwest::get(server.http_url("/metrics"))
        .await
        .ok()?
        .text()
        .await
        .ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' '))?
        .trim()
        .parse()
        .ok()
}

/// `usip_requests_in_flight` from /metrics.
async fn in_flight(server: &ServerProcess) -> Option<f64> {
    metric(server, "usip_requests_in_flight").await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_cancelling_mid_stream_leaves_the_server_healthy() {
    let seq = scans::simulated(2);
    let mut server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    for i in 0..12 {
        tx.send(request(
            &format!("c{i}"),
            &seq.scans[i % 2],
            &options(i, 32),
        ))
        .await
        .unwrap();
    }
    let mut responses = client
        .detect_stream(ReceiverStream::new(rx))
        .await
        .expect("DetectStream opens")
        .into_inner();
    let first = responses.message().await.unwrap().expect("a first answer");
    assert_eq!(first.id, "c0");
    // cancel: the client goes away with scans queued and in flight
    drop(responses);
    drop(tx);
    drop(client);
    let t0 = Instant::now();
    while in_flight(&server).await != Some(0.0) {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "in-flight work of the cancelled stream never drained: {:?}",
            in_flight(&server).await
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(server.running(), "the server survived the cancel");
    assert_eq!(server.health().await, Some(ServingStatus::Serving as i32));
    let r = server
        .client()
        .await
        .detect(request("after", &seq.scans[0], &options(0, 16)))
        .await
        .expect("a new request succeeds")
        .into_inner();
    assert_eq!(r.keypoints.len(), 16);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_reader_does_not_make_the_server_buffer_without_bound() {
    const SCANS: usize = 64;
    // Well under the 64 scans' wire bytes (~1.9 MB each as a KITTI .bin, ~120 MB in all).
    const MAX_GROWTH_MIB: u64 = 150;
    let seq = scans::simulated(1);
    let scan = &seq.scans[0];
    let server = ServerProcess::start(&[]).await;
    // A small receive window, and the largest answers, so unread answers stop the server
    // sending after a few scans: from then on only its own buffering could grow.
    let window = 64 * 1024;
    let channel = Channel::from_shared(server.grpc_url())
        .unwrap()
        .initial_stream_window_size(window)
        .initial_connection_window_size(window)
        .connect()
        .await
        .expect("gRPC connects");
    let mut client = KeypointDetectorClient::new(channel);
    let max_keypoints = client
        .get_model(pb::GetModelRequest::default())
        .await
        .unwrap()
        .into_inner()
        .limits
        .unwrap()
        .max_keypoints as usize;
    // a quickly read burst first, so the baseline holds the working memory of full batches
    let burst = (0..8).map(|i| request(&format!("warm-{i}"), scan, &options(i, max_keypoints)));
    let mut warm = client
        .detect_stream(tokio_stream::iter(burst.collect::<Vec<_>>()))
        .await
        .expect("DetectStream opens")
        .into_inner();
    while warm.message().await.expect("warm-up stream").is_some() {}
    let baseline = server.rss_kib().expect("VmRSS of the server");
    let peak = Arc::new(AtomicU64::new(baseline));
    let done = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (peak, done, pid) = (peak.clone(), done.clone(), server.pid());
        tokio::spawn(async move {
            while !done.load(Ordering::Relaxed) {
                if let Some(kib) = rss_kib(pid) {
                    peak.fetch_max(kib, Ordering::Relaxed);
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    };
    let pulled = Arc::new(AtomicUsize::new(0));
    let requests = {
        let pulled = pulled.clone();
        let all: Vec<pb::DetectRequest> = (0..SCANS)
            .map(|i| request(&format!("slow-{i}"), scan, &options(i, max_keypoints)))
            .collect();
        futures::stream::iter(all).inspect(move |_| {
            pulled.fetch_add(1, Ordering::Relaxed);
        })
    };
    let t0 = Instant::now();
    let mut responses = client
        .detect_stream(requests)
        .await
        .expect("DetectStream opens")
        .into_inner();
    let first = responses.message().await.unwrap().expect("a first answer");
    assert_eq!(first.id, "slow-0");
    // the reader stalls: the transport may take only what the windows and in-flight slots hold
    tokio::time::sleep(Duration::from_secs(2)).await;
    let taken = pulled.load(Ordering::Relaxed);
    println!(
        "slow reader: {taken} of {SCANS} scans taken by the transport while the reader stalled"
    );
    assert!(
        taken < SCANS / 2,
        "{taken} of {SCANS} scans left the client while nobody read the answers"
    );
    let mut n = 1;
    while let Some(r) = responses.message().await.expect("stream stays healthy") {
        assert_eq!(r.id, format!("slow-{n}"));
        assert!(r.error.is_none(), "{:?}", r.error);
        assert_eq!(r.keypoints.len(), max_keypoints);
        n += 1;
        tokio::time::sleep(Duration::from_millis(60)).await;
    }
    done.store(true, Ordering::Relaxed);
    sampler.await.unwrap();
    assert_eq!(n, SCANS);
    let peak = peak.load(Ordering::Relaxed);
    let growth_mib = peak.saturating_sub(baseline) / 1024;
    println!(
        "slow reader: {SCANS} scans of {:.1} MB; server RSS {} MiB after warm-up, peak {} MiB (+{growth_mib} MiB) over {:.1} s",
        scan.bytes.len() as f64 / 1e6,
        baseline / 1024,
        peak / 1024,
        t0.elapsed().as_secs_f64()
    );
    assert!(
        growth_mib < MAX_GROWTH_MIB,
        "server RSS grew {growth_mib} MiB while the client read slowly"
    );
}

/// Polls `usip_heap_trims_total` until it reaches `at_least` (20 s at most); returns it.
async fn trims_reach(server: &ServerProcess, at_least: f64) -> f64 {
    let t0 = Instant::now();
    loop {
        let n = metric(server, "usip_heap_trims_total").await.unwrap_or(0.0);
        if n >= at_least || t0.elapsed() > Duration::from_secs(20) {
            return n;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_server_hands_back_the_heap_it_kept() {
    const STREAMS: usize = 8;
    let seq = Arc::new(scans::simulated(4));
    // 2 s: the server looks once a second, so its trim comes at least 1 s after the work ends,
    // after the busy RSS below is read
    let server = ServerProcess::start(&["--trim-after-idle-s", "2"]).await;
    // the start-up (model loading, warm-up) counts as work, so one trim comes first
    assert_eq!(
        trims_reach(&server, 1.0).await,
        1.0,
        "the trim after start-up"
    );
    let mut tasks = Vec::new();
    for s in 0..STREAMS {
        let (seq, client) = (seq.clone(), server.client().await);
        tasks.push(tokio::spawn(async move {
            let requests: Vec<pb::DetectRequest> = (0..seq.scans.len())
                .map(|k| request(&format!("s{s}-{k}"), &seq.scans[k], &options(k, 64)))
                .collect();
            let answers = stream_all(client, requests).await;
            for r in &answers {
                assert!(r.error.is_none(), "{:?}", r.error);
            }
            answers.len()
        }));
    }
    for t in tasks {
        assert_eq!(t.await.unwrap(), seq.scans.len());
    }
    let busy = server.rss_kib().expect("VmRSS of the server");
    // no trim while the work went on, one once it has been idle
    assert_eq!(
        metric(&server, "usip_heap_trims_total").await,
        Some(1.0),
        "trimmed during the work"
    );
    assert_eq!(
        trims_reach(&server, 2.0).await,
        2.0,
        "the trim after the work"
    );
    let idle = server.rss_kib().expect("VmRSS of the server");
    println!(
        "idle trim: server RSS {} MiB after {STREAMS} streams of {} scans, {} MiB once trimmed",
        busy / 1024,
        seq.scans.len(),
        idle / 1024
    );
    assert!(
        idle < busy,
        "RSS {idle} KiB after the idle trim, {busy} KiB before it"
    );
    // nothing more to give back without new work
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(
        metric(&server, "usip_heap_trims_total").await,
        Some(2.0),
        "trimmed again with no work in between"
    );
}
