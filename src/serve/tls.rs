//! Optional TLS on both listeners (rustls), with optional client certificates (mTLS).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::WebPkiClientVerifier;
use tokio_rustls::rustls::{RootCertStore, ServerConfig};

use super::config::ConfigError;

/// TLS options; without a certificate both listeners speak plain TCP.
#[derive(Debug, Clone, PartialEq, Default, clap::Args)]
pub struct TlsArgs {
    /// PEM certificate chain served on both listeners (gRPC and HTTP); enables TLS.
    #[arg(long, env = "USIP_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "USIP_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA bundle: clients must present a certificate it signed (mutual TLS).
    #[arg(long, env = "USIP_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
}

/// The PEM files, read and checked at start so a bad path fails the start, not a handshake.
#[derive(Clone)]
pub struct TlsFiles {
    cert: Vec<u8>,
    key: Vec<u8>,
    client_ca: Option<Vec<u8>>,
}

impl std::fmt::Debug for TlsFiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TlsFiles(<redacted>)")
    }
}

/// rustls's ring backend. rustls deprecates it for lacking post-quantum key exchange; the
/// alternative, aws-lc-rs, builds C with cmake, which a fresh machine lacks.
#[allow(deprecated)]
fn ring_provider() -> tokio_rustls::rustls::crypto::CryptoProvider {
    tokio_rustls::rustls::crypto::ring::default_provider()
}

fn tls(option: &'static str, reason: impl std::fmt::Display) -> ConfigError {
    ConfigError::Tls {
        option,
        reason: reason.to_string(),
    }
}

fn read(path: &Path, option: &'static str) -> Result<Vec<u8>, ConfigError> {
    std::fs::read(path).map_err(|e| tls(option, format!("{}: {e}", path.display())))
}

impl TlsArgs {
    /// Reads the files when TLS is configured.
    pub fn load(&self) -> Result<Option<TlsFiles>, ConfigError> {
        let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) else {
            return Ok(None);
        };
        // tonic builds its rustls config from the process default; make that explicit. Fails
        // only when a default is installed already, which is fine.
        let _ = ring_provider().install_default();
        let files = TlsFiles {
            cert: read(cert, "--tls-cert")?,
            key: read(key, "--tls-key")?,
            client_ca: self
                .tls_client_ca
                .as_deref()
                .map(|p| read(p, "--tls-client-ca"))
                .transpose()?,
        };
        files.rustls_config()?;
        Ok(Some(files))
    }
}

impl TlsFiles {
    /// rustls configuration for the HTTP listener (ALPN h2 and http/1.1).
    pub fn rustls_config(&self) -> Result<Arc<ServerConfig>, ConfigError> {
        let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(&self.cert)
            .collect::<Result<_, _>>()
            .map_err(|e| tls("--tls-cert", e))?;
        if certs.is_empty() {
            return Err(tls("--tls-cert", "holds no PEM certificate"));
        }
        let key = PrivateKeyDer::from_pem_slice(&self.key).map_err(|e| tls("--tls-key", e))?;
        let provider = Arc::new(ring_provider());
        let builder = ServerConfig::builder_with_provider(provider.clone())
            .with_safe_default_protocol_versions()
            .map_err(|e| tls("--tls-cert", e))?;
        let builder = match &self.client_ca {
            None => builder.with_no_client_auth(),
            Some(pem) => {
                let mut roots = RootCertStore::empty();
                for ca in CertificateDer::pem_slice_iter(pem) {
                    let ca = ca.map_err(|e| tls("--tls-client-ca", e))?;
                    roots.add(ca).map_err(|e| tls("--tls-client-ca", e))?;
                }
                let verifier = WebPkiClientVerifier::builder_with_provider(roots.into(), provider)
                    .build()
                    .map_err(|e| tls("--tls-client-ca", e))?;
                builder.with_client_cert_verifier(verifier)
            }
        };
        let mut config = builder
            .with_single_cert(certs, key)
            .map_err(|e| tls("--tls-cert / --tls-key", e))?;
        config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
        Ok(Arc::new(config))
    }

    pub fn acceptor(&self) -> Result<TlsAcceptor, ConfigError> {
        self.rustls_config().map(TlsAcceptor::from)
    }

    /// The same certificate, key and client CA for tonic's listener.
    pub fn tonic_config(&self) -> tonic::transport::ServerTlsConfig {
        let identity = tonic::transport::Identity::from_pem(&self.cert, &self.key);
        let config = tonic::transport::ServerTlsConfig::new().identity(identity);
        match &self.client_ca {
            Some(ca) => config.client_ca_root(tonic::transport::Certificate::from_pem(ca)),
            None => config,
        }
    }
}
