//! Server names as given (`--server a:50051,http://b:50051`) and their resolution to addresses:
//! a DNS name stands for every address it resolves to, as a headless Kubernetes Service does.

use std::collections::BTreeSet;
use std::net::{IpAddr, SocketAddr};

use super::ClientError;

/// The gRPC port `usip serve` listens on by default.
pub const DEFAULT_GRPC_PORT: u16 = 50051;

/// One server as named: a host (DNS name or IP literal) and a port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerName {
    pub host: String,
    pub port: u16,
}

/// Parses a comma-separated list of `[http://]host[:port]`; the port defaults to 50051.
pub fn parse_servers(list: &str) -> Result<Vec<ServerName>, ClientError> {
    let names: Vec<ServerName> = list
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(parse_server)
        .collect::<Result<_, _>>()?;
    if names.is_empty() {
        return Err(ClientError::NoEndpoints(format!("no server in {list:?}")));
    }
    Ok(names)
}

fn parse_server(url: &str) -> Result<ServerName, ClientError> {
    let bad = |reason: &str| ClientError::BadServer {
        url: url.to_string(),
        reason: reason.to_string(),
    };
    let rest = match url.split_once("://") {
        Some(("http", rest)) => rest,
        Some(("https", _)) => {
            return Err(bad(
                "TLS is not built into the client; terminate it in the mesh or use http://",
            ));
        }
        Some((scheme, _)) => return Err(bad(&format!("unsupported scheme {scheme:?}"))),
        None => url,
    };
    let authority = rest.trim_end_matches('/');
    if authority.contains('/') {
        return Err(bad("a server is host[:port], without a path"));
    }
    let (host, port) = if let Some(v6) = authority.strip_prefix('[') {
        // [::1]:50051
        let (host, after) = v6.split_once(']').ok_or_else(|| bad("unclosed '['"))?;
        match after.strip_prefix(':') {
            Some(p) => (host, Some(p)),
            None if after.is_empty() => (host, None),
            None => return Err(bad("expected ':' after ']'")),
        }
    } else {
        match authority.rsplit_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (authority, None),
        }
    };
    if host.is_empty() {
        return Err(bad("empty host"));
    }
    let port = match port {
        Some(p) => p
            .parse()
            .map_err(|_| bad("the port is not a number 0..65535"))?,
        None => DEFAULT_GRPC_PORT,
    };
    Ok(ServerName {
        host: host.to_string(),
        port,
    })
}

impl ServerName {
    /// Every address of this server: the literal, or all of the name's DNS records.
    pub async fn resolve(&self) -> Result<Vec<SocketAddr>, ClientError> {
        if let Ok(ip) = self.host.parse::<IpAddr>() {
            return Ok(vec![SocketAddr::new(ip, self.port)]);
        }
        let found = tokio::net::lookup_host((self.host.as_str(), self.port))
            .await
            .map_err(|e| ClientError::NoEndpoints(format!("resolving {}: {e}", self.host)))?;
        Ok(found.collect())
    }
}

/// The union of every server's addresses; fails only when none resolves to anything, so one
/// name missing from DNS does not stop the others.
pub async fn resolve_all(names: &[ServerName]) -> Result<BTreeSet<SocketAddr>, ClientError> {
    let mut all = BTreeSet::new();
    let mut errors = Vec::new();
    for name in names {
        match name.resolve().await {
            Ok(addrs) => all.extend(addrs),
            Err(e) => errors.push(e.to_string()),
        }
    }
    if all.is_empty() {
        return Err(ClientError::NoEndpoints(if errors.is_empty() {
            "the names resolved to no address".into()
        } else {
            errors.join("; ")
        }));
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn name(host: &str, port: u16) -> ServerName {
        ServerName {
            host: host.into(),
            port,
        }
    }

    #[test]
    fn parses_lists_schemes_ports_and_ipv6() {
        let got = parse_servers("http://a.svc:7000, b ,[::1]:9,10.0.0.2:1,[fe80::1]").unwrap();
        assert_eq!(
            got,
            vec![
                name("a.svc", 7000),
                name("b", DEFAULT_GRPC_PORT),
                name("::1", 9),
                name("10.0.0.2", 1),
                name("fe80::1", DEFAULT_GRPC_PORT),
            ]
        );
    }

    #[test]
    fn rejects_what_cannot_be_dialled() {
        for bad in [
            "",
            " , ",
            "https://a",
            "grpc://a",
            "a:port",
            "a:70000",
            "a/b",
            "[::1",
            ":80",
        ] {
            assert!(parse_servers(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[tokio::test]
    async fn a_name_resolves_to_all_its_addresses() {
        let lit = resolve_all(&[name("127.0.0.1", 5), name("127.0.0.1", 5)])
            .await
            .unwrap();
        assert_eq!(lit.len(), 1, "duplicates merge");
        let local = name("localhost", 5).resolve().await.unwrap();
        assert!(!local.is_empty());
        assert!(local.iter().all(|a| a.ip().is_loopback() && a.port() == 5));
        assert!(
            resolve_all(&[name("no-such-host.invalid", 5)])
                .await
                .is_err()
        );
    }
}
