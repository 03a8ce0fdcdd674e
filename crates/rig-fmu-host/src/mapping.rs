//! The mapping file: which FMU variables feed and report each axis, unit scales, parameters.

use std::collections::BTreeMap;
use std::path::Path;

use rig_physics::{CurrentSensorParams, EncoderParams, ForceSensorParams};
use serde::{Deserialize, Serialize};

use crate::FmuHostError;

fn one() -> f64 {
    1.0
}

fn default_step() -> f64 {
    1e-3
}

fn default_ratio() -> f64 {
    rig_physics::AxisParams::default().ratio()
}

/// One FMU variable (a Real / Float64) and the factor between its unit and ours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VarMap {
    /// FMU variable name, e.g. `"X.theta"`.
    pub name: String,
    /// For outputs: our value = FMU value × `scale` (e.g. 0.017453 for an angle in degrees).
    /// For the command: FMU value = command × `scale` (e.g. Kt·N to send a joint torque
    /// \[N·m\] for a current command \[A\]). Default 1.
    #[serde(default = "one")]
    pub scale: f64,
}

/// How one rig axis maps onto the FMU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisMap {
    /// Axis name (for messages).
    pub name: String,
    /// Input receiving the axis command (`Plant::advance`'s `commands[i]`, a target current
    /// \[A\], times `scale`).
    pub command: VarMap,
    /// Joint angle output (→ rad).
    pub theta: VarMap,
    /// Joint velocity output (→ rad/s). Without it, ω is the finite difference of θ.
    #[serde(default)]
    pub omega: Option<VarMap>,
    /// Joint acceleration output (→ rad/s²). Without it, α is the finite difference of ω.
    #[serde(default)]
    pub alpha: Option<VarMap>,
    /// Actual motor current output (→ A). Without it, the command is taken as the current
    /// (an ideal current loop).
    #[serde(default)]
    pub current: Option<VarMap>,
    /// True tangential force at the lever end (→ N). Default 0.
    #[serde(default)]
    pub force: Option<VarMap>,
    /// Force the sensor sees (→ N). Default: `force`.
    #[serde(default)]
    pub force_sensor: Option<VarMap>,
    /// Input engaging the holding brake (`Plant::set_brake`), set before every step: a
    /// Boolean (true = engaged), or a Real / Float64 that gets `scale` when engaged and 0 when
    /// released (default scale 1: 1.0 / 0.0). Without it the plant has no brake:
    /// `set_brake` returns `PhysicsError::Unsupported("brake")`.
    #[serde(default)]
    pub brake: Option<VarMap>,
    /// Output telling whether the brake is engaged: a Boolean, or a Real / Float64 read as
    /// engaged when `value × scale > 0.5`. Default: the brake command of the last step.
    #[serde(default)]
    pub brake_engaged: Option<VarMap>,
    /// Brake torque at the joint, load convention (→ N·m; positive opposes positive motion).
    /// Default 0.
    #[serde(default)]
    pub tau_brake: Option<VarMap>,
    /// Motor angle / joint angle, for the encoder. Default: the rig's belt × reducer (60).
    #[serde(default = "default_ratio")]
    pub motor_ratio: f64,
    /// Motor encoder model.
    #[serde(default)]
    pub encoder: EncoderParams,
    /// Current measurement model.
    #[serde(default)]
    pub current_sensor: CurrentSensorParams,
    /// Force sensor model (its dynamics run at the communication step).
    #[serde(default)]
    pub force_sensor_model: ForceSensorParams,
}

/// The mapping file (JSON), see `docs/fmu.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FmuMapping {
    /// Axes in command order.
    pub axes: Vec<AxisMap>,
    /// FMU parameters (Real / Float64, by name) set before initialization.
    #[serde(default)]
    pub parameters: BTreeMap<String, f64>,
    /// Communication step \[s\]: `advance(dt)` runs `round(dt / step_s)` FMU steps. Default 1 ms.
    #[serde(default = "default_step")]
    pub step_s: f64,
    /// FMU start time \[s\]. Default 0.
    #[serde(default)]
    pub start_time: f64,
    /// Seed of the instruments' noise (streams as in `rig_physics::Rig`).
    #[serde(default)]
    pub seed: u64,
}

impl FmuMapping {
    /// Parses a JSON mapping.
    pub fn from_json(text: &str) -> Result<Self, FmuHostError> {
        let m: Self =
            serde_json::from_str(text).map_err(|e| FmuHostError::Mapping(e.to_string()))?;
        m.validate()?;
        Ok(m)
    }

    /// Reads and parses a JSON mapping file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, FmuHostError> {
        let p = path.as_ref();
        let text = std::fs::read_to_string(p).map_err(|e| FmuHostError::Io {
            path: p.display().to_string(),
            source: e,
        })?;
        Self::from_json(&text)
    }

    /// Checks counts, steps and scales (not the variable names: those need the FMU).
    pub fn validate(&self) -> Result<(), FmuHostError> {
        let bad = |what: String| Err(FmuHostError::Mapping(what));
        if self.axes.is_empty() {
            return bad("need at least one axis".into());
        }
        if !(self.step_s.is_finite() && self.step_s > 0.0) {
            return bad(format!("step_s must be > 0, got {}", self.step_s));
        }
        if !self.start_time.is_finite() {
            return bad("start_time must be finite".into());
        }
        for (name, v) in &self.parameters {
            if !v.is_finite() {
                return bad(format!("parameter {name} is not finite"));
            }
        }
        for a in &self.axes {
            let vars = [Some(&a.command), Some(&a.theta)]
                .into_iter()
                .chain(
                    [
                        &a.omega,
                        &a.alpha,
                        &a.current,
                        &a.force,
                        &a.force_sensor,
                        &a.brake,
                        &a.brake_engaged,
                        &a.tau_brake,
                    ]
                    .map(Option::as_ref),
                )
                .flatten();
            for v in vars {
                if !(v.scale.is_finite() && v.scale != 0.0) {
                    return bad(format!(
                        "axis {}: scale of {} must be finite and non-zero",
                        a.name, v.name
                    ));
                }
            }
            if !(a.motor_ratio.is_finite() && a.motor_ratio != 0.0) {
                return bad(format!(
                    "axis {}: motor_ratio must be finite and non-zero",
                    a.name
                ));
            }
        }
        Ok(())
    }

    /// The mapping for `rig-plant-fmu` (our own FMU, axes X and Y): current commands, the
    /// brake inputs, all outputs, unit scales 1.
    pub fn rig_plant() -> Self {
        let v = |n: &str| VarMap {
            name: n.to_owned(),
            scale: 1.0,
        };
        let axis = |ax: &str| AxisMap {
            name: ax.to_owned(),
            command: v(&format!("{ax}.i_cmd")),
            theta: v(&format!("{ax}.theta")),
            omega: Some(v(&format!("{ax}.omega"))),
            alpha: Some(v(&format!("{ax}.alpha"))),
            current: Some(v(&format!("{ax}.current"))),
            force: Some(v(&format!("{ax}.f_true"))),
            force_sensor: Some(v(&format!("{ax}.f_sensor"))),
            brake: Some(v(&format!("{ax}.brake"))),
            brake_engaged: Some(v(&format!("{ax}.brake_engaged"))),
            tau_brake: Some(v(&format!("{ax}.tau_brake"))),
            motor_ratio: default_ratio(),
            encoder: EncoderParams::default(),
            current_sensor: CurrentSensorParams::default(),
            force_sensor_model: ForceSensorParams::default(),
        };
        Self {
            axes: vec![axis("X"), axis("Y")],
            parameters: BTreeMap::new(),
            step_s: 1e-3,
            start_time: 0.0,
            seed: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_json_gets_defaults() {
        let m = FmuMapping::from_json(
            r#"{"axes": [{"name": "J", "command": {"name": "tau", "scale": 19.2},
                          "theta": {"name": "phi"}}],
                "parameters": {"J": 0.5}}"#,
        )
        .unwrap();
        assert_eq!(m.step_s, 1e-3);
        assert_eq!(m.axes[0].theta.scale, 1.0);
        assert_eq!(m.axes[0].command.scale, 19.2);
        assert_eq!(m.axes[0].motor_ratio, 60.0);
        assert!(m.axes[0].omega.is_none());
        assert!(m.axes[0].brake.is_none() && m.axes[0].tau_brake.is_none());
        assert_eq!(m.parameters["J"], 0.5);
    }

    #[test]
    fn bad_mappings_are_refused() {
        assert!(FmuMapping::from_json("{}").is_err());
        assert!(FmuMapping::from_json(r#"{"axes": []}"#).is_err());
        let zero_scale = r#"{"axes": [{"name": "J", "command": {"name": "tau", "scale": 0},
                                       "theta": {"name": "phi"}}]}"#;
        assert!(FmuMapping::from_json(zero_scale).is_err());
        let unknown = r#"{"axes": [{"name": "J", "command": {"name": "tau"},
                                    "theta": {"name": "phi"}, "thetta": {"name": "x"}}]}"#;
        assert!(FmuMapping::from_json(unknown).is_err());
        let step = r#"{"step_s": -1, "axes": [{"name": "J", "command": {"name": "tau"},
                                               "theta": {"name": "phi"}}]}"#;
        assert!(FmuMapping::from_json(step).is_err());
        let brake_scale = r#"{"axes": [{"name": "J", "command": {"name": "tau"},
                                        "theta": {"name": "phi"},
                                        "brake": {"name": "b", "scale": 0}}]}"#;
        assert!(FmuMapping::from_json(brake_scale).is_err());
    }

    #[test]
    fn brake_keys_parse() {
        let m = FmuMapping::from_json(
            r#"{"axes": [{"name": "J", "command": {"name": "tau"}, "theta": {"name": "phi"},
                          "brake": {"name": "brake_on"},
                          "brake_engaged": {"name": "locked"},
                          "tau_brake": {"name": "tb", "scale": 60.0}}]}"#,
        )
        .unwrap();
        let a = &m.axes[0];
        assert_eq!(a.brake.as_ref().unwrap().name, "brake_on");
        assert_eq!(a.brake.as_ref().unwrap().scale, 1.0);
        assert_eq!(a.brake_engaged.as_ref().unwrap().name, "locked");
        assert_eq!(a.tau_brake.as_ref().unwrap().scale, 60.0);
        let ours = FmuMapping::rig_plant();
        assert_eq!(ours.axes[1].brake.as_ref().unwrap().name, "Y.brake");
        assert_eq!(ours.axes[0].tau_brake.as_ref().unwrap().name, "X.tau_brake");
    }

    #[test]
    fn rig_plant_mapping_round_trips_through_json() {
        let m = FmuMapping::rig_plant();
        let text = serde_json::to_string_pretty(&m).unwrap();
        assert_eq!(FmuMapping::from_json(&text).unwrap(), m);
    }
}
