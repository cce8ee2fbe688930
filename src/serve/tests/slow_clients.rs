//! Clients that trickle their headers or their message cannot hold a connection or a slot,
//! and a shed gRPC call is answered before its message is read; everyone else is still served.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tonic::Code;

use super::fixture::{EchoDetector, Fixture, cloud, config, request};
use crate::serve::proto as pb;

/// A server that admits one cloud at a time.
fn one_slot() -> crate::serve::ServeConfig {
    let mut c = config();
    c.limits.max_concurrent = 1;
    c.limits.max_batch = 1;
    c
}

/// A `Detect` call whose message never comes: the client streams nothing and never ends, the
/// way a client trickling a large cloud looks to the server until its last byte.
async fn detect_without_a_message(f: &Fixture) -> Result<pb::DetectResponse, tonic::Status> {
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", f.server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    let codec = tonic_prost::ProstCodec::<pb::DetectRequest, pb::DetectResponse>::default();
    let path = http::uri::PathAndQuery::from_static("/usip.v1.KeypointDetector/Detect");
    let never = tonic::Request::new(futures::stream::pending::<pb::DetectRequest>());
    grpc.client_streaming(never, path, codec)
        .await
        .map(tonic::Response::into_inner)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trickled_headers_are_cut_off_while_others_are_served() {
    let mut c = config();
    c.limits.header_timeout_ms = 300;
    let f = Fixture::start(c, EchoDetector::new(Duration::ZERO)).await;
    let mut slow = tokio::net::TcpStream::connect(f.server.http_addr)
        .await
        .unwrap();
    slow.write_all(b"POST /v1/detect HTTP/1.1\r\nhost: usip\r\n")
        .await
        .unwrap();
    let started = Instant::now();
    let mut buf = [0u8; 256];
    let cut_off = loop {
        // One header byte every 50 ms: always sending, never finishing.
        tokio::time::sleep(Duration::from_millis(50)).await;
        if slow.write_all(b"x").await.is_err() {
            break started.elapsed();
        }
        match tokio::time::timeout(Duration::from_millis(1), slow.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break started.elapsed(),
            // hyper may answer 408 before it closes
            Ok(Ok(n)) => {
                let text = String::from_utf8_lossy(&buf[..n]).to_string();
                assert!(text.starts_with("HTTP/1.1 408"), "{text}");
                break started.elapsed();
            }
            Err(_) => assert!(
                started.elapsed() < Duration::from_secs(5),
                "a trickling client held its connection for 5 s"
            ),
        }
    };
    assert!(cut_off >= Duration::from_millis(250), "{cut_off:?}");
    assert!(cut_off < Duration::from_secs(2), "{cut_off:?}");
    let r = f.http.get(f.url("/health/live")).send().await.unwrap();
    assert_eq!(r.status(), 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shed_grpc_call_is_answered_before_its_message_is_read() {
    let c = one_slot();
    let f = Fixture::start(c, EchoDetector::new(Duration::ZERO)).await;
    f.detector.close();
    let mut held = f.grpc().await;
    let holder =
        tokio::spawn(async move { held.detect(request("held", &cloud(30, 1), None)).await });
    super::fixture::wait_until(Duration::from_secs(2), || {
        f.server.metrics().in_flight.get() == 1
    })
    .await;
    // Decoding first would wait for a message that never comes; the gate answers from the headers.
    let s = tokio::time::timeout(Duration::from_secs(5), detect_without_a_message(&f))
        .await
        .expect("answered without the message")
        .unwrap_err();
    assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
    assert!(s.message().contains("limit of 1 clouds"), "{s:?}");
    f.detector.open();
    assert_eq!(holder.await.unwrap().unwrap().into_inner().id, "held");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trickled_grpc_message_cannot_hold_its_slot_past_the_deadline() {
    let mut c = one_slot();
    c.limits.default_deadline_ms = 400;
    let f = Fixture::start(c, EchoDetector::new(Duration::ZERO)).await;
    let started = Instant::now();
    let s = tokio::time::timeout(Duration::from_secs(5), detect_without_a_message(&f))
        .await
        .expect("answered at the deadline")
        .unwrap_err();
    let waited = started.elapsed();
    assert_eq!(s.code(), Code::DeadlineExceeded, "{s:?}");
    assert!(s.message().contains("reading the request"), "{s:?}");
    assert!(waited >= Duration::from_millis(350), "{waited:?}");
    // The one slot is free again.
    assert_eq!(f.server.metrics().in_flight.get(), 0);
    let mut client = f.grpc().await;
    let r = client.detect(request("next", &cloud(30, 2), None)).await;
    assert_eq!(r.unwrap().into_inner().id, "next");
}
