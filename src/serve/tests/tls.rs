//! TLS on both listeners, and mutual TLS: real handshakes with certificates made for the test.

use std::time::Duration;

use rcgen::{BasicConstraints, CertificateParams, IsCa, KeyPair};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

use super::fixture::{EchoDetector, Fixture, cloud, config, request};
use crate::serve::proto::keypoint_detector_client::KeypointDetectorClient;

struct Pki {
    ca: String,
    server: (String, String),
    client: (String, String),
    dir: tempfile::TempDir,
}

/// A CA, a server certificate for localhost / 127.0.0.1 and a client certificate, all signed by it.
fn pki() -> Pki {
    let ca_key = KeyPair::generate().unwrap();
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let leaf = |names: Vec<String>| {
        let key = KeyPair::generate().unwrap();
        let cert = CertificateParams::new(names)
            .unwrap()
            .signed_by(&key, &ca, &ca_key)
            .unwrap();
        (cert.pem(), key.serialize_pem())
    };
    Pki {
        ca: ca.pem(),
        server: leaf(vec!["localhost".into(), "127.0.0.1".into()]),
        client: leaf(vec!["mapping-backend".into()]),
        dir: tempfile::tempdir().unwrap(),
    }
}

impl Pki {
    fn write(&self, name: &str, pem: &str) -> std::path::PathBuf {
        let path = self.dir.path().join(name);
        std::fs::write(&path, pem).unwrap();
        path
    }

    async fn start(&self, mutual: bool) -> Fixture {
        let mut c = config();
        c.tls.tls_cert = Some(self.write("server.pem", &self.server.0));
        c.tls.tls_key = Some(self.write("server.key", &self.server.1));
        if mutual {
            c.tls.tls_client_ca = Some(self.write("ca.pem", &self.ca));
        }
        Fixture::start(c, EchoDetector::new(Duration::ZERO)).await
    }

    fn https(&self, with_identity: bool) -> reqwest::Client {
        let mut b = reqwest::Client::builder()
            .add_root_certificate(reqwest::Certificate::from_pem(self.ca.as_bytes()).unwrap());
        if with_identity {
            let pem = format!("{}{}", self.client.0, self.client.1);
            b = b.identity(reqwest::Identity::from_pem(pem.as_bytes()).unwrap());
        }
        b.build().unwrap()
    }

    async fn grpc(
        &self,
        f: &Fixture,
        with_identity: bool,
    ) -> Result<KeypointDetectorClient<Channel>, tonic::transport::Error> {
        let mut tls = ClientTlsConfig::new()
            .ca_certificate(Certificate::from_pem(&self.ca))
            .domain_name("localhost");
        if with_identity {
            tls = tls.identity(Identity::from_pem(&self.client.0, &self.client.1));
        }
        let channel = Channel::from_shared(format!("https://{}", f.server.grpc_addr))
            .unwrap()
            .tls_config(tls)?
            .connect()
            .await?;
        Ok(KeypointDetectorClient::new(channel))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn both_listeners_speak_tls_and_refuse_plain_text() {
    let pki = pki();
    let f = pki.start(false).await;
    let port = f.server.http_addr.port();
    let r = pki
        .https(false)
        .get(format!("https://localhost:{port}/health/ready"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let mut grpc = pki.grpc(&f, false).await.unwrap();
    let reply = grpc
        .detect(request("tls", &cloud(50, 1), None))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.id, "tls");
    assert!(!reply.keypoints.is_empty());
    // Plain HTTP to the TLS port gets no answer.
    assert!(f.http.get(f.url("/health/ready")).send().await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_requires_a_client_certificate_from_the_ca() {
    let pki = pki();
    let f = pki.start(true).await;
    let url = format!(
        "https://localhost:{}/health/live",
        f.server.http_addr.port()
    );
    assert!(pki.https(false).get(&url).send().await.is_err());
    let r = pki.https(true).get(&url).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let refused = match pki.grpc(&f, false).await {
        Err(_) => true,
        Ok(mut c) => c.detect(request("x", &cloud(50, 1), None)).await.is_err(),
    };
    assert!(refused, "gRPC without a client certificate was served");
    let mut grpc = pki.grpc(&f, true).await.unwrap();
    assert!(grpc.detect(request("y", &cloud(50, 1), None)).await.is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_certificate_fails_the_start_naming_the_option() {
    let mut c = config();
    c.tls.tls_cert = Some("/nonexistent/cert.pem".into());
    c.tls.tls_key = Some("/nonexistent/key.pem".into());
    let e = crate::serve::server::Server::start(
        &c,
        std::sync::Arc::new(EchoDetector::new(Duration::ZERO)),
        crate::serve::model_info::ModelInfo::for_tests(8, 256),
    )
    .await
    .err()
    .expect("start refused");
    assert!(e.to_string().contains("--tls-cert"), "{e}");
}
