//! A CiA 306 EDS (electronic data sheet) writer, readable by python `canopen`'s EDS import.

use crate::od::{DataType, EntryInfo, ObjectDictionary, ObjectKind, Value};
use core::fmt::Write as _;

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
        }
    }
}

/// INI values end at the line break: keep every value on one line.
fn clean(s: &str) -> String {
    s.chars()
        .map(|c| if c == '\r' || c == '\n' { ' ' } else { c })
        .collect()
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

fn write_var(out: &mut String, section: &str, e: &EntryInfo<'_>) {
    let name = if e.name.is_empty() {
        format!("Object 0x{:04X} sub {}", e.index, e.sub)
    } else {
        clean(e.name)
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
    let _ = writeln!(out, "DefaultValue={}", format_value(e.data_type, e.default));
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
/// numbers from 0x1018 when present, PDO counts from 0x1400../0x1800..), `[DummyUsage]`,
/// `[Comments]`, the three object lists and one `[XXXX]` / `[XXXXsubN]` section per object
/// and subindex. Default values are the values entries had when inserted. Not RT-safe.
pub fn write_eds(od: &ObjectDictionary, info: &EdsInfo) -> String {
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
                write_var(&mut out, &section, &e);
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
            clean(o.name)
        };
        let _ = writeln!(out, "[{:04X}]", o.index);
        let _ = writeln!(out, "ParameterName={name}");
        let _ = writeln!(out, "ObjectType=0x{:X}", kind.code());
        let _ = writeln!(out, "SubNumber={}", od.entries_of(o.index).count());
        let _ = writeln!(out);
        for e in od.entries_of(o.index) {
            let section = format!("{:04X}sub{:X}", e.index, e.sub);
            write_var(&mut out, &section, &e);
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
        let mut od = ObjectDictionary::new();
        crate::objects::insert_communication_objects(
            &mut od,
            0x0002_0192,
            0xABCD,
            0x42,
            3,
            99,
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
        let node = NodeId::new(2).unwrap();
        let r1 = PdoDefault::standard(PdoKind::Rpdo, 1, node, 1, &[(0x6040, 0, 16)]).unwrap();
        let t1 = PdoDefault::standard(PdoKind::Tpdo, 1, node, 1, &[(0x6064, 0, 32)]).unwrap();
        insert_pdo_objects(&mut od, node, &[r1], &[t1]).unwrap();
        od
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
        assert_eq!(ini["ManufacturerObjects"]["SupportedObjects"], "3");
        let optional: usize = ini["OptionalObjects"]["SupportedObjects"].parse().unwrap();
        // 0x1005, 0x1008, 0x1009, 0x100A, 0x1017, 16 PDO objects, 0x6040, 0x6064.
        assert_eq!(optional, 23);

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
}
