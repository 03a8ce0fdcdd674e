//! Prints the native rig's trajectory as CSV, the reference for the FMU checks
//! (tests/python/test_fmu.py and rig-fmu-host's tests).
//!
//! `native_trajectory <stop_time> <step> <X.i_cmd> <Y.i_cmd> <X.load_mass> <Y.load_mass>
//!  [<X.brake_on> <X.brake_off> <Y.brake_on> <Y.brake_off>]`
//!
//! Same parameters as the FMU's start values (the default two-axis rig); one row at t = 0 and
//! one after every `advance(step)`, like a co-simulation master with that step. The optional
//! brake times \[s\]: the axis' brake is engaged for the steps that start at a time `t` with
//! `on <= t < off` (as a master that sets `<axis>.brake` before the `doStep` from `t`); a
//! negative `on` means never.

use rig_physics::{LoadConfig, Rig, RigParams, RopeLoad, Schedule};

const USAGE: &str = "usage: native_trajectory <stop> <step> <X.i_cmd> <Y.i_cmd> <X.load_mass> \
                     <Y.load_mass> [<X.brake_on> <X.brake_off> <Y.brake_on> <Y.brake_off>]";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse::<f64>())
        .collect::<Result<_, _>>()?;
    let (base, brakes) = match args.len() {
        6 => (&args[..6], [-1.0, -1.0, -1.0, -1.0]),
        10 => (&args[..6], [args[6], args[7], args[8], args[9]]),
        _ => return Err(USAGE.into()),
    };
    let [stop, step, ix, iy, mx, my] = base[..] else {
        return Err(USAGE.into());
    };
    let mut rig = Rig::new(RigParams::default())?;
    for (a, m) in [mx, my].into_iter().enumerate() {
        if m != 0.0 {
            rig.set_load(
                a,
                LoadConfig::Rope(RopeLoad {
                    mass_kg: Schedule::constant(m),
                    pulley_loss: 0.0,
                    pulley_eps_mps: 1e-3,
                }),
            )?;
        }
    }
    let names = ["X", "Y"];
    let mut header = String::from("time");
    for n in names {
        for v in [
            "theta",
            "omega",
            "alpha",
            "current",
            "f_true",
            "f_sensor",
            "brake_engaged",
            "tau_brake",
        ] {
            header.push_str(&format!(",{n}.{v}"));
        }
    }
    println!("{header}");
    let steps = (stop / step).round() as u64;
    for k in 0..=steps {
        if k > 0 {
            // The step from t = (k - 1)·step, with the brakes of that time.
            let t = (k - 1) as f64 * step;
            for a in 0..names.len() {
                let (on, off) = (brakes[2 * a], brakes[2 * a + 1]);
                rig.set_brake(a, on >= 0.0 && t >= on - 1e-12 && t < off - 1e-12)?;
            }
            rig.advance(step, &[ix, iy])?;
        }
        let mut row = format!("{:.9}", k as f64 * step);
        for a in 0..names.len() {
            let t = rig.truth(a)?;
            for v in [
                t.theta,
                t.omega,
                t.alpha,
                t.current_a,
                t.force_true_n,
                t.force_sensor_true_n,
                if t.brake_engaged { 1.0 } else { 0.0 },
                t.tau_brake,
            ] {
                row.push_str(&format!(",{v:.17e}"));
            }
        }
        println!("{row}");
    }
    Ok(())
}
