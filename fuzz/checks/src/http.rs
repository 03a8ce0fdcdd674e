//! rig-http + rig-params: `PATCH /params` bodies with `If-Match`, and `POST /captures`
//! bodies, through the real axum router (in-process, no socket) with target-rt's schema.

use std::sync::Arc;

use axum::body::Body;
use axum::http::{header, HeaderValue, Request, StatusCode};
use rig_http::{AccessPolicy, AppState, CaptureHub, ControlPlane, SampleSink, SignalInfo};
use rig_params::{ParamChannel, ParamSet};
use serde_json::{json, Value};
use target_rt::app::AppParams;
use tower::ServiceExt;

struct Control;

fn signals() -> Vec<SignalInfo> {
    vec![
        SignalInfo::new("ramp", "1", "the cycle"),
        SignalInfo::new("sine", "rad", "sin(cycle / 10)"),
    ]
}

impl ControlPlane for Control {
    fn status(&self) -> Value {
        json!({"state": "idle"})
    }
    fn metrics_text(&self) -> String {
        String::new()
    }
    fn signals(&self) -> Vec<SignalInfo> {
        signals()
    }
}

thread_local! {
    static RT: tokio::runtime::Runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("a current-thread runtime");
}

struct Server {
    app: axum::Router,
    params: rig_params::ParamsHandle<AppParams>,
    hub: CaptureHub,
    sink: SampleSink,
}

thread_local! {
    // A server whose state an input left as it found it, for the next input.
    static PRISTINE: std::cell::RefCell<Option<Server>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` on a server in its initial state: the one the last input left pristine, or a new
/// one (building the router costs more than most requests). `f` returns whether the server
/// is still in its initial state; only then is it kept.
fn with_server<R>(f: impl FnOnce(&mut Server) -> (R, bool)) -> R {
    let mut s = PRISTINE
        .with(|p| p.borrow_mut().take())
        .unwrap_or_else(server);
    let (r, pristine) = f(&mut s);
    if pristine {
        PRISTINE.with(|p| *p.borrow_mut() = Some(s));
    }
    r
}

fn server() -> Server {
    let ch = ParamChannel::new(AppParams::default());
    let (hub, sink) = CaptureHub::new(signals(), 256);
    let state = Arc::new(AppState::new(
        Control,
        ch.handle.clone(),
        hub.clone(),
        AccessPolicy::Open,
        "fuzz",
    ));
    Server {
        app: rig_http::router(state),
        params: ch.handle,
        hub,
        sink,
    }
}

async fn call(app: &axum::Router, req: Request<Body>) -> (StatusCode, Vec<u8>) {
    let resp = app
        .clone()
        .oneshot(req)
        .await
        .expect("the router is infallible");
    let status = resp.status();
    let body = axum::body::to_bytes(resp.into_body(), 1 << 24)
        .await
        .expect("a response body");
    (status, body.to_vec())
}

fn check_answer(what: &str, status: StatusCode, body: &[u8]) {
    // 507: the capture memory budget (a deliberate answer, not a failure).
    assert!(
        !status.is_server_error() || status == StatusCode::INSUFFICIENT_STORAGE,
        "{what}: {status} {}",
        String::from_utf8_lossy(body)
    );
    if status.is_client_error() {
        let v: Value = serde_json::from_slice(body)
            .unwrap_or_else(|e| panic!("{what}: {status} with a non-JSON error body: {e}"));
        assert!(
            v.get("error").is_some(),
            "{what}: error body without `error`: {v}"
        );
    }
}

/// Every value of `p` is valid under its spec.
fn params_valid(p: &AppParams) {
    for spec in AppParams::schema() {
        let v = p.get(spec.name).expect("every schema name has a value");
        rig_params::validate(spec, &v.to_json())
            .unwrap_or_else(|e| panic!("{} = {v:?} is invalid after a PATCH: {e}", spec.name));
    }
}

/// `PATCH /params`: input = [flags, if-match length, if-match bytes.., body..]. Never a 5xx
/// or a panic; errors are JSON; a refused PATCH changes nothing (all or nothing); an accepted
/// one leaves every parameter valid and bumps the version by one.
pub fn patch(data: &[u8]) {
    let Some((&flags, rest)) = data.split_first() else {
        return;
    };
    let (if_match, body) = if flags & 1 != 0 {
        let Some((&n, rest)) = rest.split_first() else {
            return;
        };
        let n = usize::from(n).min(rest.len());
        (Some(&rest[..n]), &rest[n..])
    } else {
        (None, rest)
    };
    let mut req = Request::patch("/params").header(header::CONTENT_TYPE, "application/json");
    if let Some(m) = if_match {
        let Ok(v) = HeaderValue::from_bytes(m) else {
            return;
        };
        req = req.header(header::IF_MATCH, v);
    }
    let req = req.body(Body::from(body.to_vec())).expect("a request");
    // A PATCH that kept the version kept the parameters (asserted below), and the channel's
    // state is the value and its version: the server is as new.
    with_server(|s| ((), patch_on(s, req)));
}

/// One PATCH with its checks; true if the version is unchanged.
fn patch_on(s: &Server, req: Request<Body>) -> bool {
    let (before, v0) = s.params.get();
    RT.with(|rt| {
        rt.block_on(async {
            let (status, resp) = call(&s.app, req).await;
            check_answer("PATCH /params", status, &resp);
            let (after, v1) = s.params.get();
            if status.is_success() {
                params_valid(&after);
                assert!(
                    v1 == v0 + 1 || (v1 == v0 && after == before),
                    "version {v0} -> {v1}"
                );
            } else {
                assert_eq!(v1, v0, "a refused PATCH bumped the version");
                assert!(after == before, "a refused PATCH changed parameters");
            }
            v1 == v0
        })
    })
}

/// `POST /captures`: any body; then samples, the status, the JSON and the CSV of whatever
/// was created. Never a 5xx or a panic; errors are JSON; a created capture can be read.
pub fn capture(data: &[u8]) {
    let req = Request::post("/captures")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(data.to_vec()))
        .expect("a request");
    // A refused POST into an empty hub changes nothing (no capture, no id taken).
    with_server(|s| ((), !capture_on(s, req)));
}

/// The POST and, if it created a capture, the rest; true if a capture was created.
fn capture_on(s: &mut Server, req: Request<Body>) -> bool {
    RT.with(|rt| {
        rt.block_on(async {
            let (status, resp) = call(&s.app, req).await;
            check_answer("POST /captures", status, &resp);
            if !status.is_success() {
                return false;
            }
            let v: Value = serde_json::from_slice(&resp).expect("a JSON answer");
            let id = v["id"].as_u64().expect("a created capture has an id");
            for c in 0..300u64 {
                let _ = s
                    .sink
                    .push(c, c as f64 * 1e-3, &[c as f64, (c as f64 / 10.0).sin()]);
            }
            s.hub.drain_now();
            for suffix in ["", ".json", ".csv"] {
                let uri = format!("/captures/{id}{suffix}");
                let req = Request::get(&uri).body(Body::empty()).expect("a request");
                let (status, resp) = call(&s.app, req).await;
                check_answer(&uri, status, &resp);
                assert!(
                    status.is_success() || status == StatusCode::CONFLICT,
                    "{uri}: {status}"
                );
            }
            let req = Request::delete(format!("/captures/{id}"))
                .body(Body::empty())
                .expect("a request");
            let (status, resp) = call(&s.app, req).await;
            check_answer("DELETE", status, &resp);
            true
        })
    })
}
