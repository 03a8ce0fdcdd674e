//! The parameters of an FMU, read from its modelDescription.xml: every variable with
//! `causality="parameter"` of a type a host can set (Real / Float64, Integer / Int32, Boolean),
//! with its variability, start value, min, max, unit and description (a `declaredType`'s
//! TypeDefinitions fill in what the variable does not say).
//!
//! Own parser (a tokenizer, `xmlparser`): the `fmi` crate's schema drops FMI 2.0's
//! unit / min / max attributes of a Real.

use std::collections::HashMap;
#[cfg(feature = "host")]
use std::path::Path;

use rig_params::{ParamSpec, ParamType, ParamValue};

use crate::FmuHostError;

/// The value type of an FMU parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// Real (2.0) / Float64 (3.0).
    Float,
    /// Integer (2.0) / Int32 (3.0).
    Int,
    /// Boolean.
    Bool,
}

/// One parameter of an FMU.
#[derive(Debug, Clone, PartialEq)]
pub struct FmuParam {
    /// The variable name as in modelDescription.xml.
    pub name: String,
    /// Value reference.
    pub vr: u32,
    /// Type.
    pub kind: ParamKind,
    /// `variability="tunable"`: may be set between communication steps (else fixed: only
    /// before initialization).
    pub tunable: bool,
    /// Start value (a bool as 0 / 1), if given.
    pub start: Option<f64>,
    /// Inclusive bounds, if given.
    pub min: Option<f64>,
    /// Inclusive upper bound, if given.
    pub max: Option<f64>,
    /// Unit name (`""` if none).
    pub unit: String,
    /// Description (`""` if none).
    pub description: String,
}

/// The parameters found, and the parameter variables left out (name and why).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FmuParams {
    /// Settable parameters, in modelDescription order.
    pub params: Vec<FmuParam>,
    /// Parameters of a type the host does not set (String, Enumeration, Float32, Int64, ...)
    /// or constant ones: `(name, reason)`.
    pub skipped: Vec<(String, String)>,
}

#[derive(Debug, Default, Clone)]
struct TypeDef {
    unit: Option<String>,
    min: Option<f64>,
    max: Option<f64>,
}

/// A variable under construction (FMI 2.0: ScalarVariable attributes + its type child).
#[derive(Debug, Default)]
struct Var {
    attrs: HashMap<String, String>,
    ty: Option<String>,
    type_attrs: HashMap<String, String>,
    /// FMI 3.0: has a `<Dimension>` (an array).
    array: bool,
}

fn num(s: Option<&String>) -> Option<f64> {
    s.and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|x| x.is_finite())
}

fn bool_num(s: Option<&String>) -> Option<f64> {
    match s.map(|s| s.trim()) {
        Some("true") | Some("1") => Some(1.0),
        Some("false") | Some("0") => Some(0.0),
        _ => None,
    }
}

fn unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_owned();
    }
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

/// Parses the parameters out of a modelDescription.xml text (FMI 2.0 or 3.0).
pub fn parse_parameters(xml: &str) -> Result<FmuParams, FmuHostError> {
    use xmlparser::{ElementEnd, Token};
    let bad = |e: xmlparser::Error| FmuHostError::Import(format!("modelDescription.xml: {e}"));
    let mut fmi3 = false;
    let mut types: HashMap<String, TypeDef> = HashMap::new();
    let mut vars: Vec<Var> = Vec::new();
    // Element stack (local names) and the element being opened with its attributes.
    let mut stack: Vec<String> = Vec::new();
    let mut open: Option<(String, HashMap<String, String>)> = None;
    // FMI 2.0: the SimpleType being read.
    let mut simple_type: Option<String> = None;
    for tok in xmlparser::Tokenizer::from(xml) {
        match tok.map_err(bad)? {
            Token::ElementStart { local, .. } => {
                open = Some((local.as_str().to_owned(), HashMap::new()));
            }
            Token::Attribute { local, value, .. } => {
                if let Some((_, a)) = open.as_mut() {
                    a.insert(local.as_str().to_owned(), unescape(value.as_str()));
                }
            }
            Token::ElementEnd { end, .. } => match end {
                ElementEnd::Open | ElementEnd::Empty => {
                    let Some((name, attrs)) = open.take() else {
                        continue;
                    };
                    let parent = stack.last().map(String::as_str).unwrap_or("");
                    if name == "fmiModelDescription" {
                        fmi3 = attrs.get("fmiVersion").is_some_and(|v| v.starts_with('3'));
                    }
                    let in_types = stack.iter().any(|s| s == "TypeDefinitions");
                    if in_types && !fmi3 && name == "SimpleType" {
                        simple_type = attrs.get("name").cloned();
                    } else if in_types && !fmi3 && parent == "SimpleType" {
                        if let Some(t) = &simple_type {
                            types.insert(
                                t.clone(),
                                TypeDef {
                                    unit: attrs.get("unit").cloned(),
                                    min: num(attrs.get("min")),
                                    max: num(attrs.get("max")),
                                },
                            );
                        }
                    } else if in_types && fmi3 && parent == "TypeDefinitions" {
                        if let Some(t) = attrs.get("name") {
                            types.insert(
                                t.clone(),
                                TypeDef {
                                    unit: attrs.get("unit").cloned(),
                                    min: num(attrs.get("min")),
                                    max: num(attrs.get("max")),
                                },
                            );
                        }
                    } else if parent == "ModelVariables" {
                        let mut v = Var {
                            attrs,
                            ..Var::default()
                        };
                        if fmi3 {
                            v.ty = Some(name.clone());
                            v.type_attrs = v.attrs.clone();
                        }
                        vars.push(v);
                    } else if fmi3
                        && name == "Dimension"
                        && stack.len() >= 2
                        && stack[stack.len() - 2] == "ModelVariables"
                    {
                        if let Some(v) = vars.last_mut() {
                            v.array = true;
                        }
                    } else if !fmi3 && parent == "ScalarVariable" {
                        if let Some(v) = vars.last_mut() {
                            if v.ty.is_none() {
                                v.ty = Some(name.clone());
                                v.type_attrs = attrs;
                            }
                        }
                    }
                    if matches!(end, ElementEnd::Open) {
                        stack.push(name);
                    }
                }
                ElementEnd::Close(_, local) => {
                    if local.as_str() == "SimpleType" {
                        simple_type = None;
                    }
                    stack.pop();
                }
            },
            _ => {}
        }
    }
    let mut out = FmuParams::default();
    for v in vars {
        if v.attrs.get("causality").map(String::as_str) != Some("parameter") {
            continue;
        }
        let Some(name) = v.attrs.get("name").cloned() else {
            continue;
        };
        let ty = v.ty.unwrap_or_default();
        let kind = match ty.as_str() {
            "Real" | "Float64" => ParamKind::Float,
            "Integer" | "Int32" => ParamKind::Int,
            "Boolean" => ParamKind::Bool,
            other => {
                out.skipped.push((
                    name,
                    format!(
                        "type {other} (the host sets Real / Float64, Integer / Int32, Boolean)"
                    ),
                ));
                continue;
            }
        };
        let variability = v.attrs.get("variability").map(String::as_str);
        let tunable = match variability {
            Some("tunable") => true,
            // FMI 2.0 and 3.0: a parameter's variability is fixed or tunable; fixed by default.
            Some("fixed") | None => false,
            Some(other) => {
                out.skipped.push((name, format!("variability {other}")));
                continue;
            }
        };
        let several_starts = v
            .attrs
            .get("start")
            .is_some_and(|s| s.split_whitespace().count() > 1);
        if fmi3 && (v.array || several_starts) {
            // Arrays (several start values) are not one parameter.
            out.skipped.push((name, "an array variable".into()));
            continue;
        }
        let Some(vr) = v
            .attrs
            .get("valueReference")
            .and_then(|s| s.trim().parse::<u32>().ok())
        else {
            out.skipped.push((name, "no valueReference".into()));
            continue;
        };
        let td = v
            .type_attrs
            .get("declaredType")
            .and_then(|t| types.get(t))
            .cloned()
            .unwrap_or_default();
        let (start, min, max, unit) = match kind {
            ParamKind::Bool => (bool_num(v.type_attrs.get("start")), None, None, None),
            _ => (
                num(v.type_attrs.get("start")),
                num(v.type_attrs.get("min")).or(td.min),
                num(v.type_attrs.get("max")).or(td.max),
                v.type_attrs.get("unit").cloned().or(td.unit),
            ),
        };
        out.params.push(FmuParam {
            name,
            vr,
            kind,
            tunable,
            start,
            min,
            max,
            unit: unit.unwrap_or_default(),
            description: v.attrs.get("description").cloned().unwrap_or_default(),
        });
    }
    Ok(out)
}

/// The online name of FMU variable `variable`: `fmu.` and the name with every character
/// outside `[A-Za-z0-9_.]` replaced by `_`; a name already in `taken` gets `_2`, `_3`, ...
/// (first come, in modelDescription order). Deterministic; both hosts (target-rt's
/// controller FMU, plant-emulator's plant FMU) name by it.
pub fn online_name(variable: &str, taken: &[String]) -> String {
    let mut base = String::from("fmu.");
    base.extend(variable.chars().map(|c| {
        if c.is_ascii_alphanumeric() || c == '_' || c == '.' {
            c
        } else {
            '_'
        }
    }));
    if base == "fmu." {
        base.push('_');
    }
    let mut name = base.clone();
    let mut n = 2;
    while taken.contains(&name) {
        name = format!("{base}_{n}");
        n += 1;
    }
    name
}

/// [`online_name`] of every parameter, in order.
pub fn online_names(params: &[FmuParam]) -> Vec<String> {
    let mut taken: Vec<String> = Vec::with_capacity(params.len());
    for p in params {
        let n = online_name(&p.name, &taken);
        taken.push(n);
    }
    taken
}

/// One FMU parameter as a parameter schema needs it: [`FmuParam`] in rig-params' types
/// (what [`param_spec`] turns into the online parameter).
#[derive(Debug, Clone, PartialEq)]
pub struct FmuVar {
    /// The FMU's variable name.
    pub variable: String,
    /// Its value reference.
    pub vr: u32,
    /// `F64` (Real / Float64), `I64` (Integer / Int32) or `Bool`.
    pub ty: ParamType,
    /// `variability="tunable"`: set between steps while running; else fixed (only at start).
    pub tunable: bool,
    /// Start value (a bool as 0 / 1).
    pub start: f64,
    /// Lower bound from the model description.
    pub min: Option<f64>,
    /// Upper bound.
    pub max: Option<f64>,
    /// Unit.
    pub unit: String,
    /// Description.
    pub description: String,
}

impl From<&FmuParam> for FmuVar {
    fn from(p: &FmuParam) -> Self {
        FmuVar {
            variable: p.name.clone(),
            vr: p.vr,
            ty: match p.kind {
                ParamKind::Float => ParamType::F64,
                ParamKind::Int => ParamType::I64,
                ParamKind::Bool => ParamType::Bool,
            },
            tunable: p.tunable,
            start: p.start.unwrap_or(0.0),
            min: p.min,
            max: p.max,
            unit: p.unit.clone(),
            description: p.description.clone(),
        }
    }
}

/// Which FMU a parameter belongs to: the word its description names it by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmuRole {
    /// plant-emulator's `--plant-fmu`.
    Plant,
    /// target-rt's `--controller-fmu`.
    Controller,
}

impl FmuRole {
    fn word(self) -> &'static str {
        match self {
            FmuRole::Plant => "plant",
            FmuRole::Controller => "controller",
        }
    }
}

/// The schema entry of FMU parameter `var`, online as `name` ([`online_name`]): the FMU's
/// unit, bounds (an integer's clamped to what fmi*SetInt* carries, widened to hold the
/// start), start as default and description; writable while running if tunable. Not
/// RT-safe (leaks the strings: once per parameter and process).
pub fn param_spec(var: &FmuVar, name: &str, role: FmuRole) -> ParamSpec {
    let ty = var.ty;
    let (mut min, mut max) = (var.min, var.max);
    if ty == ParamType::I64 {
        min = Some(min.map_or(f64::from(i32::MIN), |m| m.max(f64::from(i32::MIN))));
        max = Some(max.map_or(f64::from(i32::MAX), |m| m.min(f64::from(i32::MAX))));
    }
    if ty == ParamType::Bool {
        (min, max) = (None, None);
    }
    // A start outside the FMU's own bounds would make the schema refuse its default.
    let start = var.start;
    min = min.map(|m| m.min(start));
    max = max.map(|m| m.max(start));
    let default = match ty {
        ParamType::I64 => ParamValue::I64(start as i64),
        ParamType::Bool => ParamValue::Bool(start != 0.0),
        _ => ParamValue::F64(start),
    };
    let kind = if var.tunable {
        "tunable"
    } else {
        "fixed: set at start with --set"
    };
    let role = role.word();
    let description = if var.description.is_empty() {
        let mut d = format!("{role} FMU parameter {:?} ({kind})", var.variable);
        // Capitalized: the sentence starts with the role.
        if let Some(first) = d.get_mut(0..1) {
            first.make_ascii_uppercase();
        }
        d
    } else {
        format!(
            "{} ({role} FMU parameter {:?}, {kind})",
            var.description, var.variable
        )
    };
    ParamSpec {
        name: String::leak(name.to_owned()),
        ty,
        unit: String::leak(var.unit.clone()),
        min,
        max,
        default,
        description: String::leak(description),
        writable_while_running: var.tunable,
    }
}

/// The parameters of the FMU at `path` (its modelDescription.xml read from the archive;
/// nothing is unpacked, loaded or instantiated). Not RT-safe.
#[cfg(feature = "host")]
pub fn read_parameters(path: &Path) -> Result<FmuParams, FmuHostError> {
    use std::io::Read as _;
    let io = |source: std::io::Error| FmuHostError::Io {
        path: path.display().to_string(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut zip = zip::ZipArchive::new(file)
        .map_err(|e| FmuHostError::Import(format!("{}: {e}", path.display())))?;
    let mut md = zip.by_name("modelDescription.xml").map_err(|e| {
        FmuHostError::Import(format!("{}: modelDescription.xml: {e}", path.display()))
    })?;
    let mut xml = String::new();
    md.read_to_string(&mut xml).map_err(io)?;
    parse_parameters(&xml)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn online_names_follow_target_rts_rule() {
        let mut taken = Vec::new();
        let mut next = |v: &str| {
            let n = online_name(v, &taken);
            taken.push(n.clone());
            n
        };
        // The cases of target-rt's registry test: both hosts name alike.
        assert_eq!(next("Kp"), "fmu.Kp");
        assert_eq!(next("pid.k"), "fmu.pid.k");
        assert_eq!(next("gain[1]"), "fmu.gain_1_");
        assert_eq!(next("my gain"), "fmu.my_gain");
        assert_eq!(next("my-gain"), "fmu.my_gain_2");
        assert_eq!(next("my?gain"), "fmu.my_gain_3");
        assert_eq!(next("Kµ"), "fmu.K_");
        assert_eq!(next(""), "fmu._");
    }

    #[test]
    fn param_specs_keep_the_start_inside_the_range() {
        let v = FmuVar {
            variable: "n".into(),
            vr: 3,
            ty: ParamType::I64,
            tunable: false,
            start: 7.0,
            min: Some(10.0),
            max: None,
            unit: String::new(),
            description: String::new(),
        };
        let s = param_spec(&v, "fmu.n", FmuRole::Controller);
        assert_eq!(s.name, "fmu.n");
        assert_eq!((s.min, s.max), (Some(7.0), Some(f64::from(i32::MAX))));
        assert_eq!(s.default, ParamValue::I64(7));
        assert!(!s.writable_while_running);
        assert_eq!(
            s.description,
            "Controller FMU parameter \"n\" (fixed: set at start with --set)"
        );
        let b = FmuVar {
            variable: "on".into(),
            ty: ParamType::Bool,
            tunable: true,
            start: 1.0,
            min: Some(0.0),
            max: Some(1.0),
            description: "enable".into(),
            ..v
        };
        let s = param_spec(&b, "fmu.on", FmuRole::Plant);
        assert_eq!((s.min, s.max), (None, None));
        assert_eq!(s.default, ParamValue::Bool(true));
        assert!(s.writable_while_running);
        assert_eq!(
            s.description,
            "enable (plant FMU parameter \"on\", tunable)"
        );
    }

    #[test]
    fn fmi3_parameters_with_declared_types() {
        let xml = r#"<?xml version="1.0"?>
<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="t">
  <UnitDefinitions><Unit name="N.m"/></UnitDefinitions>
  <TypeDefinitions>
    <Float64Type name="Torque" unit="N.m" min="-5" max="5"/>
    <Int32Type name="Percent" min="0" max="200"/>
  </TypeDefinitions>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent"/>
    <Float64 name="k" valueReference="1" causality="parameter" variability="tunable" declaredType="Torque" start="1.5" description="a &amp; b"/>
    <Float64 name="lim" valueReference="2" causality="parameter" variability="fixed" start="3" min="0" max="9" unit="N.m"/>
    <Int32 name="pct" valueReference="3" causality="parameter" variability="tunable" declaredType="Percent" start="100"/>
    <Boolean name="on" valueReference="4" causality="parameter" variability="tunable" start="true"/>
    <String name="s" valueReference="5" causality="parameter" variability="fixed"><Start value="x"/></String>
    <Float64 name="u" valueReference="6" causality="input" start="0"/>
  </ModelVariables>
</fmiModelDescription>"#;
        let p = parse_parameters(xml).unwrap();
        let names: Vec<&str> = p.params.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["k", "lim", "pct", "on"]);
        let k = &p.params[0];
        assert_eq!(
            (
                k.vr,
                k.kind,
                k.tunable,
                k.start,
                k.min,
                k.max,
                k.unit.as_str()
            ),
            (
                1,
                ParamKind::Float,
                true,
                Some(1.5),
                Some(-5.0),
                Some(5.0),
                "N.m"
            )
        );
        assert_eq!(k.description, "a & b");
        let lim = &p.params[1];
        assert_eq!(
            (lim.tunable, lim.min, lim.max),
            (false, Some(0.0), Some(9.0))
        );
        assert_eq!(
            (p.params[2].kind, p.params[2].min, p.params[2].max),
            (ParamKind::Int, Some(0.0), Some(200.0))
        );
        assert_eq!(
            (p.params[3].kind, p.params[3].start),
            (ParamKind::Bool, Some(1.0))
        );
        assert_eq!(p.skipped.len(), 1, "{:?}", p.skipped);
        assert_eq!(p.skipped[0].0, "s");
    }

    #[test]
    fn fmi2_parameters_with_attributes_and_simple_types() {
        let xml = r#"<?xml version="1.0"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="g">
  <TypeDefinitions>
    <SimpleType name="Stiff"><Real unit="N.m/rad" min="0" max="1000"/></SimpleType>
  </TypeDefinitions>
  <ModelVariables>
    <ScalarVariable name="K" valueReference="7" causality="parameter" variability="tunable">
      <Real declaredType="Stiff" start="200"/>
    </ScalarVariable>
    <ScalarVariable name="G" valueReference="8" causality="parameter" variability="fixed" description="gravity">
      <Real start="10.8" unit="N.m" min="0" max="50"/>
    </ScalarVariable>
    <ScalarVariable name="n" valueReference="9" causality="parameter" variability="tunable">
      <Integer start="3"/>
    </ScalarVariable>
    <ScalarVariable name="c" valueReference="10" causality="parameter" variability="constant">
      <Real start="1"/>
    </ScalarVariable>
    <ScalarVariable name="x" valueReference="11" causality="input"><Real start="0"/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>"#;
        let p = parse_parameters(xml).unwrap();
        assert_eq!(p.params.len(), 3, "{p:?}");
        let k = &p.params[0];
        assert_eq!(
            (
                k.name.as_str(),
                k.vr,
                k.tunable,
                k.start,
                k.min,
                k.max,
                k.unit.as_str()
            ),
            (
                "K",
                7,
                true,
                Some(200.0),
                Some(0.0),
                Some(1000.0),
                "N.m/rad"
            )
        );
        let g = &p.params[1];
        assert_eq!(
            (
                g.tunable,
                g.min,
                g.max,
                g.unit.as_str(),
                g.description.as_str()
            ),
            (false, Some(0.0), Some(50.0), "N.m", "gravity")
        );
        assert_eq!(
            (p.params[2].kind, p.params[2].start),
            (ParamKind::Int, Some(3.0))
        );
        assert_eq!(
            p.skipped,
            [("c".to_string(), "variability constant".to_string())]
        );
    }

    #[test]
    fn malformed_xml_is_an_error_not_a_panic() {
        assert!(parse_parameters(
            "<fmiModelDescription fmiVersion=\"3.0\"><ModelVariables><Float64 name="
        )
        .is_err());
        assert_eq!(parse_parameters("").unwrap(), FmuParams::default());
    }
}
