//! Several models in one server: `--models DIR` beside `--model`, each request answered by the
//! model it names (the default when it names none), over gRPC and HTTP.

use burn::tensor::Device;
use usip::detect::DetectOptions;
use usip::model::{Fpn, FpnConfig, ModelFiles, Provenance};
use usip::serve::json;
use usip::serve::proto as pb;

use super::harness::{ServerProcess, repo};
use super::scans::{self, request};

/// `dir/shipped` (a link to the shipped model) and `dir/tiny` (a random tiny network saved
/// as `usip train` saves one), so the two answer differently.
fn model_dir(dir: &std::path::Path) {
    std::os::unix::fs::symlink(repo().join("models/default"), dir.join("shipped")).unwrap();
    let config = FpnConfig::tiny();
    let device = Device::flex();
    device.seed(3);
    ModelFiles::new(dir.join("tiny"))
        .save(
            &Fpn::new(&config, &device),
            "tiny-test",
            "0.0.1-tiny",
            &config,
            Provenance::default(),
        )
        .unwrap();
    // a folder without a manifest is no model
    std::fs::create_dir(dir.join("notes")).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_dir_serves_each_model_by_name_over_both_transports() {
    let dir = tempfile::tempdir().unwrap();
    model_dir(dir.path());
    let models = dir.path().to_str().unwrap();
    // --model (models/default, named by its manifest) stays the default
    let server = ServerProcess::start(&["--models", models]).await;
    let mut client = server.client().await;
    let list = client
        .list_models(pb::ListModelsRequest {})
        .await
        .unwrap()
        .into_inner()
        .models;
    let shipped_version = list
        .iter()
        .find(|m| m.default)
        .and_then(|m| m.info.clone())
        .unwrap()
        .version;
    let seen: Vec<(String, bool)> = list
        .iter()
        .map(|m| (m.info.clone().unwrap().name, m.default))
        .collect();
    assert_eq!(
        seen,
        [
            ("shipped".into(), false),
            ("tiny".into(), false),
            ("usip-kitti-sim".into(), true),
        ]
    );
    let weights = std::fs::metadata(repo().join("models/default/weights.bpk"))
        .unwrap()
        .len();
    assert_eq!(list[0].memory_bytes, weights, "shipped: its weights file");
    let scan = &scans::simulated(1).scans[0];
    let options = DetectOptions {
        keypoint_count: 16,
        ..DetectOptions::default()
    };
    let mut answers = Vec::new();
    for (model, version) in [
        ("", shipped_version.as_str()),
        ("shipped", shipped_version.as_str()),
        ("tiny", "0.0.1-tiny"),
    ] {
        let r = client
            .detect(pb::DetectRequest {
                model: model.into(),
                ..request("g", scan, &options)
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.model_version, version, "gRPC model {model:?}");
        let grpc: Vec<[f32; 3]> = r.keypoints.iter().map(|k| [k.x, k.y, k.z]).collect();
        // HTTP, octet-stream with ?model=
        let query = if model.is_empty() {
            String::new()
        } else {
            format!("&model={model}")
        };
        let r: json::DetectResponse = reqwest::Client::new()
            .post(server.http_url(&format!("/v1/detect?keypoints=16&layout=xyzi{query}")))
            .header("content-type", "application/octet-stream")
            .body(scan.bytes.to_vec())
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(r.model_version, version, "HTTP model {model:?}");
        let http: Vec<[f32; 3]> = r.keypoints.iter().map(|k| k.position).collect();
        assert_eq!(grpc, http, "model {model:?}: both transports, one answer");
        answers.push(grpc);
    }
    // the same weights under two names answer alike; the tiny network answers its own way
    assert_eq!(answers[0], answers[1]);
    assert_ne!(answers[0], answers[2]);
    // registration detects both clouds on the model named
    let cloud = || pb::Cloud {
        layout: pb::Layout::Xyzi as i32,
        data: scan.bytes.clone(),
        ..Default::default()
    };
    // within the tiny network's M of 64 keypoints (a limit of that model alone)
    let options = pb::RegisterOptions {
        detect: Some(pb::DetectOptions {
            keypoint_count: Some(32),
            ..Default::default()
        }),
        ..Default::default()
    };
    for (model, version) in [("tiny", "0.0.1-tiny"), ("", shipped_version.as_str())] {
        let reply = client
            .register(pb::RegisterRequest {
                source: Some(cloud()),
                target: Some(cloud()),
                options: Some(options.clone()),
                model: model.into(),
                ..Default::default()
            })
            .await
            .expect("Register answers")
            .into_inner();
        assert_eq!(reply.model_version, version, "Register model {model:?}");
    }
    let body = serde_json::json!({
        "source": {"points": scan.cloud.points},
        "target": {"points": scan.cloud.points},
        "options": {"keypoints": 32},
        "model": "tiny",
    });
    let r: serde_json::Value = reqwest::Client::new()
        .post(server.http_url("/v1/register"))
        .json(&body)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(r["model_version"], "0.0.1-tiny", "{r}");
    // an unknown name: 404 listing the served models
    let r = reqwest::Client::new()
        .get(server.http_url("/v1/model?name=nope"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    let e: serde_json::Value = r.json().await.unwrap();
    assert_eq!(e["error_type"], "unknown_model");
    assert_eq!(
        e["error"],
        "query.name: no served model is named \"nope\"; available: shipped, tiny, usip-kitti-sim"
    );
}
