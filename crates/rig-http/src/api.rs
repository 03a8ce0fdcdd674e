//! The axum router and its handlers.

use crate::access::{AccessPolicy, AuthError};
use crate::capture::{CaptureError, CaptureHub, CaptureRequest, SampleBlock, SignalInfo};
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
        }
    }
}

/// A JSON error response: `{"error": kind, "message": text, "details": [...]}`.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    kind: &'static str,
    message: String,
    details: Vec<Value>,
}

impl ApiError {
    fn new(status: StatusCode, kind: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            kind,
            message: message.into(),
            details: Vec::new(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = json!({"error": self.kind, "message": self.message, "details": self.details});
        let mut r = (self.status, Json(body)).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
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
        .layer(middleware::from_fn_with_state(state.clone(), auth::<C, P>))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

async fn auth<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    req: Request,
    next: Next,
) -> Response {
    match st.access.check(req.method(), req.headers()) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            // Never log the header or token: only the outcome and the path.
            tracing::info!(method = %req.method(), path = %req.uri().path(), "refused write: {e}");
            let kind = match e {
                AuthError::Missing => "missing_token",
                AuthError::Invalid => "invalid_token",
            };
            ApiError::new(StatusCode::UNAUTHORIZED, kind, e.to_string()).into_response()
        }
    }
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

fn read_json(headers: &HeaderMap, body: Result<Bytes, BytesRejection>) -> Result<Value, ApiError> {
    require_json(headers)?;
    let bytes = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload_too_large",
                format!("request body exceeds {MAX_BODY_BYTES} bytes"),
            )
        } else {
            ApiError::new(e.status(), "bad_body", e.body_text())
        }
    })?;
    serde_json::from_slice(&bytes).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            "malformed_json",
            format!("malformed JSON: {e}"),
        )
    })
}

fn parse_if_match(headers: &HeaderMap) -> Result<Option<u64>, ApiError> {
    let Some(raw) = headers.get(header::IF_MATCH) else {
        return Ok(None);
    };
    let bad = || {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            "bad_if_match",
            "If-Match must be a parameter version (e.g. `3` or `\"3\"`) or `*`",
        )
    };
    let s = raw.to_str().map_err(|_| bad())?.trim();
    if s == "*" {
        return Ok(None);
    }
    let s = s.strip_prefix("W/").unwrap_or(s);
    let s = s.trim_matches('"');
    s.parse::<u64>().map(Some).map_err(|_| bad())
}

async fn patch_params<C: ControlPlane, P: ParamSet>(
    State(st): St<C, P>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let v = read_json(&headers, body)?;
    let if_match = parse_if_match(&headers)?;
    let Value::Object(batch) = v else {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "not_an_object",
            "body must be a JSON object mapping parameter names to values",
        ));
    };
    match st.params.patch(&batch, if_match).await {
        Ok(out) => {
            let (cycle, time_s, how) = match out.applied {
                AppliedAt::Cycle { cycle, time_s } => (Some(cycle), Some(time_s), "cycle"),
                AppliedAt::NotRunning => (None, None, "not_running"),
                AppliedAt::Pending => (None, None, "pending"),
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
        Err(PatchError::Conflict { expected, current }) => Err(ApiError::new(
            StatusCode::PRECONDITION_FAILED,
            "precondition_failed",
            format!("If-Match version {expected} is stale: the current version is {current}"),
        )),
        Err(PatchError::Invalid(b)) => {
            let (status, kind) = if b.only_read_only() {
                (StatusCode::CONFLICT, "read_only_while_running")
            } else {
                (StatusCode::UNPROCESSABLE_ENTITY, "invalid_params")
            };
            let details = b
                .errors
                .iter()
                .map(|e| json!({"name": e.name(), "error": e.kind(), "message": e.to_string()}))
                .collect();
            Err(ApiError {
                status,
                kind,
                message: b.to_string(),
                details,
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
    Json(st.control.status())
}

async fn metrics<C: ControlPlane, P: ParamSet>(State(st): St<C, P>) -> Response {
    let mut text = st.control.metrics_text();
    if !text.is_empty() && !text.ends_with('\n') {
        text.push('\n');
    }
    let hub = &st.captures;
    text.push_str(&format!(
        "# HELP rig_capture_ring_overflow_total Samples dropped because the capture ring was full.\n\
         # TYPE rig_capture_ring_overflow_total counter\n\
         rig_capture_ring_overflow_total {}\n\
         # HELP rig_capture_rejected_total Samples dropped for a wrong value count.\n\
         # TYPE rig_capture_rejected_total counter\n\
         rig_capture_rejected_total {}\n\
         # HELP rig_params_version Current parameter version.\n\
         # TYPE rig_params_version gauge\n\
         rig_params_version {}\n",
        hub.overflow_count(),
        hub.rejected_count(),
        st.params.version()
    ));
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
    Html(crate::page::render(&st.title))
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
}

fn parse_capture_path(raw: &str) -> Result<(u64, Format), ApiError> {
    let (id, fmt) = if let Some(id) = raw.strip_suffix(".csv") {
        (id, Format::Csv)
    } else if let Some(id) = raw.strip_suffix(".json") {
        (id, Format::Json)
    } else {
        (raw, Format::Status)
    };
    let id = id.parse::<u64>().map_err(|_| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no capture `{raw}` (ids are integers; downloads end in .csv or .json)"),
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
            let v = st.captures.json(id)?;
            (
                [(
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"capture-{id}.json\""),
                )],
                Json(v),
            )
                .into_response()
        }
        Format::Csv => {
            let text = st.captures.csv(id)?;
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
) -> Result<StatusCode, ApiError> {
    let (id, _) = parse_capture_path(&raw)?;
    st.captures.delete(id)?;
    Ok(StatusCode::NO_CONTENT)
}

struct StreamState {
    rx: broadcast::Receiver<Arc<SampleBlock>>,
    cols: Vec<usize>,
    decimation: u64,
    phase: u64,
    queue: VecDeque<Event>,
}

impl StreamState {
    fn enqueue(&mut self, b: &SampleBlock) {
        for i in 0..b.len() {
            if self.phase == 0 {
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
            self.phase = (self.phase + 1) % self.decimation;
        }
    }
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
    let meta = Event::default()
        .event("meta")
        .data(json!({"signals": names, "decimation": decimation}).to_string());
    let state = StreamState {
        rx: hub.subscribe(),
        cols,
        decimation,
        phase: 0,
        queue: VecDeque::from([meta]),
    };
    let events = futures_util::stream::unfold(state, |mut s| async move {
        loop {
            if let Some(e) = s.queue.pop_front() {
                return Some((Ok::<Event, Infallible>(e), s));
            }
            match s.rx.recv().await {
                Ok(block) => s.enqueue(&block),
                Err(broadcast::error::RecvError::Lagged(n)) => s.queue.push_back(
                    Event::default()
                        .event("lagged")
                        .data(json!({"skipped_blocks": n}).to_string()),
                ),
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    Ok(Sse::new(events)
        .keep_alive(KeepAlive::default())
        .into_response())
}
