//! A registered controller (target-rt as a library, `target_rt::registry`) with registered
//! parameters and published signals: the parameters join the schema, reach the controller
//! through `ExtValues::read_into`, and the cycle path (apply_params, step, read_signals, the
//! schedule's snapshot) allocates nothing, counted by a global allocator while armed.

use rig_rt::alloc_count::{self, CountingAlloc};
use target_rt::app::{AppParams, RigApp};
use target_rt::controller::{
    builtin, AxisCommand, AxisInput, Controller, ControllerChoice, ControllerConfig,
    ControllerError, ControllerFault, CycleInput,
};
use target_rt::registry::{ControllerSignal, Registry};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[derive(Debug, Clone, PartialEq)]
struct TestParams {
    gain: f64,
    steps: i64,
    on: bool,
}

rig_params::param_set! {
    impl ParamSet for TestParams {
        gain as "t_gain": f64 [0.0, 10.0] "N·m/rad" = 2.0, always, "test gain";
        steps as "t_steps": i64 [0.0, 100.0] "" = 7, stopped, "test integer";
        on as "t_on": bool = true, always, "test switch";
    }
}

#[derive(Debug)]
struct Gain {
    p: TestParams,
    last: [f64; 3],
    signals: Vec<ControllerSignal>,
}

impl Controller for Gain {
    fn name(&self) -> &'static str {
        "t-gain"
    }
    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        cfg.params.ext.read_into(&mut self.p);
        self.signals = vec![
            ControllerSignal::new("gain", "N·m/rad", "the gain in force"),
            ControllerSignal::new("x.tau", "N·m", "x torque"),
        ];
        Ok(())
    }
    fn start(&mut self, _input: &CycleInput<'_>) {}
    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault> {
        for (i, (a, o)) in input.axes.iter().zip(out.iter_mut()).enumerate() {
            let t = if self.p.on {
                self.p.gain * (a.theta_ref - a.theta)
            } else {
                0.0
            };
            self.last[i] = t;
            *o = AxisCommand::Torque(t);
        }
        Ok(())
    }
    fn stop(&mut self) {}
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        params.ext.read_into(&mut self.p);
        Ok(())
    }
    fn signals(&self) -> &[ControllerSignal] {
        &self.signals
    }
    fn read_signals(&self, out: &mut [f64]) {
        if let [g, x, ..] = out {
            *g = self.p.gain;
            *x = self.last[0];
        }
    }
}

fn make() -> Box<dyn Controller> {
    Box::new(Gain {
        p: TestParams {
            gain: 0.0,
            steps: 0,
            on: false,
        },
        last: [0.0; 3],
        signals: Vec::new(),
    })
}

#[test]
fn registered_controller_parameters_and_signals() {
    // One test (one process-wide registry): installed before the schema is read.
    Registry::new()
        .controller("t-gain", make)
        .params::<TestParams>()
        .install()
        .unwrap();
    assert_eq!(
        Registry::new().install(),
        Err(target_rt::registry::RegistryError::AlreadyInstalled)
    );
    use rig_params::ParamSet;
    let schema = AppParams::schema();
    let names: Vec<_> = schema.iter().map(|s| s.name).collect();
    assert!(names.ends_with(&["t_gain", "t_steps", "t_on"]), "{names:?}");
    let ctl = schema.iter().find(|s| s.name == "controller").unwrap();
    assert!(matches!(ctl.ty, rig_params::ParamType::Enum(m) if m.contains(&"t-gain")));
    rig_params::check_schema_consistency(AppParams::default()).unwrap();
    assert!(target_rt::params::markdown()
        .contains("| `t_gain` | f64 | N·m/rad | [0, 10] | 2 | always |"));

    // --set reaches the typed struct; the controller is chosen by name.
    let mut params = AppParams::default();
    target_rt::params::apply_set(
        &mut params,
        &[
            "controller=t-gain".into(),
            "t_gain=3".into(),
            "t_steps=9".into(),
        ],
    )
    .unwrap();
    assert_eq!(params.controller, ControllerChoice::Custom(0));
    assert!(target_rt::params::apply_set(&mut params, &["t_gain=11".into()]).is_err());
    let cfg = ControllerConfig {
        axes: 2,
        period_s: 1e-3,
        params: &params,
    };
    let mut c = builtin(params.controller, &cfg).unwrap();
    assert_eq!(c.name(), "t-gain");
    assert_eq!(c.signals().len(), 2);

    let mut changed = params.clone();
    target_rt::params::apply_set(&mut changed, &["t_gain=5".into(), "t_on=false".into()]).unwrap();
    let axes = [
        AxisInput {
            fresh: true,
            theta_ref: 0.1,
            ..AxisInput::default()
        },
        AxisInput {
            fresh: true,
            theta_ref: -0.1,
            ..AxisInput::default()
        },
    ];
    let mut out = [AxisCommand::default(); 2];
    let mut sig = [0.0; 2];
    let mut seen = Vec::with_capacity(4);
    let (counts, ()) = alloc_count::count(|| {
        for k in 0..2_000u64 {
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
            if k == 1_000 {
                c.apply_params(&changed).unwrap();
            }
            c.step(&input, &mut out).unwrap();
            c.read_signals(&mut sig);
            if k == 999 || k == 1_000 {
                seen.push((sig[0], sig[1]));
            }
        }
        c.stop();
    });
    assert_eq!(counts.allocations, 0, "{counts:?}");
    // gain 3 from --set, then 5 with the switch off from the cycle it was applied.
    assert!(
        (seen[0].0 - 3.0).abs() < 1e-12 && (seen[0].1 - 0.3).abs() < 1e-12,
        "{seen:?}"
    );
    assert_eq!(seen[1], (5.0, 0.0));

    // Through the application: a schedule entry naming a registered parameter.
    let text = r#"{"entries": [{"cycle": 10, "set": {"t_gain": 7}}]}"#;
    let mut schedule = target_rt::schedule::ParamSchedule::parse(text, &params).unwrap();
    let mut app = RigApp::new(params.clone(), 2, None).unwrap();
    assert_eq!(app.controller_name(), "t-gain");
    assert_eq!(app.controller_signals().len(), 2);
    let (counts, ()) = alloc_count::count(|| {
        for cycle in 0..100u64 {
            if let Some(p) = schedule.due(cycle) {
                app.apply_params(p).unwrap();
            }
        }
    });
    assert_eq!(counts.allocations, 0, "{counts:?}");
    assert_eq!(app.params().ext.get_f64("t_gain"), Some(7.0));
}
