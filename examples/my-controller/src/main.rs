//! `my-target-rt`: target-rt with one more controller, `my-pd`, and its parameters, from a
//! crate of its own (no change to target-rt's sources). Everything else (the command line,
//! the safety envelope, HTTP, captures, reports) is target-rt's.
//!
//!     my-target-rt --controller my-pd --set my_kp=300 --mode lockstep ...

use target_rt::controller::{
    AxisCommand, Controller, ControllerConfig, ControllerError, ControllerFault, CycleInput,
    MAX_AXES,
};
use target_rt::registry::{ControllerSignal, Registry};

/// The controller's own parameters, declared with target-rt's macro: they appear in
/// `/params`, `/openapi.json`, `--set` and `--print-params-md` under these names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MyPdParams {
    /// Stiffness (N·m/rad).
    pub kp: f64,
    /// Damping (N·m·s/rad).
    pub kd: f64,
    /// Add the gravity feedforward (`gravity_ff` sin(theta)).
    pub gravity: bool,
}

impl Default for MyPdParams {
    fn default() -> Self {
        Self {
            kp: 400.0,
            kd: 30.0,
            gravity: true,
        }
    }
}

rig_params::param_set! {
    impl ParamSet for MyPdParams {
        kp as "my_kp": f64 [0.0, 5000.0] "N·m/rad" = 400.0, always,
            "my-pd: stiffness Kp of tau = Kp (theta_ref - theta) + Kd (omega_ref - omega) + G sin(theta)";
        kd as "my_kd": f64 [0.0, 500.0] "N·m·s/rad" = 30.0, always,
            "my-pd: damping Kd";
        gravity as "my_gravity": bool = true, always,
            "my-pd: add the gravity feedforward (the gravity_ff parameter's amplitude)";
    }
}

/// A PD law with gravity feedforward, limited to `torque_limit`. Fixed-size state only.
#[derive(Debug, Default)]
pub struct MyPd {
    p: MyPdParams,
    gravity_ff: f64,
    torque_limit: f64,
    axes: usize,
    signals: Vec<ControllerSignal>,
    /// Per axis: position error (rad) and commanded torque (N·m), published each step.
    error: [f64; MAX_AXES],
    torque: [f64; MAX_AXES],
}

impl MyPd {
    fn take(&mut self, params: &target_rt::app::AppParams) {
        params.ext.read_into(&mut self.p);
        self.gravity_ff = params.gains.gravity_ff;
        self.torque_limit = params.gains.torque_limit.abs();
    }
}

impl Controller for MyPd {
    fn name(&self) -> &'static str {
        "my-pd"
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        if cfg.axes == 0 || cfg.axes > MAX_AXES {
            return Err(ControllerError::Config(format!("{} axes", cfg.axes)));
        }
        self.axes = cfg.axes;
        self.take(cfg.params);
        // Fixed here, before the cycle starts: two signals per axis.
        self.signals.clear();
        for a in ["x", "y", "z"].iter().take(cfg.axes) {
            self.signals.push(ControllerSignal::new(
                &format!("{a}.error"),
                "rad",
                "my-pd: theta_ref - theta",
            ));
            self.signals.push(ControllerSignal::new(
                &format!("{a}.tau"),
                "N·m",
                "my-pd: joint torque asked (before the rate limit)",
            ));
        }
        Ok(())
    }

    fn start(&mut self, _input: &CycleInput<'_>) {
        self.error = [0.0; MAX_AXES];
        self.torque = [0.0; MAX_AXES];
    }

    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault> {
        for (i, (a, o)) in input.axes.iter().zip(out.iter_mut()).enumerate() {
            // A stale axis holds its command anyway: leave its state alone.
            if !a.fresh {
                continue;
            }
            let e = a.theta_ref - a.theta;
            let ff = if self.p.gravity {
                self.gravity_ff * a.theta.sin()
            } else {
                0.0
            };
            let tau = (self.p.kp * e + self.p.kd * (a.omega_ref - a.omega) + ff)
                .clamp(-self.torque_limit, self.torque_limit);
            self.error[i] = e;
            self.torque[i] = tau;
            *o = AxisCommand::Torque(tau);
        }
        Ok(())
    }

    fn stop(&mut self) {}

    fn apply_params(&mut self, params: &target_rt::app::AppParams) -> Result<(), ControllerFault> {
        self.take(params);
        Ok(())
    }

    fn signals(&self) -> &[ControllerSignal] {
        &self.signals
    }

    fn read_signals(&self, out: &mut [f64]) {
        for (k, v) in out.iter_mut().enumerate() {
            let axis = k / 2;
            if axis < self.axes {
                *v = if k % 2 == 0 {
                    self.error[axis]
                } else {
                    self.torque[axis]
                };
            }
        }
    }
}

fn main() {
    target_rt::main_with(
        Registry::new()
            .controller("my-pd", || Box::<MyPd>::default())
            .params::<MyPdParams>(),
    )
}
