//! A controller FMU's parameters by their own names, two processes in lockstep: target-rt
//! with the pythonfmu3 FMU of fmu-controller/python/tunable_controller3.py (seven tunable
//! parameters and a fixed one) lists them as `fmu.<name>` in GET /params and /openapi.json
//! with the FMU's units, ranges and start values; a PATCH by name is in force from the cycle
//! its reply names (each captured torque is the FMU's law with the parameters of that cycle);
//! bad values (out of range, wrong type, unknown name, the fixed one while running) are
//! refused with the reason and change nothing. No LD_PRELOAD: target-rt loads libpython.
//!
//! Needs the built FMU: run through `scripts/fmu/test.sh` (sets TUNABLE_FMU, TARGET_BIN),
//! hence ignored in a plain `cargo test`.

use rig_tests::http::{
    assert_patches_refused, fmu_param_names, get_json, patch, stop_target, wait_status,
};
use rig_tests::run::Rig;
use rig_tests::{free_addr, wait_exit, Csv};
use serde_json::json;

const NAMES: [&str; 8] = [
    "fmu.Kp",
    "fmu.Kd",
    "fmu.gravity_ff",
    "fmu.ref_scale",
    "fmu.bias.tau_offset",
    "fmu.tau_max",
    "fmu.gain_pct",
    "fmu.use_gravity_ff",
];

/// Parameters of the law in force (tau_max fixed at start).
#[derive(Clone, Copy, Debug)]
struct Law {
    kp: f64,
    kd: f64,
    pct: f64,
    grav: bool,
    off: f64,
}

const TAU_MAX: f64 = 60.0;

impl Law {
    /// tunable_controller3.py's law (ref_scale 1).
    fn tau(&self, theta: f64, omega: f64, theta_ref: f64, omega_ref: f64) -> f64 {
        let s = self.pct / 100.0;
        let g = if self.grav { 10.59 * 1.02 } else { 0.0 };
        let tau = s * self.kp * (theta_ref - theta) + s * self.kd * (omega_ref - omega)
            - g * theta.sin()
            + self.off;
        tau.clamp(-TAU_MAX, TAU_MAX)
    }
}

#[test]
#[ignore = "needs TunableController3.fmu (scripts/fmu/test.sh)"]
fn fmu_parameters_by_name_patch_at_the_named_cycle() {
    let fmu = std::env::var("TUNABLE_FMU").expect("TUNABLE_FMU: path of TunableController3.fmu");
    let rig = Rig::lockstep("fmu-params");
    let http_addr = free_addr();
    let cap = rig.path("capture.csv");
    let mut plant = rig.plant().args(["--idle-exit-s", "8"]).start();
    let mut target = rig
        .target()
        .cycles(40000)
        .http(http_addr)
        .capture(&cap)
        .args(["--controller-fmu", &fmu])
        .set("controller_budget_us=50000")
        // The fixed parameter, before initialization.
        .set(format!("fmu.tau_max={TAU_MAX}"))
        .without_preload()
        .inherit_output()
        .start();
    wait_status(http_addr, 60, |s| {
        // Past the start's dwell and blend (1.9 s from 0 into the default sine): the law
        // takes the reference's velocity from the sine itself.
        s["phase"] == "run" && s["run_cycles"].as_u64().unwrap_or(0) > 3000
    });

    // GET /params and /openapi.json list the FMU's parameters by name, from the FMU.
    let p = get_json(http_addr, "/params");
    let names = fmu_param_names(&p);
    assert_eq!(names, NAMES, "{p}");
    let values = &p["values"];
    assert_eq!(values["fmu.Kp"], json!(200.0));
    assert_eq!(
        values["fmu.tau_max"],
        json!(TAU_MAX),
        "--set of the fixed one"
    );
    assert_eq!(values["fmu.gain_pct"], json!(100));
    assert_eq!(values["fmu.use_gravity_ff"], json!(true));
    let api = get_json(http_addr, "/openapi.json");
    let props = &api["components"]["schemas"]["Params"]["properties"];
    let writable: Vec<&str> = NAMES
        .iter()
        .copied()
        .filter(|n| props[*n]["x-writable-while-running"] == json!(true))
        .collect();
    assert_eq!(writable.len(), 7, "seven tunable: {writable:?}");
    assert_eq!(
        props["fmu.tau_max"]["x-writable-while-running"],
        json!(false)
    );
    assert_eq!(props["fmu.Kp"]["x-unit"], "N.m/rad");
    assert_eq!(props["fmu.Kp"]["minimum"], json!(0.0));
    assert_eq!(props["fmu.Kp"]["maximum"], json!(2000.0));
    assert_eq!(props["fmu.Kp"]["default"], json!(200.0));
    assert_eq!(props["fmu.gain_pct"]["type"], "integer");
    assert_eq!(props["fmu.use_gravity_ff"]["type"], "boolean");
    assert!(props["fmu.Kd"]["description"]
        .as_str()
        .is_some_and(|d| d.contains("Damper constant")));

    // Bad values: refused with the reason, nothing changes.
    let after = assert_patches_refused(
        http_addr,
        &[
            (json!({"fmu.Kp": 5000.0}), "out of range"),
            (json!({"fmu.gain_pct": 1.5}), "integer"),
            (json!({"fmu.use_gravity_ff": 1}), "bool"),
            (json!({"fmu.no_such": 1.0}), "unknown"),
            (
                json!({"fmu.tau_max": 50.0}),
                "read-only while the cycle is running",
            ),
            (json!({"fmu.Kd": 5.0, "fmu.Kp": -1.0}), "out of range"),
        ],
    );
    assert_eq!(after["values"]["fmu.Kd"], json!(20.0));
    assert_eq!(after["values"]["fmu.Kp"], json!(200.0));

    // Two PATCHes by name, each in force from the cycle its reply names.
    let l0 = Law {
        kp: 200.0,
        kd: 20.0,
        pct: 100.0,
        grav: true,
        off: 0.0,
    };
    let (code, r) = patch(
        http_addr,
        json!({"fmu.bias.tau_offset": 2.0, "fmu.gain_pct": 50, "fmu.Kd": 10.0}),
    );
    assert_eq!(code, 200, "{r}");
    assert_eq!(r["applied"], "cycle", "{r}");
    let k1 = r["applied_cycle"].as_u64().expect("applied_cycle");
    let l1 = Law {
        pct: 50.0,
        off: 2.0,
        kd: 10.0,
        ..l0
    };
    let s = wait_status(http_addr, 10, |_| true);
    let next = s["run_cycles"].as_u64().unwrap_or(0) + 600;
    wait_status(http_addr, 60, |s| {
        s["run_cycles"].as_u64().unwrap_or(0) > next
    });
    let (code, r) = patch(
        http_addr,
        json!({"fmu.use_gravity_ff": false, "fmu.Kp": 300.0}),
    );
    assert_eq!(code, 200, "{r}");
    let k2 = r["applied_cycle"].as_u64().expect("applied_cycle");
    let l2 = Law {
        grav: false,
        kp: 300.0,
        ..l1
    };
    assert!(k2 > k1 + 300, "{k1} {k2}");
    let s = wait_status(http_addr, 10, |_| true);
    let next = s["run_cycles"].as_u64().unwrap_or(0) + 600;
    wait_status(http_addr, 60, |s| {
        s["run_cycles"].as_u64().unwrap_or(0) > next
    });
    let now = get_json(http_addr, "/params")["values"].clone();
    assert_eq!(now["fmu.gain_pct"], json!(50));
    assert_eq!(now["fmu.use_gravity_ff"], json!(false));

    stop_target(&mut target, 30);
    assert!(wait_exit(&mut plant, 10));

    let c = Csv::read(&cap);
    let cycle = c.col("cycle");
    let running = c.col("running");
    let (theta, omega, theta_ref, tq) = (
        c.col("x.theta"),
        c.col("x.omega"),
        c.col("x.theta_ref"),
        c.col("x.torque_cmd"),
    );
    let row = |k: u64| {
        cycle
            .iter()
            .position(|c| *c as u64 == k)
            .expect("the named cycle in the capture")
    };
    let (i1, i2) = (row(k1), row(k2));
    // The default sine's reference velocity, from the first running cycle.
    let k0 = cycle[running.iter().position(|r| *r == 1.0).expect("running")];
    let omega_ref = |dk: f64| {
        let w = 2.0 * std::f64::consts::PI / 20.0;
        0.25 * w * (w * dk * 1e-3).cos()
    };
    let window = i1.saturating_sub(300)..(i2 + 300).min(cycle.len());
    assert!(window.clone().all(|j| running[j] == 1.0), "not all running");
    let mut told_apart = 0;
    for j in window.clone() {
        let (law, before) = if j >= i2 {
            (l2, l1)
        } else if j >= i1 {
            (l1, l0)
        } else {
            (l0, l0)
        };
        let args = (theta[j], omega[j], theta_ref[j], omega_ref(cycle[j] - k0));
        let want = law.tau(args.0, args.1, args.2, args.3);
        let old = before.tau(args.0, args.1, args.2, args.3);
        // To the drive's torque quantum (0.01 N·m at the joint).
        assert!(
            (tq[j] - want).abs() < 0.02,
            "cycle {}: torque {} vs the law in force {want} (previous: {old}); PATCHes at {k1}, {k2}",
            cycle[j],
            tq[j]
        );
        if j >= i1 && (tq[j] - old).abs() > 0.05 {
            told_apart += 1;
        }
    }
    let changed = window.end - i1;
    assert!(
        told_apart * 10 >= changed * 8,
        "only {told_apart} of {changed} cycles after the first PATCH tell the laws apart"
    );
}
