//! The registration calls beyond one pair: `RegisterCandidates` ranks the true neighbour
//! first, `RegisterStream` chains consecutive scans onto their true poses, and the multipart
//! form of `POST /v1/register` (sent by curl) gives the gRPC pose.

use std::process::Command;

use futures::StreamExt;
use usip::cloud::kitti_bin;
use usip::geometry::Rigid;
use usip::serve::proto as pb;

use super::harness::ServerProcess;
use super::scans;

fn cloud(bytes: &[u8]) -> pb::Cloud {
    pb::Cloud {
        layout: pb::Layout::Xyzi as i32,
        data: bytes.to_vec().into(),
        ..Default::default()
    }
}

fn rigid(v: &[f64]) -> Rigid {
    assert_eq!(v.len(), 16, "a 4x4 pose");
    Rigid::from_3x4(&std::array::from_fn(|i| v[i]))
}

/// A scan of another simulated street, which overlaps none of [`scans::SIM_SEED`]'s.
fn unrelated_scan() -> Vec<u8> {
    let sensor = usip::sim::sensor::SensorModel::hdl64e();
    let cloud = usip::sim::SimSequence::plan(0x5EED_0001, 40)
        .scan(&sensor, 30)
        .cloud;
    kitti_bin::to_bytes(&cloud)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn candidates_rank_the_true_neighbour_first_and_a_bad_one_fails_alone() {
    let seq = scans::simulated(2);
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let few_points = kitti_bin::to_bytes(&usip::cloud::PointCloud::new(vec![[1.0, 2.0, 3.0]; 4]));
    let reply = client
        .register_candidates(pb::RegisterCandidatesRequest {
            id: "loop".into(),
            source: Some(cloud(&seq.scans[0].bytes)),
            candidates: vec![
                cloud(&unrelated_scan()),
                cloud(&few_points),
                cloud(&seq.scans[1].bytes),
            ],
            options: None,
            ..Default::default()
        })
        .await
        .expect("RegisterCandidates answers")
        .into_inner();
    assert_eq!(reply.id, "loop");
    assert_eq!(reply.results.len(), 3);
    let [unrelated, bad, neighbour] = &reply.results[..] else {
        unreachable!()
    };
    assert_eq!(reply.best, Some(2), "{:?}", reply.results);
    let n = neighbour
        .registration
        .as_ref()
        .expect("the neighbour registers");
    assert!(n.converged, "{}", n.reason);
    assert_eq!(neighbour.score, n.inliers as f64);
    let u = unrelated
        .registration
        .as_ref()
        .expect("the unrelated street registers");
    assert!(!u.converged, "an unrelated street converged: {}", u.reason);
    assert_eq!(unrelated.score, 0.0);
    let e = bad.error.as_ref().expect("four points are refused");
    assert_eq!(e.code, tonic::Code::InvalidArgument as i32);
    assert!(e.message.starts_with("candidates[1]."), "{}", e.message);
    assert!(bad.registration.is_none());
    // the neighbour's pose is Register's on the same pair, and the true motion
    let pair = client
        .register(pb::RegisterRequest {
            id: String::new(),
            source: Some(cloud(&seq.scans[0].bytes)),
            target: Some(cloud(&seq.scans[1].bytes)),
            options: None,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let d = n
        .transform
        .iter()
        .zip(&pair.transform)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(d < 1e-6, "candidates and Register differ by {d}");
    let (rre, rte) = rigid(&n.transform)
        .inverse()
        .compose(&seq.next[0])
        .magnitude();
    assert!(rte < 0.2 && rre < 1.0, "off by {rte:.3} m, {rre:.3} deg");
    // no candidates at all is refused, naming the field
    let e = client
        .register_candidates(pb::RegisterCandidatesRequest {
            source: Some(cloud(&seq.scans[0].bytes)),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("candidates"), "{}", e.message());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_register_stream_chains_consecutive_scans_onto_their_true_poses() {
    let frames = 5;
    let seq = scans::simulated(frames);
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    // a bad cloud after the second scan: answered with an error and skipped
    let mut requests: Vec<pb::RegisterStreamRequest> = seq
        .scans
        .iter()
        .map(|s| pb::RegisterStreamRequest {
            id: s.id.clone(),
            cloud: Some(cloud(&s.bytes)),
            options: None,
            ..Default::default()
        })
        .collect();
    requests.insert(
        2,
        pb::RegisterStreamRequest {
            id: "broken".into(),
            cloud: Some(pb::Cloud {
                layout: pb::Layout::Xyzi as i32,
                data: vec![0u8; 10].into(),
                ..Default::default()
            }),
            options: None,
            ..Default::default()
        },
    );
    let answers: Vec<pb::RegisterStreamResponse> = client
        .register_stream(futures::stream::iter(requests.clone()))
        .await
        .expect("RegisterStream opens")
        .into_inner()
        .map(|r| r.expect("an answer, not a stream error"))
        .collect()
        .await;
    let ids: Vec<&str> = answers.iter().map(|a| a.id.as_str()).collect();
    let sent: Vec<&str> = requests.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, sent, "one answer a cloud, in order");
    let broken = &answers[2];
    let e = broken.error.as_ref().expect("the broken cloud is refused");
    assert!(e.message.contains("cloud.data"), "{}", e.message);
    assert!(broken.registration.is_none() && broken.pose.is_empty());
    let good: Vec<&pb::RegisterStreamResponse> =
        answers.iter().filter(|a| a.error.is_none()).collect();
    assert_eq!(good.len(), frames);
    assert!(
        good[0].registration.is_none(),
        "the first cloud has nothing to register onto"
    );
    // truth: frame k into frame 0 is the chain of the inverse next-motions
    let mut truth = Rigid::identity();
    for (k, a) in good.iter().enumerate() {
        if k > 0 {
            truth = truth.compose(&seq.next[k - 1].inverse());
            let r = a.registration.as_ref().unwrap();
            assert!(r.converged, "link {k}: {}", r.reason);
            assert!(!a.extrapolated);
            let (rre, rte) = rigid(&r.transform)
                .inverse()
                .compose(&seq.next[k - 1].inverse())
                .magnitude();
            assert!(
                rte < 0.2 && rre < 1.0,
                "link {k} off by {rte:.3} m, {rre:.3} deg"
            );
        }
        let (rre, rte) = rigid(&a.pose).inverse().compose(&truth).magnitude();
        println!("scan {k}: chained pose off by {rte:.3} m, {rre:.3} deg");
        assert!(
            rte < 0.3 && rre < 1.0,
            "scan {k} off by {rte:.3} m, {rre:.3} deg"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn curl_posts_a_multipart_pair_and_gets_the_grpc_pose() {
    if Command::new("curl").arg("--version").output().is_err() {
        return usip::require::skip("curl", "the multipart registration");
    }
    let seq = scans::simulated(2);
    let dir = tempfile::tempdir().unwrap();
    let files = seq.write_bins(dir.path());
    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let options = pb::RegisterOptions {
        inlier_threshold: Some(0.8),
        ..Default::default()
    };
    let pair = client
        .register(pb::RegisterRequest {
            id: String::new(),
            source: Some(cloud(&seq.scans[0].bytes)),
            target: Some(cloud(&seq.scans[1].bytes)),
            options: Some(options),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let curl = |extra: &[String]| {
        let out = Command::new("curl")
            .args(["--silent", "--show-error", "--max-time", "120"])
            .args(["--write-out", "\n%{http_code}"])
            .args(extra)
            .arg(server.http_url("/v1/register"))
            .output()
            .expect("curl runs");
        let text = String::from_utf8(out.stdout).unwrap();
        let (body, code) = text.rsplit_once('\n').unwrap();
        (code.to_string(), body.to_string())
    };
    let form = |name: &str, value: String| vec!["--form".to_string(), format!("{name}={value}")];
    let source = form("source", format!("@{}", files[0].display()));
    let target = form("target", format!("@{}", files[1].display()));
    let opts = form("options", r#"{"inlier_threshold": 0.8}"#.into());
    let id = form("id", "form-pair".into());
    let (code, body) = curl(&[source.clone(), target, opts.clone(), id].concat());
    assert_eq!(code, "200", "{body}");
    let answer: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(answer["id"], "form-pair");
    let rows: Vec<f64> = serde_json::from_value::<Vec<Vec<f64>>>(answer["transform"].clone())
        .unwrap()
        .concat();
    let d = rows
        .iter()
        .zip(&pair.transform)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(d < 1e-6, "multipart and gRPC differ by {d}");
    // a missing part and an unknown one are named
    let (code, body) = curl(&[source.clone(), opts].concat());
    assert_eq!(code, "400", "{body}");
    assert!(
        body.contains("target") && body.contains("missing"),
        "{body}"
    );
    let (code, body) = curl(&[source, form("colour", "red".into())].concat());
    assert_eq!(code, "400", "{body}");
    assert!(
        body.contains("colour") && body.contains("unknown part"),
        "{body}"
    );
}
