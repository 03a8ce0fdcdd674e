//! Online parameter edits over HTTP on the two real processes in lockstep: a PATCH mid-run
//! takes effect exactly at the cycle (target-rt) or SYNC (plant) that its reply names, as the
//! CSV captures show. HTTP goes to loopback only, through a raw `TcpStream`.

use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_tests::{bin, free_addr, private_bus, scratch, try_http, wait_exit, Csv, Proc};
use serde_json::{json, Value};

/// As [`try_http`], panicking if the server cannot be reached.
fn http(addr: SocketAddr, method: &str, path: &str, body: Option<&Value>) -> (u16, String) {
    try_http(addr, method, path, body).unwrap_or_else(|| panic!("{method} {addr}{path}: no answer"))
}

fn get_json(addr: SocketAddr, path: &str) -> Option<Value> {
    let (code, body) = try_http(addr, "GET", path, None)?;
    if code != 200 {
        return None;
    }
    serde_json::from_str(&body).ok()
}

/// Polls `GET path` until `pred` holds (or panics after `secs`).
fn wait_for(addr: SocketAddr, path: &str, secs: u64, pred: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some(v) = get_json(addr, path) {
            if pred(&v) {
                return v;
            }
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting on {addr}{path}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn patch(addr: SocketAddr, body: Value) -> Value {
    let (code, text) = http(addr, "PATCH", "/params", Some(&body));
    assert_eq!(code, 200, "PATCH {body} -> {code} {text}");
    serde_json::from_str(&text).unwrap()
}

#[test]
fn patch_mid_run_takes_effect_at_the_named_cycle() {
    let dir = scratch("http-patch");
    let bus = private_bus();
    let (plant_http, target_http) = (free_addr(), free_addr());
    let truth = dir.join("truth.csv");
    let cap = dir.join("capture.csv");
    let (plant_log, target_log) = (dir.join("plant.err"), dir.join("target.err"));
    let mut plant = Proc(
        Command::new(bin("plant-emulator"))
            .args(["--bus", &bus, "--mode", "lockstep", "--idle-exit-s", "3"])
            .args(["--http", &plant_http.to_string()])
            .args(["--truth", truth.to_str().unwrap()])
            .env_remove("RUST_LOG")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&plant_log).unwrap())
            .spawn()
            .unwrap(),
    );
    wait_for(plant_http, "/status", 10, |s| s["state"] == "running");
    let mut target = Proc(
        Command::new(bin("target-rt"))
            .args(["--bus", &bus, "--mode", "lockstep", "--cycles", "40000"])
            // The arm starts at the reference's start (0): no dwell, and a blend of the
            // encoder's few-microradian offset only (skipped below), so theta_ref is the law.
            .args(["--set", "start_dwell_s=0", "--set", "start_min_s=0"])
            .args(["--rt-priority", "0", "--http", &target_http.to_string()])
            .args(["--capture", cap.to_str().unwrap()])
            .env_remove("RUST_LOG")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&target_log).unwrap())
            .spawn()
            .unwrap(),
    );

    // Mid-run: the drives are enabled and the reference has been running for a while.
    wait_for(target_http, "/status", 30, |s| {
        s["phase"] == "run" && s["run_cycles"].as_u64().unwrap_or(0) > 1500
    });
    let (_, before) = http(target_http, "GET", "/params/ref_amplitude", None);
    assert!(before.contains("0.25"), "{before}");
    // A refused batch changes nothing (and is refused as a whole).
    let (code, text) = http(
        target_http,
        "PATCH",
        "/params",
        Some(&json!({"ref_amplitude": 0.1, "kv": -3})),
    );
    assert_eq!(code, 422, "{text}");
    let (code, text) = http(
        target_http,
        "PATCH",
        "/params",
        Some(&json!({"period_us": 500})),
    );
    assert_eq!(code, 409, "{text}");

    let r = patch(target_http, json!({"ref_amplitude": 0.1}));
    assert_eq!(r["applied"], "cycle", "{r}");
    assert_eq!(r["changed"], json!(["ref_amplitude"]));
    let k_applied = r["applied_cycle"].as_u64().unwrap();
    let version = r["version"].as_u64().unwrap();
    let p = get_json(target_http, "/params").unwrap();
    assert_eq!(p["values"]["ref_amplitude"], 0.1);

    // The plant: a constant 2 kg weight on X from the named SYNC on.
    let rp = patch(
        plant_http,
        json!({"load_x_mode": "mass", "load_x_mass_kg": 2.0}),
    );
    assert_eq!(rp["applied"], "cycle", "{rp}");
    let s_applied = rp["applied_cycle"].as_u64().unwrap();

    let status = get_json(target_http, "/status").unwrap();
    assert!(status["bus"]["tx_frames"].as_u64().unwrap() > 0, "{status}");
    assert_eq!(status["params_applied_cycle"].as_u64(), Some(k_applied));

    assert!(
        wait_exit(&mut target, 120),
        "target-rt did not finish cleanly"
    );
    assert!(wait_exit(&mut plant, 15), "plant did not exit cleanly");

    // Each write left one audit line on the process's stderr, in order, refused ones too.
    let audit = |path: &std::path::Path| -> Vec<String> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .filter(|l| l.contains("rig_http::audit"))
            .map(str::to_owned)
            .collect()
    };
    let t = audit(&target_log);
    assert_eq!(t.len(), 3, "{t:#?}");
    assert!(
        t[0].contains("status=422") && t[0].contains("result=refused"),
        "{}",
        t[0]
    );
    assert!(
        t[1].contains("status=409") && t[1].contains("params=period_us"),
        "{}",
        t[1]
    );
    assert!(
        t[2].contains("params=ref_amplitude") && t[2].contains("result=accepted"),
        "{}",
        t[2]
    );
    let p = audit(&plant_log);
    assert_eq!(p.len(), 1, "{p:#?}");
    assert!(
        p[0].contains("params=load_x_mode,load_x_mass_kg")
            || p[0].contains("params=load_x_mass_kg,load_x_mode"),
        "{}",
        p[0]
    );

    // target-rt's capture: theta_ref follows 0.25 sin before the named cycle, 0.1 sin from it.
    let c = Csv::read(&cap);
    let cycle = c.col("cycle");
    let running = c.col("running");
    let theta_ref = c.col("x.theta_ref");
    let pver = c.col("params_version");
    let k0 = running.iter().position(|r| *r == 1.0).unwrap();
    let k0_cycle = cycle[k0];
    let w = 2.0 * std::f64::consts::PI / 20.0;
    let mut checked = [0usize; 2];
    for i in k0..cycle.len() {
        if running[i] != 1.0 {
            break;
        }
        let t = (cycle[i] - k0_cycle) * 1e-3;
        if t < 0.05 {
            continue;
        }
        let new = cycle[i] as u64 >= k_applied;
        let amp = if new { 0.1 } else { 0.25 };
        let expected = amp * (w * t).sin();
        assert!(
            (theta_ref[i] - expected).abs() < 1e-12,
            "cycle {}: theta_ref {} != {expected} (applied at {k_applied})",
            cycle[i],
            theta_ref[i]
        );
        assert_eq!(
            pver[i],
            if new { version as f64 } else { 0.0 },
            "cycle {}",
            cycle[i]
        );
        checked[usize::from(new)] += 1;
    }
    assert!(checked[0] > 1000 && checked[1] > 1000, "{checked:?}");
    // The change is visible at the named cycle itself (not a zero crossing).
    let i = cycle.iter().position(|c| *c as u64 == k_applied).unwrap();
    let t = (cycle[i] - k0_cycle) * 1e-3;
    assert!(
        (0.25 - 0.1) * (w * t).sin().abs() > 1e-3,
        "change invisible at {k_applied}"
    );

    // The plant's truth: the weight appears exactly at the named SYNC.
    let tr = Csv::read(&truth).sync_rows();
    let sync = tr.col("sync");
    let weight = tr.col("x.weight_n");
    for (s, wgt) in sync.iter().zip(&weight) {
        if (*s as u64) < s_applied {
            assert_eq!(*wgt, 0.0, "sync {s}: weight {wgt} before {s_applied}");
        } else {
            assert!((wgt - 2.0 * 9.80665).abs() < 1e-9, "sync {s}: weight {wgt}");
        }
    }
    assert!(sync.iter().any(|s| *s as u64 == s_applied));
}
