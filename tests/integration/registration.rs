//! `Register` over gRPC, `POST /v1/register` over HTTP and the library call agree on the pose of
//! a simulated pair, which they recover against its true motion; bad requests name the field.

use usip::detect::{DetectOptions, Detector};
use usip::register::{DescriptorKind, PairSettings, Side, register_pair};
use usip::serve::proto as pb;

use super::harness::ServerProcess;
use super::scans;

fn transform_of(v: &[f64]) -> [[f64; 4]; 4] {
    assert_eq!(v.len(), 16, "a 4x4 transform");
    std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c]))
}

fn max_abs_difference(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn register_over_grpc_and_http_gives_the_library_pose_and_the_true_motion() {
    let seq = scans::simulated(2);
    let (source, target) = (&seq.scans[0], &seq.scans[1]);
    // The library call, as the server makes it: one pass over both, FPFH, then RANSAC and ICP.
    let detector = scans::in_process_detector();
    let options = DetectOptions {
        keypoint_count: 256,
        descriptor: Some(DescriptorKind::Fpfh),
        ..Default::default()
    };
    let found = detector.detect_batch(&[&source.cloud, &target.cloud], &[options, options]);
    let (s, t) = (found[0].as_ref().unwrap(), found[1].as_ref().unwrap());
    let positions = |k: &usip::detect::Keypoints| -> Vec<[f32; 3]> {
        k.points.iter().map(|p| p.position).collect()
    };
    let (sp, tp) = (positions(s), positions(t));
    let library = register_pair(
        Side {
            keypoints: &sp,
            descriptors: s.descriptors.as_ref().unwrap(),
            support: s.support.as_deref(),
        },
        Side {
            keypoints: &tp,
            descriptors: t.descriptors.as_ref().unwrap(),
            support: t.support.as_deref(),
        },
        &PairSettings::default(),
    )
    .unwrap();
    assert!(library.converged, "{}", library.reason);
    // Frame 0 into frame 1 of the simulated drive: the pose must be the true one.
    let truth = &seq.next[0];
    let estimate =
        usip::geometry::Rigid::from_3x4(&std::array::from_fn(|i| library.transform[i / 4][i % 4]));
    let (rre, rte) = estimate.inverse().compose(truth).magnitude();
    assert!(
        rte < 0.2 && rre < 1.0,
        "library pose off by {rte:.3} m, {rre:.3} deg"
    );

    let server = ServerProcess::start(&[]).await;
    let mut client = server.client().await;
    let cloud = |scan: &scans::Scan| pb::Cloud {
        layout: pb::Layout::Xyzi as i32,
        data: scan.bytes.clone(),
        ..Default::default()
    };
    let reply = client
        .register(pb::RegisterRequest {
            id: "pair".into(),
            source: Some(cloud(source)),
            target: Some(cloud(target)),
            options: None,
            ..Default::default()
        })
        .await
        .expect("Register answers")
        .into_inner();
    assert_eq!(reply.id, "pair");
    assert!(reply.converged, "{}", reply.reason);
    assert_eq!((reply.source_keypoints, reply.target_keypoints), (256, 256));
    assert_eq!(reply.information.len(), 36);
    let grpc = transform_of(&reply.transform);
    let d = max_abs_difference(&grpc, &library.transform);
    assert!(d < 1e-6, "gRPC differs from the library call by {d}");

    let body = serde_json::json!({
        "id": "pair",
        "source": {"points": source.cloud.points},
        "target": {"points": target.cloud.points},
    });
    let http = reqwest::Client::new()
        .post(server.http_url("/v1/register"))
        .json(&body)
        .send()
        .await
        .expect("HTTP request");
    assert_eq!(http.status(), 200);
    let answer: serde_json::Value = http.json().await.unwrap();
    let rows: [[f64; 4]; 4] = serde_json::from_value(answer["transform"].clone()).unwrap();
    // The JSON path drops the intensity channel, which the detector never reads.
    let d = max_abs_difference(&rows, &library.transform);
    assert!(d < 1e-6, "HTTP differs from the library call by {d}");
    assert_eq!(answer["converged"], true);
    assert_eq!(
        answer["model_version"].as_str(),
        Some(reply.model_version.as_str())
    );

    // Stored detections registered without the clouds: the RANSAC pose, no refinement.
    let features = |k: &usip::detect::Keypoints| pb::Features {
        keypoints: k
            .points
            .iter()
            .map(|p| pb::Keypoint {
                x: p.position[0],
                y: p.position[1],
                z: p.position[2],
                sigma: p.sigma,
            })
            .collect(),
        descriptors: Some(usip::serve::grpc::descriptors_to_proto(
            k.descriptors.as_ref().unwrap(),
        )),
    };
    let stored = client
        .register_features(pb::RegisterFeaturesRequest {
            id: "stored".into(),
            source: Some(features(s)),
            target: Some(features(t)),
            options: None,
        })
        .await
        .expect("RegisterFeatures answers")
        .into_inner();
    assert!(stored.fitness.is_none(), "no ICP without clouds");
    let coarse = transform_of(&stored.transform);
    let estimate = usip::geometry::Rigid::from_3x4(&std::array::from_fn(|i| coarse[i / 4][i % 4]));
    let (rre, rte) = estimate.inverse().compose(truth).magnitude();
    assert!(
        rte < 1.0 && rre < 3.0,
        "RANSAC alone off by {rte:.3} m, {rre:.3} deg"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn registration_refusals_name_the_field_and_the_limit() {
    let seq = scans::simulated(1);
    let server = ServerProcess::start(&["--max-ransac-iterations", "500"]).await;
    let mut client = server.client().await;
    let cloud = pb::Cloud {
        layout: pb::Layout::Xyzi as i32,
        data: seq.scans[0].bytes.clone(),
        ..Default::default()
    };
    let ask = |options: pb::RegisterOptions, target: Option<pb::Cloud>| pb::RegisterRequest {
        id: String::new(),
        source: Some(cloud.clone()),
        target,
        options: Some(options),
        ..Default::default()
    };
    let too_many = pb::RegisterOptions {
        max_iterations: Some(501),
        ..Default::default()
    };
    let e = client
        .register(ask(too_many, Some(cloud.clone())))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(
        e.message().contains("options.max_iterations") && e.message().contains("500"),
        "{}",
        e.message()
    );
    let e = client
        .register(ask(pb::RegisterOptions::default(), None))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("target."), "{}", e.message());
    let bad_prior = pb::RegisterOptions {
        prior: Some(pb::Pose {
            matrix: vec![2.0; 16],
        }),
        ..Default::default()
    };
    let e = client
        .register(ask(bad_prior, Some(cloud.clone())))
        .await
        .unwrap_err();
    assert!(e.message().contains("options.prior"), "{}", e.message());
    // Identical clouds: the identity, converged.
    let same = client
        .register(ask(pb::RegisterOptions::default(), Some(cloud.clone())))
        .await
        .unwrap()
        .into_inner();
    assert!(same.converged, "{}", same.reason);
    let identity = [
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ];
    let off = same
        .transform
        .iter()
        .zip(identity)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        off < 1e-3,
        "identical clouds registered {off} from the identity"
    );
}

/// Scans of different simulated streets never overlap: a pose between them is wrong whatever it
/// is, so none may come back converged under the service's rule (docs/registration.md has the
/// 200-pair figure; this is its CI-sized check).
#[test]
fn unrelated_streets_are_never_registered_with_confidence() {
    use usip::sim::SimSequence;
    use usip::sim::sensor::SensorModel;
    let sensor = SensorModel::hdl64e();
    let scans: Vec<usip::cloud::PointCloud> = (0..7u64)
        .map(|i| {
            SimSequence::plan(0x5EED_0000 + i, 40)
                .scan(&sensor, 30)
                .cloud
        })
        .collect();
    let detector = scans::in_process_detector();
    let options = DetectOptions {
        keypoint_count: 256,
        descriptor: Some(DescriptorKind::Fpfh),
        ..Default::default()
    };
    let refs: Vec<&usip::cloud::PointCloud> = scans.iter().collect();
    let found: Vec<usip::detect::Keypoints> = detector
        .detect_batch(&refs, &vec![options; refs.len()])
        .into_iter()
        .map(|r| r.expect("a simulated scan detects"))
        .collect();
    let mut accepted = Vec::new();
    for i in 0..found.len() {
        let j = (i + 1) % found.len();
        let positions = |k: &usip::detect::Keypoints| -> Vec<[f32; 3]> {
            k.points.iter().map(|p| p.position).collect()
        };
        let (sp, tp) = (positions(&found[i]), positions(&found[j]));
        let r = register_pair(
            Side {
                keypoints: &sp,
                descriptors: found[i].descriptors.as_ref().unwrap(),
                support: found[i].support.as_deref(),
            },
            Side {
                keypoints: &tp,
                descriptors: found[j].descriptors.as_ref().unwrap(),
                support: found[j].support.as_deref(),
            },
            &PairSettings::default(),
        )
        .expect("enough keypoints");
        println!("street {i} onto {j}: {}", r.reason);
        if r.converged {
            accepted.push((i, j, r.reason));
        }
    }
    assert!(
        accepted.is_empty(),
        "confident poses between unrelated streets: {accepted:?}"
    );
}

/// One plane leaves two translations and a rotation free: the registration must refuse or
/// say it has not converged, never hand back a confident pose.
#[test]
fn a_plane_gives_an_error_or_no_confident_pose() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let plane: Vec<[f32; 3]> = (0..40_000)
        .map(|_| {
            [
                rng.random_range(-40.0..40.0),
                rng.random_range(-40.0..40.0),
                -1.7 + rng.random_range(-0.02..0.02),
            ]
        })
        .collect();
    let shifted: Vec<[f32; 3]> = plane.iter().map(|p| [p[0] + 2.0, p[1], p[2]]).collect();
    let detector = scans::in_process_detector();
    let options = DetectOptions {
        keypoint_count: 256,
        descriptor: Some(DescriptorKind::Fpfh),
        ..Default::default()
    };
    let (a, b) = (
        usip::cloud::PointCloud::new(plane),
        usip::cloud::PointCloud::new(shifted),
    );
    let found = detector.detect_batch(&[&a, &b], &[options, options]);
    let (Ok(s), Ok(t)) = (&found[0], &found[1]) else {
        // A clear refusal is an answer too.
        return println!(
            "refused: {:?}",
            found.iter().map(|r| r.as_ref().err()).collect::<Vec<_>>()
        );
    };
    let positions = |k: &usip::detect::Keypoints| -> Vec<[f32; 3]> {
        k.points.iter().map(|p| p.position).collect()
    };
    let (sp, tp) = (positions(s), positions(t));
    match register_pair(
        Side {
            keypoints: &sp,
            descriptors: s.descriptors.as_ref().unwrap(),
            support: s.support.as_deref(),
        },
        Side {
            keypoints: &tp,
            descriptors: t.descriptors.as_ref().unwrap(),
            support: t.support.as_deref(),
        },
        &PairSettings::default(),
    ) {
        Ok(r) => {
            println!("plane: {}", r.reason);
            assert!(!r.converged, "a confident pose on one plane: {}", r.reason);
            assert!(r.reason.contains("constraint"), "{}", r.reason);
        }
        Err(e) => println!("refused: {e}"),
    }
}
