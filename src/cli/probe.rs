//! `usip probe`: exits 0 when a local `usip serve` is ready (a container HEALTHCHECK).

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use anyhow::bail;
use clap::Args;

use usip::client::balancer::HEALTH_SERVICE;
use usip::client::probe::{grpc_serving, http_ok};

/// Check that a server is ready: its gRPC health service (default), or an HTTP path.
#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// gRPC address to check; an unspecified IP (0.0.0.0, the listen default) means loopback.
    #[arg(long, env = "USIP_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    pub grpc: SocketAddr,
    /// Health service name to ask for ("" = the whole server).
    #[arg(long, default_value = HEALTH_SERVICE)]
    pub service: String,
    /// Check `GET http://HTTP_ADDR/health/ready` instead of gRPC.
    #[arg(long)]
    pub http: Option<SocketAddr>,
    /// HTTP path for --http.
    #[arg(long, default_value = "/health/ready")]
    pub path: String,
    /// Seconds before the probe gives up.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
}

fn loopback_if_unspecified(mut a: SocketAddr) -> SocketAddr {
    if a.ip().is_unspecified() {
        a.set_ip(IpAddr::V4(Ipv4Addr::LOCALHOST));
    }
    a
}

impl ProbeArgs {
    pub fn run(self) -> anyhow::Result<()> {
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0) {
            bail!("--timeout-s must be positive");
        }
        let timeout = Duration::from_secs_f64(self.timeout_s);
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let result = runtime.block_on(async {
            match self.http {
                Some(a) => http_ok(loopback_if_unspecified(a), &self.path, timeout).await,
                None => {
                    grpc_serving(loopback_if_unspecified(self.grpc), &self.service, timeout).await
                }
            }
        });
        match result {
            Ok(()) => Ok(()),
            Err(e) => bail!("not ready: {e}"),
        }
    }
}
