//! Quirk profiles of EDS nodes (`plant-emulator --node ID=FILE.eds,profile=QUIRKS.json`): the
//! vendor behaviours in bring-up and in the CiA 402 state machine that a master meets on real
//! drives, as a JSON file (format in docs/canopen.md, "Quirk profiles"). Parsing is not
//! RT-safe; the parsed [`Quirks`] are plain data the node and axis read in their cycle.

use serde::{Deserialize, Deserializer};

/// Why a quirk profile could not be used.
#[derive(Debug, thiserror::Error)]
pub enum QuirksError {
    /// The file could not be read.
    #[error("reading {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        error: std::io::Error,
    },
    /// Not valid JSON, an unknown field, a wrong type (serde's message names the field).
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error.
        column: usize,
        /// What is wrong (serde's message).
        message: String,
    },
    /// Valid JSON, but a value no node can use.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        #[source]
        reason: InvalidQuirk,
    },
}

/// A value of a well-formed profile that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum InvalidQuirk {
    /// More objects in a list than a node tracks.
    #[error("{field}: at most {max} entries")]
    TooMany {
        /// The list.
        field: &'static str,
        /// Its limit.
        max: usize,
    },
    /// An STO bit beyond the object's 32 bits.
    #[error("sto.bit: {0} is not 0..=31")]
    StoBit(u8),
    /// A delay that is negative or not finite.
    #[error("{0}: must be a finite number of ms >= 0")]
    Delay(&'static str),
}

/// Most entries of `required_before_enable` (tracked in a bit mask).
pub const MAX_REQUIRED: usize = 32;

/// An object of the node's dictionary: `{"index": "0x2100", "sub": 0}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectRef {
    /// Index (number or `"0x..."` string).
    #[serde(deserialize_with = "de_u16")]
    pub index: u16,
    /// Sub-index (default 0).
    #[serde(default, deserialize_with = "de_u8")]
    pub sub: u8,
}

/// An object that must hold `value` before the drive leaves SWITCH ON DISABLED.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectValue {
    /// Index.
    #[serde(deserialize_with = "de_u16")]
    pub index: u16,
    /// Sub-index (default 0).
    #[serde(default, deserialize_with = "de_u8")]
    pub sub: u8,
    /// The value (compared as an integer of the entry's type).
    #[serde(deserialize_with = "de_i64")]
    pub value: i64,
}

/// A safe-torque-off input: a bit of an object (a manufacturer input object, or 0x60FD).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sto {
    /// The object holding the input.
    #[serde(deserialize_with = "de_u16")]
    pub index: u16,
    /// Its sub-index.
    #[serde(default, deserialize_with = "de_u8")]
    pub sub: u8,
    /// The bit (0..=31); set = STO input high = torque allowed.
    #[serde(default, deserialize_with = "de_u8")]
    pub bit: u8,
    /// EMCY / 0x603F code while the input is low (enable refused, or a fault if it drops
    /// while enabled).
    #[serde(deserialize_with = "de_u16")]
    pub emcy_code: u16,
}

/// What a controlword that comes before `transition_delay_ms` has passed does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EarlyCommand {
    /// Applied once the delay has passed (the drive is busy, the command waits).
    #[default]
    Defer,
    /// Dropped: the master has to send it again (a changed controlword) after the delay.
    Ignore,
}

/// A quirk profile. Every field is optional; an absent one is the well-behaved drive.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quirks {
    /// Free text (the vendor, the firmware the quirks were seen on).
    #[serde(default)]
    pub description: String,
    /// The node is silent (no boot-up, no answer) for this long after power-on / reset.
    #[serde(default)]
    pub boot_delay_ms: f64,
    /// The node answers SDOs at once, but its boot-up message comes this much later.
    #[serde(default)]
    pub late_boot_up_ms: f64,
    /// Every SDO response is sent this much after the request.
    #[serde(default)]
    pub sdo_response_delay_ms: f64,
    /// Objects that must be written (SDO download, any value) after each boot before the
    /// drive leaves SWITCH ON DISABLED.
    #[serde(default)]
    pub required_before_enable: Vec<ObjectRef>,
    /// Objects that must hold a value before the drive leaves SWITCH ON DISABLED.
    #[serde(default)]
    pub switch_on_disabled_until: Vec<ObjectValue>,
    /// EMCY code sent once per refused enable attempt (a gate above closed); none if absent.
    #[serde(default, deserialize_with = "de_opt_u16")]
    pub enable_refused_emcy: Option<u16>,
    /// 0x6060 written while controlword bit 8 (halt) is set is refused (SDO abort
    /// 0x08000022); an RPDO-mapped 0x6060 is ignored.
    #[serde(default)]
    pub halt_blocks_mode_change: bool,
    /// The STO input.
    #[serde(default)]
    pub sto: Option<Sto>,
    /// Code of a following error (CiA 402: 0x8611).
    #[serde(default, deserialize_with = "de_opt_u16")]
    pub following_error_emcy: Option<u16>,
    /// Least time between two state transitions of the power state machine.
    #[serde(default)]
    pub transition_delay_ms: f64,
    /// What a command before the delay does.
    #[serde(default)]
    pub early_command: EarlyCommand,
    /// Profile position takes no set-point (bit 12 stays clear) before a homing succeeded.
    #[serde(default)]
    pub homing_required_for_pp: bool,
}

impl Quirks {
    /// Reads and checks a profile. Not RT-safe.
    pub fn from_file(path: &std::path::Path) -> Result<Self, QuirksError> {
        let label = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| QuirksError::Io {
            path: label.clone(),
            error,
        })?;
        Self::from_json(&text, &label)
    }

    /// Parses and checks a profile; `label` names it in errors. Not RT-safe.
    pub fn from_json(text: &str, label: &str) -> Result<Self, QuirksError> {
        let q: Quirks = serde_json::from_str(text).map_err(|e| QuirksError::Parse {
            path: label.to_owned(),
            line: e.line(),
            column: e.column(),
            // serde_json appends " at line L column C": already in the prefix.
            message: {
                let m = e.to_string();
                let suffix = format!(" at line {} column {}", e.line(), e.column());
                m.strip_suffix(&suffix)
                    .map_or_else(|| m.clone(), str::to_owned)
            },
        })?;
        q.check().map_err(|reason| QuirksError::Invalid {
            path: label.to_owned(),
            reason,
        })?;
        Ok(q)
    }

    fn check(&self) -> Result<(), InvalidQuirk> {
        if self.required_before_enable.len() > MAX_REQUIRED {
            return Err(InvalidQuirk::TooMany {
                field: "required_before_enable",
                max: MAX_REQUIRED,
            });
        }
        if let Some(s) = self.sto.filter(|s| s.bit > 31) {
            return Err(InvalidQuirk::StoBit(s.bit));
        }
        for (name, v) in [
            ("boot_delay_ms", self.boot_delay_ms),
            ("late_boot_up_ms", self.late_boot_up_ms),
            ("sdo_response_delay_ms", self.sdo_response_delay_ms),
            ("transition_delay_ms", self.transition_delay_ms),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(InvalidQuirk::Delay(name));
            }
        }
        Ok(())
    }
}

/// A delay in ms as µs (checked finite and >= 0 at parse time).
pub fn ms_to_us(ms: f64) -> u64 {
    (ms.max(0.0) * 1000.0) as u64
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Num {
    Int(i64),
    Text(String),
}

fn parse_num(n: Num) -> Result<i64, String> {
    match n {
        Num::Int(v) => Ok(v),
        Num::Text(t) => {
            let t = t.trim();
            let (neg, t) = match t.strip_prefix('-') {
                Some(r) => (true, r),
                None => (false, t),
            };
            let v = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
                Some(h) => i64::from_str_radix(&h.replace('_', ""), 16),
                None => t.replace('_', "").parse(),
            }
            .map_err(|_| format!("{t:?} is not a number (decimal or \"0x..\")"))?;
            Ok(if neg { -v } else { v })
        }
    }
}

fn de_i64<'de, D: Deserializer<'de>>(d: D) -> Result<i64, D::Error> {
    parse_num(Num::deserialize(d)?).map_err(serde::de::Error::custom)
}

fn de_u16<'de, D: Deserializer<'de>>(d: D) -> Result<u16, D::Error> {
    let v = de_i64(d)?;
    u16::try_from(v).map_err(|_| serde::de::Error::custom(format!("{v} is not 0..=0xFFFF")))
}

fn de_u8<'de, D: Deserializer<'de>>(d: D) -> Result<u8, D::Error> {
    let v = de_i64(d)?;
    u8::try_from(v).map_err(|_| serde::de::Error::custom(format!("{v} is not 0..=255")))
}

fn de_opt_u16<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u16>, D::Error> {
    de_u16(d).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_profile_parses() {
        let q = Quirks::from_json(
            r#"{
              "description": "x",
              "boot_delay_ms": 1500,
              "sdo_response_delay_ms": 5.5,
              "required_before_enable": [{"index": "0x3000", "sub": 1}, {"index": 24720}],
              "switch_on_disabled_until": [{"index": "0x2200", "value": "0x1"}],
              "enable_refused_emcy": "0xFF01",
              "halt_blocks_mode_change": true,
              "sto": {"index": "0x2210", "bit": 3, "emcy_code": "0x5441"},
              "following_error_emcy": "0x8611",
              "transition_delay_ms": 20,
              "early_command": "ignore",
              "homing_required_for_pp": true
            }"#,
            "q.json",
        )
        .expect("parses");
        assert_eq!(q.boot_delay_ms, 1500.0);
        assert_eq!(
            q.required_before_enable,
            [
                ObjectRef {
                    index: 0x3000,
                    sub: 1
                },
                ObjectRef {
                    index: 0x6090,
                    sub: 0
                }
            ]
        );
        assert_eq!(q.switch_on_disabled_until[0].value, 1);
        assert_eq!(q.enable_refused_emcy, Some(0xFF01));
        assert_eq!(q.sto.map(|s| (s.index, s.bit)), Some((0x2210, 3)));
        assert_eq!(q.early_command, EarlyCommand::Ignore);
        assert_eq!(
            Quirks::from_json("{}", "e").expect("empty"),
            Quirks::default()
        );
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let e = Quirks::from_json("{\n  \"boot_delay_ms\": 1,\n  \"bogus\": 2\n}", "q.json")
            .expect_err("unknown field")
            .to_string();
        assert!(e.starts_with("q.json:3:"), "{e}");
        assert!(e.contains("unknown field `bogus`"), "{e}");
        assert!(!e.contains("at line"), "the position once: {e}");
        let e = Quirks::from_json("{\"sto\": {\"index\": \"0x2000\", \"pin\": 1}}", "q.json")
            .expect_err("unknown nested field")
            .to_string();
        assert!(e.contains("unknown field `pin`"), "{e}");
        let e = Quirks::from_json(
            "{\"required_before_enable\": [{\"index\": \"0x1FFFF\"}]}",
            "f",
        )
        .expect_err("index range")
        .to_string();
        assert!(e.contains("not 0..=0xFFFF"), "{e}");
        let e = Quirks::from_json(
            "{\"sto\": {\"index\": 1, \"bit\": 40, \"emcy_code\": 1}}",
            "f",
        )
        .expect_err("bit")
        .to_string();
        assert!(e.contains("sto.bit"), "{e}");
        let e = Quirks::from_json("{\"boot_delay_ms\": -1}", "f")
            .expect_err("negative")
            .to_string();
        assert!(e.contains("boot_delay_ms"), "{e}");
        assert!(Quirks::from_json("[1,", "f").is_err());
    }

    #[test]
    fn shipped_profiles_parse() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("quirks");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).expect("quirks dir") {
            let p = e.expect("entry").path();
            if p.extension().is_some_and(|x| x == "json") {
                Quirks::from_file(&p).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 3, "{n} profiles in {}", dir.display());
    }
}
