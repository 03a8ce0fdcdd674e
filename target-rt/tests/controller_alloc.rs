//! The built-in controllers allocate nothing on the cycle path (start, step, apply_params,
//! stop), counted by a global allocator while armed; the inputs cover fresh, stale and
//! restarted axes, saturation and an online parameter change.

use rig_rt::alloc_count::{self, CountingAlloc};
use target_rt::app::AppParams;
use target_rt::controller::{
    builtin, AxisCommand, AxisInput, ControllerChoice, ControllerConfig, CycleInput,
};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn builtin_controllers_do_not_allocate_per_cycle() {
    let params = AppParams::default();
    let mut changed = params.clone();
    changed.gains.kv = 10.0;
    changed.impedance.stiffness = 50.0;
    changed.admittance.stiffness = 10.0;
    let cfg = ControllerConfig {
        axes: 3,
        period_s: 1e-3,
        params: &params,
    };
    for choice in [
        ControllerChoice::Cascade,
        ControllerChoice::Impedance,
        ControllerChoice::Admittance,
        ControllerChoice::Csp,
        ControllerChoice::Csv,
    ] {
        let mut c = builtin(choice, &cfg).unwrap();
        let mut axes = [AxisInput::default(); 3];
        let mut out = [AxisCommand::default(); 3];
        let (counts, steps) = alloc_count::count(|| {
            let mut steps = 0;
            for k in 0..5_000u64 {
                for (i, a) in axes.iter_mut().enumerate() {
                    let t = k as f64 * 1e-3 + i as f64;
                    *a = AxisInput {
                        fresh: k % 97 != 0,
                        restarted: k % 101 == 0,
                        theta: 0.2 * t.sin(),
                        omega: 0.2 * t.cos(),
                        f_est: if k % 500 < 250 { 30.0 } else { -30.0 },
                        theta_ref: if k > 4_000 { 3.0 } else { 0.0 },
                        ..AxisInput::default()
                    };
                }
                let input = CycleInput {
                    cycle: k,
                    t_run: k as f64 * 1e-3,
                    dt: 1e-3,
                    lever_m: 0.55,
                    axes: &axes,
                };
                if k == 0 {
                    c.start(&input);
                }
                if k == 2_500 {
                    c.apply_params(&changed).unwrap();
                }
                c.step(&input, &mut out).unwrap();
                steps += 1;
            }
            c.stop();
            steps
        });
        assert_eq!(steps, 5_000);
        assert_eq!(counts.allocations, 0, "{}: {counts:?}", choice.name());
        let kind = c.command_kind();
        assert!(
            out.iter().all(|o| o.is_finite() && o.is_kind(kind)),
            "{}: {out:?}",
            choice.name()
        );
    }
}
