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
