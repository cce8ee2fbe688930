//! Dynamic batching: concurrent requests share forward passes, and batching never changes results.

use std::sync::atomic::Ordering;
use std::time::Duration;

use super::fixture::{EchoDetector, Fixture, cloud, config, request, settled_stats, wait_until};
use crate::detect::{DetectOptions, Detector};
use crate::serve::json;
use crate::serve::proto as pb;
use crate::serve::wire::{Layout, encode_cloud};

fn options(i: u64) -> pb::DetectOptions {
    pb::DetectOptions {
        keypoint_count: Some(4 + i as u32),
        sigma_threshold: i.is_multiple_of(2).then_some(0.8),
        nms_radius: Some(if i.is_multiple_of(3) { 1.5 } else { 0.0 }),
        seed: Some(i),
        ..Default::default()
    }
}

fn keypoints(r: &pb::DetectResponse) -> Vec<[f32; 4]> {
    r.keypoints
        .iter()
        .map(|k| [k.x, k.y, k.z, k.sigma])
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_share_passes_and_match_single_results() {
    let mut cfg = config();
    cfg.batching.max_batch_clouds = 8;
    cfg.batching.max_queue_delay_us = 100_000;
    let f = Fixture::start(cfg, EchoDetector::new(Duration::from_millis(30))).await;
    let c = f.grpc().await;
    let n = 8u64;
    let batched: Vec<pb::DetectResponse> = futures::future::join_all((0..n).map(|i| {
        let mut c = c.clone();
        async move {
            c.detect(request(
                &format!("c{i}"),
                &cloud(40 + i as usize * 10, i),
                Some(options(i)),
            ))
            .await
            .unwrap()
            .into_inner()
        }
    }))
    .await;
    let passes = f.passes_after_warm_up();
    assert!(passes < n as usize, "{n} requests took {passes} passes");
    let stats = settled_stats(&f.server, n + 1).await;
    assert!(stats.largest_pass >= 2, "{stats:?}");
    assert_eq!(stats.clouds, n + 1);
    // One at a time: each alone in its pass; results must be identical.
    for (i, b) in batched.iter().enumerate() {
        let i = i as u64;
        let before = f.detector.passes();
        let single = c
            .clone()
            .detect(request(
                &format!("c{i}"),
                &cloud(40 + i as usize * 10, i),
                Some(options(i)),
            ))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(f.detector.passes(), before + 1);
        assert_eq!(single.id, b.id);
        assert_eq!(keypoints(&single), keypoints(b), "cloud {i}");
        assert_eq!(single.proposals, b.proposals);
        // And equal to in-process detection of the same cloud.
        let o = DetectOptions {
            keypoint_count: 4 + i as usize,
            sigma_threshold: i.is_multiple_of(2).then_some(0.8),
            nms_radius: if i.is_multiple_of(3) { 1.5 } else { 0.0 },
            seed: i,
            ..Default::default()
        };
        let direct = f
            .detector
            .detect(&cloud(40 + i as usize * 10, i), &o)
            .unwrap();
        let direct: Vec<[f32; 4]> = direct
            .points
            .iter()
            .map(|k| [k.position[0], k.position[1], k.position[2], k.sigma])
            .collect();
        assert_eq!(keypoints(&single), direct);
    }
    assert!(!f.detector.ran_on_runtime_thread.load(Ordering::SeqCst));
    let m = f.server.metrics();
    // every pass but the warm-up's (the server's own cloud, not a request)
    assert_eq!(m.batch_clouds.get_sample_count(), stats.passes - 1 + n);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn passes_overlap_up_to_max_passes() {
    for max_passes in [1, 2, 3] {
        let mut cfg = config();
        cfg.batching.max_batch_clouds = 1;
        cfg.batching.compute_threads = 3;
        cfg.batching.max_passes = max_passes;
        let f = Fixture::start(cfg, EchoDetector::new(Duration::ZERO)).await;
        let warm = f.detector.entered.load(Ordering::SeqCst);
        f.detector.close();
        let c = f.grpc().await;
        let pending: Vec<_> = (0..4u64)
            .map(|i| {
                let mut c = c.clone();
                tokio::spawn(async move {
                    c.detect(request(&format!("p{i}"), &cloud(30, i), None))
                        .await
                })
            })
            .collect();
        // all four admitted; as many passes begin as there are slots, the rest wait queued
        wait_until(Duration::from_secs(2), || {
            f.server.metrics().in_flight.get() == 4
                && f.detector.entered.load(Ordering::SeqCst) - warm == max_passes
        })
        .await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(
            f.detector.entered.load(Ordering::SeqCst) - warm,
            max_passes,
            "passes running at once with --max-passes {max_passes}"
        );
        f.detector.open();
        for p in pending {
            assert!(p.await.unwrap().is_ok());
        }
        assert_eq!(f.detector.entered.load(Ordering::SeqCst) - warm, 4);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_passes_never_run_nested_inside_one_another() {
    let mut cfg = config();
    cfg.batching.max_batch_clouds = 1;
    cfg.batching.compute_threads = 2;
    cfg.batching.max_passes = 2;
    cfg.limits.max_concurrent = 32;
    let mut detector = EchoDetector::new(Duration::ZERO);
    // Uneven parallel work inside each pass, so its workers wait in joins, where rayon steals.
    detector.fan_out = Duration::from_millis(1);
    let f = Fixture::start(cfg, detector).await;
    let c = f.grpc().await;
    let pending: Vec<_> = (0..24u64)
        .map(|i| {
            let mut c = c.clone();
            tokio::spawn(async move {
                c.detect(request(&format!("n{i}"), &cloud(30, i), None))
                    .await
            })
        })
        .collect();
    for p in pending {
        p.await.unwrap().expect("every cloud is served");
    }
    assert!(f.detector.passes() >= 24);
    // A pass nested in an older one holds it until the newer ends: FIFO order and deadlines break.
    assert_eq!(
        f.detector.nested.load(Ordering::SeqCst),
        0,
        "passes run nested"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn passes_run_at_the_configured_niceness() {
    // SAFETY: getpriority reads this thread's niceness and touches no memory of ours.
    let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
    for nice in [0, 7] {
        let mut cfg = config();
        cfg.batching.compute_nice = nice;
        let f = Fixture::start(cfg, EchoDetector::new(Duration::ZERO)).await;
        f.grpc()
            .await
            .detect(request("nice", &cloud(30, 1), None))
            .await
            .expect("served");
        // Compute threads are spawned from the runtime's, which run at the test's own niceness.
        assert_eq!(f.detector.nice.load(Ordering::SeqCst), (own + nice).min(19));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_apis_isolate_bad_clouds_and_agree_across_transports() {
    let f = Fixture::start(config(), EchoDetector::new(Duration::ZERO)).await;
    let mut c = f.grpc().await;
    let clouds: Vec<_> = (0..3).map(|i| cloud(60, 10 + i)).collect();
    let mut requests: Vec<pb::DetectRequest> = clouds
        .iter()
        .enumerate()
        .map(|(i, cl)| request(&format!("g{i}"), cl, Some(options(i as u64))))
        .collect();
    // The second cloud is bad: its failure must not touch the others.
    requests.insert(1, request("bad", &cloud(3, 0), None));
    let out = c
        .detect_batch(pb::DetectBatchRequest {
            requests,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .results;
    assert_eq!(
        out.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(),
        ["g0", "bad", "g1", "g2"]
    );
    let err = out[1].error.as_ref().unwrap();
    assert_eq!(err.code, tonic::Code::InvalidArgument as i32);
    assert_eq!(err.reason, "too_few_points");
    assert!(
        err.message.starts_with("requests[1].cloud.data:"),
        "{}",
        err.message
    );
    for (i, r) in [&out[0], &out[2], &out[3]].into_iter().enumerate() {
        assert!(r.error.is_none());
        let single = c
            .detect(request("s", &clouds[i], Some(options(i as u64))))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(keypoints(r), keypoints(&single));
        // HTTP octet-stream with the same options gives the same keypoints.
        let o = options(i as u64);
        let mut url = format!(
            "/v1/detect?keypoints={}&nms_radius={}&seed={}&layout=xyzi",
            o.keypoint_count.unwrap(),
            o.nms_radius.unwrap(),
            o.seed.unwrap()
        );
        if let Some(t) = o.sigma_threshold {
            url.push_str(&format!("&sigma_threshold={t}"));
        }
        let h: json::DetectResponse = f
            .http
            .post(f.url(&url))
            .header("content-type", "application/octet-stream")
            .body(encode_cloud(&clouds[i], Layout::Xyzi))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let hk: Vec<[f32; 4]> = h
            .keypoints
            .iter()
            .map(|k| [k.position[0], k.position[1], k.position[2], k.sigma])
            .collect();
        assert_eq!(hk, keypoints(r));
    }
    // HTTP batch: same isolation, same keypoints.
    let body = serde_json::json!({ "requests": [
        { "id": "h0", "points": clouds[0].points, "options": { "keypoint_count": 4, "sigma_threshold": 0.8, "nms_radius": 1.5, "seed": 0 } },
        { "id": "hbad", "points": clouds[1].points, "options": { "keypoint_count": 0 } },
    ]});
    let r: json::DetectBatchResponse = f
        .http
        .post(f.url("/v1/detect/batch"))
        .json(&body)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(r.results.len(), 2);
    let good = r.results[0].response.as_ref().unwrap();
    assert_eq!(good.id.as_deref(), Some("h0"));
    let gk: Vec<[f32; 4]> = good
        .keypoints
        .iter()
        .map(|k| [k.position[0], k.position[1], k.position[2], k.sigma])
        .collect();
    assert_eq!(gk, keypoints(&out[0]));
    let bad = r.results[1].error.as_ref().unwrap();
    assert_eq!(bad.status, 422);
    assert!(
        bad.error.starts_with("requests[1].options:"),
        "{}",
        bad.error
    );
    assert_eq!(f.server.metrics().in_flight.get(), 0);
}
