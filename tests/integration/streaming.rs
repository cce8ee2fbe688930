//! DetectStream over a simulated and the real KITTI sequence: order, ids, counts, thresholds,
//! geometry, equality with in-process detection and repeatability under the true motion.

use std::time::Instant;

use usip::detect::{DetectOptions, Detector};
use usip::serve::proto as pb;

use super::checks::{
    Kp, assert_same, distances_to_cloud, from_detect, from_pb, mean_repeatability, positions,
};
use super::harness::{ServerProcess, stream_all};
use super::scans::{self, Sequence, in_process_detector, request};

/// Every keypoint within this distance of the nearest raw point of its scan: the shipped
/// model (0.3.0) puts them 0.88 m away at most on the streamed real scans (0.58 m simulated), and a broken
/// wire (scrambled floats, a wrong layout) puts them far off.
const NEAR: f32 = 1.0;

/// Keypoints asked per scan (the `usip eval` default of the shipped-model tests).
const KEYPOINTS: usize = 64;

fn options(k: usize) -> DetectOptions {
    DetectOptions {
        keypoint_count: KEYPOINTS,
        seed: k as u64,
        ..DetectOptions::default()
    }
}

/// Streams `seq` and checks every response; returns the mean consecutive-frame repeatability.
async fn stream_and_check(server: &ServerProcess, seq: &Sequence) -> f64 {
    let t0 = Instant::now();
    let detector = in_process_detector();
    let local: Vec<Vec<Kp>> = seq
        .scans
        .iter()
        .enumerate()
        .map(|(k, s)| from_detect(&detector.detect(&s.cloud, &options(k)).unwrap().points))
        .collect();
    println!(
        "{}: {} scans detected in process in {:.2} s",
        seq.name,
        seq.scans.len(),
        t0.elapsed().as_secs_f64()
    );
    // a threshold that keeps about half of the first scan's keypoints
    let threshold = local[0][KEYPOINTS / 2][3];
    let thresholded = |k: usize| DetectOptions {
        sigma_threshold: Some(threshold),
        ..options(k)
    };
    // every scan once without threshold; the first two again with it
    let mut plan: Vec<(String, usize, DetectOptions)> = Vec::new();
    for (k, s) in seq.scans.iter().enumerate() {
        plan.push((s.id.clone(), k, options(k)));
        if k < 2 {
            plan.push((format!("{}-sigma", s.id), k, thresholded(k)));
        }
    }
    let requests: Vec<pb::DetectRequest> = plan
        .iter()
        .map(|(id, k, o)| request(id, &seq.scans[*k], o))
        .collect();
    let t1 = Instant::now();
    let got = stream_all(server.client().await, requests).await;
    println!(
        "{}: {} responses streamed in {:.2} s",
        seq.name,
        got.len(),
        t1.elapsed().as_secs_f64()
    );
    assert_eq!(got.len(), plan.len(), "one response per scan");
    let version = in_process_detector().manifest().version.clone();
    let mut frames = vec![Vec::new(); seq.scans.len()];
    let mut farthest = 0.0f32;
    let mut off_cloud = Vec::new();
    for (r, (id, k, o)) in got.iter().zip(&plan) {
        assert_eq!(&r.id, id, "responses in request order, echoing ids");
        assert!(r.error.is_none(), "{id}: {:?}", r.error);
        assert_eq!(r.model_version, version);
        let kps = from_pb(&r.keypoints);
        assert!(
            kps.windows(2).all(|w| w[0][3] <= w[1][3]),
            "{id}: sorted by sigma"
        );
        let dist = distances_to_cloud(&positions(&kps), &seq.scans[*k].cloud);
        let far = dist.iter().copied().fold(0.0f32, f32::max);
        let near = dist.iter().filter(|d| **d < NEAR).count();
        println!(
            "{id}: {near} of {} keypoints within {NEAR} m of the cloud, farthest {far:.2} m",
            dist.len()
        );
        if near < dist.len() {
            off_cloud.push(format!(
                "{id}: {near} of {} within {NEAR} m, farthest {far:.2} m",
                dist.len()
            ));
        }
        farthest = farthest.max(far);
        match o.sigma_threshold {
            None => {
                assert_eq!(kps.len(), KEYPOINTS, "{id}: requested count");
                assert_same(&format!("{id} vs in-process"), &kps, &local[*k]);
                frames[*k] = positions(&kps);
            }
            Some(t) => {
                assert!(kps.iter().all(|p| p[3] < t), "{id}: sigma at or over {t}");
                // the count cut comes after the threshold, so this is the unthresholded top
                // list filtered
                let want: Vec<Kp> = local[*k].iter().copied().filter(|p| p[3] < t).collect();
                assert!(
                    !want.is_empty() && want.len() < KEYPOINTS,
                    "{id}: threshold bites"
                );
                assert_same(&format!("{id} vs in-process"), &kps, &want);
            }
        }
    }
    println!(
        "{}: farthest keypoint {farthest:.2} m from its cloud",
        seq.name
    );
    assert!(
        off_cloud.is_empty(),
        "keypoints off the cloud: {off_cloud:?}"
    );
    let rep = mean_repeatability(&frames, &seq.next);
    println!(
        "{}: mean repeatability of {KEYPOINTS} streamed keypoints between consecutive frames: {rep:.3}",
        seq.name
    );
    rep
}

/// Half of the 0.675 the shipped model (0.3.0) gives over 6 frames of seed 0xC0FFEE.
const SIMULATED_FLOOR: f64 = 0.34;
/// Half of the 0.566 the shipped model (0.3.0) gives over the 6 real scans (ICP relative poses).
const KITTI_FLOOR: f64 = 0.28;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_simulated_sequence_streams_like_in_process_detection() {
    let seq = scans::simulated(6);
    let server = ServerProcess::start(&[]).await;
    let rep = stream_and_check(&server, &seq).await;
    assert!(
        rep >= SIMULATED_FLOOR,
        "repeatability {rep:.3} < floor {SIMULATED_FLOOR}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_real_kitti_scans_stream_like_in_process_detection() {
    let Some(seq) = scans::kitti() else { return };
    let server = ServerProcess::start(&[]).await;
    let rep = stream_and_check(&server, &seq).await;
    assert!(
        rep >= KITTI_FLOOR,
        "repeatability {rep:.3} < floor {KITTI_FLOOR}"
    );
}
