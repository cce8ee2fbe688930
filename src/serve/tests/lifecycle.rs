//! Health transitions, the shutdown drain, model info, request ids, reflection and metrics.

use std::time::Duration;

use http::StatusCode;
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use super::fixture::{EchoDetector, Fixture, MAX_KEYPOINTS, MIN_POINTS, cloud, config, request};
use crate::serve::health::SERVICE_NAME;
use crate::serve::json;
use crate::serve::proto as pb;

async fn health(f: &Fixture, service: &str) -> i32 {
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", f.server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: service.into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status
}

async fn ready_status(f: &Fixture) -> (StatusCode, String) {
    let r = f.http.get(f.url("/health/ready")).send().await.unwrap();
    let status = r.status();
    let body: json::HealthBody = r.json().await.unwrap();
    (status, body.status)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn not_serving_until_warmed_then_serving_then_draining() {
    let mut f = Fixture::start_unready(config(), EchoDetector::closed(Duration::ZERO)).await;
    // Warm-up is blocked: not ready on either transport, detection refused as UNAVAILABLE.
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        health(&f, SERVICE_NAME).await,
        ServingStatus::NotServing as i32
    );
    assert_eq!(
        ready_status(&f).await,
        (StatusCode::SERVICE_UNAVAILABLE, "starting".into())
    );
    let live = f.http.get(f.url("/health/live")).send().await.unwrap();
    assert_eq!(live.status(), StatusCode::OK);
    let s = f
        .grpc()
        .await
        .detect(request("early", &cloud(30, 1), None))
        .await
        .unwrap_err();
    assert_eq!(s.code(), Code::Unavailable);
    assert!(s.message().contains("loading"));
    f.detector.open();
    f.server.wait_ready().await.unwrap();
    assert_eq!(
        health(&f, SERVICE_NAME).await,
        ServingStatus::Serving as i32
    );
    assert_eq!(health(&f, "").await, ServingStatus::Serving as i32);
    assert_eq!(ready_status(&f).await, (StatusCode::OK, "serving".into()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_refuses_new_work_and_drains_in_flight() {
    let mut cfg = config();
    cfg.batching.max_batch_clouds = 1;
    let f = Fixture::start(cfg, EchoDetector::new(Duration::from_millis(250))).await;
    let c = f.grpc().await;
    let in_flight: Vec<_> = (0..3)
        .map(|i| {
            let mut c = c.clone();
            tokio::spawn(
                async move { c.detect(request(&i.to_string(), &cloud(30, i), None)).await },
            )
        })
        .collect();
    let http_in_flight = {
        let http = f.http.clone();
        let url = f.url("/v1/detect");
        let body =
            crate::serve::wire::encode_cloud(&cloud(30, 7), crate::serve::wire::Layout::Xyzi);
        tokio::spawn(async move {
            http.post(url)
                .header("content-type", "application/octet-stream")
                .body(body)
                .send()
                .await
                .unwrap()
                .status()
        })
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(f.server.metrics().in_flight.get(), 4);
    let (grpc_addr, http_base) = (f.server.grpc_addr, f.base.clone());
    let http = f.http.clone();
    let Fixture { server, .. } = f;
    let started = std::time::Instant::now();
    let drain = tokio::spawn(server.shutdown());
    tokio::time::sleep(Duration::from_millis(50)).await;
    // Draining: NOT_SERVING at once, new work refused on both transports.
    let channel = tonic::transport::Channel::from_shared(format!("http://{grpc_addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let h = HealthClient::new(channel.clone())
        .check(HealthCheckRequest {
            service: SERVICE_NAME.into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(h.status, ServingStatus::NotServing as i32);
    let s = pb::keypoint_detector_client::KeypointDetectorClient::new(channel)
        .detect(request("late", &cloud(30, 5), None))
        .await
        .unwrap_err();
    assert_eq!(s.code(), Code::Unavailable);
    assert!(s.message().contains("shutting down"));
    let r = http
        .post(format!("{http_base}/v1/detect"))
        .header("content-type", "application/octet-stream")
        .body(crate::serve::wire::encode_cloud(
            &cloud(30, 7),
            crate::serve::wire::Layout::Xyzi,
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(r.headers().get("retry-after").unwrap(), "1");
    let r = http
        .get(format!("{http_base}/health/ready"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
    // Every accepted request is answered.
    for h in in_flight {
        assert!(h.await.unwrap().is_ok());
    }
    assert_eq!(http_in_flight.await.unwrap(), StatusCode::OK);
    let report = drain.await.unwrap().unwrap();
    assert_eq!(report.in_flight_at_start, 4);
    assert_eq!(report.left_over, 0);
    assert!(
        started.elapsed() < Duration::from_secs(4),
        "{:?}",
        started.elapsed()
    );
    // The listeners are gone.
    assert!(tokio::net::TcpStream::connect(grpc_addr).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drain_gives_up_after_the_drain_timeout() {
    let mut cfg = config();
    cfg.drain_timeout_s = 1;
    let f = Fixture::start(cfg, EchoDetector::new(Duration::ZERO)).await;
    f.detector.close();
    let mut c = f.grpc().await;
    let stuck = tokio::spawn(async move { c.detect(request("stuck", &cloud(30, 1), None)).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let detector = f.detector.clone();
    let started = std::time::Instant::now();
    let shutdown = tokio::spawn(f.server.shutdown());
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // The drain has ended by now; let the stuck pass finish so the listeners can close.
    detector.open();
    let report = shutdown.await.unwrap().unwrap();
    assert_eq!(report.left_over, 1);
    assert!((0.9..2.0).contains(&report.seconds), "{report:?}");
    assert!(started.elapsed() < Duration::from_secs(8));
    let _ = stuck.await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn model_info_request_ids_reflection_and_metrics() {
    let f = Fixture::start(config(), EchoDetector::new(Duration::ZERO)).await;
    let mut c = f.grpc().await;
    let m = c
        .get_model(pb::GetModelRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(m.name, "test-echo");
    assert_eq!(m.version, "0.0.0-test");
    assert_eq!(m.sha256.len(), 64);
    let config_json: serde_json::Value = serde_json::from_str(&m.config).unwrap();
    assert_eq!(config_json["max_keypoints"], MAX_KEYPOINTS);
    let l = m.limits.unwrap();
    assert_eq!(
        (l.max_points, l.min_points, l.max_keypoints, l.max_batch),
        (1000, MIN_POINTS as u64, MAX_KEYPOINTS as u32, 4)
    );
    assert_eq!(l.max_body_bytes, 64 * 1024);
    let h: json::ModelBody = f
        .http
        .get(f.url("/v1/model"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(h.limits.max_batch, 4);
    assert_eq!(h.sha256, m.sha256);

    // Request ids: echoed when given, generated when not, on both transports.
    let mut req = tonic::Request::new(request("x", &cloud(30, 1), None));
    req.metadata_mut()
        .insert("x-request-id", "trace-42".parse().unwrap());
    let resp = c.detect(req).await.unwrap();
    assert_eq!(resp.metadata().get("x-request-id").unwrap(), "trace-42");
    let resp = c.detect(request("y", &cloud(30, 1), None)).await.unwrap();
    assert_eq!(resp.metadata().get("x-request-id").unwrap().len(), 36);
    let r = f
        .http
        .get(f.url("/v1/model"))
        .header("x-request-id", "abc")
        .send()
        .await
        .unwrap();
    assert_eq!(r.headers().get("x-request-id").unwrap(), "abc");
    let r = f.http.get(f.url("/health/live")).send().await.unwrap();
    assert_eq!(r.headers().get("x-request-id").unwrap().len(), 36);

    // Reflection v1 and v1alpha list our service and health.
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", f.server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    {
        use tonic_reflection::pb::v1alpha::ServerReflectionRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut s = ServerReflectionClient::new(channel.clone())
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .unwrap()
            .into_inner();
        let Some(MessageResponse::ListServicesResponse(list)) =
            s.message().await.unwrap().unwrap().message_response
        else {
            panic!("no service list");
        };
        let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
        assert!(names.contains(&SERVICE_NAME), "{names:?}");
        assert!(names.contains(&"grpc.health.v1.Health"), "{names:?}");
    }
    {
        use tonic_reflection::pb::v1::ServerReflectionRequest;
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::FileContainingSymbol(SERVICE_NAME.into())),
        };
        let mut s = ServerReflectionClient::new(channel)
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .unwrap()
            .into_inner();
        let r = s.message().await.unwrap().unwrap().message_response;
        assert!(
            matches!(r, Some(MessageResponse::FileDescriptorResponse(ref d)) if !d.file_descriptor_proto.is_empty()),
            "{r:?}"
        );
    }

    // Metrics: text exposition with every family the issue names.
    let text = f
        .http
        .get(f.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for family in [
        "usip_request_duration_seconds_bucket{grpc_code=\"OK\",http_status=\"\",method=\"Detect\",model=\"test-echo\",transport=\"grpc\"",
        "usip_request_duration_seconds_bucket{grpc_code=\"\",http_status=\"200\",method=\"/v1/model\",model=\"test-echo\",transport=\"http\"",
        "usip_queue_duration_seconds_count",
        "usip_inference_duration_seconds_count{model=\"test-echo\",stage=\"batch\"}",
        "usip_inference_duration_seconds_count{model=\"test-echo\",stage=\"network\"}",
        "usip_batch_clouds_count",
        "usip_cloud_points_count",
        "usip_requests_in_flight 0",
        "usip_queue_depth 0",
        "usip_model_info{name=\"test-echo\",sha256=\"",
    ] {
        assert!(text.contains(family), "missing {family}");
    }
    let doc = f.http.get(f.url("/openapi.yaml")).send().await.unwrap();
    assert_eq!(
        doc.headers().get("content-type").unwrap(),
        "application/yaml"
    );
    assert!(doc.text().await.unwrap().contains("/v1/detect/batch"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_warm_up_cloud_stays_out_of_the_request_metrics() {
    let f = Fixture::start(config(), EchoDetector::new(Duration::ZERO)).await;
    assert!(
        f.detector.clouds.load(std::sync::atomic::Ordering::SeqCst) >= 1,
        "warmed up"
    );
    let m = f.server.metrics();
    let counts = || {
        (
            m.batch_clouds.get_sample_count(),
            m.cloud_points.get_sample_count(),
            m.queue_duration.get_sample_count(),
            m.inference_duration
                .with_label_values(&["test-echo", "batch"])
                .get_sample_count(),
        )
    };
    assert_eq!(counts(), (0, 0, 0, 0), "the warm-up is not a request");
    f.grpc()
        .await
        .detect(request("one", &cloud(30, 1), None))
        .await
        .unwrap();
    assert_eq!(counts(), (1, 1, 1, 1), "one request, one of each");
}
