//! Several models in one server: `--models DIR` beside `--model`, each request answered by the
//! model it names (the default when it names none), over gRPC and HTTP.

use burn::tensor::Device;
use usip::descriptor::{DESCRIPTOR_RADIUS, DescriptorNet, save_descriptor};
use usip::detect::DetectOptions;
use usip::model::{Fpn, FpnConfig, ModelFiles, Provenance};
use usip::serve::json;
use usip::serve::proto as pb;

use super::harness::{ServerProcess, repo};
use super::scans::{self, request};

/// `dir/shipped` (a copy of the shipped detector without its descriptor: `--models` skips links,
/// which alias a model)
/// and `dir/tiny` ([`tiny_model`]), so the two answer differently.
fn model_dir(dir: &std::path::Path) {
    let shipped = dir.join("shipped");
    std::fs::create_dir(&shipped).unwrap();
    // the detector alone: its manifest without the descriptor section, so the catalogue holds
    // a model with a learned descriptor (tiny, and --model's) and one without
    let source = ModelFiles::new(repo().join("models/kitti-hdl64"));
    std::fs::copy(source.weights_path(), shipped.join("weights.bpk")).unwrap();
    let mut manifest = source.read_manifest().unwrap();
    manifest.descriptor = None;
    std::fs::write(
        shipped.join("manifest.json"),
        serde_json::to_vec_pretty(&manifest).unwrap(),
    )
    .unwrap();
    tiny_model(dir);
    // a folder without a manifest is no model
    std::fs::create_dir(dir.join("notes")).unwrap();
}

/// The version of [`tiny_model`]'s network.
pub const TINY_VERSION: &str = "0.0.1-tiny";

/// `dir/tiny`: a random tiny network (M = 64) saved as `usip train` saves one, with a random
/// learned descriptor saved as `usip train-descriptor` adds one.
pub fn tiny_model(dir: &std::path::Path) {
    let config = FpnConfig::tiny();
    let device = Device::flex();
    device.seed(3);
    let tiny = dir.join("tiny");
    ModelFiles::new(&tiny)
        .save(
            &Fpn::new(&config, &device),
            "tiny-test",
            TINY_VERSION,
            &config,
            Provenance::default(),
        )
        .unwrap();
    save_descriptor(
        &tiny,
        &DescriptorNet::new(&device),
        DESCRIPTOR_RADIUS,
        Provenance::default(),
    )
    .unwrap();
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
    // the learned descriptor is listed where the folder ships one, on both transports
    let plain = ["fpfh", "shot"].map(String::from).to_vec();
    let learned = ["fpfh", "shot", "learned"].map(String::from).to_vec();
    let descriptors: Vec<Vec<String>> = list
        .iter()
        .map(|m| m.info.clone().unwrap().descriptors)
        .collect();
    assert_eq!(
        descriptors,
        [plain.clone(), learned.clone(), learned.clone()]
    );
    let http: json::ModelsBody = reqwest::get(server.http_url("/v1/models"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let descriptors: Vec<&[String]> = http
        .models
        .iter()
        .map(|m| m.model.descriptors.as_slice())
        .collect();
    assert_eq!(descriptors, [&plain[..], &learned[..], &learned[..]]);
    let tiny: json::ModelBody = reqwest::get(server.http_url("/v1/model?name=tiny"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(tiny.descriptors, learned);
    let scan = &scans::simulated(1).scans[0];
    let options = DetectOptions {
        keypoint_count: 16,
        ..DetectOptions::default()
    };
    let mut answers = Vec::new();
    for (model, version) in [
        ("", shipped_version.as_str()),
        ("shipped", shipped_version.as_str()),
        ("tiny", TINY_VERSION),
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
    for (model, version) in [("tiny", TINY_VERSION), ("", shipped_version.as_str())] {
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
    // the candidates call, the odometry stream and the multipart register name theirs too
    for (model, version) in [("tiny", TINY_VERSION), ("", shipped_version.as_str())] {
        let reply = client
            .register_candidates(pb::RegisterCandidatesRequest {
                source: Some(cloud()),
                candidates: vec![cloud()],
                options: Some(options.clone()),
                model: model.into(),
                ..Default::default()
            })
            .await
            .expect("RegisterCandidates answers")
            .into_inner();
        let candidate = &reply.results[0];
        let registration = candidate
            .registration
            .as_ref()
            .unwrap_or_else(|| panic!("model {model:?}: {:?}", candidate.error));
        assert_eq!(
            registration.model_version, version,
            "candidates model {model:?}"
        );
        // the first cloud names the model, the second continues on it
        let answers = odometry(
            &mut client,
            vec![
                stream_request(cloud(), &options, model),
                stream_request(cloud(), &options, ""),
            ],
        )
        .await;
        let link = answers[1]
            .registration
            .as_ref()
            .unwrap_or_else(|| panic!("model {model:?}: {:?}", answers[1].error));
        assert_eq!(link.model_version, version, "stream model {model:?}");
        let r =
            multipart_register(&server, &scan.bytes, (!model.is_empty()).then_some(model)).await;
        assert_eq!(r.status(), 200, "multipart model {model:?}");
        let r: serde_json::Value = r.json().await.unwrap();
        assert_eq!(
            r["model_version"], version,
            "multipart model {model:?}: {r}"
        );
    }
    // a stream switching model is refused on that cloud, naming the field
    let answers = odometry(
        &mut client,
        vec![
            stream_request(cloud(), &options, "tiny"),
            stream_request(cloud(), &options, "shipped"),
        ],
    )
    .await;
    let e = answers[1].error.as_ref().expect("the switch is refused");
    assert_eq!(e.reason, "malformed");
    assert!(
        e.message
            .starts_with("model: \"shipped\" differs from this stream's model \"tiny\""),
        "{}",
        e.message
    );
    // an unknown name on each: NOT_FOUND / 404 unknown_model
    let s = client
        .register_candidates(pb::RegisterCandidatesRequest {
            source: Some(cloud()),
            candidates: vec![cloud()],
            model: "nope".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::NotFound, "{}", s.message());
    let answers = odometry(&mut client, vec![stream_request(cloud(), &options, "nope")]).await;
    let e = answers[0].error.as_ref().expect("nope is refused");
    assert_eq!(
        (e.code, e.reason.as_str()),
        (tonic::Code::NotFound as i32, "unknown_model")
    );
    let r = multipart_register(&server, &scan.bytes, Some("nope")).await;
    assert_eq!(r.status(), 404);
    let e: serde_json::Value = r.json().await.unwrap();
    assert_eq!(e["error_type"], "unknown_model", "{e}");
    // the request histogram has a series a model, and none for the unknown name
    let text = reqwest::get(server.http_url("/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for model in ["tiny", "usip-kitti-sim"] {
        for needle in [
            format!("method=\"RegisterCandidates\",model=\"{model}\",transport=\"grpc\""),
            format!("method=\"RegisterStream\",model=\"{model}\",transport=\"grpc\""),
            format!(
                "http_status=\"200\",method=\"/v1/register\",model=\"{model}\",transport=\"http\""
            ),
        ] {
            assert!(text.contains(&needle), "missing {needle}");
        }
    }
    assert!(!text.contains("model=\"nope\""));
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

fn stream_request(
    cloud: pb::Cloud,
    options: &pb::RegisterOptions,
    model: &str,
) -> pb::RegisterStreamRequest {
    pb::RegisterStreamRequest {
        cloud: Some(cloud),
        options: Some(options.clone()),
        model: model.into(),
        ..Default::default()
    }
}

/// Every answer of one `RegisterStream`.
async fn odometry(
    client: &mut pb::keypoint_detector_client::KeypointDetectorClient<tonic::transport::Channel>,
    requests: Vec<pb::RegisterStreamRequest>,
) -> Vec<pb::RegisterStreamResponse> {
    let n = requests.len();
    let mut out = client
        .register_stream(futures::stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut answers = Vec::new();
    while let Some(a) = out.message().await.unwrap() {
        answers.push(a);
    }
    assert_eq!(answers.len(), n, "one answer a cloud");
    answers
}

/// `POST /v1/register` as multipart/form-data: the scan (KITTI records) onto itself, 32
/// keypoints, with a `model` part when given.
async fn multipart_register(
    server: &ServerProcess,
    scan: &[u8],
    model: Option<&str>,
) -> reqwest::Response {
    let boundary = "usip-models-boundary";
    let mut parts: Vec<(&str, &[u8])> = vec![
        ("source", scan),
        ("target", scan),
        ("options", br#"{"keypoints": 32}"#),
    ];
    if let Some(m) = model {
        parts.push(("model", m.as_bytes()));
    }
    let mut body = Vec::new();
    for (name, data) in parts {
        body.extend_from_slice(
            format!("--{boundary}\r\ncontent-disposition: form-data; name=\"{name}\"\r\n\r\n")
                .as_bytes(),
        );
        body.extend_from_slice(data);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    reqwest::Client::new()
        .post(server.http_url("/v1/register"))
        .header(
            "content-type",
            format!("multipart/form-data; boundary={boundary}"),
        )
        .body(body)
        .send()
        .await
        .unwrap()
}
