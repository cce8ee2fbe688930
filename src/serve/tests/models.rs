//! Several models in one server: each request runs on the model it names (the default when it
//! names none), over both transports, registrations included; batches never mix models; an
//! unknown name is NOT_FOUND; the request histogram is labelled by the model that ran.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tonic::transport::Channel;

use crate::cloud::PointCloud;
use crate::detect::{DetectError, DetectOptions, Detector, Keypoint, Keypoints, StageTimings};
use crate::register::Descriptors;
use crate::serve::json;
use crate::serve::proto as pb;
use crate::serve::proto::keypoint_detector_client::KeypointDetectorClient;
use crate::serve::wire::{Layout, encode_cloud};
use crate::serve::{ModelInfo, Server};

use super::fixture::{MAX_KEYPOINTS, MIN_POINTS, cloud, config, get_json, request};

/// Answers a cloud's first points (at most `cap` of them) moved `shift` metres along x, and
/// records the first x of every cloud of every pass: a cloud's first point marks the model it
/// was sent to. Asked for descriptors, keypoint i gets one that depends on i alone, so two
/// clouds of equally many points match point by point and register exactly.
struct Shifted {
    shift: f32,
    cap: usize,
    passes: Mutex<Vec<Vec<f32>>>,
}

impl Shifted {
    fn new(shift: f32, cap: usize) -> Self {
        Self {
            shift,
            cap,
            passes: Mutex::new(Vec::new()),
        }
    }

    /// Clouds this model detected after the warm-up pass.
    fn clouds_after_warm_up(&self) -> usize {
        self.passes_after_warm_up().iter().map(Vec::len).sum()
    }

    /// The first-point markers of each pass after the warm-up one.
    fn passes_after_warm_up(&self) -> Vec<Vec<f32>> {
        self.passes
            .lock()
            .unwrap()
            .iter()
            .skip(1)
            .cloned()
            .collect()
    }
}

impl Detector for Shifted {
    fn name(&self) -> &str {
        "shifted"
    }

    fn max_keypoints(&self) -> usize {
        MAX_KEYPOINTS
    }

    fn detect(&self, cloud: &PointCloud, o: &DetectOptions) -> Result<Keypoints, DetectError> {
        o.validate(MAX_KEYPOINTS)?;
        let points: Vec<Keypoint> = cloud
            .points
            .iter()
            .take(o.keypoint_count.min(self.cap))
            .map(|p| Keypoint {
                position: [p[0] + self.shift, p[1], p[2]],
                sigma: 0.5,
            })
            .collect();
        let descriptors = o.descriptor.map(|kind| {
            let dim = kind.dim();
            Descriptors {
                kind,
                dim,
                radius: o.descriptor_radius.unwrap_or(1.5),
                data: (0..points.len())
                    .flat_map(|i| (0..dim).map(move |d| ((i + 1) as f32 * (d + 1) as f32).sin()))
                    .collect(),
            }
        });
        Ok(Keypoints {
            points,
            proposals: cloud.len(),
            timings: StageTimings::default(),
            descriptors,
            support: None,
        })
    }

    fn detect_batch(
        &self,
        clouds: &[&PointCloud],
        options: &[DetectOptions],
    ) -> Vec<Result<Keypoints, DetectError>> {
        // long enough that clouds sent together queue behind the pass and share the next one
        std::thread::sleep(Duration::from_millis(30));
        self.passes
            .lock()
            .unwrap()
            .push(clouds.iter().map(|c| c.points[0][0]).collect());
        clouds
            .iter()
            .zip(options)
            .map(|(c, o)| self.detect(c, o))
            .collect()
    }
}

const ALPHA_SHIFT: f32 = 0.0;
const BETA_SHIFT: f32 = 100.0;
/// Keypoints each model finds at most: a registration's inliers tell the models apart.
const ALPHA_CAP: usize = 30;
const BETA_CAP: usize = 20;

fn info(name: &str, version: &str, memory_bytes: u64) -> ModelInfo {
    ModelInfo {
        name: name.into(),
        version: version.into(),
        memory_bytes,
        ..ModelInfo::for_tests(MIN_POINTS, MAX_KEYPOINTS)
    }
}

struct Two {
    server: Server,
    alpha: Arc<Shifted>,
    beta: Arc<Shifted>,
    http: reqwest::Client,
}

/// alpha and beta served at once, beta the default (not the first by name, so "default"
/// is not mistaken for "first").
async fn two() -> Two {
    let (alpha, beta) = (
        Arc::new(Shifted::new(ALPHA_SHIFT, ALPHA_CAP)),
        Arc::new(Shifted::new(BETA_SHIFT, BETA_CAP)),
    );
    let mut server = Server::start_models(
        &config(),
        vec![
            (
                alpha.clone() as Arc<dyn Detector>,
                info("alpha", "1.0.0-alpha", 1000),
            ),
            (
                beta.clone() as Arc<dyn Detector>,
                info("beta", "2.0.0-beta", 2000),
            ),
        ],
        Some("beta"),
    )
    .await
    .expect("server starts");
    server.wait_ready().await.expect("both models warm up");
    Two {
        server,
        alpha,
        beta,
        http: reqwest::Client::new(),
    }
}

impl Two {
    async fn grpc(&self) -> KeypointDetectorClient<Channel> {
        let channel = Channel::from_shared(format!("http://{}", self.server.grpc_addr))
            .unwrap()
            .connect()
            .await
            .unwrap();
        KeypointDetectorClient::new(channel)
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.server.http_addr)
    }

    async fn metrics(&self) -> String {
        let r = self.http.get(self.url("/metrics")).send().await.unwrap();
        r.text().await.unwrap()
    }

    /// `POST /v1/register` as multipart/form-data (XYZ records), with a `model` part when given.
    async fn multipart_register(
        &self,
        source: &PointCloud,
        target: &PointCloud,
        model: Option<&str>,
    ) -> reqwest::Response {
        let boundary = "usip-models-test-boundary";
        let mut parts: Vec<(&str, Vec<u8>)> = vec![
            ("source", encode_cloud(source, Layout::Xyz)),
            ("target", encode_cloud(target, Layout::Xyz)),
            ("layout", b"xyz".to_vec()),
        ];
        if let Some(m) = model {
            parts.push(("model", m.as_bytes().to_vec()));
        }
        let mut body = Vec::new();
        for (name, data) in parts {
            body.extend_from_slice(
                format!("--{boundary}\r\ncontent-disposition: form-data; name=\"{name}\"\r\n\r\n")
                    .as_bytes(),
            );
            body.extend_from_slice(&data);
            body.extend_from_slice(b"\r\n");
        }
        body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
        self.http
            .post(self.url("/v1/register"))
            .header(
                "content-type",
                format!("multipart/form-data; boundary={boundary}"),
            )
            .body(body)
            .send()
            .await
            .unwrap()
    }
}

/// A cloud as XYZ records.
fn wire(c: &PointCloud) -> pb::Cloud {
    pb::Cloud {
        layout: pb::Layout::Xyz as i32,
        data: encode_cloud(c, Layout::Xyz).into(),
        ..Default::default()
    }
}

/// `base` moved by `t` (source into target: the pose that registers `base` onto it).
fn moved(base: &PointCloud, t: [f32; 3]) -> PointCloud {
    PointCloud::new(
        base.points
            .iter()
            .map(|p| [p[0] + t[0], p[1] + t[1], p[2] + t[2]])
            .collect(),
    )
}

fn stream_request(id: &str, c: &PointCloud, model: &str) -> pb::RegisterStreamRequest {
    pb::RegisterStreamRequest {
        id: id.into(),
        cloud: Some(wire(c)),
        options: None,
        model: model.into(),
    }
}

/// Every answer of one `RegisterStream`.
async fn odometry(
    c: &mut KeypointDetectorClient<Channel>,
    requests: Vec<pb::RegisterStreamRequest>,
) -> Vec<pb::RegisterStreamResponse> {
    let n = requests.len();
    let mut out = c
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

/// Fails unless the translation of a row-major 4x4 pose is `want` (the registrations here are
/// exact up to float rounding).
fn assert_translation(pose: &[f64], want: [f32; 3], what: &str) {
    assert_eq!(pose.len(), 16, "{what}: {pose:?}");
    let got = [pose[3], pose[7], pose[11]];
    let off = (0..3)
        .map(|i| (got[i] - want[i] as f64).abs())
        .fold(0.0, f64::max);
    assert!(off < 1e-3, "{what}: translation {got:?}, expected {want:?}");
}

/// A cloud whose first point is at x = `marker`.
fn marked(marker: f32, seed: u64) -> PointCloud {
    let mut c = cloud(40, seed);
    c.points[0] = [marker, 0.0, 0.0];
    c
}

fn named(model: &str, r: pb::DetectRequest) -> pb::DetectRequest {
    pb::DetectRequest {
        model: model.into(),
        ..r
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_request_gets_the_answer_of_the_model_it_names_over_both_transports() {
    let t = two().await;
    let mut c = t.grpc().await;
    let cl = marked(3.0, 1);
    // gRPC: named, and the default when empty
    for (model, version, shift) in [
        ("alpha", "1.0.0-alpha", ALPHA_SHIFT),
        ("beta", "2.0.0-beta", BETA_SHIFT),
        ("", "2.0.0-beta", BETA_SHIFT),
    ] {
        let r = c
            .detect(named(model, request("g", &cl, None)))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.model_version, version, "gRPC model {model:?}");
        assert_eq!(r.keypoints[0].x, 3.0 + shift, "gRPC model {model:?}");
    }
    // HTTP: a JSON body's "model", a binary body's ?model=, and neither
    for (model, version, shift) in [
        (Some("alpha"), "1.0.0-alpha", ALPHA_SHIFT),
        (Some("beta"), "2.0.0-beta", BETA_SHIFT),
        (None, "2.0.0-beta", BETA_SHIFT),
    ] {
        let body = json::DetectRequest {
            id: None,
            points: cl.points.clone(),
            options: DetectOptions::default(),
            model: model.map(str::to_string),
        };
        let r: json::DetectResponse = t
            .http
            .post(t.url("/v1/detect"))
            .json(&body)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(r.model_version, version, "JSON model {model:?}");
        assert_eq!(r.keypoints[0].position[0], 3.0 + shift);
        let query = model.map_or(String::new(), |m| format!("?model={m}"));
        let r: json::DetectResponse = t
            .http
            .post(t.url(&format!("/v1/detect{query}")))
            .header("content-type", "application/octet-stream")
            .body(encode_cloud(&cl, Layout::Xyz))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(r.model_version, version, "binary model {model:?}");
        assert_eq!(r.keypoints[0].position[0], 3.0 + shift);
    }
    // a stream's scans each pick their own model
    let scans = futures::stream::iter(vec![
        named("alpha", request("s0", &cl, None)),
        named("beta", request("s1", &cl, None)),
    ]);
    let mut out = c.detect_stream(scans).await.unwrap().into_inner();
    let first = out.message().await.unwrap().unwrap();
    let second = out.message().await.unwrap().unwrap();
    assert_eq!(
        (first.model_version.as_str(), second.model_version.as_str()),
        ("1.0.0-alpha", "2.0.0-beta")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_registration_call_detects_on_the_model_it_names() {
    let t = two().await;
    let mut c = t.grpc().await;
    let base = cloud(40, 7);
    let (t1, t2) = ([1.5f32, -0.5, 0.25], [-2.0f32, 1.0, 0.0]);
    let back = [-t1[0], -t1[1], -t1[2]];
    for (model, version, cap) in [
        ("alpha", "1.0.0-alpha", ALPHA_CAP),
        ("beta", "2.0.0-beta", BETA_CAP),
        ("", "2.0.0-beta", BETA_CAP),
    ] {
        let before = [
            t.alpha.clouds_after_warm_up(),
            t.beta.clouds_after_warm_up(),
        ];
        let cap32 = cap as u32;
        // one source against two candidates: each registered exactly, on the named model
        let reply = c
            .register_candidates(pb::RegisterCandidatesRequest {
                id: "loop".into(),
                source: Some(wire(&base)),
                candidates: vec![wire(&moved(&base, t1)), wire(&moved(&base, t2))],
                options: None,
                model: model.into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(reply.results.len(), 2);
        for (i, (r, shift)) in reply.results.iter().zip([t1, t2]).enumerate() {
            let what = format!("candidates, model {model:?}, candidate {i}");
            let reg = r
                .registration
                .as_ref()
                .unwrap_or_else(|| panic!("{what}: {:?}", r.error));
            assert_eq!(reg.model_version, version, "{what}");
            assert!(reg.converged, "{what}: {}", reg.reason);
            assert_eq!(
                (reg.source_keypoints, reg.target_keypoints, reg.inliers),
                (cap32, cap32, cap32),
                "{what}: every keypoint of this model's count is an inlier"
            );
            assert_eq!(r.score, cap as f64, "{what}");
            assert_translation(&reg.transform, shift, &what);
        }
        assert_eq!(reply.best, Some(0), "equal scores: the first");
        // a stream naming its model on the first cloud (and repeating it on the third)
        let answers = odometry(
            &mut c,
            vec![
                stream_request("s0", &base, model),
                stream_request("s1", &moved(&base, t1), ""),
                stream_request(
                    "s2",
                    &moved(&base, [2.0 * t1[0], 2.0 * t1[1], 2.0 * t1[2]]),
                    model,
                ),
            ],
        )
        .await;
        let what = format!("stream, model {model:?}");
        assert!(
            answers.iter().all(|a| a.error.is_none()),
            "{what}: {answers:?}"
        );
        assert!(
            answers[0].registration.is_none(),
            "{what}: the first starts the chain"
        );
        assert_translation(&answers[0].pose, [0.0; 3], &what);
        for (i, pose) in [
            (1, back),
            (2, [2.0 * back[0], 2.0 * back[1], 2.0 * back[2]]),
        ] {
            let reg = answers[i]
                .registration
                .as_ref()
                .expect("a later cloud registers");
            assert_eq!(reg.model_version, version, "{what}, cloud {i}");
            assert_eq!(reg.inliers, cap32, "{what}, cloud {i}");
            assert_translation(&reg.transform, back, &format!("{what}, cloud {i}"));
            assert_translation(&answers[i].pose, pose, &format!("{what}, pose {i}"));
        }
        // the multipart register, its `model` part naming the model (absent for the default)
        let r = t
            .multipart_register(
                &base,
                &moved(&base, t1),
                (!model.is_empty()).then_some(model),
            )
            .await;
        assert_eq!(r.status(), 200, "multipart, model {model:?}");
        let body: crate::serve::register::RegisterResponseBody = r.json().await.unwrap();
        let what = format!("multipart, model {model:?}");
        assert_eq!(body.model_version, version, "{what}");
        assert_eq!(
            (body.source_keypoints, body.registration.inliers),
            (cap, cap),
            "{what}"
        );
        assert!(
            body.registration.converged,
            "{what}: {}",
            body.registration.reason
        );
        let flat: Vec<f64> = body
            .registration
            .transform
            .iter()
            .flatten()
            .copied()
            .collect();
        assert_translation(&flat, t1, &what);
        // 3 clouds of candidates, 3 of the stream, 2 of the multipart: all on the named model
        let after = [
            t.alpha.clouds_after_warm_up(),
            t.beta.clouds_after_warm_up(),
        ];
        let expected = if version == "1.0.0-alpha" {
            [8, 0]
        } else {
            [0, 8]
        };
        assert_eq!(
            [after[0] - before[0], after[1] - before[1]],
            expected,
            "model {model:?}"
        );
    }
    // a stream that names another model mid-way is refused on that cloud, naming the field; the
    // next cloud registers onto the last good one, on the stream's model
    let answers = odometry(
        &mut c,
        vec![
            stream_request("s0", &base, "alpha"),
            stream_request("s1", &moved(&base, t1), "beta"),
            stream_request("s2", &moved(&base, t1), ""),
        ],
    )
    .await;
    let e = answers[1].error.as_ref().expect("the switch is refused");
    assert_eq!(
        (e.code, e.reason.as_str()),
        (tonic::Code::InvalidArgument as i32, "malformed")
    );
    assert!(
        e.message
            .starts_with("model: \"beta\" differs from this stream's model \"alpha\""),
        "{}",
        e.message
    );
    let reg = answers[2]
        .registration
        .as_ref()
        .expect("the stream goes on");
    assert_eq!(
        (reg.model_version.as_str(), reg.inliers),
        ("1.0.0-alpha", ALPHA_CAP as u32)
    );
    assert_translation(&reg.transform, back, "after the refused switch");
    // the request histogram carries each model's own series
    let text = t.metrics().await;
    for m in ["alpha", "beta"] {
        for method in ["RegisterCandidates", "RegisterStream"] {
            let needle = format!(
                "grpc_code=\"OK\",http_status=\"\",method=\"{method}\",model=\"{m}\",transport=\"grpc\""
            );
            assert!(text.contains(&needle), "missing {needle}");
        }
        let needle = format!(
            "grpc_code=\"\",http_status=\"200\",method=\"/v1/register\",model=\"{m}\",transport=\"http\""
        );
        assert!(text.contains(&needle), "missing {needle}");
    }
    // the refused switch is labelled by the (served) model it named
    assert!(text.contains(
        "usip_request_duration_seconds_count{grpc_code=\"INVALID_ARGUMENT\",http_status=\"\",method=\"RegisterStream\",model=\"beta\",transport=\"grpc\"} 1"
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_model_is_not_found_and_lists_the_served_ones() {
    let t = two().await;
    let mut c = t.grpc().await;
    let cl = marked(1.0, 2);
    let s = c
        .detect(named("gamma", request("g", &cl, None)))
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::NotFound);
    assert_eq!(
        s.message(),
        "model: no served model is named \"gamma\"; available: alpha, beta"
    );
    assert_eq!(
        s.metadata().get("x-usip-error-type").unwrap(),
        "unknown_model"
    );
    let s = c
        .get_model(pb::GetModelRequest {
            name: Some("gamma".into()),
        })
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::NotFound);
    assert!(s.message().starts_with("name: "), "{}", s.message());
    // HTTP: a JSON field, a query parameter and the model route
    let body = json::DetectRequest {
        id: None,
        points: cl.points.clone(),
        options: DetectOptions::default(),
        model: Some("gamma".into()),
    };
    let json_refusal = t
        .http
        .post(t.url("/v1/detect"))
        .json(&body)
        .send()
        .await
        .unwrap();
    let binary_refusal = t
        .http
        .post(t.url("/v1/detect?model=gamma"))
        .header("content-type", "application/octet-stream")
        .body(encode_cloud(&cl, Layout::Xyz))
        .send()
        .await
        .unwrap();
    let model_refusal = t
        .http
        .get(t.url("/v1/model?name=gamma"))
        .send()
        .await
        .unwrap();
    for (response, field) in [
        (json_refusal, "model"),
        (binary_refusal, "query.model"),
        (model_refusal, "query.name"),
    ] {
        assert_eq!(response.status(), 404);
        let e: crate::serve::error::ErrorBody = response.json().await.unwrap();
        assert_eq!(e.error_type, "unknown_model");
        assert_eq!(
            e.error,
            format!("{field}: no served model is named \"gamma\"; available: alpha, beta")
        );
    }
    let s = c
        .register(pb::RegisterRequest {
            model: "gamma".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::NotFound);
    let gamma = "model: no served model is named \"gamma\"; available: alpha, beta";
    let s = c
        .register_candidates(pb::RegisterCandidatesRequest {
            source: Some(wire(&cl)),
            candidates: vec![wire(&cl)],
            model: "gamma".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::NotFound);
    assert_eq!(s.message(), gamma);
    assert_eq!(
        s.metadata().get("x-usip-error-type").unwrap(),
        "unknown_model"
    );
    // a stream's cloud naming an unknown model is answered NOT_FOUND and the stream goes on
    let answers = odometry(
        &mut c,
        vec![
            stream_request("s0", &cl, "gamma"),
            stream_request("s1", &cl, ""),
        ],
    )
    .await;
    let e = answers[0].error.as_ref().expect("gamma is refused");
    assert_eq!(
        (e.code, e.reason.as_str(), e.message.as_str()),
        (tonic::Code::NotFound as i32, "unknown_model", gamma)
    );
    // the refused cloud started no chain, so the next one is the first (on the default model)
    assert!(answers[1].error.is_none() && answers[1].registration.is_none());
    assert_eq!(t.beta.clouds_after_warm_up(), 1);
    let r = t.multipart_register(&cl, &cl, Some("gamma")).await;
    assert_eq!(r.status(), 404);
    let e: crate::serve::error::ErrorBody = r.json().await.unwrap();
    assert_eq!(
        (e.error_type.as_str(), e.error.as_str()),
        ("unknown_model", gamma)
    );
    // refusals before a model resolved carry no model label, and a caller's name never becomes one
    let text = t.metrics().await;
    for needle in [
        "grpc_code=\"NOT_FOUND\",http_status=\"\",method=\"RegisterCandidates\",model=\"\",transport=\"grpc\"",
        "grpc_code=\"NOT_FOUND\",http_status=\"\",method=\"RegisterStream\",model=\"\",transport=\"grpc\"",
        "grpc_code=\"\",http_status=\"404\",method=\"/v1/register\",model=\"\",transport=\"http\"",
    ] {
        assert!(text.contains(needle), "missing {needle}");
    }
    assert!(!text.contains("model=\"gamma\""), "{text}");
    // nothing reached alpha, and beta only the stream's second cloud
    assert!(t.alpha.passes_after_warm_up().is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn list_models_and_get_model_describe_each_model() {
    let t = two().await;
    let mut c = t.grpc().await;
    let list = c
        .list_models(pb::ListModelsRequest {})
        .await
        .unwrap()
        .into_inner()
        .models;
    let seen: Vec<(String, String, bool, u64)> = list
        .iter()
        .map(|m| {
            let info = m.info.as_ref().unwrap();
            (
                info.name.clone(),
                info.version.clone(),
                m.default,
                m.memory_bytes,
            )
        })
        .collect();
    assert_eq!(
        seen,
        [
            ("alpha".into(), "1.0.0-alpha".into(), false, 1000),
            ("beta".into(), "2.0.0-beta".into(), true, 2000),
        ]
    );
    for (name, version) in [
        (None, "2.0.0-beta"),
        (Some(""), "2.0.0-beta"),
        (Some("alpha"), "1.0.0-alpha"),
    ] {
        let m = c
            .get_model(pb::GetModelRequest {
                name: name.map(str::to_string),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(m.version, version, "GetModel {name:?}");
        assert_eq!(m.limits.unwrap().max_keypoints as usize, MAX_KEYPOINTS);
    }
    let models: json::ModelsBody = get_json(&t.http, &t.url("/v1/models")).await;
    let seen: Vec<(&str, bool, u64)> = models
        .models
        .iter()
        .map(|m| (m.model.name.as_str(), m.default, m.memory_bytes))
        .collect();
    assert_eq!(seen, [("alpha", false, 1000), ("beta", true, 2000)]);
    for (path, version) in [
        ("/v1/model", "2.0.0-beta"),
        ("/v1/model?name=alpha", "1.0.0-alpha"),
    ] {
        let m: json::ModelBody = get_json(&t.http, &t.url(path)).await;
        assert_eq!(m.version, version, "{path}");
    }
    let text = t
        .http
        .get(t.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for needle in [
        "usip_model_info{name=\"alpha\",sha256=\"",
        "usip_model_info{name=\"beta\",sha256=\"",
        "usip_model_memory_bytes{model=\"alpha\"} 1000",
        "usip_model_memory_bytes{model=\"beta\"} 2000",
    ] {
        assert!(text.contains(needle), "missing {needle}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batches_form_per_model_and_never_mix() {
    let t = two().await;
    let c = t.grpc().await;
    // a cloud's first x says which model it was sent to
    let (to_alpha, to_beta) = (1.0f32, 2.0f32);
    let batch = |model: &str, marker: f32, seed: u64| pb::DetectBatchRequest {
        requests: (0..3)
            .map(|i| request(&i.to_string(), &marked(marker, seed + i), None))
            .collect(),
        model: model.into(),
    };
    let http_batch = |model: &str, marker: f32| json::DetectBatchRequest {
        requests: (0..3)
            .map(|i| json::DetectRequest {
                id: Some(i.to_string()),
                points: marked(marker, 10 + i).points,
                options: DetectOptions::default(),
                model: None,
            })
            .collect(),
        model: Some(model.into()),
    };
    // all in flight at once, over both transports
    let (mut c1, mut c2) = (c.clone(), c.clone());
    let (a, b, ha, hb) = tokio::join!(
        c1.detect_batch(batch("alpha", to_alpha, 0)),
        c2.detect_batch(batch("", to_beta, 3)),
        t.http
            .post(t.url("/v1/detect/batch"))
            .json(&http_batch("alpha", to_alpha))
            .send(),
        t.http
            .post(t.url("/v1/detect/batch"))
            .json(&http_batch("beta", to_beta))
            .send(),
    );
    for (results, version, x) in [
        (
            a.unwrap().into_inner().results,
            "1.0.0-alpha",
            to_alpha + ALPHA_SHIFT,
        ),
        (
            b.unwrap().into_inner().results,
            "2.0.0-beta",
            to_beta + BETA_SHIFT,
        ),
    ] {
        assert_eq!(results.len(), 3);
        for r in results {
            assert_eq!(r.error, None);
            assert_eq!(r.model_version, version);
            assert_eq!(r.keypoints[0].x, x);
        }
    }
    for (response, version) in [(ha, "1.0.0-alpha"), (hb, "2.0.0-beta")] {
        let body: json::DetectBatchResponse = response.unwrap().json().await.unwrap();
        assert_eq!(body.results.len(), 3);
        for item in body.results {
            assert_eq!(item.response.unwrap().model_version, version);
        }
    }
    let (alpha, beta) = (
        t.alpha.passes_after_warm_up(),
        t.beta.passes_after_warm_up(),
    );
    assert_eq!(alpha.iter().map(Vec::len).sum::<usize>(), 6, "{alpha:?}");
    assert_eq!(beta.iter().map(Vec::len).sum::<usize>(), 6, "{beta:?}");
    assert!(alpha.iter().flatten().all(|x| *x == to_alpha), "{alpha:?}");
    assert!(beta.iter().flatten().all(|x| *x == to_beta), "{beta:?}");
    // a registration's two clouds go to the model it names
    let wire = |marker: f32, seed: u64| pb::Cloud {
        layout: pb::Layout::Xyz as i32,
        data: encode_cloud(&marked(marker, seed), Layout::Xyz).into(),
        ..Default::default()
    };
    let before = t.alpha.passes_after_warm_up().len();
    // the registration's answer is checked below (every_registration_call_...): the pass is the point
    let _ = c
        .clone()
        .register(pb::RegisterRequest {
            source: Some(wire(to_alpha, 30)),
            target: Some(wire(to_alpha, 31)),
            model: "alpha".into(),
            ..Default::default()
        })
        .await;
    let alpha = t.alpha.passes_after_warm_up();
    let registered: Vec<f32> = alpha[before..].iter().flatten().copied().collect();
    assert_eq!(registered, [to_alpha, to_alpha], "{alpha:?}");
    // an item naming another model than its batch is refused by its index, the rest run
    let mut mixed = batch("alpha", to_alpha, 20);
    mixed.requests[1].model = "beta".into();
    let results = c
        .clone()
        .detect_batch(mixed)
        .await
        .unwrap()
        .into_inner()
        .results;
    let e = results[1].error.as_ref().unwrap();
    assert_eq!(e.reason, "malformed");
    assert!(
        e.message.starts_with("requests[1].model: \"beta\" differs"),
        "{}",
        e.message
    );
    assert!(results[0].error.is_none() && results[2].error.is_none());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_duplicate_name_or_an_unknown_default_refuses_to_start() {
    let one = || Arc::new(Shifted::new(0.0, MAX_KEYPOINTS)) as Arc<dyn Detector>;
    let e = Server::start_models(
        &config(),
        vec![(one(), info("a", "1", 0)), (one(), info("a", "2", 0))],
        None,
    )
    .await
    .err()
    .expect("a name served twice is refused");
    assert_eq!(
        e.to_string(),
        "models: two models are named \"a\"; each served model needs its own name"
    );
    let e = Server::start_models(&config(), vec![(one(), info("a", "1", 0))], Some("b"))
        .await
        .err()
        .expect("an unknown default is refused");
    assert_eq!(
        e.to_string(),
        "models: --default-model \"b\" is not among the served models (a)"
    );
}

/// A random tiny USIP detector, described as `usip serve` describes a loaded one; with a learned
/// descriptor (random weights, 2 m radius) when `learned`.
fn usip_model(name: &str, learned: bool) -> (Arc<dyn Detector>, ModelInfo) {
    use crate::descriptor::{DescriptorNet, LearnedDescriptor};
    use crate::detect::UsipDetector;
    let mut detector = UsipDetector::random(crate::model::FpnConfig::tiny(), 3);
    if learned {
        let device = burn::tensor::Device::default();
        let net = LearnedDescriptor::from_net(&DescriptorNet::new(&device), 2.0);
        detector.set_learned_descriptor(Some(Arc::new(net)));
    }
    let info = ModelInfo {
        name: name.into(),
        version: "0.0.1".into(),
        config: serde_json::to_value(detector.config()).unwrap(),
        sha256: detector.manifest().weights_sha256.clone(),
        min_points: detector.min_points(),
        max_keypoints: detector.max_keypoints(),
        memory_bytes: 0,
        descriptors: ModelInfo::descriptors_of(&detector),
    };
    (Arc::new(detector), info)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_model_lists_the_descriptors_it_serves_and_serves_them() {
    let mut server = Server::start_models(
        &crate::serve::ServeConfig::local(),
        vec![usip_model("learned", true), usip_model("plain", false)],
        Some("plain"),
    )
    .await
    .expect("server starts");
    server.wait_ready().await.expect("both models warm up");
    let http = reqwest::Client::new();
    let url = |path: &str| format!("http://{}{path}", server.http_addr);
    let channel = Channel::from_shared(format!("http://{}", server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut c = KeypointDetectorClient::new(channel);
    let with = ["fpfh", "shot", "learned"].map(String::from).to_vec();
    let without = ["fpfh", "shot"].map(String::from).to_vec();
    let listed: Vec<(String, Vec<String>)> = c
        .list_models(pb::ListModelsRequest {})
        .await
        .unwrap()
        .into_inner()
        .models
        .into_iter()
        .map(|m| {
            let info = m.info.unwrap();
            (info.name, info.descriptors)
        })
        .collect();
    assert_eq!(
        listed,
        [
            ("learned".to_string(), with.clone()),
            ("plain".to_string(), without.clone())
        ]
    );
    let models: json::ModelsBody = get_json(&http, &url("/v1/models")).await;
    let listed: Vec<(&str, &[String])> = models
        .models
        .iter()
        .map(|m| (m.model.name.as_str(), m.model.descriptors.as_slice()))
        .collect();
    assert_eq!(
        listed,
        [("learned", with.as_slice()), ("plain", without.as_slice())]
    );
    for (name, want) in [(None, &without), (Some("learned"), &with)] {
        let m = c
            .get_model(pb::GetModelRequest {
                name: name.map(str::to_string),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(&m.descriptors, want, "GetModel {name:?}");
        let path = name.map_or("/v1/model".to_string(), |n| format!("/v1/model?name={n}"));
        let m: json::ModelBody = get_json(&http, &url(&path)).await;
        assert_eq!(&m.descriptors, want, "{path}");
    }
    // the lists tell what a request gets: the learned descriptor on one model, a refusal on the other
    let cl = cloud(2000, 41);
    let learned = pb::DetectOptions {
        keypoint_count: Some(16),
        descriptor: pb::Descriptor::Learned as i32,
        ..Default::default()
    };
    let d = c
        .detect(named("learned", request("l", &cl, Some(learned))))
        .await
        .unwrap()
        .into_inner();
    let descriptors = d.descriptors.expect("the learned descriptor");
    assert_eq!(descriptors.dim, 32);
    let s = c
        .detect(named("plain", request("p", &cl, Some(learned))))
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::InvalidArgument);
    assert!(
        s.message()
            .starts_with("options: descriptor: this model ships no learned descriptor"),
        "{}",
        s.message()
    );
}
