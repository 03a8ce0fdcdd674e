//! Serving the router for a process: `--http` / `--http-token` parsing and a one-worker tokio
//! runtime whose threads are apart from the cycle. Both processes use this; only their default
//! address, title and control plane differ.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use rig_params::{ParamSet, ParamsHandle};

use crate::{router, AccessError, AccessPolicy, AppState, CaptureHub, ControlPlane};

/// Environment variable read for the bearer token when `--http-token` is not given.
pub const TOKEN_ENV: &str = "RIG_HTTP_TOKEN";

/// How a process's HTTP server is configured.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HttpOptions {
    /// Where to listen.
    pub addr: SocketAddr,
    /// Bearer token for writes (required for a non-loopback address).
    pub token: Option<String>,
    /// If binding fails, warn and run without HTTP instead of failing (used for the default
    /// address, so that several processes on one machine still run).
    pub optional: bool,
}

/// Why `--http` / `--http-token` were refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HttpOptionsError {
    /// Not `off` and not an `IP:PORT`.
    #[error("--http {given:?}: expected IP:PORT (e.g. {example}) or `off`")]
    InvalidAddr { given: String, example: String },
    /// A bad token, or a non-loopback address without one.
    #[error("--http-token")]
    Access(#[from] AccessError),
}

/// Why serving could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The access policy refused the address / token.
    #[error(transparent)]
    Access(#[from] AccessError),
    /// The address could not be bound.
    #[error("binding HTTP to {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    /// The runtime or the listener could not be set up.
    #[error("starting the HTTP runtime: {0}")]
    Runtime(#[from] std::io::Error),
}

/// Parses `--http`: `off` disables the server (`None`), otherwise an `IP:PORT`.
pub fn parse_http_addr(s: &str) -> Option<Option<SocketAddr>> {
    let t = s.trim();
    if t.eq_ignore_ascii_case("off") {
        return Some(None);
    }
    t.parse::<SocketAddr>().ok().map(Some)
}

impl HttpOptions {
    /// From the command line: `--http` (or `default_addr`), `--http-token` or [`TOKEN_ENV`].
    /// `None` when disabled. Fails on a bad address, or on a non-loopback address without a
    /// token, before anything starts.
    pub fn from_cli(
        http: Option<&str>,
        token: Option<String>,
        default_addr: &str,
    ) -> Result<Option<Self>, HttpOptionsError> {
        let optional = http.is_none();
        let given = http.unwrap_or(default_addr);
        let Some(addr) = parse_http_addr(given).ok_or_else(|| HttpOptionsError::InvalidAddr {
            given: given.to_owned(),
            example: default_addr.to_owned(),
        })?
        else {
            return Ok(None);
        };
        let token = token.or_else(|| std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()));
        AccessPolicy::for_bind(addr, token.clone())?;
        Ok(Some(HttpOptions {
            addr,
            token,
            optional,
        }))
    }
}

/// A running HTTP server and its runtime; dropping it (or [`HttpServer::shutdown`]) stops it.
pub struct HttpServer {
    runtime: tokio::runtime::Runtime,
    addr: SocketAddr,
}

impl HttpServer {
    /// The address actually bound (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops serving; open streams are dropped after at most a second.
    pub fn shutdown(self) {
        self.runtime.shutdown_timeout(Duration::from_secs(1));
    }
}

/// Binds `opts.addr` and serves the router on a one-worker tokio runtime (threads named
/// `http`, normal priority). The drain task moves samples from the cycle's ring every 10 ms.
/// Returns `Ok(None)` if binding failed and `opts.optional` is set (a warning is printed,
/// prefixed with `title`). Not RT-safe: call before the cycle starts.
pub fn serve<C: ControlPlane, P: ParamSet>(
    opts: &HttpOptions,
    control: C,
    params: ParamsHandle<P>,
    hub: CaptureHub,
    title: &str,
) -> Result<Option<HttpServer>, ServeError> {
    let access = AccessPolicy::for_bind(opts.addr, opts.token.clone())?;
    let listener = match std::net::TcpListener::bind(opts.addr) {
        Ok(l) => l,
        Err(e) if opts.optional => {
            eprintln!(
                "{title}: warning: HTTP disabled: cannot bind {} ({e}); pass --http ADDR or --http off",
                opts.addr
            );
            return Ok(None);
        }
        Err(source) => {
            return Err(ServeError::Bind {
                addr: opts.addr,
                source,
            })
        }
    };
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .max_blocking_threads(2)
        .thread_name("http")
        .enable_all()
        .build()?;
    let state = Arc::new(AppState::new(control, params, hub.clone(), access, title));
    let title_owned = title.to_owned();
    runtime.block_on(async {
        hub.spawn_drain(Duration::from_millis(10));
        let listener = tokio::net::TcpListener::from_std(listener)?;
        tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, router(state)).await {
                eprintln!("{title_owned}: HTTP server stopped: {e}");
            }
        });
        Ok::<(), std::io::Error>(())
    })?;
    eprintln!("{title}: HTTP on http://{addr}/");
    Ok(Some(HttpServer { runtime, addr }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn http_flag_parses_off_and_addresses() {
        assert_eq!(parse_http_addr("off"), Some(None));
        assert_eq!(parse_http_addr("OFF"), Some(None));
        assert_eq!(
            parse_http_addr("127.0.0.1:8701"),
            Some(Some("127.0.0.1:8701".parse().unwrap()))
        );
        assert!(parse_http_addr("localhost").is_none());
        assert!(parse_http_addr("127.0.0.1").is_none());
    }

    #[test]
    fn cli_options() {
        std::env::remove_var(TOKEN_ENV);
        let d = "127.0.0.1:8701";
        assert_eq!(HttpOptions::from_cli(Some("off"), None, d).unwrap(), None);
        assert_eq!(HttpOptions::from_cli(Some(" OFF "), None, d).unwrap(), None);
        let o = HttpOptions::from_cli(None, None, d).unwrap().unwrap();
        assert!(o.optional);
        assert_eq!(o.addr, d.parse::<SocketAddr>().unwrap());
        let o = HttpOptions::from_cli(Some("127.0.0.1:9000"), None, d)
            .unwrap()
            .unwrap();
        assert!(!o.optional);
        assert!(matches!(
            HttpOptions::from_cli(Some("nonsense"), None, d),
            Err(HttpOptionsError::InvalidAddr { .. })
        ));
        assert!(matches!(
            HttpOptions::from_cli(Some("0.0.0.0:1"), None, d),
            Err(HttpOptionsError::Access(AccessError::TokenRequired(_)))
        ));
        assert!(
            HttpOptions::from_cli(Some("0.0.0.0:1"), Some("s3cret".into()), d)
                .unwrap()
                .is_some()
        );
    }
}
