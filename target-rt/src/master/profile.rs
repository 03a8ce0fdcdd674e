//! The drive profile file (JSON, `--drive-profile FILE`): what target-rt maps and which
//! scaling it assumes where a drive or sensor lacks an optional object. Every field is
//! optional; docs/canopen.md lists them with their defaults.

use super::pdo::{MapEntry, MapError, PdoMap, DEFAULT_DRIVE_RPDO1, DEFAULT_DRIVE_TPDO1};
use serde::Deserialize;

/// How the drives are set up (one profile for every drive of the rig): the file's `drive`
/// object, one key per field (JSON mappings as `"IIII:SS:BITS"` strings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveProfile {
    /// 0x1000's low 16 bits (the device profile) a drive must report (402 = 0x0192).
    pub device_profile: u16,
    /// TPDO1 mapping written to 0x1A00 (statusword and 0x6064 or 0x6063 required).
    pub tpdo1: PdoMap,
    /// RPDO1 mapping written to 0x1600 (controlword required).
    pub rpdo1: PdoMap,
    /// false: do not write the mappings; read 0x1A00 / 0x1600 back and decode by them.
    pub write_pdos: bool,
    /// Used when the drive has no 0x6075 (mA).
    pub rated_current_ma: Option<u32>,
    /// Used when the drive has no 0x6076 (mN·m).
    pub rated_torque_mnm: Option<u32>,
    /// Used when the drive has no 0x608F (increments per `motor_revolutions`).
    pub encoder_increments: Option<u32>,
    /// Used with `encoder_increments` when the drive has no 0x608F: the motor revolutions
    /// those increments span (0x608F:2).
    pub motor_revolutions: Option<u32>,
    /// Overrides the factor group: position units (0x6064) per motor revolution.
    pub position_units_per_motor_rev: Option<f64>,
    /// The identity (0x1018) each listed node must report before it is configured (the
    /// file's `identity` object, keyed by node id; drives and the sensor alike).
    pub identities: [Option<ExpectedIdentity>; MAX_IDENTITIES],
}

/// Most nodes a profile file can give an expected identity for.
pub const MAX_IDENTITIES: usize = 8;

/// What one node must report in 0x1018 (CiA 302-style boot check).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExpectedIdentity {
    /// The node id.
    pub node: u8,
    /// 0x1018 sub 1..4: vendor-ID, product code, revision number, serial number; `None` =
    /// not checked.
    pub subs: [Option<u32>; 4],
    /// Where the expectation comes from (named in a refusal).
    pub source: IdentitySource,
}

/// Where an expected identity comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IdentitySource {
    /// The profile file's `identity` object.
    #[default]
    ProfileFile,
    /// `--expect-identity`.
    Cli,
    /// 0x1018's `ParameterValue`s in the node's DCF (`--dcf`).
    Dcf,
}

impl DriveProfile {
    /// Sets (or replaces) the identity node `node` must report; false when every slot is
    /// taken by other nodes.
    pub fn set_identity(&mut self, id: ExpectedIdentity) -> bool {
        let slot = self
            .identities
            .iter_mut()
            .find(|s| s.is_some_and(|i| i.node == id.node));
        if let Some(s) = slot {
            *s = Some(id);
            return true;
        }
        match self.identities.iter_mut().find(|s| s.is_none()) {
            Some(s) => {
                *s = Some(id);
                true
            }
            None => false,
        }
    }
}

impl DriveProfile {
    /// The identity node `node` must report, if the file gives one.
    pub fn identity(&self, node: u8) -> Option<&ExpectedIdentity> {
        self.identities.iter().flatten().find(|i| i.node == node)
    }
}

impl Default for DriveProfile {
    fn default() -> Self {
        Self {
            device_profile: rig_profile::objects::PROFILE_CIA402,
            tpdo1: PdoMap::new(&DEFAULT_DRIVE_TPDO1).unwrap_or_default(),
            rpdo1: PdoMap::new(&DEFAULT_DRIVE_RPDO1).unwrap_or_default(),
            write_pdos: true,
            rated_current_ma: None,
            rated_torque_mnm: None,
            encoder_increments: None,
            motor_revolutions: None,
            position_units_per_motor_rev: None,
            identities: [None; MAX_IDENTITIES],
        }
    }
}

/// How the force sensor is set up: the file's `sensor` object, one key per field.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorProfile {
    /// TPDO1 mapping to write; `None`: read 0x1A00 back and decode by it.
    pub tpdo1: Option<PdoMap>,
    /// Newton per raw unit of each channel (Fx, Fy, Fz); `None`: from 0x6131 / 0x6132 (CiA
    /// 404) or plant-emulator's 0x2100 (mN).
    pub newton_per_unit: Option<[f64; 3]>,
}

/// Why a profile file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// The text is not JSON, or has an unknown key or a value of the wrong type.
    #[error("not valid profile JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A mapping entry string that does not parse.
    #[error(
        "{what}: mapping entry {entry:?} is not IIII:SS:BITS (hex index, hex sub, decimal bits)"
    )]
    Entry {
        /// The mapping's key, e.g. `drive.tpdo1`.
        what: &'static str,
        /// The entry as written in the file.
        entry: String,
    },
    /// A mapping that parses but cannot be used (too long, a required object missing ...).
    #[error("{what}: {source}")]
    Map {
        /// The mapping's key, e.g. `drive.tpdo1`.
        what: &'static str,
        /// What is wrong with it.
        source: MapError,
    },
    /// A value out of range, the message naming its key.
    #[error("{0}")]
    Value(String),
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    drive: RawDrive,
    #[serde(default)]
    sensor: RawSensor,
    #[serde(default)]
    identity: std::collections::BTreeMap<String, RawIdentity>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawIdentity {
    vendor_id: Option<RawU32>,
    product_code: Option<RawU32>,
    revision_number: Option<RawU32>,
    serial_number: Option<RawU32>,
}

/// A number, or a string with one in hex (`0x...`) or decimal (EDS style).
#[derive(Deserialize)]
#[serde(untagged)]
enum RawU32 {
    Num(u32),
    Text(String),
}

impl RawU32 {
    fn value(&self, what: &str) -> Result<u32, ProfileError> {
        match self {
            RawU32::Num(v) => Ok(*v),
            RawU32::Text(t) => {
                let t = t.trim();
                let v = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
                    Some(h) => u32::from_str_radix(h, 16).ok(),
                    None => t.parse().ok(),
                };
                v.ok_or_else(|| {
                    ProfileError::Value(format!("{what}: {t:?} is not a 32-bit number"))
                })
            }
        }
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawDrive {
    device_profile: Option<u16>,
    tpdo1: Option<Vec<String>>,
    rpdo1: Option<Vec<String>>,
    write_pdos: Option<bool>,
    rated_current_ma: Option<u32>,
    rated_torque_mnm: Option<u32>,
    encoder_increments: Option<u32>,
    motor_revolutions: Option<u32>,
    position_units_per_motor_rev: Option<f64>,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawSensor {
    tpdo1: Option<Vec<String>>,
    newton_per_unit: Option<Vec<f64>>,
}

fn parse_map(what: &'static str, entries: &[String]) -> Result<PdoMap, ProfileError> {
    let mut v = Vec::with_capacity(entries.len());
    for e in entries {
        v.push(MapEntry::parse(e).ok_or_else(|| ProfileError::Entry {
            what,
            entry: e.clone(),
        })?);
    }
    PdoMap::new(&v).map_err(|source| ProfileError::Map { what, source })
}

/// Parses a profile file's text.
pub fn parse(text: &str) -> Result<(DriveProfile, SensorProfile), ProfileError> {
    let raw: RawFile = serde_json::from_str(text)?;
    let mut d = DriveProfile::default();
    if let Some(p) = raw.drive.device_profile {
        d.device_profile = p;
    }
    if let Some(t) = &raw.drive.tpdo1 {
        d.tpdo1 = parse_map("drive.tpdo1", t)?;
    }
    if let Some(r) = &raw.drive.rpdo1 {
        d.rpdo1 = parse_map("drive.rpdo1", r)?;
    }
    // Checked now, not at bring-up.
    super::pdo::DriveTpdoLayout::from_map(&d.tpdo1).map_err(|source| ProfileError::Map {
        what: "drive.tpdo1",
        source,
    })?;
    super::pdo::DriveRpdoLayout::from_map(&d.rpdo1).map_err(|source| ProfileError::Map {
        what: "drive.rpdo1",
        source,
    })?;
    d.write_pdos = raw.drive.write_pdos.unwrap_or(true);
    d.rated_current_ma = raw.drive.rated_current_ma;
    d.rated_torque_mnm = raw.drive.rated_torque_mnm;
    d.encoder_increments = raw.drive.encoder_increments;
    d.motor_revolutions = raw.drive.motor_revolutions;
    d.position_units_per_motor_rev = raw.drive.position_units_per_motor_rev;
    for (name, v) in [
        ("drive.rated_current_ma", d.rated_current_ma),
        ("drive.rated_torque_mnm", d.rated_torque_mnm),
        ("drive.encoder_increments", d.encoder_increments),
        ("drive.motor_revolutions", d.motor_revolutions),
    ] {
        if v == Some(0) {
            return Err(ProfileError::Value(format!("{name} must be > 0")));
        }
    }
    if let Some(u) = d.position_units_per_motor_rev {
        if !(u.is_finite() && u > 0.0) {
            return Err(ProfileError::Value(
                "drive.position_units_per_motor_rev must be > 0".into(),
            ));
        }
    }
    if raw.identity.len() > MAX_IDENTITIES {
        return Err(ProfileError::Value(format!(
            "identity: at most {MAX_IDENTITIES} nodes"
        )));
    }
    for (slot, (key, id)) in d.identities.iter_mut().zip(&raw.identity) {
        let node = key
            .parse::<u8>()
            .ok()
            .filter(|n| (1..=127).contains(n))
            .ok_or_else(|| {
                ProfileError::Value(format!("identity: key {key:?} is not a node id 1..127"))
            })?;
        let mut subs = [None; 4];
        for (k, (name, v)) in [
            ("vendor_id", &id.vendor_id),
            ("product_code", &id.product_code),
            ("revision_number", &id.revision_number),
            ("serial_number", &id.serial_number),
        ]
        .into_iter()
        .enumerate()
        {
            if let Some(v) = v {
                subs[k] = Some(v.value(&format!("identity.{key}.{name}"))?);
            }
        }
        *slot = Some(ExpectedIdentity {
            node,
            subs,
            source: IdentitySource::ProfileFile,
        });
    }
    let mut s = SensorProfile::default();
    if let Some(t) = &raw.sensor.tpdo1 {
        let m = parse_map("sensor.tpdo1", t)?;
        super::pdo::SensorTpdoLayout::from_map(&m).map_err(|source| ProfileError::Map {
            what: "sensor.tpdo1",
            source,
        })?;
        s.tpdo1 = Some(m);
    }
    if let Some(n) = &raw.sensor.newton_per_unit {
        if n.is_empty() || n.len() > 3 || n.iter().any(|x| !x.is_finite() || *x == 0.0) {
            return Err(ProfileError::Value(
                "sensor.newton_per_unit: 1 to 3 finite, non-zero numbers".into(),
            ));
        }
        let mut a = [n[0]; 3];
        a[..n.len()].copy_from_slice(n);
        s.newton_per_unit = Some(a);
    }
    Ok((d, s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_the_default() {
        let (d, s) = parse("{}").unwrap();
        assert_eq!(d, DriveProfile::default());
        assert_eq!(s, SensorProfile::default());
    }

    #[test]
    fn a_full_file_parses_and_bad_ones_are_named() {
        let (d, s) = parse(
            r#"{"drive": {"tpdo1": ["6041:00:16", "6063:00:32"], "rated_torque_mnm": 250,
                "write_pdos": true},
               "sensor": {"tpdo1": ["7130:01:16", "7130:02:16"], "newton_per_unit": [0.1, 0.1]}}"#,
        )
        .unwrap();
        assert_eq!(d.tpdo1.byte_len(), 6);
        assert_eq!(d.rated_torque_mnm, Some(250));
        assert_eq!(s.tpdo1.unwrap().byte_len(), 4);
        assert_eq!(s.newton_per_unit, Some([0.1, 0.1, 0.1]));
        let e = parse(r#"{"drive": {"tpdo1": ["6064:00:32"]}}"#).unwrap_err();
        assert!(e.to_string().contains("statusword 0x6041"), "{e}");
        let e = parse(r#"{"drive": {"rpdo1": ["6040:00:16", "2000:00:16"]}}"#).unwrap_err();
        assert!(e.to_string().contains("0x2000"), "{e}");
        let e = parse(r#"{"drive": {"tpdo1": ["6041:00"]}}"#).unwrap_err();
        assert!(e.to_string().contains("6041:00"), "{e}");
        assert!(parse(r#"{"drive": {"typo": 1}}"#).is_err());
    }

    #[test]
    fn identities_parse_by_node_in_hex_or_decimal() {
        let (d, _) = parse(
            r#"{"identity": {"32": {"vendor_id": "0x000000FB", "product_code": 5,
                "revision_number": "65536"}, "1": {"serial_number": "0XAB"}}}"#,
        )
        .unwrap();
        assert_eq!(
            d.identity(32).map(|i| i.subs),
            Some([Some(0xFB), Some(5), Some(65_536), None])
        );
        assert_eq!(
            d.identity(1).map(|i| i.subs),
            Some([None, None, None, Some(0xAB)])
        );
        assert_eq!(d.identity(2), None);
        let e = parse(r#"{"identity": {"200": {"vendor_id": 1}}}"#).unwrap_err();
        assert!(e.to_string().contains("\"200\""), "{e}");
        let e = parse(r#"{"identity": {"3": {"vendor_id": "0xZZ"}}}"#).unwrap_err();
        assert!(e.to_string().contains("identity.3.vendor_id"), "{e}");
        assert!(parse(r#"{"identity": {"3": {"vendor": 1}}}"#).is_err());
    }
}
