//! A health probe for places without curl or grpc_health_probe (a slim container's HEALTHCHECK):
//! the named gRPC health service, or an HTTP GET that must answer 2xx.

use std::net::SocketAddr;
use std::time::Duration;

use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// Whether `addr`'s gRPC health service reports `service` SERVING (a description when not).
pub async fn grpc_serving(
    addr: SocketAddr,
    service: &str,
    timeout: Duration,
) -> Result<(), String> {
    let check = async {
        let channel = Channel::from_shared(format!("http://{addr}"))
            .map_err(|e| e.to_string())?
            .connect_timeout(timeout)
            .connect()
            .await
            .map_err(|e| format!("connecting to {addr}: {e}"))?;
        let status = HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: service.to_string(),
            })
            .await
            .map_err(|s| format!("health check: {}", s.message()))?
            .into_inner()
            .status;
        if status == ServingStatus::Serving as i32 {
            Ok(())
        } else {
            let name = ServingStatus::try_from(status)
                .map(|s| s.as_str_name().to_string())
                .unwrap_or_else(|_| status.to_string());
            Err(format!("health service {service:?} is {name}"))
        }
    };
    tokio::time::timeout(timeout, check)
        .await
        .map_err(|_| format!("no answer from {addr} within {timeout:?}"))?
}

/// Sends `GET path` over HTTP/1.1 to `addr` (hyper's client) and succeeds on a 2xx status.
pub async fn http_ok(addr: SocketAddr, path: &str, timeout: Duration) -> Result<(), String> {
    let get = async {
        let stream = tokio::net::TcpStream::connect(addr)
            .await
            .map_err(|e| format!("connecting to {addr}: {e}"))?;
        let (mut sender, connection) =
            hyper::client::conn::http1::handshake(hyper_util::rt::TokioIo::new(stream))
                .await
                .map_err(|e| format!("HTTP handshake with {addr}: {e}"))?;
        tokio::spawn(connection);
        let request = http::Request::get(path)
            .header(http::header::HOST, addr.to_string())
            .body(http_body_util::Empty::<prost::bytes::Bytes>::new())
            .map_err(|e| format!("GET {path}: {e}"))?;
        let status = sender
            .send_request(request)
            .await
            .map_err(|e| format!("GET {path}: not an HTTP answer: {e}"))?
            .status();
        if status.is_success() {
            Ok(())
        } else {
            Err(format!("GET {path}: {status}"))
        }
    };
    tokio::time::timeout(timeout, get)
        .await
        .map_err(|_| format!("no answer from {addr} within {timeout:?}"))?
}

#[cfg(test)]
mod tests {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;
    use crate::client::balancer::HEALTH_SERVICE;

    async fn one_shot_http(answer: &'static str) -> SocketAddr {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(async move {
            let (mut s, _) = listener.accept().await.unwrap();
            let mut buf = [0u8; 256];
            let _ = s.read(&mut buf).await;
            let _ = s.write_all(answer.as_bytes()).await;
        });
        addr
    }

    #[tokio::test]
    async fn http_probe_reads_the_status_line() {
        let t = Duration::from_secs(2);
        let ok = one_shot_http("HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n").await;
        assert_eq!(http_ok(ok, "/health/ready", t).await, Ok(()));
        let busy = one_shot_http("HTTP/1.1 503 Service Unavailable\r\n\r\n").await;
        let e = http_ok(busy, "/health/ready", t).await.unwrap_err();
        assert!(e.contains("503"), "{e}");
        let junk = one_shot_http("SSH-2.0\r\n").await;
        assert!(http_ok(junk, "/", t).await.is_err());
    }

    #[tokio::test]
    async fn probes_fail_on_a_closed_port() {
        let addr = SocketAddr::from(([127, 0, 0, 1], 1));
        let t = Duration::from_secs(2);
        assert!(http_ok(addr, "/", t).await.is_err());
        assert!(grpc_serving(addr, HEALTH_SERVICE, t).await.is_err());
    }
}
