//! What both processes share to bring their control plane up: the `--http*` flags
//! ([`HttpArgs`]) and the start-up ([`start`]: parameter channel, capture hub, server).

use rig_params::{ParamChannel, ParamSet, ParamsCycleEnd};

use crate::{
    serve, CaptureHub, ControlPlane, HttpOptions, HttpOptionsError, HttpServer, SampleSink,
    ServeError, SignalInfo,
};

/// Records a process's sample ring holds (about 4 s at 1 kHz).
pub const SAMPLE_RING_RECORDS: usize = 4096;

/// The HTTP flags of a rig process (`#[command(flatten)]` into its CLI).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct HttpArgs {
    /// HTTP control plane address IP:PORT, or `off` [default: 127.0.0.1:8701 for target-rt,
    /// 127.0.0.1:8702 for plant-emulator; if that is taken, the process runs without HTTP].
    #[arg(long, value_name = "ADDR|off")]
    pub http: Option<String>,
    /// Bearer token for HTTP writes (else --http-token-file, else $RIG_HTTP_TOKEN); required
    /// for a non-loopback --http. Prefer the file: a token on the command line is visible in
    /// the process list.
    #[arg(long)]
    pub http_token: Option<String>,
    /// Read the HTTP bearer token from this file (first line).
    #[arg(long, value_name = "PATH")]
    pub http_token_file: Option<String>,
    /// A Host name the HTTP server answers to besides localhost and IP addresses (repeat for
    /// more), e.g. the machine's name on a lab network; other Host headers get 421.
    #[arg(long, value_name = "NAME")]
    pub http_allow_host: Vec<String>,
    /// The other rig process's HTTP origin (e.g. http://127.0.0.1:8701): this page also plots
    /// its stream, and pages from that origin may read (GET only) this server.
    #[arg(long, value_name = "URL")]
    pub http_peer: Option<String>,
    /// Keep the HTTP server up this long after the run ends, so that the live view shows the
    /// final status and the stop reason.
    #[arg(long, value_name = "SECS", default_value_t = 0.0)]
    pub http_linger_s: f64,
    /// Serve HTTPS with this certificate chain (PEM, leaf first); with --http-tls-key. Use it
    /// for any address off loopback: without it the token travels in clear text.
    #[arg(long, value_name = "PEM")]
    pub http_tls_cert: Option<String>,
    /// The private key (PEM) of --http-tls-cert.
    #[arg(long, value_name = "PEM")]
    pub http_tls_key: Option<String>,
}

impl HttpArgs {
    /// The options these flags ask for, `default_addr` without `--http`; `None` for `--http
    /// off`. Fails on a bad address or peer, or a non-loopback address without a token.
    pub fn options(&self, default_addr: &str) -> Result<Option<HttpOptions>, HttpOptionsError> {
        HttpOptions::from_cli_full(
            self.http.as_deref(),
            self.http_token.clone(),
            self.http_token_file.as_deref(),
            &self.http_allow_host,
            default_addr,
        )?
        .map(|h| {
            h.with_linger_s(self.http_linger_s)
                .with_peer(self.http_peer.as_deref())?
                .with_tls(self.http_tls_cert.as_deref(), self.http_tls_key.as_deref())
        })
        .transpose()
    }
}

/// A started control plane: the server and the cycle's side of it.
pub struct Started<P> {
    /// The server; `None` when the optional default address was taken.
    pub server: Option<HttpServer>,
    /// Cycle end of the parameter channel.
    pub cycle_end: ParamsCycleEnd<P>,
    /// The cycle's first snapshot.
    pub current: Box<P>,
    /// Sample sink for the cycle; `None` without a server (nobody would drain the ring).
    pub sink: Option<SampleSink>,
}

impl<P> std::fmt::Debug for Started<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Started")
            .field("serving", &self.server.is_some())
            .field("sink", &self.sink.is_some())
            .finish_non_exhaustive()
    }
}

/// Starts a process's control plane for `initial` parameters: the parameter channel, a capture
/// hub of [`SAMPLE_RING_RECORDS`] over `signals`, the [`ControlPlane`] `control` builds from
/// them, served under `title`. Not RT-safe: call before the cycle starts.
pub fn start<P: ParamSet, C: ControlPlane>(
    opts: &HttpOptions,
    initial: P,
    signals: Vec<SignalInfo>,
    title: &str,
    control: impl FnOnce(Vec<SignalInfo>, CaptureHub) -> C,
) -> Result<Started<P>, ServeError> {
    let ch = ParamChannel::new(initial);
    let (hub, sink) = CaptureHub::new(signals.clone(), SAMPLE_RING_RECORDS);
    let server = serve(opts, control(signals, hub.clone()), ch.handle, hub, title)?;
    Ok(Started {
        sink: server.is_some().then_some(sink),
        server,
        cycle_end: ch.cycle_end,
        current: ch.initial,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TOKEN_ENV;

    fn options(
        http: Option<&str>,
        token: Option<&str>,
        file: Option<&str>,
        hosts: &[&str],
    ) -> Result<Option<HttpOptions>, HttpOptionsError> {
        HttpArgs {
            http: http.map(str::to_owned),
            http_token: token.map(str::to_owned),
            http_token_file: file.map(str::to_owned),
            http_allow_host: hosts.iter().map(|h| h.to_string()).collect(),
            http_peer: Some("http://127.0.0.1:8701".into()),
            http_linger_s: 2.5,
            ..HttpArgs::default()
        }
        .options("127.0.0.1:8799")
    }

    #[test]
    fn the_flags_make_the_options() {
        std::env::remove_var(TOKEN_ENV);
        // A non-loopback bind needs a token.
        assert!(options(Some("0.0.0.0:8701"), None, None, &[]).is_err());
        assert!(options(Some("nonsense"), None, None, &[]).is_err());
        let o = options(Some("0.0.0.0:8701"), Some("s3cret"), None, &[])
            .unwrap()
            .unwrap();
        assert_eq!(o.token.as_deref(), Some("s3cret"));
        assert!(!o.optional);
        assert_eq!(o.linger, std::time::Duration::from_millis(2500));
        assert!(o.peer.is_some());
        // Without --http: the process's default address, optional.
        let d = options(None, None, None, &[]).unwrap().unwrap();
        assert!(d.optional);
        assert_eq!(d.addr, "127.0.0.1:8799".parse().unwrap());
        assert_eq!(options(Some("off"), None, None, &[]).unwrap(), None);
        // The token from a file; a non-loopback bind accepts it.
        let f = std::env::temp_dir().join(format!("rig-cli-token-{}", std::process::id()));
        std::fs::write(&f, "from-file\n").unwrap();
        let o = options(Some("0.0.0.0:8701"), None, f.to_str(), &["bench"])
            .unwrap()
            .unwrap();
        let _ = std::fs::remove_file(&f);
        assert_eq!(o.token.as_deref(), Some("from-file"));
        assert_eq!(o.allowed_hosts, vec!["bench".to_string()]);
        // A bad peer is refused.
        let bad = HttpArgs {
            http_peer: Some("not a url".into()),
            ..HttpArgs::default()
        };
        assert!(bad.options("127.0.0.1:8799").is_err());
    }
}
