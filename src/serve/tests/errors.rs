//! The error table of issue 7 on both transports: each case's status and a message naming field and limit.

use std::time::Duration;

use http::StatusCode;
use tonic::Code;

use super::fixture::{Fixture, MAX_KEYPOINTS, cloud, config, request, wait_until};
use crate::serve::error::{ERROR_TYPE_HEADER, ErrorBody};
use crate::serve::proto as pb;
use crate::serve::wire::{Layout, encode_cloud};

/// Name, request, expected code, reason, and what the message must contain.
type GrpcCase<'a> = (&'a str, pb::DetectRequest, Code, &'a str, Vec<&'a str>);
/// Name, path, content type, body, expected status, reason, and what the message must contain.
type HttpCase<'a> = (
    &'a str,
    &'a str,
    &'a str,
    Vec<u8>,
    StatusCode,
    &'a str,
    Vec<&'a str>,
);

fn check_status(s: &tonic::Status, code: Code, reason: &str, needles: &[&str]) {
    assert_eq!(s.code(), code, "{s:?}");
    if !reason.is_empty() {
        assert_eq!(
            s.metadata()
                .get(ERROR_TYPE_HEADER)
                .and_then(|v| v.to_str().ok()),
            Some(reason),
            "{s:?}"
        );
    }
    for n in needles {
        assert!(s.message().contains(n), "{:?} lacks {n:?}", s.message());
    }
}

fn raw(layout: pb::Layout, data: Vec<u8>) -> pb::DetectRequest {
    pb::DetectRequest {
        id: "r".into(),
        cloud: Some(pb::Cloud {
            layout: layout as i32,
            data: data.into(),
            ..Default::default()
        }),
        options: None,
        ..Default::default()
    }
}

fn with_options(o: pb::DetectOptions) -> pb::DetectRequest {
    request("r", &cloud(50, 1), Some(o))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_error_table() {
    let f = Fixture::start(config(), super::fixture::EchoDetector::new(Duration::ZERO)).await;
    let mut c = f.grpc().await;
    let xyz = |n: usize| encode_cloud(&cloud(n, 3), Layout::Xyz);
    let mut nan = xyz(20);
    nan[5 * 12 + 8..5 * 12 + 12].copy_from_slice(&f32::NAN.to_le_bytes());
    let mut inf = xyz(20);
    inf[7 * 12..7 * 12 + 4].copy_from_slice(&f32::NEG_INFINITY.to_le_bytes());
    let max_k = MAX_KEYPOINTS.to_string();
    let cases: Vec<GrpcCase> = vec![
        (
            "empty",
            raw(pb::Layout::Xyz, vec![]),
            Code::InvalidArgument,
            "empty_cloud",
            vec!["cloud.data", "empty", "8 points"],
        ),
        (
            "no cloud",
            pb::DetectRequest::default(),
            Code::InvalidArgument,
            "empty_cloud",
            vec!["cloud:", "empty"],
        ),
        (
            "too few",
            raw(pb::Layout::Xyz, xyz(5)),
            Code::InvalidArgument,
            "too_few_points",
            vec!["cloud.data", "5 points", "8 required"],
        ),
        (
            "too many",
            raw(pb::Layout::Xyz, xyz(1001)),
            Code::InvalidArgument,
            "too_many_points",
            vec!["cloud.data", "1001", "limit of 1000"],
        ),
        (
            "record",
            raw(pb::Layout::Xyz, vec![0; 13]),
            Code::InvalidArgument,
            "record_length",
            vec!["cloud.data", "13", "12-byte record"],
        ),
        (
            "xyzi record",
            raw(pb::Layout::Xyzi, vec![0; 24]),
            Code::InvalidArgument,
            "record_length",
            vec!["24", "16-byte record"],
        ),
        (
            "nan",
            raw(pb::Layout::Xyz, nan),
            Code::InvalidArgument,
            "non_finite",
            vec!["cloud.data", "point 5", "NaN or Inf"],
        ),
        (
            "inf",
            raw(pb::Layout::Xyz, inf),
            Code::InvalidArgument,
            "non_finite",
            vec!["point 7"],
        ),
        (
            "layout 9",
            pb::DetectRequest {
                cloud: Some(pb::Cloud {
                    layout: 9,
                    data: xyz(20).into(),
                    ..Default::default()
                }),
                ..Default::default()
            },
            Code::InvalidArgument,
            "unknown_layout",
            vec!["cloud.layout", "\"9\"", "xyz or xyzi"],
        ),
        (
            "layout unset",
            raw(pb::Layout::Unspecified, xyz(20)),
            Code::InvalidArgument,
            "unknown_layout",
            vec!["cloud.layout", "\"0\""],
        ),
        (
            "k = 0",
            with_options(pb::DetectOptions {
                keypoint_count: Some(0),
                ..Default::default()
            }),
            Code::InvalidArgument,
            "keypoint_count",
            vec!["keypoint_count", &max_k, "got 0"],
        ),
        (
            "k > M",
            with_options(pb::DetectOptions {
                keypoint_count: Some(257),
                ..Default::default()
            }),
            Code::InvalidArgument,
            "keypoint_count",
            vec!["keypoint_count", &max_k, "got 257"],
        ),
        (
            "sigma < 0",
            with_options(pb::DetectOptions {
                sigma_threshold: Some(-1.0),
                ..Default::default()
            }),
            Code::InvalidArgument,
            "sigma_threshold",
            vec!["sigma_threshold", "positive", "-1"],
        ),
        (
            "sigma NaN",
            with_options(pb::DetectOptions {
                sigma_threshold: Some(f32::NAN),
                ..Default::default()
            }),
            Code::InvalidArgument,
            "sigma_threshold",
            vec!["sigma_threshold", "NaN"],
        ),
        (
            "nms < 0",
            with_options(pb::DetectOptions {
                nms_radius: Some(-0.5),
                ..Default::default()
            }),
            Code::InvalidArgument,
            "nms_radius",
            vec!["nms_radius", ">= 0", "-0.5"],
        ),
    ];
    for (name, req, code, reason, needles) in cases {
        let s = c.detect(req).await.expect_err(name);
        check_status(&s, code, reason, &needles);
    }
    // A message over --max-body-bytes is refused by the decoder, naming the limit; no
    // pushback, so a client's retry policy leaves it alone.
    let big = raw(pb::Layout::Xyz, vec![0; 70_000]);
    let s = c.detect(big).await.unwrap_err();
    check_status(
        &s,
        Code::ResourceExhausted,
        "body_too_large",
        &["65536", "--max-body-bytes"],
    );
    assert!(s.metadata().get("grpc-retry-pushback-ms").is_none());
    // Batch over --max-batch.
    let five = pb::DetectBatchRequest {
        requests: (0..5)
            .map(|i| request(&i.to_string(), &cloud(20, i), None))
            .collect(),
        ..Default::default()
    };
    let s = c.detect_batch(five).await.unwrap_err();
    check_status(
        &s,
        Code::InvalidArgument,
        "batch_too_large",
        &["requests:", "5 clouds", "limit of 4"],
    );
    // A good request still works after all of that: nothing panicked.
    let ok = c
        .detect(request("fine", &cloud(50, 1), None))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.id, "fine");
    assert_eq!(ok.keypoints.len(), 50);
    let metrics = f.server.metrics().render();
    assert!(
        metrics
            .contains("usip_request_failures_total{reason=\"record_length\",transport=\"grpc\"} 2")
    );
}

struct HttpReply {
    status: StatusCode,
    headers: http::HeaderMap,
    body: ErrorBody,
}

async fn post(f: &Fixture, path: &str, content_type: &str, body: Vec<u8>) -> HttpReply {
    let r = f
        .http
        .post(f.url(path))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .unwrap();
    let status = r.status();
    let headers = r.headers().clone();
    let text = r.text().await.unwrap();
    let body = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{status}: {text:?}: {e}"));
    HttpReply {
        status,
        headers,
        body,
    }
}

fn check_reply(name: &str, r: &HttpReply, status: StatusCode, reason: &str, needles: &[&str]) {
    assert_eq!(r.status, status, "{name}: {:?}", r.body);
    assert_eq!(r.body.status, status.as_u16(), "{name}");
    assert_eq!(r.body.error_type, reason, "{name}: {:?}", r.body);
    assert_eq!(r.headers.get(ERROR_TYPE_HEADER).unwrap(), reason, "{name}");
    for n in needles {
        assert!(
            r.body.error.contains(n),
            "{name}: {:?} lacks {n:?}",
            r.body.error
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_error_table() {
    let f = Fixture::start(config(), super::fixture::EchoDetector::new(Duration::ZERO)).await;
    let bin = |n: usize| encode_cloud(&cloud(n, 3), Layout::Xyzi);
    let mut nan = bin(20);
    nan[3 * 16 + 4..3 * 16 + 8].copy_from_slice(&f32::NAN.to_le_bytes());
    let octet = "application/octet-stream";
    let json = "application/json";
    let points_json = |n: usize| {
        serde_json::to_vec(&serde_json::json!({ "points": cloud(n, 3).points })).unwrap()
    };
    let cases: Vec<HttpCase> = vec![
        ("empty", "/v1/detect", octet, vec![], StatusCode::UNPROCESSABLE_ENTITY, "empty_cloud", vec!["body:", "empty", "8 points"]),
        ("empty json", "/v1/detect", json, br#"{"points": []}"#.to_vec(), StatusCode::UNPROCESSABLE_ENTITY, "empty_cloud", vec!["points:", "empty"]),
        ("too few", "/v1/detect", octet, bin(5), StatusCode::UNPROCESSABLE_ENTITY, "too_few_points", vec!["body:", "5 points", "8 required"]),
        ("too many", "/v1/detect", octet, bin(1001), StatusCode::PAYLOAD_TOO_LARGE, "too_many_points", vec!["body:", "1001", "limit of 1000"]),
        ("too many json", "/v1/detect", json, points_json(1001), StatusCode::PAYLOAD_TOO_LARGE, "too_many_points", vec!["points:", "limit of 1000"]),
        ("record", "/v1/detect?layout=xyz", octet, vec![0; 13], StatusCode::BAD_REQUEST, "record_length", vec!["body:", "13", "12-byte record"]),
        ("nan", "/v1/detect", octet, nan, StatusCode::UNPROCESSABLE_ENTITY, "non_finite", vec!["body:", "point 3", "NaN or Inf"]),
        ("inf json", "/v1/detect", json, br#"{"points": [[0,0,0],[1e39,0,0],[0,1,0],[1,1,1],[2,2,2],[3,3,3],[4,4,4],[5,5,5]]}"#.to_vec(), StatusCode::UNPROCESSABLE_ENTITY, "non_finite", vec!["points:", "point 1"]),
        ("layout", "/v1/detect?layout=rgb", octet, bin(20), StatusCode::BAD_REQUEST, "unknown_layout", vec!["layout:", "\"rgb\"", "xyz or xyzi"]),
        ("k = 0", "/v1/detect?keypoints=0", octet, bin(20), StatusCode::UNPROCESSABLE_ENTITY, "keypoint_count", vec!["keypoint_count", "1..=256", "got 0"]),
        ("k > M", "/v1/detect?keypoints=257", octet, bin(20), StatusCode::UNPROCESSABLE_ENTITY, "keypoint_count", vec!["1..=256", "got 257"]),
        ("k > M json", "/v1/detect", json, br#"{"points": [[0,0,0],[1,0,0],[0,1,0],[1,1,1],[2,2,2],[3,3,3],[4,4,4],[5,5,5]], "options": {"keypoint_count": 400}}"#.to_vec(), StatusCode::UNPROCESSABLE_ENTITY, "keypoint_count", vec!["got 400"]),
        ("sigma < 0", "/v1/detect?sigma_threshold=-1", octet, bin(20), StatusCode::UNPROCESSABLE_ENTITY, "sigma_threshold", vec!["sigma_threshold", "-1"]),
        ("sigma NaN", "/v1/detect?sigma_threshold=NaN", octet, bin(20), StatusCode::UNPROCESSABLE_ENTITY, "sigma_threshold", vec!["sigma_threshold", "NaN"]),
        ("nms < 0", "/v1/detect?nms_radius=-0.5", octet, bin(20), StatusCode::UNPROCESSABLE_ENTITY, "nms_radius", vec!["nms_radius", "-0.5"]),
        ("bad query", "/v1/detect?keypoints=many", octet, bin(20), StatusCode::BAD_REQUEST, "malformed", vec!["query.keypoints:", "invalid digit"]),
        ("negative query", "/v1/detect?keypoints=-1", octet, bin(20), StatusCode::BAD_REQUEST, "malformed", vec!["query.keypoints:"]),
        ("unknown query", "/v1/detect?keypoint=4", octet, bin(20), StatusCode::BAD_REQUEST, "malformed", vec!["query.keypoint:", "unknown field"]),
        ("body", "/v1/detect", octet, vec![0; 70_000], StatusCode::PAYLOAD_TOO_LARGE, "body_too_large", vec!["body:", "65536 bytes"]),
        ("json syntax", "/v1/detect", json, b"{\"points\": [[1,2,3]".to_vec(), StatusCode::BAD_REQUEST, "malformed", vec!["body:", "invalid JSON"]),
        ("json shape", "/v1/detect", json, br#"{"points": [[1,2]]}"#.to_vec(), StatusCode::BAD_REQUEST, "malformed", vec!["points[0]:", "invalid length 2"]),
        ("json type", "/v1/detect", json, br#"{"points": [[1,2,3]], "options": {"keypoint_count": "many"}}"#.to_vec(), StatusCode::BAD_REQUEST, "malformed", vec!["options.keypoint_count:", "invalid type"]),
        ("batch json type", "/v1/detect/batch", json, br#"{"requests": [{"points": [[1,2,3]]}, {"points": [[1,2,3]], "options": {"nms_radius": "wide"}}]}"#.to_vec(), StatusCode::BAD_REQUEST, "malformed", vec!["requests[1].options.nms_radius:"]),
        ("content type", "/v1/detect", "text/plain", bin(20), StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type", vec!["content-type", "text/plain", "application/octet-stream"]),
        ("batch type", "/v1/detect/batch", octet, bin(20), StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type", vec!["application/json"]),
        ("batch size", "/v1/detect/batch", json, serde_json::to_vec(&serde_json::json!({"requests": (0..5).map(|i| serde_json::json!({"points": cloud(20, i).points})).collect::<Vec<_>>()})).unwrap(), StatusCode::PAYLOAD_TOO_LARGE, "batch_too_large", vec!["requests:", "5 clouds", "limit of 4"]),
    ];
    for (name, path, ct, body, status, reason, needles) in cases {
        let r = post(&f, path, ct, body).await;
        check_reply(name, &r, status, reason, &needles);
    }
    // A malformed deadline header names itself.
    let r = f
        .http
        .post(f.url("/v1/detect"))
        .header("content-type", octet)
        .header("x-request-timeout-ms", "soon")
        .body(bin(20))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::BAD_REQUEST);
    assert!(r.text().await.unwrap().contains("x-request-timeout-ms"));
    // Still healthy, and a good binary request answers with the right options applied.
    let r = f
        .http
        .post(f.url("/v1/detect?keypoints=5&layout=xyzi&seed=3"))
        .header("content-type", octet)
        .body(bin(50))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let body: crate::serve::json::DetectResponse = r.json().await.unwrap();
    assert_eq!(body.keypoints.len(), 5);
    assert!(body.keypoints.windows(2).all(|w| w[0].sigma <= w[1].sigma));
    let metrics = f.server.metrics().render();
    assert!(
        metrics.contains(
            "usip_request_failures_total{reason=\"keypoint_count\",transport=\"http\"} 3"
        )
    );
    assert!(metrics.contains("grpc_code=\"\",http_status=\"413\",method=\"/v1/detect\",model=\""));
}

/// A refused upload still gets its answer: without the lingering read, the server closing a socket
/// with the body unread resets the connection and the client sees no 413 at all (issue seen in CI).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_uploads_get_their_answer_not_a_reset() {
    let f = Fixture::start(config(), super::fixture::EchoDetector::new(Duration::ZERO)).await;
    for (i, size) in [70_000usize, 1 << 20, 6 << 20]
        .into_iter()
        .cycle()
        .take(24)
        .enumerate()
    {
        // Fresh connections each time, as a load balancer's clients would open them.
        let client = reqwest::Client::new();
        let r = client
            .post(f.url("/v1/detect"))
            .header("content-type", "application/octet-stream")
            .body(vec![0u8; size])
            .send()
            .await
            .unwrap_or_else(|e| panic!("upload {i} of {size} bytes lost its answer: {e:?}"));
        assert_eq!(r.status(), StatusCode::PAYLOAD_TOO_LARGE, "upload {i}");
        let body: ErrorBody = r.json().await.unwrap();
        assert!(body.error.contains("65536 bytes"), "{}", body.error);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_key_guards_detection_on_both_transports_but_not_health() {
    let mut cfg = config();
    cfg.api_key = Some("k3y".parse().unwrap());
    let f = Fixture::start(cfg, super::fixture::EchoDetector::new(Duration::ZERO)).await;
    let mut c = f.grpc().await;
    let req = || request("a", &cloud(30, 2), None);
    let s = c.detect(req()).await.unwrap_err();
    check_status(
        &s,
        Code::Unauthenticated,
        "unauthenticated",
        &["authorization", "missing"],
    );
    let mut wrong = tonic::Request::new(req());
    wrong
        .metadata_mut()
        .insert("authorization", "Bearer nope".parse().unwrap());
    let s = c.detect(wrong).await.unwrap_err();
    check_status(
        &s,
        Code::Unauthenticated,
        "unauthenticated",
        &["invalid API key"],
    );
    let mut right = tonic::Request::new(req());
    right
        .metadata_mut()
        .insert("authorization", "Bearer k3y".parse().unwrap());
    assert_eq!(c.detect(right).await.unwrap().into_inner().id, "a");
    let s = c
        .get_model(pb::GetModelRequest::default())
        .await
        .unwrap_err();
    assert_eq!(s.code(), Code::Unauthenticated);
    // gRPC health needs no key.
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", f.server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let h = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: crate::serve::health::SERVICE_NAME.into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        h.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    let body = encode_cloud(&cloud(30, 2), Layout::Xyzi);
    let r = post(&f, "/v1/detect", "application/octet-stream", body.clone()).await;
    check_reply(
        "missing",
        &r,
        StatusCode::UNAUTHORIZED,
        "unauthenticated",
        &["authorization"],
    );
    assert_eq!(r.headers.get("www-authenticate").unwrap(), "Bearer");
    let r = f
        .http
        .post(f.url("/v1/detect"))
        .header("content-type", "application/octet-stream")
        .header("authorization", "Bearer k3y!")
        .body(body.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    let r = f
        .http
        .post(f.url("/v1/detect"))
        .header("content-type", "application/octet-stream")
        .header("authorization", "Bearer k3y")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let r = f.http.get(f.url("/v1/model")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    for open in ["/health/live", "/health/ready", "/metrics", "/openapi.yaml"] {
        let r = f.http.get(f.url(open)).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{open}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_shed_with_429_and_resource_exhausted() {
    let mut cfg = config();
    cfg.limits.max_concurrent = 2;
    cfg.limits.max_batch = 2;
    cfg.batching.max_batch_clouds = 1;
    let f = Fixture::start(cfg, super::fixture::EchoDetector::new(Duration::ZERO)).await;
    f.detector.close();
    let c = f.grpc().await;
    let hung: Vec<_> = (0..2)
        .map(|i| {
            let mut c = c.clone();
            tokio::spawn(
                async move { c.detect(request(&i.to_string(), &cloud(30, i), None)).await },
            )
        })
        .collect();
    // Wait until both are admitted.
    wait_until(Duration::from_secs(1), || {
        f.server.metrics().in_flight.get() == 2
    })
    .await;
    assert_eq!(f.server.metrics().in_flight.get(), 2);
    let started = std::time::Instant::now();
    let s = c
        .clone()
        .detect(request("x", &cloud(30, 9), None))
        .await
        .unwrap_err();
    check_status(
        &s,
        Code::ResourceExhausted,
        "overloaded",
        &["limit of 2", "--max-concurrent"],
    );
    assert_eq!(s.metadata().get("grpc-retry-pushback-ms").unwrap(), "1000");
    let r = post(
        &f,
        "/v1/detect",
        "application/octet-stream",
        encode_cloud(&cloud(30, 9), Layout::Xyzi),
    )
    .await;
    check_reply(
        "overload",
        &r,
        StatusCode::TOO_MANY_REQUESTS,
        "overloaded",
        &["limit of 2"],
    );
    assert_eq!(r.headers.get("retry-after").unwrap(), "1");
    // Shedding is immediate, not a wait for capacity.
    assert!(started.elapsed() < Duration::from_millis(500));
    f.detector.open();
    for h in hung {
        assert!(h.await.unwrap().is_ok());
    }
    assert_eq!(f.server.metrics().in_flight.get(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deadlines_are_answered_in_time_and_expired_clouds_never_computed() {
    let mut cfg = config();
    cfg.batching.max_batch_clouds = 1;
    let f = Fixture::start(
        cfg,
        super::fixture::EchoDetector::new(Duration::from_millis(400)),
    )
    .await;
    let c = f.grpc().await;
    // A occupies the model; B, queued behind it with 100 ms to live, must expire unserved.
    let mut ca = c.clone();
    let a = tokio::spawn(async move { ca.detect(request("a", &cloud(30, 1), None)).await });
    tokio::time::sleep(Duration::from_millis(50)).await;
    let mut b = tonic::Request::new(request("b", &cloud(30, 2), None));
    b.set_timeout(Duration::from_millis(100));
    let started = std::time::Instant::now();
    let s = c.clone().detect(b).await.unwrap_err();
    let waited = started.elapsed();
    check_status(&s, Code::DeadlineExceeded, "deadline_exceeded", &["100 ms"]);
    assert!(waited < Duration::from_millis(300), "{waited:?}");
    // HTTP: the same through x-request-timeout-ms.
    let r = f
        .http
        .post(f.url("/v1/detect"))
        .header("content-type", "application/octet-stream")
        .header("x-request-timeout-ms", "100")
        .body(encode_cloud(&cloud(30, 3), Layout::Xyzi))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::GATEWAY_TIMEOUT);
    let body: ErrorBody = r.json().await.unwrap();
    assert_eq!(body.error_type, "deadline_exceeded");
    assert!(body.error.contains("100 ms"));
    assert!(a.await.unwrap().is_ok());
    // Let the batcher see the expired entries, then check they never reached the model.
    tokio::time::sleep(Duration::from_millis(600)).await;
    let stats = f.server.engine_stats().await.unwrap();
    assert_eq!(
        f.detector.clouds.load(std::sync::atomic::Ordering::SeqCst),
        2,
        "warm-up + a only"
    );
    assert_eq!(stats.cancelled + stats.expired, 2, "{stats:?}");
}

/// One cloud a pass, 200 ms a pass, and one pass after the warm-up done, so the engine has
/// measured what a cloud costs.
async fn engine_that_knows_a_cloud_takes_200_ms() -> (
    Fixture,
    crate::serve::proto::keypoint_detector_client::KeypointDetectorClient<
        tonic::transport::Channel,
    >,
) {
    let mut cfg = config();
    cfg.batching.max_batch_clouds = 1;
    let f = Fixture::start(
        cfg,
        super::fixture::EchoDetector::new(Duration::from_millis(200)),
    )
    .await;
    let c = f.grpc().await;
    c.clone()
        .detect(request("first", &cloud(30, 1), None))
        .await
        .unwrap();
    (f, c)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadline_under_the_work_itself_is_a_deadline_error_at_once_not_overload() {
    let (f, c) = engine_that_knows_a_cloud_takes_200_ms().await;
    // The first such arrival at an idle server is its once-a-second probe, computed anyway; a
    // loaded machine may delay one past its 100 ms before the server sees it, so a few tries.
    let mut refusal = None;
    for i in 0..5 {
        let mut d = tonic::Request::new(request(&format!("d{i}"), &cloud(30, 4 + i), None));
        d.set_timeout(Duration::from_millis(100));
        if let Err(s) = c.clone().detect(d).await
            && s.metadata()
                .get(ERROR_TYPE_HEADER)
                .and_then(|v| v.to_str().ok())
                == Some("deadline_too_short")
        {
            refusal = Some(s);
            break;
        }
    }
    // The reason alone proves it: only admission, before any work, answers deadline_too_short.
    let s = refusal.expect("a short deadline refused as too short within five tries");
    check_status(
        &s,
        Code::DeadlineExceeded,
        "deadline_too_short",
        &["100 ms", "with nothing queued"],
    );
    // the need is the measured pace of a 200 ms cloud, which a loaded machine only lengthens
    let need: u64 = s.message()["at least ".len() + s.message().find("at least ").unwrap()..]
        .split(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .expect("the need in ms");
    assert!(need >= 200, "{}", s.message());
    assert!(
        s.metadata().get("grpc-retry-pushback-ms").is_none(),
        "a retry cannot help"
    );
    let r = f
        .http
        .post(f.url("/v1/detect"))
        .header("content-type", "application/octet-stream")
        .header("x-request-timeout-ms", "100")
        .body(encode_cloud(&cloud(30, 6), Layout::Xyzi))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::GATEWAY_TIMEOUT);
    assert!(r.headers().get("retry-after").is_none());
    let body: ErrorBody = r.json().await.unwrap();
    assert_eq!(body.error_type, "deadline_too_short");
    // warm-up, first and the probes at most; never the refused one or the HTTP cloud
    assert!(f.detector.clouds.load(std::sync::atomic::Ordering::SeqCst) <= 6);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadline_the_queue_cannot_meet_is_shed_on_arrival_and_never_computed() {
    let (f, c) = engine_that_knows_a_cloud_takes_200_ms().await;
    // Three clouds with time to wait: about 600 ms of work ahead of the next arrival.
    let queued: Vec<_> = (0..3)
        .map(|i| {
            let mut c = c.clone();
            tokio::spawn(async move {
                c.detect(request(&format!("q{i}"), &cloud(30, 10 + i), None))
                    .await
            })
        })
        .collect();
    wait_until(Duration::from_secs(1), || {
        f.server.metrics().in_flight.get() == 3
    })
    .await;
    assert_eq!(f.server.metrics().in_flight.get(), 3);
    let mut d = tonic::Request::new(request("d", &cloud(30, 7), None));
    d.set_timeout(Duration::from_millis(300));
    let started = std::time::Instant::now();
    let s = c.clone().detect(d).await.unwrap_err();
    let waited = started.elapsed();
    check_status(
        &s,
        Code::ResourceExhausted,
        "deadline_unreachable",
        &["deadline of 300 ms", "retry after 1 s"],
    );
    assert_eq!(s.metadata().get("grpc-retry-pushback-ms").unwrap(), "1000");
    // Answered on arrival, not when the deadline ran out (its reply-by is 270 ms).
    assert!(waited < Duration::from_millis(200), "{waited:?}");
    let r = f
        .http
        .post(f.url("/v1/detect"))
        .header("content-type", "application/octet-stream")
        .header("x-request-timeout-ms", "300")
        .body(encode_cloud(&cloud(30, 8), Layout::Xyzi))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    assert_eq!(r.headers().get("retry-after").unwrap(), "1");
    let body: ErrorBody = r.json().await.unwrap();
    assert_eq!(body.error_type, "deadline_unreachable");
    for q in queued {
        assert!(q.await.unwrap().is_ok());
    }
    let shed = |transport: &str| {
        f.server
            .metrics()
            .failures
            .with_label_values(&[transport, "deadline_unreachable"])
            .get()
    };
    assert_eq!((shed("grpc"), shed("http")), (1, 1));
    assert_eq!(
        f.detector.clouds.load(std::sync::atomic::Ordering::SeqCst),
        5,
        "warm-up, first and the three queued; never the shed two"
    );
    assert_eq!(f.server.metrics().in_flight.get(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cloud_the_next_pass_would_finish_too_late_is_answered_not_computed() {
    let (f, c) = engine_that_knows_a_cloud_takes_200_ms().await;
    // A holds the model behind the closed gate; B (1 s to live, reply-by 900 ms) is admitted
    // behind it, since then the queue looked short enough (2 x 400 ms of work).
    f.detector.close();
    let mut ca = c.clone();
    let a = tokio::spawn(async move { ca.detect(request("a", &cloud(30, 2), None)).await });
    wait_until(Duration::from_secs(1), || {
        f.detector.entered.load(std::sync::atomic::Ordering::SeqCst) == 3
    })
    .await;
    let mut b = tonic::Request::new(request("b", &cloud(30, 3), None));
    b.set_timeout(Duration::from_millis(1000));
    let mut cb = c.clone();
    let b = tokio::spawn(async move { cb.detect(b).await });
    // A is slower than the estimate: it ends about 850 ms after B arrived, so B's pass would
    // end at about 1,050 ms, after B's reply-by time.
    tokio::time::sleep(Duration::from_millis(650)).await;
    f.detector.open();
    assert!(a.await.unwrap().is_ok());
    let s = b.await.unwrap().unwrap_err();
    check_status(
        &s,
        Code::DeadlineExceeded,
        "deadline_exceeded",
        &["1000 ms"],
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    let stats = f.server.engine_stats().await.unwrap();
    assert_eq!(
        f.detector.clouds.load(std::sync::atomic::Ordering::SeqCst),
        3,
        "warm-up, first and a; never b"
    );
    assert_eq!(stats.expired + stats.cancelled, 1, "{stats:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_paths_and_methods_answer_with_the_error_body() {
    let f = Fixture::start(config(), super::fixture::EchoDetector::new(Duration::ZERO)).await;
    let r = f.http.get(f.url("/v1/nothing")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    assert_eq!(r.headers().get(ERROR_TYPE_HEADER).unwrap(), "not_found");
    let body: ErrorBody = r.json().await.unwrap();
    assert_eq!((body.status, body.error_type.as_str()), (404, "not_found"));
    assert!(body.error.contains("/v1/nothing"), "{}", body.error);
    let r = f.http.get(f.url("/v1/detect")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::METHOD_NOT_ALLOWED);
    let body: ErrorBody = r.json().await.unwrap();
    assert_eq!(body.error_type, "method_not_allowed");
    assert!(body.error.contains("GET"), "{}", body.error);
}

/// One raw gRPC call over HTTP/2: a frame header claiming `claimed` bytes, then `payload`.
/// Returns the grpc-status, the decoded grpc-message and the error type of the answer.
async fn raw_grpc(
    f: &Fixture,
    method: &str,
    claimed: u32,
    payload: &[u8],
) -> (i32, String, String) {
    use http_body_util::{BodyExt, Full};
    use hyper::body::Bytes;
    let client = hyper_util::client::legacy::Client::builder(hyper_util::rt::TokioExecutor::new())
        .http2_only(true)
        .build_http::<Full<Bytes>>();
    let mut frame = vec![0u8];
    frame.extend_from_slice(&claimed.to_be_bytes());
    frame.extend_from_slice(payload);
    let request = http::Request::post(format!(
        "http://{}/usip.v1.KeypointDetector/{method}",
        f.server.grpc_addr
    ))
    .header("content-type", "application/grpc")
    .header("te", "trailers")
    .body(Full::new(Bytes::from(frame)))
    .unwrap();
    let response = client.request(request).await.expect("HTTP/2 answers");
    let (parts, body) = response.into_parts();
    // trailers-only, or trailers after the body
    let trailers = body
        .collect()
        .await
        .ok()
        .and_then(|b| b.trailers().cloned());
    let headers = match parts.headers.get("grpc-status") {
        Some(_) => parts.headers,
        None => trailers.expect("grpc trailers"),
    };
    let status = tonic::Status::from_header_map(&headers).expect("a grpc-status");
    let reason = headers
        .get(ERROR_TYPE_HEADER)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    (status.code() as i32, status.message().to_string(), reason)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_oversized_protobuf_name_the_problem_and_are_counted() {
    let f = Fixture::start(config(), super::fixture::EchoDetector::new(Duration::ZERO)).await;
    // field 1 (id) as a length-delimited string claiming 100 bytes, with 2 present
    let garbage = [0x0a, 100, b'x', b'y'];
    let (code, message, reason) = raw_grpc(&f, "Detect", garbage.len() as u32, &garbage).await;
    assert_eq!(code, Code::InvalidArgument as i32, "{message}");
    assert_eq!(reason, "malformed");
    assert!(
        message.starts_with("message: not a valid protobuf"),
        "{message}"
    );
    // a frame claiming more than --max-body-bytes (64 KiB here): refused before it is read
    let (code, message, reason) = raw_grpc(&f, "Detect", 64 * 1024 + 1, &[0u8; 16]).await;
    assert_eq!(code, Code::ResourceExhausted as i32, "{message}");
    assert_eq!(reason, "body_too_large");
    assert!(
        message.contains("65536 bytes (--max-body-bytes)"),
        "{message}"
    );
    let counted = |reason: &str| {
        f.server
            .metrics()
            .failures
            .with_label_values(&["grpc", reason])
            .get()
    };
    assert_eq!(counted("malformed"), 1);
    assert_eq!(counted("body_too_large"), 1);
    // the same in the middle of a stream: the stream ends with the named error
    let (code, message, reason) =
        raw_grpc(&f, "DetectStream", garbage.len() as u32, &garbage).await;
    assert_eq!(code, Code::InvalidArgument as i32, "{message}");
    assert_eq!(reason, "malformed");
}
