//! Clients that trickle their headers cannot hold a connection; everyone else is still served.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use super::fixture::{EchoDetector, Fixture, config};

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
