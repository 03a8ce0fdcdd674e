//! Parsing of `--load-x` / `--load-y` load specifications.

use rig_physics::{ForceProfile, LoadConfig, RopeLoad, Schedule};

/// Accepted forms, for error messages and `--help`.
pub const LOAD_SPEC_FORMS: &str = "none | paper | rope:T=KG,T=KG,... (weights in kg from time T s) | \
force:const:N | force:sine:AMP_N:FREQ_HZ | force:sweep:START_S:DURATION_S:FROM_N:TO_N | @FILE.json (a LoadConfig)";

/// Parses a load specification.
pub fn parse_load(spec: &str) -> Result<LoadConfig, String> {
    let bad = |why: &str| format!("bad load spec {spec:?}: {why}; accepted: {LOAD_SPEC_FORMS}");
    let num = |s: &str| -> Result<f64, String> {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad(&format!("{s:?} is not a finite number")))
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
                .ok_or_else(|| bad(&format!("{part:?} is not T=KG")))?;
            steps.push((num(t)?, num(m)?));
        }
        let schedule = Schedule::from_steps(0.0, &steps, 0.06).map_err(|e| bad(&e.to_string()))?;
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
            _ => return Err(bad("unknown force profile")),
        }
    } else if let Some(path) = spec.strip_prefix('@') {
        let text =
            std::fs::read_to_string(path).map_err(|e| bad(&format!("reading {path}: {e}")))?;
        serde_json::from_str(&text).map_err(|e| bad(&format!("parsing {path}: {e}")))?
    } else {
        return Err(bad("unknown form"));
    };
    cfg.validate().map_err(|e| bad(&e.to_string()))?;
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
            let e = parse_load(bad).unwrap_err();
            assert!(e.contains("accepted"), "{bad}: {e}");
        }
    }
}
