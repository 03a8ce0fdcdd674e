//! Parsing of `--load-x` / `--load-y` load specifications.

use rig_physics::{ForceProfile, LoadConfig, PhysicsError, RopeLoad, Schedule};

/// Accepted forms, for error messages and `--help`.
pub const LOAD_SPEC_FORMS: &str = "none | paper | rope:T=KG,T=KG,... (weights in kg from time T s) | \
force:const:N | force:sine:AMP_N:FREQ_HZ | force:sweep:START_S:DURATION_S:FROM_N:TO_N | @FILE.json (a LoadConfig)";

/// A load specification that does not parse or does not describe a valid load.
#[derive(Debug, thiserror::Error)]
#[error("bad load spec {spec:?}: {problem}; accepted: {LOAD_SPEC_FORMS}")]
pub struct LoadSpecError {
    /// The specification as given.
    pub spec: String,
    /// What is wrong with it.
    pub problem: LoadSpecProblem,
}

/// What is wrong with a load specification ([`LoadSpecError`]).
#[derive(Debug, thiserror::Error)]
pub enum LoadSpecProblem {
    /// A number field that is not a finite number.
    #[error("{0:?} is not a finite number")]
    NotANumber(String),
    /// A `rope:` step that is not `T=KG`.
    #[error("{0:?} is not T=KG")]
    NotAStep(String),
    /// A `force:` profile other than const, sine and sweep (or the wrong number of fields).
    #[error("unknown force profile")]
    UnknownForceProfile,
    /// None of the accepted forms.
    #[error("unknown form")]
    UnknownForm,
    /// An `@FILE` that cannot be read.
    #[error("reading {path}: {error}")]
    Read {
        /// The file.
        path: String,
        /// The cause.
        error: std::io::Error,
    },
    /// An `@FILE` that is no LoadConfig JSON.
    #[error("parsing {path}: {error}")]
    Parse {
        /// The file.
        path: String,
        /// The cause.
        error: serde_json::Error,
    },
    /// A load the physics refuses (e.g. a schedule going back in time).
    #[error("{0}")]
    Invalid(PhysicsError),
}

/// Parses a load specification.
pub fn parse_load(spec: &str) -> Result<LoadConfig, LoadSpecError> {
    let bad = |problem| LoadSpecError {
        spec: spec.to_string(),
        problem,
    };
    let num = |s: &str| -> Result<f64, LoadSpecError> {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad(LoadSpecProblem::NotANumber(s.to_string())))
    };
    let cfg = if spec == "none" {
        LoadConfig::None
    } else if spec == "paper" {
        LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::paper_weights(),
            ..RopeLoad::default()
        })
    } else if let Some(rest) = spec.strip_prefix("rope:") {
        let mut steps = Vec::new();
        for part in rest.split(',').filter(|p| !p.trim().is_empty()) {
            let (t, m) = part
                .split_once('=')
                .ok_or_else(|| bad(LoadSpecProblem::NotAStep(part.to_string())))?;
            steps.push((num(t)?, num(m)?));
        }
        let schedule = Schedule::from_steps(0.0, &steps, 0.06)
            .map_err(|e| bad(LoadSpecProblem::Invalid(e)))?;
        LoadConfig::Rope(RopeLoad {
            mass_kg: schedule,
            ..RopeLoad::default()
        })
    } else if let Some(rest) = spec.strip_prefix("force:") {
        let parts: Vec<&str> = rest.split(':').collect();
        match parts.as_slice() {
            ["const", f] => LoadConfig::Force(ForceProfile::Constant(num(f)?)),
            ["sine", a, hz] => LoadConfig::Force(ForceProfile::Sine {
                amplitude_n: num(a)?,
                frequency_hz: num(hz)?,
                offset_n: 0.0,
                phase_rad: 0.0,
            }),
            ["sweep", t0, d, from, to] => LoadConfig::Force(ForceProfile::Sweep {
                t_start_s: num(t0)?,
                duration_s: num(d)?,
                from_n: num(from)?,
                to_n: num(to)?,
            }),
            _ => return Err(bad(LoadSpecProblem::UnknownForceProfile)),
        }
    } else if let Some(path) = spec.strip_prefix('@') {
        let text = std::fs::read_to_string(path).map_err(|error| {
            bad(LoadSpecProblem::Read {
                path: path.to_string(),
                error,
            })
        })?;
        serde_json::from_str(&text).map_err(|error| {
            bad(LoadSpecProblem::Parse {
                path: path.to_string(),
                error,
            })
        })?
    } else {
        return Err(bad(LoadSpecProblem::UnknownForm));
    };
    cfg.validate()
        .map_err(|e| bad(LoadSpecProblem::Invalid(e)))?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_each_form() {
        assert_eq!(parse_load("none").unwrap(), LoadConfig::None);
        assert!(matches!(parse_load("paper").unwrap(), LoadConfig::Rope(_)));
        match parse_load("rope:1=2,3=-1").unwrap() {
            LoadConfig::Rope(r) => {
                assert_eq!(r.mass_kg.value_at(0.5), 0.0);
                assert_eq!(r.mass_kg.value_at(2.0), 2.0);
                assert_eq!(r.mass_kg.value_at(5.0), -1.0);
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            parse_load("force:sweep:1:20:-30:30").unwrap(),
            LoadConfig::Force(ForceProfile::Sweep { .. })
        ));
    }

    #[test]
    fn rejects_bad_specs_with_the_accepted_forms() {
        for bad in [
            "",
            "rope:x=1",
            "rope:1",
            "force:sine:1",
            "force:const:nan",
            "weights",
            "rope:2=1,1=2",
        ] {
            let e = parse_load(bad).unwrap_err().to_string();
            assert!(e.contains("accepted"), "{bad}: {e}");
        }
    }

    #[test]
    fn errors_say_what_and_where() {
        let e = parse_load("rope:1=x").unwrap_err();
        assert!(
            matches!(&e.problem, LoadSpecProblem::NotANumber(v) if v == "x"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            format!("bad load spec \"rope:1=x\": \"x\" is not a finite number; accepted: {LOAD_SPEC_FORMS}")
        );
        let e = parse_load("@/nonexistent/load.json").unwrap_err();
        assert!(matches!(e.problem, LoadSpecProblem::Read { .. }), "{e:?}");
        assert!(
            e.to_string().contains("reading /nonexistent/load.json: "),
            "{e}"
        );
        let e = parse_load("rope:2=1,1=2").unwrap_err();
        assert!(matches!(e.problem, LoadSpecProblem::Invalid(_)), "{e:?}");
        assert!(matches!(
            parse_load("force:ramp:1").unwrap_err().problem,
            LoadSpecProblem::UnknownForceProfile
        ));
    }
}
