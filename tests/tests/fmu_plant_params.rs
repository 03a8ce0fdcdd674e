//! A plant FMU's parameters by their own names, two processes in lockstep: plant-emulator
//! with the pythonfmu FMU of crates/rig-fmu-host/tests/fmus/tunable_plant.py (FMI 2.0; seven
//! tunable parameters and a fixed one; and the same model from pythonfmu3, FMI 3.0) lists them as `fmu.<name>` in GET /params and
//! /openapi.json with the FMU's units, ranges and start values; `--set` sets the fixed one
//! before initialization; bad values are refused and change nothing; a PATCH by name is in
//! force from the SYNC its reply names: every unbraked step of the ground truth is the FMU's
//! law with the parameters of its SYNC. No LD_PRELOAD: plant-emulator loads libpython.
//!
//! Needs the built FMUs: run through `scripts/fmu/test.sh` (sets TUNABLE_PLANT_FMU,
//! TUNABLE_PLANT3_FMU), hence ignored in a plain `cargo test`.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use rig_tests::http::{assert_patches_refused, fmu_param_names, get_json, patch, stop_target};
use rig_tests::run::Rig;
use rig_tests::{free_addr, try_http, wait_exit, Csv};
use serde_json::{json, Value};

const NAMES: [&str; 8] = [
    "fmu.inertia",
    "fmu.damping",
    "fmu.gravity",
    "fmu.mass_length",
    "fmu.tau_offset",
    "fmu.theta0",
    "fmu.friction_pct",
    "fmu.gravity_on",
];

fn mapping() -> String {
    format!(
        "{}/../crates/rig-fmu-host/tests/fmus/tunable_plant.json",
        env!("CARGO_MANIFEST_DIR")
    )
}

fn wait_syncs(addr: SocketAddr, at_least: u64, secs: u64) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some((200, body)) = try_http(addr, "GET", "/status", None) {
            let n = serde_json::from_str::<Value>(&body)
                .ok()
                .and_then(|v| v["syncs"].as_u64())
                .unwrap_or(0);
            if n >= at_least {
                return n;
            }
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {at_least} SYNCs"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// tunable_plant.py's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Law {
    inertia: f64,
    damping: f64,
    gravity: f64,
    mass_length: f64,
    tau_offset: f64,
    friction_pct: f64,
    gravity_on: bool,
}

impl Law {
    /// The acceleration of one step from (theta, omega) with the drive's current `i` (the
    /// mapping's command scale: 19.2 N·m/A).
    fn alpha(&self, theta: f64, omega: f64, i: f64) -> f64 {
        let b = self.damping * self.friction_pct / 100.0;
        let g = if self.gravity_on {
            self.mass_length * self.gravity
        } else {
            0.0
        };
        (19.2 * i + self.tau_offset - b * omega - g * theta.sin()) / self.inertia
    }
}

const THETA0: f64 = 0.02;

#[test]
#[ignore = "needs TunablePlant.fmu (scripts/fmu/test.sh)"]
fn plant_fmu_parameters_by_name_patch_at_the_named_sync_fmi2() {
    let fmu = std::env::var("TUNABLE_PLANT_FMU")
        .expect("TUNABLE_PLANT_FMU: path of TunablePlant.fmu (pythonfmu, FMI 2.0)");
    parameters_by_name(&fmu, "fmi2");
}

/// The same model from pythonfmu3 (FMI 3.0: Float64 / Int32 / Boolean, declared types).
#[test]
#[ignore = "needs TunablePlant3.fmu (scripts/fmu/test.sh)"]
fn plant_fmu_parameters_by_name_patch_at_the_named_sync_fmi3() {
    let fmu = std::env::var("TUNABLE_PLANT3_FMU")
        .expect("TUNABLE_PLANT3_FMU: path of TunablePlant3.fmu (pythonfmu3, FMI 3.0)");
    parameters_by_name(&fmu, "fmi3");
}

fn parameters_by_name(fmu: &str, tag: &str) {
    let rig = Rig::lockstep(&format!("fmu-plant-params-{tag}"));
    let http = free_addr();
    let truth = rig.path("truth.csv");
    let mut plant = rig
        .plant()
        .args(["--seed", "3", "--idle-exit-s", "8"])
        .http(http)
        .truth(&truth)
        .args(["--plant-fmu", fmu, "--fmu-mapping", &mapping()])
        // The fixed parameter, before initialization.
        .set(format!("fmu.theta0={THETA0}"))
        .without_preload()
        .start();
    let target = rig.target().cycles(40000).inherit_output();
    // Python inside the plant takes a while to start on a loaded machine.
    let deadline = Instant::now() + Duration::from_secs(60);
    while try_http(http, "GET", "/status", None).is_none() {
        assert!(Instant::now() < deadline, "plant HTTP never came up");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut target = target.start();

    // GET /params and /openapi.json: the FMU's parameters by name, from the FMU.
    let p = get_json(http, "/params");
    let names = fmu_param_names(&p);
    assert_eq!(names, NAMES, "{p}");
    let v = &p["values"];
    assert_eq!(v["fmu.inertia"], json!(1.017));
    assert_eq!(v["fmu.theta0"], json!(THETA0), "--set of the fixed one");
    assert_eq!(v["fmu.friction_pct"], json!(100));
    assert_eq!(v["fmu.gravity_on"], json!(true));
    let api = get_json(http, "/openapi.json");
    let props = &api["components"]["schemas"]["Params"]["properties"];
    let writable = NAMES
        .iter()
        .filter(|n| props[**n]["x-writable-while-running"] == json!(true))
        .count();
    assert_eq!(writable, 7, "seven tunable");
    assert_eq!(
        props["fmu.theta0"]["x-writable-while-running"],
        json!(false)
    );
    assert_eq!(props["fmu.damping"]["x-unit"], "N.m.s/rad");
    assert_eq!(props["fmu.damping"]["minimum"], json!(0.0));
    assert_eq!(props["fmu.damping"]["maximum"], json!(50.0));
    assert_eq!(props["fmu.damping"]["default"], json!(3.0));
    assert_eq!(props["fmu.friction_pct"]["type"], "integer");
    assert_eq!(props["fmu.friction_pct"]["maximum"], json!(200.0));
    assert_eq!(props["fmu.gravity_on"]["type"], "boolean");
    assert!(props["fmu.gravity"]["description"]
        .as_str()
        .is_some_and(|d| d.contains("Gravity g") && d.contains("plant FMU")));

    // Past the start (drives enabled, brakes released, the sine under way).
    wait_syncs(http, 3000, 120);
    // Bad values: refused with the reason, nothing changes.
    let after = assert_patches_refused(
        http,
        &[
            (json!({"fmu.gravity": 50.0}), "out of range"),
            (json!({"fmu.friction_pct": 1.5}), "integer"),
            (json!({"fmu.gravity_on": 1}), "bool"),
            (json!({"fmu.no_such": 1.0}), "unknown"),
            (
                json!({"fmu.theta0": 0.1}),
                "read-only while the cycle is running",
            ),
            (
                json!({"fmu.damping": 5.0, "fmu.inertia": 0.0}),
                "out of range",
            ),
        ],
    );
    assert_eq!(after["values"]["fmu.damping"], json!(3.0));

    // Two PATCHes by name, each in force from the SYNC its reply names.
    let l0 = Law {
        inertia: 1.017,
        damping: 3.0,
        gravity: 9.80665,
        mass_length: 1.08,
        tau_offset: 0.0,
        friction_pct: 100.0,
        gravity_on: true,
    };
    let (code, r) = patch(
        http,
        json!({"fmu.gravity": 4.0, "fmu.damping": 8.0, "fmu.tau_offset": 2.0}),
    );
    assert_eq!(code, 200, "{r}");
    assert_eq!(r["applied"], "cycle", "{r}");
    let s1 = r["applied_cycle"].as_u64().expect("applied_cycle");
    let l1 = Law {
        gravity: 4.0,
        damping: 8.0,
        tau_offset: 2.0,
        ..l0
    };
    wait_syncs(http, s1 + 500, 60);
    let (code, r) = patch(
        http,
        json!({"fmu.gravity_on": false, "fmu.friction_pct": 50, "fmu.inertia": 1.5}),
    );
    assert_eq!(code, 200, "{r}");
    let s2 = r["applied_cycle"].as_u64().expect("applied_cycle");
    assert!(s2 > s1 + 300, "{s1} {s2}");
    let l2 = Law {
        gravity_on: false,
        friction_pct: 50.0,
        inertia: 1.5,
        ..l1
    };
    wait_syncs(http, s2 + 500, 60);
    let now = get_json(http, "/params")["values"].clone();
    assert_eq!(now["fmu.friction_pct"], json!(50));
    assert_eq!(now["fmu.gravity_on"], json!(false));
    let status = get_json(http, "/status");
    assert_eq!(status["params_apply_errors"], json!(0), "{status}");

    stop_target(&mut target, 30);
    assert!(wait_exit(&mut plant, 20), "plant did not exit");

    // The ground truth: each unbraked step (one FMU step per SYNC) is the law of its SYNC.
    let t = Csv::read(&truth).sync_rows();
    let (sync, theta, omega, alpha, cur, brake) = (
        t.col("sync"),
        t.col("x.theta"),
        t.col("x.omega"),
        t.col("x.alpha"),
        t.col("x.current_a"),
        t.col("x.brake_engaged"),
    );
    assert_eq!(theta[0], THETA0, "theta0 set before initialization");
    let mut checked = [0usize; 3];
    let mut told_apart = 0;
    for k in 1..sync.len() {
        if sync[k] != sync[k - 1] + 1.0 || brake[k] == 1.0 {
            continue;
        }
        let s = sync[k] as u64;
        let (law, before, seg) = if s >= s2 {
            (l2, l1, 2)
        } else if s >= s1 {
            (l1, l0, 1)
        } else {
            (l0, l0, 0)
        };
        let want = law.alpha(theta[k - 1], omega[k - 1], cur[k]);
        assert!(
            (alpha[k] - want).abs() <= 1e-9 * want.abs().max(1.0),
            "sync {s}: alpha {} vs the law in force {want}; PATCHes at {s1}, {s2}",
            alpha[k]
        );
        let old = before.alpha(theta[k - 1], omega[k - 1], cur[k]);
        if seg > 0 && (alpha[k] - old).abs() > 1e-3 {
            told_apart += 1;
        }
        checked[seg] += 1;
    }
    assert!(
        checked.iter().all(|n| *n > 300),
        "steps checked per parameter set: {checked:?}"
    );
    // Only the named SYNCs change the law: the old one is wrong right after each.
    assert!(
        told_apart * 10 >= (checked[1] + checked[2]) * 9,
        "only {told_apart} of {} steps tell the laws apart",
        checked[1] + checked[2]
    );
    for s in [s1, s2] {
        assert!(sync.iter().any(|x| *x as u64 == s), "SYNC {s} in the truth");
    }
}
