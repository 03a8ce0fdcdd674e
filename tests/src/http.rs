//! The two processes' HTTP API as the tests use it: GET a JSON page, PATCH /params, wait for
//! a /status, and the refusal checks the parameter tests share.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::{try_http, Proc};

/// GET `path` as JSON; panics unless it answers 200 with JSON.
pub fn get_json(addr: SocketAddr, path: &str) -> Value {
    let (code, text) = try_http(addr, "GET", path, None).expect("GET");
    assert_eq!(code, 200, "GET {path}: {text}");
    serde_json::from_str(&text).expect("JSON")
}

/// PATCH /params with `body`: the status and the reply (as a JSON string if it is not JSON).
pub fn patch(addr: SocketAddr, body: Value) -> (u16, Value) {
    let (code, text) = try_http(addr, "PATCH", "/params", Some(&body)).expect("PATCH");
    (
        code,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// Polls GET /status until `pred` holds (returns that status) or `secs` pass (panics).
pub fn wait_status(addr: SocketAddr, secs: u64, pred: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some((200, body)) = try_http(addr, "GET", "/status", None) {
            if let Ok(v) = serde_json::from_str::<Value>(&body) {
                if pred(&v) {
                    return v;
                }
            }
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting on {addr}/status"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The names of the `fmu.*` parameters GET /params lists (`p`), in its order.
pub fn fmu_param_names(p: &Value) -> Vec<&str> {
    p["params"]
        .as_array()
        .expect("params")
        .iter()
        .filter_map(|s| s["name"].as_str())
        .filter(|n| n.starts_with("fmu."))
        .collect()
}

/// Each `(body, says)`: a PATCH of `body` is refused (4xx) with a reply that contains
/// `says`; and together they change nothing (the parameters' version stays). Returns GET
/// /params after them.
pub fn assert_patches_refused(addr: SocketAddr, cases: &[(Value, &str)]) -> Value {
    let v0 = get_json(addr, "/params")["version"].clone();
    for (body, says) in cases {
        let (code, r) = patch(addr, body.clone());
        assert!((400..500).contains(&code), "{body}: {code} {r}");
        assert!(r.to_string().contains(says), "{body}: {r}");
    }
    let after = get_json(addr, "/params");
    assert_eq!(after["version"], v0, "a refused PATCH changed the version");
    after
}

/// SIGTERM to target-rt and waits up to `secs` for it to exit (panics after).
pub fn stop_target(target: &mut Proc, secs: u64) {
    let _ = crate::send_signal(target.0.id(), "TERM");
    let deadline = Instant::now() + Duration::from_secs(secs);
    while target.0.try_wait().ok().flatten().is_none() {
        assert!(Instant::now() < deadline, "target-rt did not stop");
        std::thread::sleep(Duration::from_millis(20));
    }
}
