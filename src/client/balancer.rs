//! Client-side balancing: round robin over the healthy endpoints, each with its own HTTP/2
//! connection; an endpoint that fails is set aside and health-checked until it serves again.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use super::ClientError;
use super::backoff::Backoff;

/// The health service name `usip serve` reports NOT_SERVING while loading and draining.
pub const HEALTH_SERVICE: &str = "usip.v1.KeypointDetector";

/// One server address and its connection.
#[derive(Debug)]
pub struct Endpoint {
    pub addr: SocketAddr,
    pub channel: Channel,
    down: Mutex<Option<Down>>,
    removed: AtomicBool,
    /// Scans answered with a result.
    pub ok: AtomicU64,
    /// Scans that came back failed or unanswered from this endpoint.
    pub failed: AtomicU64,
    /// Times it was set aside.
    pub downs: AtomicU64,
}

#[derive(Debug, Clone, Copy)]
struct Down {
    probe_at: Instant,
    probes: u32,
}

/// What one endpoint did, for the closing summary.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EndpointStats {
    pub address: String,
    pub ok: u64,
    pub failed: u64,
    pub downs: u64,
    pub up: bool,
}

impl Endpoint {
    fn new(addr: SocketAddr, connect_timeout: Duration) -> Result<Self, ClientError> {
        let channel = Channel::from_shared(format!("http://{addr}"))
            .map_err(|e| ClientError::NoEndpoints(format!("{addr}: {e}")))?
            .connect_timeout(connect_timeout)
            .tcp_nodelay(true)
            // Finds a dead peer on an idle connection (a replica killed without a FIN).
            .http2_keep_alive_interval(Duration::from_secs(10))
            .keep_alive_timeout(Duration::from_secs(5))
            .keep_alive_while_idle(true)
            .connect_lazy();
        Ok(Self {
            addr,
            channel,
            down: Mutex::new(None),
            removed: AtomicBool::new(false),
            ok: AtomicU64::new(0),
            failed: AtomicU64::new(0),
            downs: AtomicU64::new(0),
        })
    }

    pub fn is_up(&self) -> bool {
        !self.removed.load(Ordering::Relaxed) && self.lock_down().is_none()
    }

    fn lock_down(&self) -> std::sync::MutexGuard<'_, Option<Down>> {
        // A poisoned lock only means a panic elsewhere; the Option inside is still coherent.
        self.down.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Asks the named health service whether this endpoint serves.
    pub async fn serving(&self, timeout: Duration) -> bool {
        let mut client = HealthClient::new(self.channel.clone());
        let check = client.check(HealthCheckRequest {
            service: HEALTH_SERVICE.into(),
        });
        matches!(
            tokio::time::timeout(timeout, check).await,
            Ok(Ok(r)) if r.get_ref().status == ServingStatus::Serving as i32
        )
    }
}

/// Tuning of the balancer.
#[derive(Debug, Clone, Copy)]
pub struct BalancerSettings {
    pub connect_timeout: Duration,
    /// Spacing of health probes of a down endpoint (grows with each failed probe).
    pub probe: Backoff,
    pub probe_timeout: Duration,
}

impl Default for BalancerSettings {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(3),
            probe: Backoff {
                base: Duration::from_millis(500),
                max: Duration::from_secs(10),
            },
            probe_timeout: Duration::from_secs(2),
        }
    }
}

/// The endpoints of a job; shared by every stream.
#[derive(Debug)]
pub struct Balancer {
    endpoints: Mutex<Vec<Arc<Endpoint>>>,
    next: AtomicUsize,
    settings: BalancerSettings,
}

impl Balancer {
    pub fn new(
        addrs: &BTreeSet<SocketAddr>,
        settings: BalancerSettings,
    ) -> Result<Self, ClientError> {
        let endpoints = addrs
            .iter()
            .map(|a| Endpoint::new(*a, settings.connect_timeout).map(Arc::new))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            endpoints: Mutex::new(endpoints),
            next: AtomicUsize::new(0),
            settings,
        })
    }

    fn list(&self) -> Vec<Arc<Endpoint>> {
        self.endpoints
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The next healthy endpoint in round-robin order, or None while all are down.
    pub fn pick(&self) -> Option<Arc<Endpoint>> {
        let all = self.list();
        let n = all.len();
        let start = self.next.fetch_add(1, Ordering::Relaxed);
        (0..n)
            .map(|k| &all[(start + k) % n])
            .find(|e| e.is_up())
            .cloned()
    }

    /// Sets an endpoint aside after a connect error, UNAVAILABLE or a broken stream.
    pub fn mark_down(&self, endpoint: &Endpoint) {
        let mut down = endpoint.lock_down();
        if down.is_none() {
            endpoint.downs.fetch_add(1, Ordering::Relaxed);
            *down = Some(Down {
                probe_at: Instant::now() + self.settings.probe.ceiling(0),
                probes: 0,
            });
        }
    }

    /// Health-checks the down endpoints that are due and restores those that serve.
    pub async fn probe_due(&self) {
        let now = Instant::now();
        for e in self.list() {
            let due = matches!(*e.lock_down(), Some(d) if d.probe_at <= now);
            if !due || e.removed.load(Ordering::Relaxed) {
                continue;
            }
            let serving = e.serving(self.settings.probe_timeout).await;
            let mut down = e.lock_down();
            if serving {
                *down = None;
            } else if let Some(d) = down.as_mut() {
                d.probes += 1;
                d.probe_at = Instant::now() + self.settings.probe.ceiling(d.probes);
            }
        }
    }

    /// Takes a fresh resolution: adds new addresses, retires vanished ones (their streams finish
    /// on their own), and restores a retired address that comes back.
    pub fn update(&self, addrs: &BTreeSet<SocketAddr>) -> Result<(), ClientError> {
        let mut list = self.endpoints.lock().unwrap_or_else(|p| p.into_inner());
        for e in list.iter() {
            e.removed.store(!addrs.contains(&e.addr), Ordering::Relaxed);
        }
        for a in addrs {
            if !list.iter().any(|e| e.addr == *a) {
                list.push(Arc::new(Endpoint::new(*a, self.settings.connect_timeout)?));
            }
        }
        Ok(())
    }

    /// Per-endpoint counts, in address order.
    pub fn stats(&self) -> Vec<EndpointStats> {
        let mut s: Vec<EndpointStats> = self
            .list()
            .iter()
            .map(|e| EndpointStats {
                address: e.addr.to_string(),
                ok: e.ok.load(Ordering::Relaxed),
                failed: e.failed.load(Ordering::Relaxed),
                downs: e.downs.load(Ordering::Relaxed),
                up: e.is_up(),
            })
            .collect();
        s.sort_by(|a, b| a.address.cmp(&b.address));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn balancer(ports: &[u16]) -> Balancer {
        let addrs = ports
            .iter()
            .map(|p| SocketAddr::from(([127, 0, 0, 1], *p)))
            .collect();
        Balancer::new(&addrs, BalancerSettings::default()).unwrap()
    }

    #[tokio::test]
    async fn round_robin_skips_down_endpoints() {
        let b = balancer(&[1, 2, 3]);
        let ports: Vec<u16> = (0..6).map(|_| b.pick().unwrap().addr.port()).collect();
        assert_eq!(ports, vec![1, 2, 3, 1, 2, 3]);
        let two = b.pick().unwrap();
        assert_eq!(two.addr.port(), 1);
        b.mark_down(&two);
        b.mark_down(&two);
        let ports: Vec<u16> = (0..4).map(|_| b.pick().unwrap().addr.port()).collect();
        assert!(ports.iter().all(|p| *p != 1), "{ports:?}");
        assert_eq!(b.stats()[0].downs, 1, "marking twice counts once");
        for e in b.list() {
            b.mark_down(&e);
        }
        assert!(b.pick().is_none());
    }

    #[tokio::test]
    async fn probes_keep_a_dead_endpoint_down_and_updates_retire() {
        // Port 1 on loopback refuses connections: the probe fails and the endpoint stays down.
        let b = balancer(&[1]);
        let e = b.pick().unwrap();
        b.mark_down(&e);
        tokio::time::sleep(Duration::from_millis(600)).await;
        b.probe_due().await;
        assert!(b.pick().is_none());
        b.update(&[SocketAddr::from(([127, 0, 0, 1], 2))].into())
            .unwrap();
        assert_eq!(b.pick().unwrap().addr.port(), 2);
        assert_eq!(b.stats().len(), 2, "the retired endpoint keeps its counts");
    }
}
