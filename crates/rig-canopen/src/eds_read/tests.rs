use super::*;
use crate::testutil::Rng;

fn od_of(text: &[u8], node: u8) -> ObjectDictionary {
    match EdsFile::parse(text).and_then(|f| f.object_dictionary(node)) {
        Ok(od) => od,
        Err(e) => panic!("{e}"),
    }
}

const BASIC: &str = "\
[Comments]\r
Lines=1\r
Line1=comments come before FileInfo here\r
[FileInfo]\r
FileName=x.eds\r
[DeviceInfo]\r
VendorName=ACME\r
VendorNumber=0x000000FB\r
ProductNumber=1234\r
[dummyusage]\r
Dummy0002=1\r
Dummy0005=0\r
[1000]\r
ParameterName=Device type\r
ObjectType=0x7\r
DataType=0x0007\r
AccessType=ro\r
DefaultValue=0x00020192 ; servo drive\r
PDOMapping=0\r
[1400]\r
ParameterName=RPDO1\r
ObjectType=0x9\r
SubNumber=3\r
[1400sub0]\r
ParameterName=Highest\r
DataType=0x0005\r
AccessType=ro\r
DefaultValue=2\r
[1400SUB1]\r
ParameterName=COB-ID\r
DataType=0x0007\r
AccessType=rw\r
DefaultValue=0x200 + $nodeId\r
[1400sub2]\r
ParameterName=Type\r
DataType=0x0005\r
AccessType=rw\r
[1800]\r
ParameterName=TPDO1\r
ObjectType=0x9\r
[1800sub0]\r
ParameterName=Highest\r
DataType=0x0005\r
AccessType=ro\r
DefaultValue=1\r
[1800sub1]\r
ParameterName=COB-ID\r
DataType=0x0007\r
AccessType=rw\r
DefaultValue=$NodeID+0x40000180\r
[1003]\r
ParameterName=Error field\r
ObjectType=0x8\r
DataType=0x0007\r
AccessType=ro\r
CompactSubObj=3\r
[1003Name]\r
NrOfEntries=1\r
2=Second error\r
[2000]\r
ParameterName=Signed hex\r
DataType=0x0004\r
AccessType=rw\r
DefaultValue=0x80000001\r
LowLimit=0x80000000\r
HighLimit=0x7FFFFFFF\r
[2001]\r
ParameterName=i8\r
DataType=0x0002\r
AccessType=rww\r
DefaultValue=0xFD\r
[2002]\r
ParameterName=decimal negative\r
DataType=0x0003\r
AccessType=rwr\r
DefaultValue=-300\r
PDOMapping=1\r
[2003]\r
ParameterName=Octal\r
DataType=0x0006\r
AccessType=rw\r
DefaultValue=010\r
[2004]\r
ParameterName=Real\r
DataType=0x0008\r
AccessType=rw\r
DefaultValue=1.5\r
[2005]\r
ParameterName=Name\r
DataType=0x0009\r
AccessType=const\r
DefaultValue=Drive; with semicolon\r
[2006]\r
ParameterName=Octets\r
DataType=0x000A\r
AccessType=rw\r
DefaultValue=01 02 0A\r
[2007]\r
ParameterName=U24\r
DataType=0x0016\r
AccessType=rw\r
DefaultValue=0x123456\r
[2008]\r
ParameterName=Program\r
ObjectType=0x2\r
[2009]\r
ParameterName=Linked\r
ObjectType=0x9\r
[2009sub0]\r
ParameterName=n\r
DataType=0x0005\r
AccessType=ro\r
DefaultValue=0\r
[2009ObjectLinks]\r
ObjectLinks=2\r
1=0x2000\r
2=0x2001\r
";

#[test]
fn basic_quirks() {
    let f = match EdsFile::parse(BASIC.as_bytes()) {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(f.vendor_name, "ACME");
    assert_eq!(f.vendor_number, Some(0xFB));
    assert_eq!(f.product_number, Some(1234));
    assert!(f.dummy_usage[2] && !f.dummy_usage[5]);
    assert_eq!(
        f.object(0x2009).map(|o| o.links.clone()),
        Some(vec![0x2000, 0x2001])
    );
    let od = od_of(BASIC.as_bytes(), 5);
    assert_eq!(od.get_value_any(0x1000, 0), Ok(Value::U32(0x0002_0192)));
    assert_eq!(od.get_value_any(0x1400, 1), Ok(Value::U32(0x205)));
    // No default: the CiA 301 transmission type.
    assert_eq!(od.get_value_any(0x1400, 2), Ok(Value::U8(0xFF)));
    assert_eq!(od.get_value_any(0x1800, 1), Ok(Value::U32(0x4000_0185)));
    assert_eq!(od.get_value_any(0x1003, 0), Ok(Value::U8(3)));
    assert_eq!(od.entry(0x1003, 2).map(|e| e.name), Ok("Second error"));
    assert_eq!(od.entry(0x1003, 3).map(|e| e.data_type), Ok(DataType::U32));
    assert_eq!(od.get_value_any(0x2000, 0), Ok(Value::I32(-0x7FFF_FFFF)));
    assert_eq!(
        od.entry(0x2000, 0).map(|e| (e.low, e.high)),
        Ok((Some(Value::I32(i32::MIN)), Some(Value::I32(i32::MAX))))
    );
    assert_eq!(od.get_value_any(0x2001, 0), Ok(Value::I8(-3)));
    assert_eq!(od.get_value_any(0x2002, 0), Ok(Value::I16(-300)));
    assert_eq!(
        od.entry(0x2002, 0).map(|e| (e.access, e.pdo_mappable)),
        Ok((Access::Rw, true))
    );
    assert_eq!(od.get_value_any(0x2003, 0), Ok(Value::U16(8)));
    assert_eq!(od.get_value_any(0x2004, 0), Ok(Value::F32(1.5)));
    // A string keeps its semicolon: only numeric values have inline comments.
    assert_eq!(od.get_str(0x2005, 0), Ok("Drive; with semicolon"));
    assert_eq!(od.get_bytes(0x2006, 0), Ok(&[1u8, 2, 10][..]));
    assert_eq!(od.get_bytes(0x2007, 0), Ok(&[0x56u8, 0x34, 0x12][..]));
    assert_eq!(
        od.entry(0x2008, 0).map(|e| e.data_type),
        Ok(DataType::Domain)
    );
    assert_eq!(
        od.objects().find(|o| o.index == 0x1003).map(|o| o.kind),
        Some(ObjectKind::Array)
    );
}

#[test]
fn latin1_and_cp437_bytes_are_read() {
    let mut b = b"[DeviceInfo]\nVendorName=M\xfcller \x81\n[1000]\nDataType=7\nAccessType=ro\nParameterName=Ger\xe4t\n".to_vec();
    let f = match EdsFile::parse(&b) {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(f.vendor_name, "M\u{fc}ller \u{81}");
    assert_eq!(
        f.object(0x1000).map(|o| o.name.as_str()),
        Some("Ger\u{e4}t")
    );
    // UTF-8 with a BOM.
    b = "\u{feff}[1000]\nDataType=7\nAccessType=ro\nParameterName=Gerät\n"
        .as_bytes()
        .to_vec();
    let f = EdsFile::parse(&b).ok();
    assert_eq!(
        f.as_ref()
            .and_then(|f| f.object(0x1000))
            .map(|o| o.name.as_str()),
        Some("Gerät")
    );
}

#[test]
fn dcf_parameter_value_wins() {
    let t = "[DeviceComissioning]\nNodeID=0x21\n[1017]\nDataType=0x0006\nAccessType=rw\nDefaultValue=0\nParameterValue=100\n";
    let f = EdsFile::parse(t.as_bytes()).ok();
    assert_eq!(f.as_ref().and_then(|f| f.dcf_node_id), Some(0x21));
    assert_eq!(
        od_of(t.as_bytes(), 1).get_value_any(0x1017, 0),
        Ok(Value::U16(100))
    );
}

#[test]
fn errors_name_line_and_key() {
    let t = "[1000]\nDataType=0x0007\nAccessType=ro\nDefaultValue=banana\n";
    let e = EdsFile::parse(t.as_bytes()).and_then(|f| f.object_dictionary(1));
    match e {
        Err(EdsReadError::Value { line, key, .. }) => {
            assert_eq!((line, key.as_str()), (4, "DefaultValue"))
        }
        other => panic!("{other:?}"),
    }
    let t = "[1000]\nDataType=0x0007\nAccessType=sometimes\n";
    match EdsFile::parse(t.as_bytes()) {
        Err(EdsReadError::Value { line, key, .. }) => {
            assert_eq!((line, key.as_str()), (3, "AccessType"))
        }
        other => panic!("{other:?}"),
    }
    let t = "[1000]\nDataType=0x0007\n";
    assert!(matches!(
        EdsFile::parse(t.as_bytes()),
        Err(EdsReadError::Missing {
            key: "AccessType",
            ..
        })
    ));
    assert!(matches!(
        EdsFile::parse(b"[1000\n"),
        Err(EdsReadError::Syntax { line: 1, .. })
    ));
    // An unsigned value out of range, a signed one beyond its unsigned pattern.
    for t in [
        "[2000]\nDataType=5\nAccessType=rw\nDefaultValue=256\n",
        "[2000]\nDataType=2\nAccessType=rw\nDefaultValue=0x100\n",
    ] {
        assert!(
            matches!(
                EdsFile::parse(t.as_bytes()).and_then(|f| f.object_dictionary(1)),
                Err(EdsReadError::Value { line: 4, .. })
            ),
            "{t}"
        );
    }
}

/// The five vendor files (outside the repository; `RIG_EDS_DIR` overrides the default).
pub(crate) fn vendor_eds_dir() -> std::path::PathBuf {
    std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/eds"),
        std::path::PathBuf::from,
    )
}

fn vendor_files() -> Vec<(String, Vec<u8>)> {
    let dir = vendor_eds_dir();
    let mut v: Vec<_> = match std::fs::read_dir(&dir) {
        Ok(d) => d
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("eds")))
            .filter_map(|p| {
                Some((
                    p.file_name()?.to_string_lossy().into_owned(),
                    std::fs::read(&p).ok()?,
                ))
            })
            .collect(),
        Err(e) => panic!("vendor EDS folder {}: {e} (set RIG_EDS_DIR)", dir.display()),
    };
    v.sort();
    assert_eq!(
        v.len(),
        5,
        "expected the five vendor EDS files in {}",
        dir.display()
    );
    v
}

#[test]
fn vendor_files_build_dictionaries() {
    for (name, bytes) in vendor_files() {
        let f = EdsFile::parse(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        let od = f
            .object_dictionary(3)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let subs: usize = f.objects.iter().map(|o| o.subs.len()).sum();
        assert_eq!(od.len(), subs, "{name}");
        assert!(od.contains(0x6040, 0) && od.contains(0x6041, 0), "{name}");
        // TPDO1's COB-ID is node-relative in every file.
        let cob = od.get_value_any(0x1800, 1).ok();
        assert!(
            matches!(cob, Some(Value::U32(c)) if c & 0x7FF == 0x183),
            "{name}: {cob:?}"
        );
        let count_sub = |i| f.object(i).map_or(0, |o| o.subs.len());
        assert!(count_sub(0x1A00) >= 2, "{name}");
    }
    // The known quirks of the sample.
    let files = vendor_files();
    let get = |n: &str| {
        files
            .iter()
            .find(|(f, _)| f.starts_with(n))
            .and_then(|(_, b)| EdsFile::parse(b).ok())
    };
    let tri = get("trinamic").map(|f| f.object_dictionary(1));
    let ze = get("zeroerr").and_then(|f| f.default_value(0x6502, 0, 1));
    assert_eq!(ze, Some(Value::U32(909)));
    let tech = get("technosoft").and_then(|f| f.default_value(0x6502, 0, 1));
    assert_eq!(tech, Some(Value::U32(0x001F_0065)));
    assert!(matches!(tri, Some(Ok(_))));
    let maxon = get("maxon");
    assert_eq!(
        maxon
            .as_ref()
            .and_then(|f| f.object(0x6502))
            .and_then(|o| o.subs[0].default.clone()),
        None
    );
}

#[test]
fn never_panics_on_mutated_input() {
    let files = vendor_files();
    let mut rng = Rng(0x5EED);
    for round in 0..300 {
        let (_, base) = &files[round % files.len()];
        let mut b = base.clone();
        for _ in 0..(1 + rng.below(20)) {
            let p = rng.below(b.len() as u64) as usize;
            match rng.below(3) {
                0 => b[p] = rng.below(256) as u8,
                1 => {
                    b.remove(p);
                }
                _ => b.insert(p, b"=[]$+x;\n0"[rng.below(9) as usize]),
            }
        }
        if let Ok(f) = EdsFile::parse(&b) {
            let _ = f.object_dictionary(rng.below(128) as u8);
        }
    }
    for len in 0..200 {
        let b: Vec<u8> = (0..len).map(|_| rng.below(256) as u8).collect();
        let _ = EdsFile::parse(&b).map(|f| f.object_dictionary(1));
    }
}

// ---- Vendor-shaped variants of the five files: each loads into the same dictionary ----

/// The dictionary as comparable rows: everything but the names (a variant with Latin-1 or
/// cp437 bytes in its names reads them differently, by design) and the objects' kinds.
fn rows(od: &ObjectDictionary) -> Vec<String> {
    let mut v: Vec<String> = od
        .entries()
        .map(|e| {
            format!(
                "{:04X}sub{} {:?} {:?} pdo={} low={:?} high={:?} default={:02X?} cap={}",
                e.index,
                e.sub,
                e.data_type,
                e.access,
                e.pdo_mappable,
                e.low,
                e.high,
                e.default,
                e.capacity
            )
        })
        .collect();
    v.extend(
        od.objects()
            .map(|o| format!("{:04X} {:?}", o.index, o.kind)),
    );
    v.sort();
    v
}

/// A `key=value` line split at its first `=` (trimmed), or `None`.
fn key_value(line: &str) -> Option<(&str, &str)> {
    let (k, v) = line.split_once('=')?;
    Some((k.trim(), v.trim()))
}

fn section_name(line: &str) -> Option<&str> {
    let l = line.trim();
    l.strip_prefix('[')?.strip_suffix(']')
}

/// The test's own reading of a CiA 306 integer (decimal, `0x` hex, leading-0 octal, `-`).
fn int_of(v: &str) -> Option<i128> {
    let v = v.split(';').next()?.trim();
    let (neg, b) = match v.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, v),
    };
    let m = if let Some(h) = b.strip_prefix("0x").or_else(|| b.strip_prefix("0X")) {
        i128::from_str_radix(h, 16).ok()?
    } else if b.len() > 1 && b.starts_with('0') {
        i128::from_str_radix(&b[1..], 8).ok()?
    } else {
        b.parse().ok()?
    };
    Some(if neg { -m } else { m })
}

/// (signed, bytes) of the integer CiA 301 types.
fn int_type(dt: u16) -> Option<(bool, u32)> {
    Some(match dt {
        0x2 => (true, 1),
        0x3 => (true, 2),
        0x4 => (true, 4),
        0x15 => (true, 8),
        0x5 => (false, 1),
        0x6 => (false, 2),
        0x7 => (false, 4),
        0x1B => (false, 8),
        _ => return None,
    })
}

/// Each section's `DataType` (by upper-cased section name).
fn data_types(text: &str) -> std::collections::HashMap<String, u16> {
    let mut m = std::collections::HashMap::new();
    let mut cur = String::new();
    for l in text.lines() {
        if let Some(s) = section_name(l) {
            cur = s.to_ascii_uppercase();
        } else if let Some((k, v)) = key_value(l) {
            if k.eq_ignore_ascii_case("DataType") {
                if let Some(d) = int_of(v).and_then(|d| u16::try_from(d).ok()) {
                    m.insert(cur.clone(), d);
                }
            }
        }
    }
    m
}

/// Rewrites every `key=value` line (and section header) through `f(section, key, value)`.
fn map_lines(
    text: &str,
    mut key: impl FnMut(&str, &str, &str) -> String,
    mut header: impl FnMut(&str) -> String,
) -> String {
    let mut out = String::new();
    let mut cur = String::new();
    for l in text.lines() {
        if let Some(s) = section_name(l) {
            cur = s.to_owned();
            out.push_str(&header(s));
        } else if let Some((k, v)) = key_value(l).filter(|_| !l.trim_start().starts_with(';')) {
            out.push_str(&key(&cur, k, v));
        } else {
            out.push_str(l);
        }
        out.push('\n');
    }
    out
}

fn lower_case(text: &str) -> String {
    map_lines(
        text,
        |_, k, v| format!("{}={v}", k.to_ascii_lowercase()),
        |s| format!("[{}]", s.to_ascii_lowercase()),
    )
}

fn upper_case(text: &str) -> String {
    map_lines(
        text,
        |_, k, v| format!("{}={v}", k.to_ascii_uppercase()),
        |s| format!("[{}]", s.to_ascii_uppercase()),
    )
}

fn spaced(text: &str) -> String {
    map_lines(text, |_, k, v| format!("{k} = {v}"), |s| format!("[{s}]"))
}

/// `$NODEID+0x180` -> `0x180 + $nodeid` (terms reversed, spaced, lower case).
fn nodeid_spelling(text: &str) -> String {
    map_lines(
        text,
        |_, k, v| {
            if !v.to_ascii_uppercase().contains("$NODEID") {
                return format!("{k}={v}");
            }
            let terms: Vec<String> = v
                .split('+')
                .rev()
                .map(|t| {
                    let t = t.trim();
                    if t.eq_ignore_ascii_case("$NODEID") {
                        "$nodeid".to_owned()
                    } else {
                        t.to_owned()
                    }
                })
                .collect();
            format!("{k}={}", terms.join(" + "))
        },
        |s| format!("[{s}]"),
    )
}

/// Appends `bytes` (not UTF-8) to every `ParameterName`.
fn with_name_bytes(text: &str, bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for l in text.lines() {
        out.extend_from_slice(l.as_bytes());
        if key_value(l).is_some_and(|(k, _)| k.eq_ignore_ascii_case("ParameterName")) {
            out.push(b' ');
            out.extend_from_slice(bytes);
        }
        out.push(b'\n');
    }
    out
}

fn crlf(text: &str) -> String {
    text.lines().map(|l| format!("{l}\r\n")).collect()
}

/// A `[Comments]` section first (any other one removed).
fn comments_first(text: &str) -> String {
    let mut out =
        String::from("[Comments]\nLines=2\nLine1=shipped by a vendor\nLine2=before FileInfo\n");
    let mut skip = false;
    for l in text.lines() {
        if let Some(s) = section_name(l) {
            skip = s.eq_ignore_ascii_case("Comments");
        }
        if !skip {
            out.push_str(l);
            out.push('\n');
        }
    }
    out
}

/// Integer defaults and limits in the other radix: hex as decimal, decimal as hex, negative
/// values of the signed types as their unsigned hex pattern (and such a pattern as decimal).
fn other_radix(text: &str) -> String {
    let types = data_types(text);
    map_lines(
        text,
        |sec, k, v| {
            let numeric = ["DefaultValue", "ParameterValue", "LowLimit", "HighLimit"]
                .iter()
                .any(|n| k.eq_ignore_ascii_case(n));
            let ty = types
                .get(&sec.to_ascii_uppercase())
                .copied()
                .and_then(int_type);
            let (Some((signed, size)), true) = (ty, numeric) else {
                return format!("{k}={v}");
            };
            let Some(x) = int_of(v).filter(|_| !v.contains('$')) else {
                return format!("{k}={v}");
            };
            let bits = 8 * size;
            let hex = v.trim().to_ascii_lowercase().starts_with("0x");
            let text = if x < 0 {
                format!("0x{:X}", (x + (1i128 << bits)) as u128)
            } else if hex && signed && x >= 1i128 << (bits - 1) {
                // An unsigned pattern of a negative value: as the negative decimal.
                format!("{}", x - (1i128 << bits))
            } else if hex {
                format!("{x}")
            } else {
                format!("0x{x:X}")
            };
            format!("{k}={text}")
        },
        |s| format!("[{s}]"),
    )
}

/// ARRAY objects whose sub 0 is an UNSIGNED8 `ro` count and whose entries agree in type,
/// access, mapping and limits, rewritten as CompactSubObj with `[xxxxName]` and
/// `[xxxxValue]` sections. Returns the text and how many objects it rewrote.
fn compact(text: &str) -> (String, usize) {
    let f = match EdsFile::parse(text.as_bytes()) {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    };
    let mut picked = Vec::new();
    for o in &f.objects {
        if o.kind != ObjectKind::Array || o.subs.len() < 2 {
            continue;
        }
        let s0 = &o.subs[0];
        let n = o.subs.len() - 1;
        let count_ok = s0.sub == 0
            && s0.data_type == 0x5
            && s0.access == Access::Ro
            && !s0.pdo_mappable
            && s0.low.is_none()
            && s0.high.is_none()
            && s0.default.as_deref().and_then(int_of) == Some(n as i128);
        let t = &o.subs[1];
        let uniform = o.subs[1..].iter().enumerate().all(|(i, s)| {
            usize::from(s.sub) == i + 1
                && s.data_type == t.data_type
                && s.access == t.access
                && s.pdo_mappable == t.pdo_mappable
                && s.low == t.low
                && s.high == t.high
        });
        if count_ok && uniform {
            picked.push(o.clone());
        }
    }
    let hex = |i: u16| format!("{i:04X}");
    let mut out = String::new();
    let mut skip = false;
    for l in text.lines() {
        if let Some(s) = section_name(l) {
            let up = s.to_ascii_uppercase();
            let of = |o: &EdsObject| up.starts_with(&hex(o.index)) && up.len() > 4;
            skip = picked.iter().any(|o| of(o) && up[4..].starts_with("SUB"));
            if let Some(o) = picked.iter().find(|o| up == hex(o.index)) {
                let t = &o.subs[1];
                out.push_str(&format!(
                    "[{}]\nParameterName={}\nObjectType=0x8\nDataType=0x{:04X}\nAccessType={}\nPDOMapping={}\nCompactSubObj={}\n",
                    hex(o.index),
                    o.name,
                    t.data_type,
                    match t.access {
                        Access::Ro => "ro",
                        Access::Wo => "wo",
                        Access::Rw => "rw",
                        Access::Const => "const",
                    },
                    u8::from(t.pdo_mappable),
                    o.subs.len() - 1
                ));
                for (key, v) in [("LowLimit", &t.low), ("HighLimit", &t.high)] {
                    if let Some(v) = v {
                        out.push_str(&format!("{key}={v}\n"));
                    }
                }
                out.push_str(&format!(
                    "[{}Name]\nNrOfEntries={}\n",
                    hex(o.index),
                    o.subs.len() - 1
                ));
                for s in &o.subs[1..] {
                    out.push_str(&format!("{}={}\n", s.sub, s.name));
                }
                let with: Vec<_> = o.subs[1..].iter().filter(|s| s.default.is_some()).collect();
                out.push_str(&format!(
                    "[{}Value]\nNrOfEntries={}\n",
                    hex(o.index),
                    with.len()
                ));
                for s in with {
                    out.push_str(&format!(
                        "{}={}\n",
                        s.sub,
                        s.default.as_deref().unwrap_or("")
                    ));
                }
                skip = true;
                continue;
            }
        }
        if !skip {
            out.push_str(l);
            out.push('\n');
        }
    }
    (out, picked.len())
}

/// Each of the five vendor files, rewritten the ways vendors' files differ (keys and
/// sections in lower and upper case, spaces around `=`, `$NODEID` as `0x180 + $nodeid`,
/// Latin-1 and cp437 bytes in the names, CRLF and LF, `[Comments]` before `[FileInfo]`,
/// ARRAYs as CompactSubObj, integer defaults and limits in the other radix with signed ones as
/// their unsigned hex pattern, and all of these at once), loads into the same dictionary as
/// the file itself (names aside), for two node ids.
#[test]
fn vendor_file_variants_load_into_the_same_dictionary() {
    let mut compacted = 0;
    for (name, bytes) in vendor_files() {
        let text = decode_text(&bytes);
        let (compact_text, n) = compact(&text);
        compacted += n;
        let all = {
            // Spaces last: the other rewrites re-emit `key=value`.
            let t = spaced(&other_radix(&nodeid_spelling(&lower_case(
                &comments_first(&compact_text),
            ))));
            with_name_bytes(&crlf(&t), b"\x82\x81\xE1 \xE9\xB5")
        };
        let variants: Vec<(&str, Vec<u8>)> = vec![
            ("lower case", lower_case(&text).into_bytes()),
            ("upper case", upper_case(&text).into_bytes()),
            ("spaces around =", spaced(&text).into_bytes()),
            ("$nodeid spelling", nodeid_spelling(&text).into_bytes()),
            ("Latin-1 names", with_name_bytes(&text, b"\xE9\xB5\xB0")),
            ("cp437 names", with_name_bytes(&text, b"\x82\x81\xE1\xF8")),
            ("CRLF", crlf(&text).into_bytes()),
            ("LF", text.replace("\r\n", "\n").into_bytes()),
            ("[Comments] first", comments_first(&text).into_bytes()),
            ("CompactSubObj", compact_text.clone().into_bytes()),
            ("other radix", other_radix(&text).into_bytes()),
            ("all at once", all),
        ];
        for (what, v) in &variants {
            // Each rewrite changed the file (the one line ending it already has aside).
            let same_ending = (*what == "LF" && !text.contains('\r'))
                || (*what == "CRLF" && text.lines().count() == text.matches("\r\n").count());
            assert!(
                same_ending || v != &bytes,
                "{name}, {what}: nothing rewritten"
            );
        }
        for node in [1u8, 127] {
            let want = rows(&od_of(&bytes, node));
            for (what, v) in &variants {
                let got = match EdsFile::parse(v).and_then(|f| f.object_dictionary(node)) {
                    Ok(od) => rows(&od),
                    Err(e) => panic!("{name}, {what}: {e}"),
                };
                if got != want {
                    let diff: Vec<_> = want
                        .iter()
                        .filter(|r| !got.contains(r))
                        .chain(got.iter().filter(|r| !want.contains(r)))
                        .take(6)
                        .collect();
                    panic!("{name}, {what}, node {node}: differs: {diff:#?}");
                }
            }
        }
    }
    assert!(
        compacted > 0,
        "no ARRAY to write as CompactSubObj in the five files"
    );
    eprintln!("vendor variants: {compacted} ARRAYs written as CompactSubObj");
}

/// Line-level mutations of the vendor files, the shapes a hand-edited or generated file takes
/// (lines dropped, duplicated or moved, sections repeated, keys with extreme or malformed
/// values: `CompactSubObj=255`, `SubNumber=0`, 40-digit and negative numbers, `$NODEID`
/// arithmetic that overflows, an ObjectType of every code): parsing and building the
/// dictionary for any node id never panic, and an accepted dictionary has one entry per
/// sub-index.
#[test]
fn never_panics_on_line_level_mutations() {
    let files = vendor_files();
    let mut rng = Rng(0xED5);
    let values = [
        "CompactSubObj=255",
        "CompactSubObj=0x1000",
        "SubNumber=0",
        "ObjectType=0x2",
        "ObjectType=0x9",
        "ObjectType=0x8",
        "ObjectType=0x5",
        "DataType=0x0009",
        "DataType=0x000F",
        "DataType=0x0016",
        "DataType=0x0011",
        "DefaultValue=0xFFFFFFFFFFFFFFFFFFFFFFFFFFFFFFFFFFFF",
        "DefaultValue=-170141183460469231731687303715884105728",
        "DefaultValue=$NODEID+0x7FFFFFFFFFFFFFFFFFFFFFFFFFFFFFFF",
        "DefaultValue=$NODEID+$NODEID+",
        "DefaultValue=",
        "LowLimit=0x10",
        "HighLimit=-1",
        "AccessType=xx",
        "PDOMapping=2",
        "NrOfEntries=300",
        "1=0x",
        "[1003Value]",
        "[1003Name]",
        "[1600sub0]",
        "[FFFFsubFF]",
        "[2000ObjectLinks]",
        "ObjectLinks=3",
    ];
    for round in 0..250 {
        let (_, base) = &files[round % files.len()];
        let mut lines: Vec<String> = decode_text(base).lines().map(str::to_owned).collect();
        for _ in 0..(1 + rng.below(8)) {
            let n = lines.len().max(1) as u64;
            let p = rng.below(n) as usize;
            match rng.below(5) {
                0 if !lines.is_empty() => {
                    lines.remove(p);
                }
                1 if !lines.is_empty() => {
                    let l = lines[p].clone();
                    let q = rng.below(n) as usize;
                    lines.insert(q.min(lines.len()), l);
                }
                2 => {
                    let v = values[rng.below(values.len() as u64) as usize];
                    lines.insert(p.min(lines.len()), v.to_owned());
                }
                3 if !lines.is_empty() => {
                    // A key's value replaced by one of the extreme ones.
                    if let Some((k, _)) = lines[p].split_once('=') {
                        let v = values[rng.below(values.len() as u64) as usize];
                        let v = v.split_once('=').map_or(v, |x| x.1);
                        lines[p] = format!("{k}={v}");
                    }
                }
                _ => {
                    // A section moved elsewhere with its keys.
                    let starts: Vec<usize> = lines
                        .iter()
                        .enumerate()
                        .filter(|(_, l)| l.starts_with('['))
                        .map(|(i, _)| i)
                        .collect();
                    if starts.len() > 2 {
                        let k = rng.below(starts.len() as u64 - 1) as usize;
                        let sec: Vec<String> = lines.drain(starts[k]..starts[k + 1]).collect();
                        let at = rng.below(lines.len() as u64) as usize;
                        for (j, l) in sec.into_iter().enumerate() {
                            lines.insert(at + j, l);
                        }
                    }
                }
            }
        }
        let text = lines.join("\n");
        if let Ok(f) = EdsFile::parse(text.as_bytes()) {
            let subs: usize = f.objects.iter().map(|o| o.subs.len()).sum();
            for node in [0u8, 1, 127, 255] {
                if let Ok(od) = f.object_dictionary(node) {
                    assert_eq!(od.len(), subs, "round {round}, node {node}");
                }
            }
        }
    }
}
