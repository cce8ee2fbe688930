//! Several models in one server: each request runs on the model it names (the default when it
//! names none), over both transports; batches never mix models; an unknown name is NOT_FOUND.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tonic::transport::Channel;

use crate::cloud::PointCloud;
use crate::detect::{DetectError, DetectOptions, Detector, Keypoint, Keypoints, StageTimings};
use crate::serve::json;
use crate::serve::proto as pb;
use crate::serve::proto::keypoint_detector_client::KeypointDetectorClient;
use crate::serve::wire::{Layout, encode_cloud};
use crate::serve::{ModelInfo, Server};

use super::fixture::{MAX_KEYPOINTS, MIN_POINTS, cloud, config, request};

/// Answers a cloud's first points moved `shift` metres along x, and records the first x of
/// every cloud of every pass: a cloud's first point marks the model it was sent to.
struct Shifted {
    shift: f32,
    passes: Mutex<Vec<Vec<f32>>>,
}

impl Shifted {
    fn new(shift: f32) -> Self {
        Self {
            shift,
            passes: Mutex::new(Vec::new()),
        }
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
        let points = cloud
            .points
            .iter()
            .take(o.keypoint_count)
            .map(|p| Keypoint {
                position: [p[0] + self.shift, p[1], p[2]],
                sigma: 0.5,
            })
            .collect();
        Ok(Keypoints {
            points,
            proposals: cloud.len(),
            timings: StageTimings::default(),
            descriptors: None,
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
        Arc::new(Shifted::new(ALPHA_SHIFT)),
        Arc::new(Shifted::new(BETA_SHIFT)),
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
    // nothing reached either model
    assert!(t.alpha.passes_after_warm_up().is_empty());
    assert!(t.beta.passes_after_warm_up().is_empty());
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
    let models: json::ModelsBody = t
        .http
        .get(t.url("/v1/models"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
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
        let m: json::ModelBody = t
            .http
            .get(t.url(path))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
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
    // the detector has no descriptors, so the registration itself may fail: the pass is the point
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
    let one = || Arc::new(Shifted::new(0.0)) as Arc<dyn Detector>;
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
