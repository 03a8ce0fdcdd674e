//! A CiA 306 EDS (electronic data sheet) writer, readable by python `canopen`'s EDS import.
//!
//! [`write_eds`] writes one dictionary with its values as they are (a node's concrete EDS; with
//! [`EdsInfo::commissioning`] set it carries a `[DeviceComissioning]` section naming the node,
//! DCF style). [`write_eds_node_relative`] writes one EDS for several node ids: it compares the
//! dictionaries the same device builds for different node ids and writes every default that
//! moves with the node id (COB-IDs of PDOs, EMCY, SDO, a serial number, ...) as a CiA 306
//! `$NODEID+offset` expression, which a master resolves for the node it adds.

use crate::od::{DataType, EntryInfo, ObjectDictionary, ObjectKind, Value};
use core::fmt::Write as _;

/// `[DeviceComissioning]` of a node-specific EDS/DCF (CiA 306 keeps the spec's spelling).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Commissioning {
    /// `NodeID`.
    pub node_id: u8,
    /// `NodeName`.
    pub node_name: String,
    /// `Baudrate` in kbit/s.
    pub baudrate_kbit: u16,
    /// `NetNumber`.
    pub net_number: u32,
    /// `NetworkName`.
    pub network_name: String,
}

/// Why a node-relative EDS could not be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EdsError {
    /// Fewer than two dictionaries, or two with the same node id: nothing to compare.
    #[error("a node-relative EDS needs dictionaries of at least two distinct node ids")]
    TooFewNodes,
    /// The dictionaries do not hold the same entries (index, subindex, type, access, name).
    #[error("object 0x{index:04X} sub {sub}: not the same entry in every node's dictionary")]
    EntryMismatch {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// A default differs between nodes, but not as `node id + constant`.
    #[error(
        "object 0x{index:04X} sub {sub}: default differs between nodes, but not as $NODEID+constant"
    )]
    NotNodeRelative {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
}

/// How one entry's `DefaultValue` is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum DefaultStyle {
    /// The dictionary's default as it is.
    Concrete,
    /// `$NODEID+offset`.
    NodeRelative(u64),
}

/// File and device information for the EDS header sections.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EdsInfo {
    /// `[FileInfo] FileName`.
    pub file_name: String,
    /// `[FileInfo] FileVersion`.
    pub file_version: u8,
    /// `[FileInfo] FileRevision`.
    pub file_revision: u8,
    /// `[FileInfo] Description`.
    pub description: String,
    /// `[FileInfo] CreatedBy` (and `ModifiedBy`).
    pub created_by: String,
    /// `[FileInfo] CreationDate` (and `ModificationDate`), `MM-DD-YYYY`. The crate reads no
    /// clock, so the caller supplies it.
    pub creation_date: String,
    /// `[FileInfo] CreationTime` (and `ModificationTime`), `hh:mmAM` / `hh:mmPM`.
    pub creation_time: String,
    /// `[DeviceInfo] VendorName`.
    pub vendor_name: String,
    /// `[DeviceInfo] ProductName`.
    pub product_name: String,
    /// `[DeviceInfo] OrderCode`.
    pub order_code: String,
    /// Baud rates in kbit/s the device supports (`BaudRate_N=1`).
    pub baud_rates_kbit: Vec<u16>,
    /// `[DeviceComissioning]` (node id, bit rate): set for one node's file, `None` for a
    /// device EDS.
    pub commissioning: Option<Commissioning>,
}

impl Default for EdsInfo {
    fn default() -> Self {
        EdsInfo {
            file_name: "device.eds".into(),
            file_version: 1,
            file_revision: 0,
            description: String::new(),
            created_by: "rig-canopen".into(),
            creation_date: "01-01-2026".into(),
            creation_time: "12:00AM".into(),
            vendor_name: String::new(),
            product_name: String::new(),
            order_code: String::new(),
            baud_rates_kbit: vec![125, 250, 500, 1000],
            commissioning: None,
        }
    }
}

/// INI values end at the line break: keep every value on one line.
fn clean(s: &str) -> String {
    s.chars()
        .map(|c| if c == '\r' || c == '\n' { ' ' } else { c })
        .collect()
}

/// A ParameterName: one line and no `=` (some EDS parsers split a line at every `=`).
fn clean_name(s: &str) -> String {
    clean(s).replace('=', "-")
}

fn format_value(dt: DataType, bytes: &[u8]) -> String {
    match dt {
        DataType::VisibleString => clean(&String::from_utf8_lossy(bytes)),
        DataType::Domain => bytes.iter().fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02X}");
            s
        }),
        _ => Value::from_le(dt, bytes)
            .map(format_scalar)
            .unwrap_or_default(),
    }
}

fn format_scalar(v: Value) -> String {
    match v {
        Value::Bool(b) => u8::from(b).to_string(),
        Value::U8(x) => format!("0x{x:02X}"),
        Value::U16(x) => format!("0x{x:04X}"),
        Value::U32(x) => format!("0x{x:08X}"),
        Value::U64(x) => format!("0x{x:016X}"),
        Value::I8(x) => x.to_string(),
        Value::I16(x) => x.to_string(),
        Value::I32(x) => x.to_string(),
        Value::I64(x) => x.to_string(),
        Value::F32(x) => x.to_string(),
    }
}

fn write_var(out: &mut String, section: &str, e: &EntryInfo<'_>, default: DefaultStyle) {
    let name = if e.name.is_empty() {
        format!("Object 0x{:04X} sub {}", e.index, e.sub)
    } else {
        clean_name(e.name)
    };
    let _ = writeln!(out, "[{section}]");
    let _ = writeln!(out, "ParameterName={name}");
    let _ = writeln!(out, "ObjectType=0x7");
    let _ = writeln!(out, "DataType=0x{:04X}", e.data_type.code());
    let _ = writeln!(out, "AccessType={}", e.access.eds_name());
    if let Some(lo) = e.low {
        let _ = writeln!(out, "LowLimit={}", format_scalar(lo));
    }
    if let Some(hi) = e.high {
        let _ = writeln!(out, "HighLimit={}", format_scalar(hi));
    }
    match default {
        DefaultStyle::Concrete => {
            let _ = writeln!(out, "DefaultValue={}", format_value(e.data_type, e.default));
        }
        DefaultStyle::NodeRelative(offset) => {
            let _ = writeln!(out, "DefaultValue=$NODEID+0x{offset:X}");
        }
    }
    let _ = writeln!(out, "PDOMapping={}", u8::from(e.pdo_mappable));
    let _ = writeln!(out);
}

fn write_list(out: &mut String, section: &str, indices: &[u16]) {
    let _ = writeln!(out, "[{section}]");
    let _ = writeln!(out, "SupportedObjects={}", indices.len());
    for (k, i) in indices.iter().enumerate() {
        let _ = writeln!(out, "{}=0x{i:04X}", k + 1);
    }
    let _ = writeln!(out);
}

/// Writes the EDS of `od`: `[FileInfo]`, `[DeviceInfo]` (vendor, product and revision
/// numbers from 0x1018 when present, PDO counts from 0x1400../0x1800..), `[DeviceComissioning]`
/// when [`EdsInfo::commissioning`] is set, `[DummyUsage]`, `[Comments]`, the three object lists
/// and one `[XXXX]` / `[XXXXsubN]` section per object and subindex. Default values are the
/// values entries had when inserted, written as they are (for the node `od` was built for).
/// Not RT-safe.
pub fn write_eds(od: &ObjectDictionary, info: &EdsInfo) -> String {
    write_eds_with(od, info, &|_| DefaultStyle::Concrete)
}

/// The unsigned value of an integer default, for comparing defaults across nodes.
fn unsigned_default(e: &EntryInfo<'_>) -> Option<u64> {
    match Value::from_le(e.data_type, e.default)? {
        Value::U8(x) => Some(u64::from(x)),
        Value::U16(x) => Some(u64::from(x)),
        Value::U32(x) => Some(u64::from(x)),
        Value::U64(x) => Some(x),
        _ => None,
    }
}

/// Which entries' defaults move with the node id: for every entry of the first dictionary,
/// `Concrete` when the default is the same in every dictionary, `NodeRelative(offset)` when it
/// is `node + offset` (unsigned integer types) in every one of them.
fn node_relative_defaults(
    ods: &[(u8, &ObjectDictionary)],
) -> Result<std::collections::BTreeMap<(u16, u8), DefaultStyle>, EdsError> {
    let mut nodes: Vec<u8> = ods.iter().map(|(n, _)| *n).collect();
    nodes.sort_unstable();
    nodes.dedup();
    if nodes.len() < 2 || nodes.len() != ods.len() {
        return Err(EdsError::TooFewNodes);
    }
    let (_, first) = ods[0];
    let mut out = std::collections::BTreeMap::new();
    for (_, od) in ods {
        if od.len() != first.len() || od.objects().count() != first.objects().count() {
            // Find an entry one side lacks, to name it.
            let missing = first
                .entries()
                .find(|e| !od.contains(e.index, e.sub))
                .or_else(|| od.entries().find(|e| !first.contains(e.index, e.sub)));
            let (index, sub) = missing.map_or((0, 0), |e| (e.index, e.sub));
            return Err(EdsError::EntryMismatch { index, sub });
        }
    }
    for e in first.entries() {
        let mismatch = EdsError::EntryMismatch {
            index: e.index,
            sub: e.sub,
        };
        let mut same = true;
        let mut offset: Option<u64> =
            unsigned_default(&e).map(|v| v.wrapping_sub(u64::from(ods[0].0)));
        for (node, od) in &ods[1..] {
            let o = od.entry(e.index, e.sub).map_err(|_| mismatch.clone())?;
            if o.data_type != e.data_type || o.access != e.access || o.name != e.name {
                return Err(mismatch);
            }
            same &= o.default == e.default;
            let off = unsigned_default(&o).map(|v| v.wrapping_sub(u64::from(*node)));
            if off != offset {
                offset = None;
            }
        }
        let d = match (same, offset) {
            (true, _) => DefaultStyle::Concrete,
            // Offsets that wrapped (value below the node id) are no `$NODEID+x`.
            (false, Some(off)) if off <= u64::MAX - 0x7F => DefaultStyle::NodeRelative(off),
            _ => {
                return Err(EdsError::NotNodeRelative {
                    index: e.index,
                    sub: e.sub,
                })
            }
        };
        out.insert((e.index, e.sub), d);
    }
    Ok(out)
}

/// Writes one EDS valid for every node id: `ods` are the dictionaries the same device builds
/// for (at least two) different node ids, `(node id, dictionary)`. Every default that is the
/// same in all of them is written as it is; every unsigned default that is `node id + c` in all
/// of them is written as `$NODEID+0xC` (CiA 306), so a master importing the EDS for node n gets
/// the node's COB-IDs (PDO, EMCY, SDO) and any other node-relative default. Everything else is
/// taken from the first dictionary. No `[DeviceComissioning]` is written (it is no one node's
/// file). Errors when the dictionaries differ in their entries, or in a default that does not
/// move with the node id. Not RT-safe.
pub fn write_eds_node_relative(
    ods: &[(u8, &ObjectDictionary)],
    info: &EdsInfo,
) -> Result<String, EdsError> {
    let defaults = node_relative_defaults(ods)?;
    let info = EdsInfo {
        commissioning: None,
        ..info.clone()
    };
    Ok(write_eds_with(ods[0].1, &info, &|e| {
        defaults
            .get(&(e.index, e.sub))
            .copied()
            .unwrap_or(DefaultStyle::Concrete)
    }))
}

fn write_eds_with(
    od: &ObjectDictionary,
    info: &EdsInfo,
    default_of: &dyn Fn(&EntryInfo<'_>) -> DefaultStyle,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "[FileInfo]");
    let _ = writeln!(out, "FileName={}", clean(&info.file_name));
    let _ = writeln!(out, "FileVersion={}", info.file_version);
    let _ = writeln!(out, "FileRevision={}", info.file_revision);
    let _ = writeln!(out, "EDSVersion=4.0");
    let _ = writeln!(out, "Description={}", clean(&info.description));
    for (what, who) in [("Creation", "CreatedBy"), ("Modification", "ModifiedBy")] {
        let _ = writeln!(out, "{what}Time={}", clean(&info.creation_time));
        let _ = writeln!(out, "{what}Date={}", clean(&info.creation_date));
        let _ = writeln!(out, "{who}={}", clean(&info.created_by));
    }
    let _ = writeln!(out);

    let ident = |sub| od.get_u32(0x1018, sub).unwrap_or(0);
    let count = |range: core::ops::RangeInclusive<u16>| {
        od.objects().filter(|o| range.contains(&o.index)).count()
    };
    let _ = writeln!(out, "[DeviceInfo]");
    let _ = writeln!(out, "VendorName={}", clean(&info.vendor_name));
    let _ = writeln!(out, "VendorNumber=0x{:08X}", ident(1));
    let _ = writeln!(out, "ProductName={}", clean(&info.product_name));
    let _ = writeln!(out, "ProductNumber=0x{:08X}", ident(2));
    let _ = writeln!(out, "RevisionNumber=0x{:08X}", ident(3));
    let _ = writeln!(out, "OrderCode={}", clean(&info.order_code));
    for rate in [10u16, 20, 50, 125, 250, 500, 800, 1000] {
        let _ = writeln!(
            out,
            "BaudRate_{rate}={}",
            u8::from(info.baud_rates_kbit.contains(&rate))
        );
    }
    let _ = writeln!(out, "SimpleBootUpMaster=0");
    let _ = writeln!(out, "SimpleBootUpSlave=1");
    let _ = writeln!(out, "Granularity=8");
    let _ = writeln!(out, "DynamicChannelsSupported=0");
    let _ = writeln!(out, "GroupMessaging=0");
    let _ = writeln!(out, "NrOfRXPDO={}", count(0x1400..=0x15FF));
    let _ = writeln!(out, "NrOfTXPDO={}", count(0x1800..=0x19FF));
    let _ = writeln!(out, "LSS_Supported=0");
    let _ = writeln!(out);

    if let Some(c) = &info.commissioning {
        let _ = writeln!(out, "[DeviceComissioning]");
        let _ = writeln!(out, "NodeID=0x{:02X}", c.node_id);
        let _ = writeln!(out, "NodeName={}", clean(&c.node_name));
        let _ = writeln!(out, "Baudrate={}", c.baudrate_kbit);
        let _ = writeln!(out, "NetNumber={}", c.net_number);
        let _ = writeln!(out, "NetworkName={}", clean(&c.network_name));
        let _ = writeln!(out, "CANopenManager=0");
        let _ = writeln!(out, "LSS_SerialNumber=0");
        let _ = writeln!(out);
    }

    // RPDO dummy entries of whole-byte types are accepted (see crate::pdo).
    let _ = writeln!(out, "[DummyUsage]");
    for i in 1..=7 {
        let _ = writeln!(out, "Dummy{i:04}={}", u8::from(i != 1));
    }
    let _ = writeln!(out);
    let _ = writeln!(out, "[Comments]");
    let _ = writeln!(out, "Lines=0");
    let _ = writeln!(out);

    let indices: Vec<u16> = od.objects().map(|o| o.index).collect();
    let mandatory: Vec<u16> = indices
        .iter()
        .copied()
        .filter(|i| matches!(i, 0x1000 | 0x1001 | 0x1018))
        .collect();
    let manufacturer: Vec<u16> = indices
        .iter()
        .copied()
        .filter(|i| (0x2000..=0x5FFF).contains(i))
        .collect();
    let optional: Vec<u16> = indices
        .iter()
        .copied()
        .filter(|i| !mandatory.contains(i) && !manufacturer.contains(i))
        .collect();
    write_list(&mut out, "MandatoryObjects", &mandatory);
    write_list(&mut out, "OptionalObjects", &optional);
    write_list(&mut out, "ManufacturerObjects", &manufacturer);

    for o in od.objects() {
        let sub0 = od.entry(o.index, 0).ok();
        if o.kind == ObjectKind::Var {
            if let Some(e) = sub0.filter(|_| od.entries_of(o.index).count() == 1) {
                let section = format!("{:04X}", o.index);
                write_var(&mut out, &section, &e, default_of(&e));
                continue;
            }
        }
        // Records and arrays (and an undeclared multi-sub index): a header plus sub sections.
        let kind = if o.kind == ObjectKind::Array {
            ObjectKind::Array
        } else {
            ObjectKind::Record
        };
        let name = if o.name.is_empty() {
            format!("Object 0x{:04X}", o.index)
        } else {
            clean_name(o.name)
        };
        let _ = writeln!(out, "[{:04X}]", o.index);
        let _ = writeln!(out, "ParameterName={name}");
        let _ = writeln!(out, "ObjectType=0x{:X}", kind.code());
        let _ = writeln!(out, "SubNumber={}", od.entries_of(o.index).count());
        let _ = writeln!(out);
        for e in od.entries_of(o.index) {
            let section = format!("{:04X}sub{:X}", e.index, e.sub);
            write_var(&mut out, &section, &e, default_of(&e));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::{Access, Entry};
    use crate::pdo::{insert_pdo_objects, PdoDefault, PdoKind};
    use crate::NodeId;
    use std::collections::BTreeMap;

    /// A minimal INI reader: section -> key -> value.
    fn parse_ini(text: &str) -> BTreeMap<String, BTreeMap<String, String>> {
        let mut m: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
        let mut cur = String::new();
        for line in text.lines() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                assert!(!m.contains_key(s), "duplicate section {s}");
                cur = s.to_string();
                m.insert(cur.clone(), BTreeMap::new());
            } else {
                let (k, v) = line.split_once('=').expect("key=value");
                let prev = m
                    .get_mut(&cur)
                    .unwrap()
                    .insert(k.to_string(), v.to_string());
                assert!(prev.is_none(), "duplicate key {k} in {cur}");
            }
        }
        m
    }

    pub(crate) fn sample_od() -> ObjectDictionary {
        sample_od_for(2, 99)
    }

    /// The sample device as built for `node`, with serial number `serial`.
    fn sample_od_for(node: u8, serial: u32) -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        crate::objects::insert_communication_objects(
            &mut od,
            0x0002_0192,
            0xABCD,
            0x42,
            3,
            serial,
            "Rig drive\nX",
            100,
        )
        .unwrap();
        od.insert(
            Entry::new(0x6040, 0, DataType::U16, Access::Rw, Value::U16(0))
                .name("Controlword")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6064, 0, DataType::I32, Access::Ro, Value::I32(-12))
                .name("Position actual value")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x2000, 0, DataType::F32, Access::Rw, Value::F32(0.25))
                .name("Gain")
                .range(Value::F32(0.0), Value::F32(10.0)),
        )
        .unwrap();
        od.insert(
            Entry::new(0x2001, 0, DataType::Bool, Access::Wo, Value::Bool(true)).name("Flag"),
        )
        .unwrap();
        od.insert(Entry::domain(0x2002, 0, Access::Rw, 8).name("Blob"))
            .unwrap();
        let node = NodeId::new(node).unwrap();
        od.insert(
            Entry::new(
                0x1014,
                0,
                DataType::U32,
                Access::Ro,
                Value::U32(0x80 + u32::from(node.get())),
            )
            .name("COB-ID EMCY"),
        )
        .unwrap();
        let r1 = PdoDefault::standard(PdoKind::Rpdo, 1, node, 1, &[(0x6040, 0, 16)]).unwrap();
        let t1 = PdoDefault::standard(PdoKind::Tpdo, 1, node, 1, &[(0x6064, 0, 32)]).unwrap();
        insert_pdo_objects(&mut od, node, &[r1], &[t1]).unwrap();
        od
    }

    /// Every ParameterName is one `=` only (the key's): a name with `=` (0x2120 once read
    /// "SYNC timeout us (0 = 1.5 x 0x1006)") crashes eds-utils' parser.
    #[test]
    fn parameter_names_carry_no_equals_sign() {
        let mut od = sample_od();
        od.insert(Entry::new(0x2003, 0, DataType::U8, Access::Rw, Value::U8(0)).name("a = b\nc"))
            .unwrap();
        let text = write_eds(&od, &EdsInfo::default());
        let names: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("ParameterName="))
            .collect();
        assert!(names.len() > 30, "{} names", names.len());
        for n in &names {
            assert!(!n.contains('='), "{n}");
        }
        assert!(names.contains(&"a - b c"));
        assert!(names.contains(&"SYNC timeout us"));
    }

    #[test]
    fn eds_sections_and_values() {
        let od = sample_od();
        let text = write_eds(
            &od,
            &EdsInfo {
                product_name: "Drive".into(),
                ..EdsInfo::default()
            },
        );
        let ini = parse_ini(&text);
        // For checking with external tools (python canopen): RIG_CANOPEN_EDS_OUT=path.
        if let Some(path) = std::env::var_os("RIG_CANOPEN_EDS_OUT") {
            std::fs::write(path, &text).unwrap();
        }
        assert_eq!(ini["FileInfo"]["EDSVersion"], "4.0");
        assert_eq!(ini["DeviceInfo"]["VendorNumber"], "0x0000ABCD");
        assert_eq!(ini["DeviceInfo"]["ProductNumber"], "0x00000042");
        assert_eq!(ini["DeviceInfo"]["NrOfRXPDO"], "4");
        assert_eq!(ini["DeviceInfo"]["NrOfTXPDO"], "4");
        assert_eq!(ini["DeviceInfo"]["BaudRate_500"], "1");
        assert_eq!(ini["DeviceInfo"]["BaudRate_10"], "0");
        assert_eq!(ini["MandatoryObjects"]["SupportedObjects"], "3");
        assert_eq!(ini["MandatoryObjects"]["3"], "0x1018");
        // The sample's three plus 0x2120 (SYNC timeout) of insert_communication_objects.
        assert_eq!(ini["ManufacturerObjects"]["SupportedObjects"], "4");
        let optional: usize = ini["OptionalObjects"]["SupportedObjects"].parse().unwrap();
        // 0x1005, 0x1008, 0x1009, 0x100A, 0x1014, 0x1017, 16 PDO objects, 0x6040, 0x6064 and
        // whatever else insert_communication_objects adds: every object outside the other two.
        assert!(optional >= 24, "{optional}");
        let others = od
            .objects()
            .filter(|o| !matches!(o.index, 0x1000 | 0x1001 | 0x1018 | 0x2000..=0x5FFF))
            .count();
        assert_eq!(optional, others);
        assert!(!ini.contains_key("DeviceComissioning"));

        let v = &ini["1000"];
        assert_eq!(
            (v["ObjectType"].as_str(), v["DataType"].as_str()),
            ("0x7", "0x0007")
        );
        assert_eq!(
            (v["AccessType"].as_str(), v["DefaultValue"].as_str()),
            ("ro", "0x00020192")
        );
        assert_eq!(ini["1008"]["DefaultValue"], "Rig drive X");
        assert_eq!(ini["1008"]["AccessType"], "const");
        assert_eq!(ini["1008"]["DataType"], "0x0009");
        assert_eq!(ini["6064"]["DefaultValue"], "-12");
        assert_eq!(ini["6064"]["PDOMapping"], "1");
        assert_eq!(ini["2000"]["LowLimit"], "0");
        assert_eq!(ini["2000"]["HighLimit"], "10");
        assert_eq!(ini["2000"]["DefaultValue"], "0.25");
        assert_eq!(ini["2001"]["AccessType"], "wo");
        assert_eq!(ini["2001"]["DefaultValue"], "1");
        assert_eq!(ini["2002"]["DataType"], "0x000F");

        let r = &ini["1018"];
        assert_eq!(
            (r["ObjectType"].as_str(), r["SubNumber"].as_str()),
            ("0x9", "5")
        );
        assert_eq!(ini["1018sub1"]["DefaultValue"], "0x0000ABCD");
        assert_eq!(ini["1018sub0"]["DataType"], "0x0005");
        assert_eq!(ini["1A00sub1"]["DefaultValue"], "0x60640020");
        assert_eq!(ini["1A00sub0"]["HighLimit"], "0x08");
        assert_eq!(ini["1800sub1"]["DefaultValue"], "0x40000182");
        assert_eq!(ini["1801sub1"]["DefaultValue"], "0xC0000282");
        assert_eq!(ini["1600"]["SubNumber"], "9");
        // Every object in the lists has a section, and every entry a section.
        for list in ["MandatoryObjects", "OptionalObjects", "ManufacturerObjects"] {
            for (k, v) in &ini[list] {
                if k != "SupportedObjects" {
                    assert!(ini.contains_key(&v[2..]), "{v}");
                }
            }
        }
        let var_sections = ini.values().filter(|s| s.contains_key("DataType")).count();
        assert_eq!(var_sections, od.len());
    }

    /// Resolves a `$NODEID+x` default the way python canopen does.
    fn resolve(v: &str, node: u8) -> String {
        match v.strip_prefix("$NODEID+0x") {
            Some(hex) => {
                let x = u64::from_str_radix(hex, 16).unwrap() + u64::from(node);
                format!("{x}")
            }
            None => v.to_string(),
        }
    }

    fn numeric(v: &str) -> String {
        match v.strip_prefix("0x") {
            Some(hex) => u64::from_str_radix(hex, 16).unwrap().to_string(),
            None => v.to_string(),
        }
    }

    #[test]
    fn node_relative_eds_resolves_to_each_nodes_concrete_eds() {
        // The serial number is the node id here: a node-relative default that is no COB-ID.
        let ods: Vec<(u8, ObjectDictionary)> = [1u8, 2, 3]
            .iter()
            .map(|&n| (n, sample_od_for(n, u32::from(n))))
            .collect();
        let refs: Vec<(u8, &ObjectDictionary)> = ods.iter().map(|(n, od)| (*n, od)).collect();
        let info = EdsInfo {
            commissioning: Some(Commissioning {
                node_id: 9,
                node_name: "ignored".into(),
                baudrate_kbit: 1000,
                net_number: 0,
                network_name: "n".into(),
            }),
            ..EdsInfo::default()
        };
        let text = write_eds_node_relative(&refs, &info).unwrap();
        let ini = parse_ini(&text);
        assert!(!ini.contains_key("DeviceComissioning"));
        assert_eq!(ini["1800sub1"]["DefaultValue"], "$NODEID+0x40000180");
        assert_eq!(ini["1801sub1"]["DefaultValue"], "$NODEID+0xC0000280");
        assert_eq!(ini["1400sub1"]["DefaultValue"], "$NODEID+0x200");
        assert_eq!(ini["1014"]["DefaultValue"], "$NODEID+0x80");
        assert_eq!(ini["1018sub4"]["DefaultValue"], "$NODEID+0x0");
        assert_eq!(ini["1018sub1"]["DefaultValue"], "0x0000ABCD");
        assert_eq!(ini["1A00sub1"]["DefaultValue"], "0x60640020");
        let relative = ini
            .values()
            .filter(|s| s.get("DefaultValue").is_some_and(|v| v.contains("$NODEID")))
            .count();
        // At least 4 RPDO + 4 TPDO COB-IDs, EMCY, serial number.
        assert!(relative >= 10, "{relative}");
        for (n, od) in &ods {
            let concrete = parse_ini(&write_eds(
                od,
                &EdsInfo {
                    commissioning: Some(Commissioning {
                        node_id: *n,
                        node_name: format!("node {n}"),
                        baudrate_kbit: 1000,
                        net_number: 0,
                        network_name: "rig".into(),
                    }),
                    ..EdsInfo::default()
                },
            ));
            assert_eq!(
                concrete["DeviceComissioning"]["NodeID"],
                format!("0x{n:02X}")
            );
            assert_eq!(concrete["DeviceComissioning"]["Baudrate"], "1000");
            for (section, keys) in &ini {
                let Some(v) = keys.get("DefaultValue") else {
                    continue;
                };
                let c = &concrete[section]["DefaultValue"];
                assert_eq!(numeric(&resolve(v, *n)), numeric(c), "{section} node {n}");
            }
        }
    }

    #[test]
    fn node_relative_eds_refuses_what_it_cannot_express() {
        let a = sample_od_for(1, 1);
        let b = sample_od_for(2, 2);
        assert_eq!(
            write_eds_node_relative(&[(1, &a)], &EdsInfo::default()),
            Err(EdsError::TooFewNodes)
        );
        assert_eq!(
            write_eds_node_relative(&[(1, &a), (1, &b)], &EdsInfo::default()),
            Err(EdsError::TooFewNodes)
        );
        // A default that differs, but not with the node id.
        let c = sample_od_for(2, 7);
        assert_eq!(
            write_eds_node_relative(&[(1, &a), (2, &c)], &EdsInfo::default()),
            Err(EdsError::NotNodeRelative {
                index: 0x1018,
                sub: 4
            })
        );
        // An entry only one node has.
        let mut d = sample_od_for(2, 2);
        d.insert(Entry::new(0x2003, 0, DataType::U8, Access::Rw, Value::U8(0)).name("Extra"))
            .unwrap();
        assert_eq!(
            write_eds_node_relative(&[(1, &a), (2, &d)], &EdsInfo::default()),
            Err(EdsError::EntryMismatch {
                index: 0x2003,
                sub: 0
            })
        );
        assert!(write_eds_node_relative(&[(1, &a), (2, &b)], &EdsInfo::default()).is_ok());
    }
}
