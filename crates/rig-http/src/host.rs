//! Host and Origin checks against DNS rebinding and cross-site writes.
//!
//! A request is served only if its `Host` and, for an absolute-form request target
//! (`PATCH http://host/params`), the target's authority name an allowed host: `localhost`, any
//! IP literal (a rebinding attack needs a DNS name the attacker controls, so IP literals are
//! safe), or a name given with `--http-allow-host`. The port is not checked there.
//!
//! A write (any method but GET/HEAD/OPTIONS) that carries an `Origin` header is served only if
//! that origin is one of the server's own: its scheme (`http`, `https` with TLS), the port it
//! serves, and as host a loopback name (`localhost`, `127.0.0.1`, `[::1]`, when it serves on
//! loopback or on every address), the address the connection arrived on, or an
//! `--http-allow-host` name. Any other origin, IP literal or not, and `Origin: null` get 403. A
//! write without `Origin` (curl, scripts) passes this check.

use axum::http::{header, HeaderMap, Method, Uri};
use std::net::{IpAddr, SocketAddr};

/// Which `Host` names are served and which origins may write (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct HostPolicy {
    /// Extra DNS names (lower case, without port), e.g. `rig-bench.local`.
    pub names: Vec<String>,
    /// The address the server is bound to ([`HostPolicy::serving`]): its port is the only one
    /// an origin may name. `None` (a router used without `serve`): origins may name any port.
    pub bound: Option<SocketAddr>,
    /// The server speaks TLS: its origins are `https://`.
    pub tls: bool,
}

/// The local address a connection arrived on, put into each request's extensions by the
/// accept loop: on a wildcard bind it is the address the client used, one of the server's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LocalAddr(pub SocketAddr);

/// Why a request was refused by the host policy.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HostError {
    /// The `Host` header names a host this server does not answer for.
    #[error("host `{0}` is not served here (allowed: localhost, IP literals and --http-allow-host names)")]
    Host(String),
    /// A write came from a page of another origin.
    #[error(
        "writes from origin `{0}` are refused (only this server's own http origins may write)"
    )]
    Origin(String),
}

/// Splits `host[:port]` / `[v6][:port]` and returns the host part, lower case.
fn host_part(authority: &str) -> Option<String> {
    let a = authority.trim();
    if a.is_empty() || a.contains(['/', '@', ' ', '?', '#']) {
        return None;
    }
    let host = if let Some(rest) = a.strip_prefix('[') {
        let (h, after) = rest.split_once(']')?;
        if !(after.is_empty() || valid_port(after.strip_prefix(':')?)) {
            return None;
        }
        h.parse::<std::net::Ipv6Addr>().ok()?;
        return Some(format!("[{}]", h.to_ascii_lowercase()));
    } else {
        match a.rsplit_once(':') {
            Some((h, p)) if valid_port(p) => h,
            Some(_) => return None,
            None => a,
        }
    };
    Some(host.trim_end_matches('.').to_ascii_lowercase())
}

fn valid_port(p: &str) -> bool {
    !p.is_empty() && p.len() <= 5 && p.bytes().all(|b| b.is_ascii_digit())
}

impl HostPolicy {
    /// A policy allowing `names` besides localhost and IP literals.
    pub fn new<I: IntoIterator<Item = S>, S: AsRef<str>>(names: I) -> Self {
        Self {
            names: names
                .into_iter()
                .filter_map(|n| host_part(n.as_ref()))
                .collect(),
            bound: None,
            tls: false,
        }
    }

    /// The same policy for a server bound to `addr`, speaking TLS or not.
    pub fn serving(mut self, addr: SocketAddr, tls: bool) -> Self {
        self.bound = Some(addr);
        self.tls = tls;
        self
    }

    /// Whether `origin` (an `Origin` header value) is one of this server's own, for a request
    /// that arrived on `local` (if known).
    pub fn own_origin(&self, origin: &str, local: Option<SocketAddr>) -> bool {
        let (scheme, default_port) = if self.tls {
            ("https://", 443)
        } else {
            ("http://", 80)
        };
        let Some(auth) = origin.strip_prefix(scheme) else {
            return false;
        };
        let Some(host) = host_part(auth) else {
            return false;
        };
        // host_part accepted the authority: after the host there is at most `:digits`.
        let port = match auth.rsplit_once(':') {
            Some((_, p)) if !auth.ends_with(']') => match p.parse::<u16>() {
                Ok(p) => p,
                Err(_) => return false,
            },
            _ => default_port,
        };
        let serves = local.or(self.bound);
        if serves.is_some_and(|a| a.port() != port) {
            return false;
        }
        if self.names.contains(&host) {
            return true;
        }
        let ip = host
            .strip_prefix('[')
            .and_then(|h| h.strip_suffix(']'))
            .unwrap_or(&host)
            .parse::<IpAddr>()
            .ok();
        let bound_ip = self.bound.map(|a| a.ip());
        let on_loopback = bound_ip.is_none_or(|b| b.is_loopback() || b.is_unspecified());
        if host == "localhost" {
            return on_loopback;
        }
        let Some(ip) = ip else {
            return false;
        };
        let canonical_loopback =
            ip == IpAddr::from([127, 0, 0, 1]) || ip == IpAddr::from(std::net::Ipv6Addr::LOCALHOST);
        (canonical_loopback && on_loopback)
            || local.is_some_and(|l| l.ip() == ip)
            || bound_ip.is_some_and(|b| b == ip && !b.is_unspecified())
    }

    /// Whether `authority` (`host[:port]`) names an allowed host.
    pub fn allows(&self, authority: &str) -> bool {
        let Some(h) = host_part(authority) else {
            return false;
        };
        if h == "localhost" || h.parse::<IpAddr>().is_ok() || self.names.contains(&h) {
            return true;
        }
        h.strip_prefix('[')
            .and_then(|x| x.strip_suffix(']'))
            .is_some_and(|x| x.parse::<IpAddr>().is_ok())
    }

    /// Checks one request's `Host`, its target's authority (absolute form) and, for writes,
    /// its `Origin`; `local` is the address the connection arrived on, if known.
    pub fn check(
        &self,
        method: &Method,
        uri: &Uri,
        headers: &HeaderMap,
        local: Option<SocketAddr>,
    ) -> Result<(), HostError> {
        if let Some(v) = headers.get(header::HOST) {
            let h = v
                .to_str()
                .map_err(|_| HostError::Host("<not ASCII>".into()))?;
            if !self.allows(h) {
                return Err(HostError::Host(h.to_owned()));
            }
        }
        // RFC 9112 3.2.2: with an absolute-form target the server uses its authority, not Host.
        if let Some(a) = uri.authority() {
            if !self.allows(a.as_str()) {
                return Err(HostError::Host(a.as_str().to_owned()));
            }
        }
        if matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
            return Ok(());
        }
        let Some(origin) = headers.get(header::ORIGIN) else {
            return Ok(());
        };
        let o = origin
            .to_str()
            .map_err(|_| HostError::Origin("<not ASCII>".into()))?;
        if self.own_origin(o, local) {
            Ok(())
        } else {
            Err(HostError::Origin(o.to_owned()))
        }
    }
}

/// The origin `http://host:port` (lower case) of a `--http-peer` URL: `http://` and an
/// authority with an explicit port, at most a trailing `/`. `None` for anything else (https,
/// paths, user info, queries): the peer is another rig process on plain loopback HTTP.
pub fn peer_origin(url: &str) -> Option<String> {
    let rest = url.trim().strip_prefix("http://")?;
    let auth = rest.strip_suffix('/').unwrap_or(rest);
    let host = host_part(auth)?;
    let port = auth.rsplit_once(':').map(|(_, p)| p)?;
    if host.is_empty() || port.parse::<u16>().is_err() || auth.ends_with(']') {
        return None;
    }
    // A DNS name or an IP literal only: the origin goes into the CSP and a CORS header.
    let name_ok = host
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-');
    if !(name_ok || host.starts_with('[')) {
        return None;
    }
    Some(format!("http://{host}:{port}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts() {
        let p = HostPolicy::new(["Rig.Local"]);
        for ok in [
            "localhost",
            "localhost:8701",
            "127.0.0.1",
            "127.0.0.1:8701",
            "[::1]",
            "[::1]:8701",
            "rig.local:80",
            "RIG.LOCAL",
            "10.0.0.5:1",
        ] {
            assert!(p.allows(ok), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8701",
            "localhost.evil.example",
            "127.0.0.1.nip.io",
            "",
            "[::1",
            "[::1]x",
            "localhost:",
            "localhost:abc",
            "a@localhost",
        ] {
            assert!(!p.allows(bad), "{bad}");
        }
    }

    #[test]
    fn peer_origins() {
        assert_eq!(
            peer_origin("http://127.0.0.1:8701/").as_deref(),
            Some("http://127.0.0.1:8701")
        );
        assert_eq!(
            peer_origin("http://LocalHost:8702").as_deref(),
            Some("http://localhost:8702")
        );
        assert_eq!(
            peer_origin("http://[::1]:8701").as_deref(),
            Some("http://[::1]:8701")
        );
        for bad in [
            "https://127.0.0.1:8701",
            "http://127.0.0.1",
            "http://127.0.0.1:8701/status",
            "http://a@127.0.0.1:8701",
            "127.0.0.1:8701",
            "http://[::1]",
            "http://127.0.0.1:87011",
            "http://:8701",
            "http://a;script-src:8701",
            "http://a'b:8701",
        ] {
            assert_eq!(peer_origin(bad), None, "{bad}");
        }
    }
}
