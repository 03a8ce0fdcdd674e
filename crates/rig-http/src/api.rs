//! The axum router and its handlers.

use crate::access::{AccessPolicy, AuthError};
use crate::capture::{CaptureError, CaptureHub, CaptureRequest, SampleBlock, SignalInfo};
use crate::host::{HostError, HostPolicy};
use crate::openapi::openapi_document;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use rig_params::{AppliedAt, ParamError, ParamSet, ParamSpec, ParamType, ParamsHandle, PatchError};
use serde_json::{json, Value};
use std::collections::{HashMap, VecDeque};
use std::convert::Infallible;
use std::sync::Arc;
use tokio::sync::broadcast;

/// Largest accepted request body (bytes); larger ones get 413.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// Largest decimation `GET /stream` accepts.
pub const MAX_STREAM_DECIMATION: u64 = 1_000_000;

/// Bounds of the HTTP side, with their defaults (see `docs/http-api.md`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HttpLimits {
    /// Connections open at once; more are closed at once after accept. Default 64.
    pub max_connections: usize,
    /// Concurrent `GET /stream` clients; more get 503. Default 8.
    pub max_sse_streams: usize,
    /// Sample events queued per SSE stream; beyond it samples are skipped and a `lagged`
    /// event says how many. Default 1024.
    pub sse_queue_events: usize,
    /// Time for a client to send a request head. Default 10 s.
    pub header_read_timeout: std::time::Duration,
    /// A connection that moves no byte either way for this long is dropped (a stalled or
    /// non-reading client). Longer than the SSE keep-alive (15 s). Default 60 s.
    pub idle_timeout: std::time::Duration,
    /// Time for a client to send a whole request body. Default 10 s.
    pub body_timeout: std::time::Duration,
    /// Memory all captures of the process may hold together (bytes); a `POST /captures`
    /// beyond it gets 507. Default 256 MiB.
    pub capture_memory_bytes: usize,
    /// Memory the unsent chunks of all streamed downloads may hold together (bytes); beyond
    /// it downloads wait for their chunks to be sent. Default 8 MiB (the connection cap times
    /// what hyper queues per connection fits in it).
    pub response_memory_bytes: usize,
}

impl Default for HttpLimits {
    fn default() -> Self {
        Self {
            max_connections: 64,
            max_sse_streams: 8,
            sse_queue_events: 1024,
            header_read_timeout: std::time::Duration::from_secs(10),
            idle_timeout: std::time::Duration::from_secs(60),
            body_timeout: std::time::Duration::from_secs(10),
            capture_memory_bytes: crate::capture::DEFAULT_CAPTURE_MEMORY_BYTES,
            response_memory_bytes: crate::capture::DEFAULT_RESPONSE_MEMORY_BYTES,
        }
    }
}

/// What a process provides to the HTTP control plane. Methods are called from async handlers,
/// so they must be quick and must not block (read atomics or a snapshot).
pub trait ControlPlane: Send + Sync + 'static {
    /// The process status, served as-is by `GET /status`.
    fn status(&self) -> Value;
    /// Prometheus text exposition (format 0.0.4), served by `GET /metrics` followed by this
    /// crate's own metrics.
    fn metrics_text(&self) -> String;
    /// The signals the process publishes; the same list, in the same order, that the
    /// [`CaptureHub`] was built with.
    fn signals(&self) -> Vec<SignalInfo>;
    /// The plot panes the web page opens with (`GET /view`). Default: none (the page then
    /// shows the first signals).
    fn default_view(&self) -> Vec<ViewPane> {
        Vec::new()
    }
}

/// One plot pane of the web page's default view.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ViewPane {
    /// Pane title, e.g. `Force X`.
    pub title: String,
    /// This process's signals plotted in it.
    pub signals: Vec<String>,
    /// Signals of the peer process (`--http-peer`) plotted beside them, if a peer is given.
    pub peer_signals: Vec<String>,
}

impl ViewPane {
    /// A pane of local signals and, when a peer is configured, peer signals.
    pub fn new(title: &str, signals: &[&str], peer_signals: &[&str]) -> Self {
        let own = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect();
        Self {
            title: title.to_owned(),
            signals: own(signals),
            peer_signals: own(peer_signals),
        }
    }
}

/// Everything the router serves from.
pub struct AppState<C, P> {
    /// The process's control plane.
    pub control: C,
    /// The parameter handle.
    pub params: ParamsHandle<P>,
    /// The capture hub.
    pub captures: CaptureHub,
    /// Who may write.
    pub access: AccessPolicy,
    /// Shown as the web page's title (e.g. `target-rt`).
    pub title: String,
    /// Which `Host` / `Origin` values are served (default: localhost and IP literals).
    pub hosts: HostPolicy,
    /// Bounds (SSE streams, body timeout; the server uses the rest).
    pub limits: HttpLimits,
    /// The peer process's origin (`--http-peer`): it may GET this server's resources
    /// (CORS), and this page may connect to it (CSP `connect-src`).
    pub peer: Option<String>,
    /// Warnings about how the server is exposed (e.g. off loopback in clear text), served in
    /// `GET /status` as `http_warnings`.
    pub warnings: Vec<String>,
    pub(crate) sse_slots: Arc<tokio::sync::Semaphore>,
}

// By hand: no `C: Debug` bound (the control plane is the process's own type).
impl<C, P> std::fmt::Debug for AppState<C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AppState")
            .field("params", &self.params)
            .field("captures", &self.captures)
            .field("access", &self.access)
            .field("title", &self.title)
            .field("hosts", &self.hosts)
            .field("limits", &self.limits)
            .field("peer", &self.peer)
            .finish_non_exhaustive()
    }
}

impl<C: ControlPlane, P: ParamSet> AppState<C, P> {
    /// Bundles the parts; warns (via `tracing`) if `control.signals()` and the hub's layout differ.
    pub fn new(
        control: C,
        params: ParamsHandle<P>,
        captures: CaptureHub,
        access: AccessPolicy,
        title: &str,
    ) -> Self {
        let names: Vec<String> = control.signals().into_iter().map(|s| s.name).collect();
        let hub: Vec<&str> = captures.signals().iter().map(|s| s.name.as_str()).collect();
        if names != hub {
            tracing::warn!(
                ?names,
                ?hub,
                "ControlPlane::signals() differs from the CaptureHub layout"
            );
        }
        Self {
            control,
            params,
            captures,
            access,
            title: title.to_owned(),
            hosts: HostPolicy::default(),
            sse_slots: Arc::new(tokio::sync::Semaphore::new(
                HttpLimits::default().max_sse_streams,
            )),
            limits: HttpLimits::default(),
            peer: None,
            warnings: Vec::new(),
        }
    }

    /// The same state with these exposure warnings (see [`AppState::warnings`]).
    pub fn with_warnings(mut self, warnings: Vec<String>) -> Self {
        self.warnings = warnings;
        self
    }

    /// The same state with a peer origin (see [`AppState::peer`]).
    pub fn with_peer(mut self, peer: Option<String>) -> Self {
        self.peer = peer;
        self
    }

    /// The same state with other limits.
    pub fn with_limits(mut self, limits: HttpLimits) -> Self {
        self.captures.set_memory_budget(limits.capture_memory_bytes);
        self.captures
            .set_response_budget(limits.response_memory_bytes);
        self.sse_slots = Arc::new(tokio::sync::Semaphore::new(limits.max_sse_streams));
        self.limits = limits;
        self
    }

    /// The same state with another host policy.
    pub fn with_hosts(mut self, hosts: HostPolicy) -> Self {
        self.hosts = hosts;
        self
    }
}

/// A JSON error response: `{"error": kind, "message": text, "details": [...]}`.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    kind: &'static str,
    message: String,
    details: Vec<Value>,
    /// Entries left out of `details` before it was built (see [`MAX_ERROR_DETAILS`]).
    omitted: usize,
}

impl ApiError {
    pub(crate) fn new(status: StatusCode, kind: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            kind,
            message: message.into(),
            details: Vec::new(),
            omitted: 0,
        }
    }
}

/// Most entries an error's `details` lists; the rest are counted in `details_omitted`.
pub const MAX_ERROR_DETAILS: usize = 32;

/// Longest error `message`, and longest string inside `details`, in bytes (longer ones are
/// cut at a character boundary and end in `...`): a request cannot make an error body large.
pub const MAX_ERROR_TEXT: usize = 512;

fn cap_text(s: &mut String) {
    if s.len() > MAX_ERROR_TEXT {
        let mut end = MAX_ERROR_TEXT - 3;
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        s.truncate(end);
        s.push_str("...");
    }
}

fn cap_value(v: &mut Value) {
    match v {
        Value::String(s) => cap_text(s),
        Value::Array(a) => a.iter_mut().for_each(cap_value),
        Value::Object(m) => m.values_mut().for_each(cap_value),
        _ => {}
    }
}

impl IntoResponse for ApiError {
    fn into_response(mut self) -> Response {
        cap_text(&mut self.message);
        let omitted = self.omitted + self.details.len().saturating_sub(MAX_ERROR_DETAILS);
        self.details.truncate(MAX_ERROR_DETAILS);
        self.details.iter_mut().for_each(cap_value);
        let mut body =
            json!({"error": self.kind, "message": self.message, "details": self.details});
        if omitted > 0 {
            body["details_omitted"] = json!(omitted);
        }
        let mut r = (self.status, Json(body)).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        if self.status == StatusCode::SERVICE_UNAVAILABLE {
            // A refused client (too many streams) must not keep holding a connection slot.
            r.headers_mut()
                .insert(header::CONNECTION, HeaderValue::from_static("close"));
        }
        r
    }
}

impl From<CaptureError> for ApiError {
    fn from(e: CaptureError) -> Self {
        let (status, kind) = match e {
            CaptureError::UnknownSignal(_) => (StatusCode::UNPROCESSABLE_ENTITY, "unknown_signal"),
            CaptureError::Invalid(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_request"),
            CaptureError::TooMany(_) => (StatusCode::CONFLICT, "too_many_captures"),
            CaptureError::NotFound(_) => (StatusCode::NOT_FOUND, "not_found"),
            CaptureError::OverBudget { .. } => {
                (StatusCode::INSUFFICIENT_STORAGE, "capture_memory_budget")
            }
            CaptureError::NotDone { .. } => (StatusCode::CONFLICT, "not_done"),
            CaptureError::Io(_) => (StatusCode::INTERNAL_SERVER_ERROR, "io"),
        };
        ApiError::new(status, kind, e.to_string())
    }
}

type St<C, P> = State<Arc<AppState<C, P>>>;

/// Builds the router. Serve it with `axum::serve`; spawn [`CaptureHub::spawn_drain`] too.
pub fn router<C: ControlPlane, P: ParamSet>(state: Arc<AppState<C, P>>) -> Router {
    Router::new()
        .route("/", get(index::<C, P>))
        .route(
            "/params",
            get(get_params::<C, P>).patch(patch_params::<C, P>),
        )
        .route("/params/{name}", get(get_param::<C, P>))
        .route("/status", get(status::<C, P>))
        .route("/metrics", get(metrics::<C, P>))
        .route("/signals", get(signals::<C, P>))
        .route("/openapi.json", get(openapi::<C, P>))
        .route(
            "/captures",
            get(list_captures::<C, P>).post(create_capture::<C, P>),
        )
        .route(
            "/captures/{id}",
            get(get_capture::<C, P>).delete(delete_capture::<C, P>),
        )
        .route("/stream", get(stream::<C, P>))
        .route("/foxglove", get(crate::foxglove::foxglove::<C, P>))
        .route("/view", get(view::<C, P>))
        .route("/page.js", get(page_js))
        .route("/page.css", get(page_css))
        .route("/vendor/{file}", get(vendor))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(state.clone(), auth::<C, P>))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(middleware::from_fn_with_state(
            Arc::new(Hardening::new(state.peer.as_deref())),
            harden,
        ))
        .with_state(state)
}

/// The CSP for a server whose page also connects to `peer` (an origin), else [`CSP`].
pub fn csp_for(peer: Option<&str>) -> String {
    match peer {
        Some(p) => CSP.replace("connect-src 'self'", &format!("connect-src 'self' {p}")),
        None => CSP.to_owned(),
    }
}

/// What [`harden`] adds to every response.
struct Hardening {
    csp: HeaderValue,
    /// The one origin (the peer's) whose GETs get `Access-Control-Allow-Origin`.
    cors: Option<HeaderValue>,
}

impl Hardening {
    fn new(peer: Option<&str>) -> Self {
        Self {
            csp: HeaderValue::from_str(&csp_for(peer))
                .unwrap_or_else(|_| HeaderValue::from_static(CSP)),
            cors: peer.and_then(|p| HeaderValue::from_str(p).ok()),
        }
    }
}

/// Longest accepted request target (path and query), bytes; longer ones get 414.
pub const MAX_URI_BYTES: usize = 8 * 1024;

/// Largest accepted total of request header names and values, bytes; more gets 431. (A head
/// over `server::MAX_HEAD_READ_BYTES` is answered with a JSON 431 by the accept loop, before
/// hyper's own bare 431 for its ~400 KiB read buffer.)
pub const MAX_HEADER_BYTES: usize = 16 * 1024;

/// Content-Security-Policy of every response: no inline script or style, nothing from
/// elsewhere, no framing.
pub const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
connect-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'; \
frame-ancestors 'none'";

async fn not_found(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("no route for {}", req.uri().path()),
    )
}

async fn method_not_allowed(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{} is not allowed on {}", req.method(), req.uri().path()),
    )
}

fn kind_for(status: StatusCode) -> &'static str {
    match status.as_u16() {
        400 => "bad_request",
        404 => "not_found",
        405 => "method_not_allowed",
        408 => "request_timeout",
        413 => "payload_too_large",
        414 => "uri_too_long",
        415 => "unsupported_media_type",
        422 => "unprocessable",
        431 => "headers_too_large",
        503 => "unavailable",
        _ => "error",
    }
}

/// Outermost layer: request-size checks, JSON bodies for every error (extractor rejections and
/// fallbacks included) and the security headers on every response.
async fn harden(State(hard): State<Arc<Hardening>>, req: Request, next: Next) -> Response {
    // CORS for the peer's page: GET/HEAD only (no preflight is ever answered, so a page of the
    // peer's origin cannot write), only the one named origin, never with credentials.
    let cors = hard.cors.as_ref().filter(|o| {
        matches!(
            *req.method(),
            axum::http::Method::GET | axum::http::Method::HEAD
        ) && req.headers().get(header::ORIGIN) == Some(*o)
    });
    let cors = cors.cloned();
    // The downloads share the route of /captures/{id} (GET, DELETE) but are read-only.
    let download = {
        let p = req.uri().path();
        p.starts_with("/captures/")
            && [".csv", ".json", ".mcap", ".mf4"]
                .iter()
                .any(|e| p.ends_with(e))
    };
    let uri_len = req.uri().path_and_query().map_or(0, |p| p.as_str().len());
    let header_len: usize = req
        .headers()
        .iter()
        .map(|(k, v)| k.as_str().len() + v.len() + 4)
        .sum();
    // hyper has already refused a malformed or repeated-and-differing Content-Length.
    let declared_len = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    let mut resp = if uri_len > MAX_URI_BYTES {
        ApiError::new(
            StatusCode::URI_TOO_LONG,
            "uri_too_long",
            format!("the request target exceeds {MAX_URI_BYTES} bytes"),
        )
        .into_response()
    } else if header_len > MAX_HEADER_BYTES {
        ApiError::new(
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "headers_too_large",
            format!("the request headers exceed {MAX_HEADER_BYTES} bytes"),
        )
        .into_response()
    } else if declared_len.is_some_and(|n| n > MAX_BODY_BYTES as u64) {
        // Refused from the head alone: the body is never read, and the connection is closed
        // rather than drained.
        let mut r = ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
            format!("request body exceeds {MAX_BODY_BYTES} bytes (Content-Length)"),
        )
        .into_response();
        r.headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        r
    } else {
        next.run(req).await
    };
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if (status.is_client_error() || status.is_server_error()) && !is_json {
        let (parts, body) = resp.into_parts();
        let text = axum::body::to_bytes(body, 4096)
            .await
            .map(|b| String::from_utf8_lossy(&b).trim().to_owned())
            .unwrap_or_default();
        let msg = if text.is_empty() {
            status.canonical_reason().unwrap_or("error").to_owned()
        } else {
            text
        };
        let mut r = ApiError::new(status, kind_for(status), msg).into_response();
        for (k, v) in parts.headers.iter() {
            if k != header::CONTENT_TYPE && k != header::CONTENT_LENGTH {
                r.headers_mut().insert(k.clone(), v.clone());
            }
        }
        *r.extensions_mut() = parts.extensions;
        resp = r;
    }
    let h = resp.headers_mut();
    if download && status == StatusCode::METHOD_NOT_ALLOWED {
        h.insert(header::ALLOW, HeaderValue::from_static("GET,HEAD"));
    }
    h.insert(header::CONTENT_SECURITY_POLICY, hard.csp.clone());
    if hard.cors.is_some() {
        h.insert(header::VARY, HeaderValue::from_static("Origin"));
    }
    if let Some(o) = cors {
        h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, o);
    }
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    resp
}

async fn page_js() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/javascript; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        crate::page::SCRIPT,
    )
        .into_response()
}

async fn page_css() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/css; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        crate::page::STYLE,
    )
        .into_response()
}

async fn vendor(Path(file): Path<String>) -> Result<Response, ApiError> {
    let (mime, body) = crate::page::vendor_file(&file).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no vendored file `{file}`"),
        )
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, mime),
            // Versioned by the binary: a day is safe and spares reloads.
            (header::CACHE_CONTROL, "max-age=86400"),
        ],
        body,
    )
        .into_response())
}

async fn view<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Json<Value> {
    let mut panes = st.control.default_view();
    if st.peer.is_none() {
        for p in &mut panes {
            p.peer_signals.clear();
        }
    }
    Json(json!({"process": st.title, "peer": st.peer, "panes": panes}))
}

/// Parameter names a write handler touched, for the audit line.
#[derive(Clone, Debug)]
pub(crate) struct AuditNames(pub Vec<String>);

fn is_write(m: &axum::http::Method) -> bool {
    !matches!(
        *m,
        axum::http::Method::GET | axum::http::Method::HEAD | axum::http::Method::OPTIONS
    )
}

async fn auth<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    req: Request,
    next: Next,
) -> Response {
    let method = req.method().clone();
    let path = req.uri().path().to_owned();
    let remote = req
        .extensions()
        .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
        .map_or_else(|| "-".to_owned(), |c| c.0.to_string());
    let local = req
        .extensions()
        .get::<crate::host::LocalAddr>()
        .map(|l| l.0);
    let refused = match st
        .hosts
        .check(req.method(), req.uri(), req.headers(), local)
    {
        Err(e @ HostError::Host(_)) => Some(
            ApiError::new(
                StatusCode::MISDIRECTED_REQUEST,
                "host_not_allowed",
                e.to_string(),
            )
            .into_response(),
        ),
        Err(e @ HostError::Origin(_)) => Some(
            ApiError::new(StatusCode::FORBIDDEN, "origin_not_allowed", e.to_string())
                .into_response(),
        ),
        Ok(()) => match st.access.check(req.method(), req.headers()) {
            Ok(()) => None,
            Err(e) => {
                let kind = match e {
                    AuthError::Missing => "missing_token",
                    AuthError::Invalid => "invalid_token",
                };
                Some(ApiError::new(StatusCode::UNAUTHORIZED, kind, e.to_string()).into_response())
            }
        },
    };
    let resp = match refused {
        Some(r) => r,
        None if is_write(&method) => {
            // Read the (small, bounded) body within the body timeout: a client that stalls
            // mid-body does not hold a handler.
            let (parts, body) = req.into_parts();
            let limit = MAX_BODY_BYTES + 1;
            match tokio::time::timeout(st.limits.body_timeout, axum::body::to_bytes(body, limit))
                .await
            {
                Err(_) => ApiError::new(
                    StatusCode::REQUEST_TIMEOUT,
                    "body_timeout",
                    format!(
                        "the request body did not arrive within {:?}",
                        st.limits.body_timeout
                    ),
                )
                .into_response(),
                Ok(Err(_)) => ApiError::new(
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "payload_too_large",
                    format!("request body exceeds {MAX_BODY_BYTES} bytes"),
                )
                .into_response(),
                Ok(Ok(b)) => {
                    next.run(Request::from_parts(parts, axum::body::Body::from(b)))
                        .await
                }
            }
        }
        None => next.run(req).await,
    };
    if is_write(&method) {
        // Never log the Authorization header or the token.
        let names = resp
            .extensions()
            .get::<AuditNames>()
            .map(|n| n.0.join(","))
            .unwrap_or_default();
        let result = if resp.status().is_success() {
            "accepted"
        } else {
            "refused"
        };
        tracing::info!(
            target: "rig_http::audit",
            remote = %remote,
            method = %method,
            path = %path,
            params = %names,
            status = resp.status().as_u16(),
            result = %result,
            "write {result}"
        );
    }
    resp
}

fn spec_json(s: &ParamSpec) -> Value {
    let mut v = json!({
        "name": s.name,
        "type": s.ty.name(),
        "unit": s.unit,
        "min": s.min,
        "max": s.max,
        "default": s.default.to_json(),
        "description": s.description,
        "writable_while_running": s.writable_while_running,
    });
    if let ParamType::Enum(members) = s.ty {
        v["enum"] = json!(members);
    }
    v
}

fn etag(version: u64) -> [(header::HeaderName, String); 1] {
    [(header::ETAG, format!("\"{version}\""))]
}

async fn get_params<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Response {
    let (p, version) = st.params.get();
    let mut values = serde_json::Map::new();
    let mut specs = Vec::new();
    for s in P::schema() {
        let value = p.get(s.name).map_or(Value::Null, |v| v.to_json());
        let mut j = spec_json(s);
        j["value"] = value.clone();
        values.insert(s.name.to_owned(), value);
        specs.push(j);
    }
    let body = json!({
        "version": version,
        "running": st.params.is_running(),
        "values": values,
        "params": specs,
    });
    (etag(version), Json(body)).into_response()
}

async fn get_param<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    Path(name): Path<String>,
) -> Result<Response, ApiError> {
    let spec = rig_params::spec_of::<P>(&name).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown_name",
            ParamError::UnknownName { name: name.clone() }.to_string(),
        )
    })?;
    let (p, version) = st.params.get();
    let value = p.get(spec.name).map_or(Value::Null, |v| v.to_json());
    let body =
        json!({"name": spec.name, "value": value, "version": version, "spec": spec_json(spec)});
    Ok((etag(version), Json(body)).into_response())
}

fn require_json(headers: &HeaderMap) -> Result<(), ApiError> {
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let mime = ct.split(';').next().unwrap_or("").trim();
    if mime.eq_ignore_ascii_case("application/json")
        || mime.eq_ignore_ascii_case("application/merge-patch+json")
    {
        Ok(())
    } else {
        let shown = if ct.is_empty() { "none" } else { ct };
        Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            format!("Content-Type must be application/json, got {shown}"),
        ))
    }
}

fn body_bytes(body: Result<Bytes, BytesRejection>) -> Result<Bytes, ApiError> {
    body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload_too_large",
                format!("request body exceeds {MAX_BODY_BYTES} bytes"),
            )
        } else {
            ApiError::new(e.status(), "bad_body", e.body_text())
        }
    })
}

fn malformed(e: serde_json::Error) -> ApiError {
    ApiError::new(
        StatusCode::BAD_REQUEST,
        "malformed_json",
        format!("malformed JSON: {e}"),
    )
}

fn read_json(headers: &HeaderMap, body: Result<Bytes, BytesRejection>) -> Result<Value, ApiError> {
    require_json(headers)?;
    let bytes = body_bytes(body)?;
    serde_json::from_slice(&bytes).map_err(malformed)
}

/// A top-level JSON value whose object keys are checked for duplicates.
enum Strict {
    Object(serde_json::Map<String, Value>),
    Duplicate(String),
    Other,
}

impl<'de> serde::Deserialize<'de> for Strict {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Strict;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a JSON value")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut m: A) -> Result<Strict, A::Error> {
                let mut out = serde_json::Map::new();
                let mut dup = None;
                while let Some(k) = m.next_key::<String>()? {
                    let v: Value = m.next_value()?;
                    if out.contains_key(&k) {
                        dup.get_or_insert(k);
                    } else {
                        out.insert(k, v);
                    }
                }
                Ok(dup.map_or(Strict::Object(out), Strict::Duplicate))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut s: A) -> Result<Strict, A::Error> {
                while s.next_element::<serde::de::IgnoredAny>()?.is_some() {}
                Ok(Strict::Other)
            }
            fn visit_bool<E>(self, _: bool) -> Result<Strict, E> {
                Ok(Strict::Other)
            }
            fn visit_i64<E>(self, _: i64) -> Result<Strict, E> {
                Ok(Strict::Other)
            }
            fn visit_u64<E>(self, _: u64) -> Result<Strict, E> {
                Ok(Strict::Other)
            }
            fn visit_f64<E>(self, _: f64) -> Result<Strict, E> {
                Ok(Strict::Other)
            }
            fn visit_str<E>(self, _: &str) -> Result<Strict, E> {
                Ok(Strict::Other)
            }
            fn visit_unit<E>(self) -> Result<Strict, E> {
                Ok(Strict::Other)
            }
        }
        d.deserialize_any(V)
    }
}

/// `If-Match` per RFC 9110 section 13.1.1: `*` (`Any`) or a list of entity tags, of which only
/// strong ones can match (`W/` tags never do). A malformed field is a 400.
#[derive(Debug, PartialEq)]
enum IfMatch {
    Absent,
    Any,
    /// Versions named by strong tags (other strong tags and weak tags match nothing).
    Versions(Vec<u64>),
}

fn bad_if_match() -> ApiError {
    ApiError::new(
        StatusCode::BAD_REQUEST,
        "bad_if_match",
        "If-Match must be `*` or a list of entity tags such as `\"3\"` (RFC 9110)",
    )
}

fn parse_if_match(headers: &HeaderMap) -> Result<IfMatch, ApiError> {
    let mut versions = Vec::new();
    let mut any_field = false;
    for raw in headers.get_all(header::IF_MATCH) {
        any_field = true;
        let s = raw.to_str().map_err(|_| bad_if_match())?.trim();
        if s == "*" {
            return Ok(IfMatch::Any);
        }
        let mut rest = s;
        loop {
            rest = rest.trim_start_matches([' ', '\t']);
            let weak = rest.starts_with("W/");
            if weak {
                rest = &rest[2..];
            }
            let body = rest.strip_prefix('"').ok_or_else(bad_if_match)?;
            let end = body.find('"').ok_or_else(bad_if_match)?;
            let opaque = &body[..end];
            // etagc = %x21 / %x23-7E / obs-text
            if !opaque
                .bytes()
                .all(|b| b == 0x21 || (0x23..=0x7e).contains(&b) || b >= 0x80)
            {
                return Err(bad_if_match());
            }
            if !weak {
                if let Ok(v) = opaque.parse::<u64>() {
                    if opaque == v.to_string() {
                        versions.push(v);
                    }
                }
            }
            rest = body[end + 1..].trim_start_matches([' ', '\t']);
            if rest.is_empty() {
                break;
            }
            rest = rest.strip_prefix(',').ok_or_else(bad_if_match)?;
            if rest.trim().is_empty() {
                break;
            }
        }
    }
    Ok(if any_field {
        IfMatch::Versions(versions)
    } else {
        IfMatch::Absent
    })
}

fn stale(tags: &str, current: u64) -> ApiError {
    ApiError::new(
        StatusCode::PRECONDITION_FAILED,
        "precondition_failed",
        format!("If-Match version {tags} is stale: the current version is {current}"),
    )
}

async fn patch_params<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    let mut names = Vec::new();
    let mut r = match patch_inner(&st, &headers, body, &mut names).await {
        Ok(r) => r,
        Err(e) => e.into_response(),
    };
    r.extensions_mut().insert(AuditNames(names));
    r
}

async fn patch_inner<C: ControlPlane, P: ParamSet>(
    st: &AppState<C, P>,
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
    names: &mut Vec<String>,
) -> Result<Response, ApiError> {
    require_json(headers)?;
    let bytes = body_bytes(body)?;
    let batch = match serde_json::from_slice::<Strict>(&bytes).map_err(malformed)? {
        Strict::Object(m) => m,
        Strict::Duplicate(k) => {
            *names = vec![k.clone()];
            return Err(ApiError {
                status: StatusCode::UNPROCESSABLE_ENTITY,
                kind: "duplicate_key",
                message: format!("parameter `{k}` is given more than once"),
                details: vec![json!({"name": k, "error": "duplicate_key"})],
                omitted: 0,
            });
        }
        Strict::Other => {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                "not_an_object",
                "body must be a JSON object mapping parameter names to values",
            ))
        }
    };
    *names = batch.keys().cloned().collect();
    let if_match = match parse_if_match(headers)? {
        IfMatch::Absent | IfMatch::Any => None,
        IfMatch::Versions(vs) => {
            let current = st.params.version();
            if vs.contains(&current) {
                Some(current)
            } else {
                let shown = match vs.as_slice() {
                    [v] => v.to_string(),
                    [] => "(no strong tag naming a version)".to_owned(),
                    _ => format!("{vs:?}"),
                };
                return Err(stale(&shown, current));
            }
        }
    };
    match st.params.patch(&batch, if_match).await {
        Ok(out) => {
            let (cycle, time_s, how) = match out.applied {
                AppliedAt::Cycle { cycle, time_s } => (Some(cycle), Some(time_s), "cycle"),
                AppliedAt::NotRunning => (None, None, "not_running"),
                AppliedAt::Pending => (None, None, "pending"),
                AppliedAt::Unchanged => (None, None, "unchanged"),
            };
            let body = json!({
                "version": out.version,
                "applied_cycle": cycle,
                "applied_time_s": time_s,
                "applied": how,
                "changed": out.changed,
            });
            Ok((etag(out.version), Json(body)).into_response())
        }
        Err(PatchError::Conflict { expected, current }) => {
            Err(stale(&expected.to_string(), current))
        }
        Err(PatchError::Invalid(b)) => {
            let (status, kind) = if b.only_read_only() {
                (StatusCode::CONFLICT, "read_only_while_running")
            } else {
                (StatusCode::UNPROCESSABLE_ENTITY, "invalid_params")
            };
            // Built only for the entries shown: one request naming thousands of unknown
            // parameters must not cost megabytes.
            let details: Vec<Value> = b
                .errors
                .iter()
                .take(MAX_ERROR_DETAILS)
                .map(|e| json!({"name": e.name(), "error": e.kind(), "message": e.to_string()}))
                .collect();
            let n = b.errors.len();
            // As BatchError's Display, but stops at the text cap instead of joining all.
            let mut message = format!("{n} invalid parameter(s): ");
            for (i, e) in b.errors.iter().enumerate() {
                if message.len() > MAX_ERROR_TEXT {
                    break;
                }
                if i > 0 {
                    message.push_str("; ");
                }
                let _ = std::fmt::Write::write_fmt(&mut message, format_args!("{e}"));
            }
            Err(ApiError {
                status,
                kind,
                message,
                details,
                omitted: n.saturating_sub(MAX_ERROR_DETAILS),
            })
        }
        Err(e @ PatchError::Timeout(_)) => Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "cycle_timeout",
            e.to_string(),
        )),
    }
}

async fn status<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Json<Value> {
    let mut v = st.control.status();
    if let Value::Object(m) = &mut v {
        m.insert("http_warnings".into(), json!(st.warnings));
    }
    Json(v)
}

async fn metrics<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Response {
    let mut text = st.control.metrics_text();
    if !text.is_empty() && !text.ends_with('\n') {
        text.push('\n');
    }
    let hub = &st.captures;
    let mut m = crate::prometheus::Metrics::new("rig");
    m.counter(
        "capture_ring_overflow_total",
        "Samples dropped because the capture ring was full.",
        hub.overflow_count(),
    )
    .counter(
        "capture_rejected_total",
        "Samples dropped for a wrong value count.",
        hub.rejected_count(),
    )
    .gauge(
        "params_version",
        "Current parameter version.",
        st.params.version(),
    );
    text.push_str(&m.into_text());
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response()
}

async fn signals<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Json<Vec<SignalInfo>> {
    Json(st.control.signals())
}

async fn openapi<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Json<Value> {
    Json(openapi_document::<P>(&st.title))
}

async fn index<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Html<String> {
    Html(crate::page::render(&st.title, st.peer.as_deref()))
}

async fn create_capture<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let v = read_json(&headers, body)?;
    let req: CaptureRequest = serde_json::from_value(v).map_err(|e| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_request",
            format!("invalid capture request: {e}"),
        )
    })?;
    let id = st.captures.create(req, &st.control.signals())?;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, format!("/captures/{id}"))],
        Json(json!({"id": id})),
    )
        .into_response())
}

async fn list_captures<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Json<Value> {
    Json(json!({"captures": st.captures.list()}))
}

enum Format {
    Status,
    Csv,
    Json,
    Binary(crate::capture::BinaryFormat),
}

fn parse_capture_path(raw: &str) -> Result<(u64, Format), ApiError> {
    let (id, fmt) = if let Some(id) = raw.strip_suffix(".csv") {
        (id, Format::Csv)
    } else if let Some(id) = raw.strip_suffix(".json") {
        (id, Format::Json)
    } else if let Some(id) = raw.strip_suffix(".mcap") {
        (id, Format::Binary(crate::capture::BinaryFormat::Mcap))
    } else if let Some(id) = raw.strip_suffix(".mf4") {
        (id, Format::Binary(crate::capture::BinaryFormat::Mf4))
    } else {
        (raw, Format::Status)
    };
    let id = id.parse::<u64>().map_err(|_| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!(
                "no capture `{raw}` (ids are integers; downloads end in .csv, .json, .mcap or .mf4)"
            ),
        )
    })?;
    Ok((id, fmt))
}

async fn get_capture<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    Path(raw): Path<String>,
) -> Result<Response, ApiError> {
    let (id, fmt) = parse_capture_path(&raw)?;
    Ok(match fmt {
        Format::Status => Json(st.captures.status(id)?).into_response(),
        Format::Json => {
            let body = axum::body::Body::from_stream(st.captures.json_stream(id)?);
            (
                [
                    (header::CONTENT_TYPE, "application/json".to_owned()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"capture-{id}.json\""),
                    ),
                ],
                body,
            )
                .into_response()
        }
        Format::Binary(f) => {
            let (ctype, ext) = match f {
                crate::capture::BinaryFormat::Mcap => ("application/vnd.mcap", "mcap"),
                // ASAM registers no media type for MDF.
                crate::capture::BinaryFormat::Mf4 => ("application/octet-stream", "mf4"),
            };
            let body = axum::body::Body::from_stream(st.captures.binary_stream(id, f)?);
            (
                [
                    (header::CONTENT_TYPE, ctype.to_owned()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"capture-{id}.{ext}\""),
                    ),
                ],
                body,
            )
                .into_response()
        }
        Format::Csv => {
            let text = axum::body::Body::from_stream(st.captures.csv_stream(id)?);
            (
                [
                    (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_owned()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"capture-{id}.csv\""),
                    ),
                ],
                text,
            )
                .into_response()
        }
    })
}

async fn delete_capture<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    Path(raw): Path<String>,
) -> Result<Response, ApiError> {
    let (id, fmt) = parse_capture_path(&raw)?;
    if !matches!(fmt, Format::Status) {
        // The downloads are read-only views; only the capture itself can be deleted.
        let mut r = ApiError::new(
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
            format!("DELETE is not allowed on /captures/{raw}; delete /captures/{id}"),
        )
        .into_response();
        r.headers_mut()
            .insert(header::ALLOW, HeaderValue::from_static("GET,HEAD"));
        return Ok(r);
    }
    st.captures.delete(id)?;
    Ok(StatusCode::NO_CONTENT.into_response())
}

pub(crate) struct StreamState {
    rx: broadcast::Receiver<Arc<SampleBlock>>,
    cols: Vec<usize>,
    decimation: u64,
    phase: u64,
    queue: VecDeque<Event>,
    cap: usize,
    /// Samples not sent since the last `lagged` event.
    pub(crate) skipped: u64,
    last_cycle: Option<u64>,
    _slot: tokio::sync::OwnedSemaphorePermit,
}

impl StreamState {
    /// Samples (after decimation) among `records` records that are skipped; advances the phase.
    pub(crate) fn skip_records(&mut self, records: u64) {
        let d = self.decimation;
        let k0 = (d - self.phase) % d;
        if records > k0 {
            self.skipped += (records - 1 - k0) / d + 1;
        }
        self.phase = (self.phase + records % d) % d;
    }

    fn enqueue(&mut self, b: &SampleBlock) {
        // Records lost between blocks (the broadcast lagged): count their samples.
        if let (Some(last), Some(&first)) = (self.last_cycle, b.cycles.first()) {
            if first > last + 1 {
                self.skip_records(first - last - 1);
            }
        }
        for i in 0..b.len() {
            if self.phase == 0 {
                let sample_events = self.queue.len();
                if sample_events >= self.cap {
                    self.skipped += 1;
                } else {
                    if self.skipped > 0 {
                        self.queue.push_back(lagged_event(self.skipped));
                        self.skipped = 0;
                    }
                    let row = b.row(i);
                    let vals: Vec<Value> = self
                        .cols
                        .iter()
                        .map(|&c| json!(row.get(c).copied().unwrap_or(f64::NAN)))
                        .collect();
                    let data = json!({"cycle": b.cycles[i], "time_s": b.times[i], "values": vals});
                    self.queue
                        .push_back(Event::default().event("sample").data(data.to_string()));
                }
            }
            self.phase = (self.phase + 1) % self.decimation;
        }
        if let Some(&c) = b.cycles.last() {
            self.last_cycle = Some(c);
        }
    }
}

#[cfg(test)]
pub(crate) fn test_stream_state(
    decimation: u64,
    slot: tokio::sync::OwnedSemaphorePermit,
) -> StreamState {
    let (_tx, rx) = broadcast::channel(1);
    StreamState {
        rx,
        cols: Vec::new(),
        decimation,
        phase: 0,
        queue: VecDeque::new(),
        cap: 1,
        skipped: 0,
        last_cycle: None,
        _slot: slot,
    }
}

fn lagged_event(skipped: u64) -> Event {
    Event::default()
        .event("lagged")
        .data(json!({"skipped_samples": skipped}).to_string())
}

async fn stream<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    Query(q): Query<HashMap<String, String>>,
) -> Result<Response, ApiError> {
    let hub = &st.captures;
    let names: Vec<String> = match q.get("signals").map(|s| s.trim()) {
        None | Some("") => hub.signals().iter().map(|s| s.name.clone()).collect(),
        Some(list) => list.split(',').map(|s| s.trim().to_owned()).collect(),
    };
    let known = st.control.signals();
    let mut cols = Vec::with_capacity(names.len());
    for n in &names {
        let col = known
            .iter()
            .any(|s| &s.name == n)
            .then(|| hub.column(n))
            .flatten()
            .ok_or_else(|| ApiError::from(CaptureError::UnknownSignal(n.clone())))?;
        cols.push(col);
    }
    let decimation = match q.get("decimation") {
        None => 1,
        Some(d) => d
            .parse::<u64>()
            .ok()
            .filter(|d| (1..=MAX_STREAM_DECIMATION).contains(d))
            .ok_or_else(|| {
                ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "bad_decimation",
                    format!(
                        "`decimation` must be an integer in 1..={MAX_STREAM_DECIMATION}, got `{d}`"
                    ),
                )
            })?,
    };
    let slot = st.sse_slots.clone().try_acquire_owned().map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too_many_streams",
            format!(
                "{} live streams are open; close one or try later",
                st.limits.max_sse_streams
            ),
        )
    })?;
    let meta = Event::default()
        .event("meta")
        .data(json!({"signals": names, "decimation": decimation}).to_string());
    let state = StreamState {
        rx: hub.subscribe(),
        cols,
        decimation,
        phase: 0,
        queue: VecDeque::from([meta]),
        cap: st.limits.sse_queue_events.max(1),
        skipped: 0,
        last_cycle: None,
        _slot: slot,
    };
    let events = futures_util::stream::unfold(state, |mut s| async move {
        loop {
            if let Some(e) = s.queue.pop_front() {
                return Some((Ok::<Event, Infallible>(e), s));
            }
            if s.skipped > 0 {
                let n = std::mem::take(&mut s.skipped);
                return Some((Ok(lagged_event(n)), s));
            }
            match s.rx.recv().await {
                Ok(block) => s.enqueue(&block),
                // The gap is counted from the cycle numbers of the next block.
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    Ok(Sse::new(events)
        .keep_alive(KeepAlive::default())
        .into_response())
}
