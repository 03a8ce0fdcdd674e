//! A CiA 306 EDS / DCF reader (sans I/O: bytes in, an [`EdsFile`] and an
//! [`ObjectDictionary`] out).
//!
//! Tolerates what vendors ship: UTF-8, Latin-1 or cp437 text (non-UTF-8 bytes are read as
//! Latin-1: only names and strings can differ), CRLF, a BOM, `[Comments]` before
//! `[FileInfo]`, `;` comment lines and inline `;` comments after numeric values, case-insensitive
//! section and key names, `$NODEID` in any case, with spaces and on either side of the `+`,
//! decimal, hex (`0x`) and octal (leading `0`) numbers, signed values written as their
//! unsigned hex pattern (INTEGER8 `0xFD` = -3), `CompactSubObj` arrays with `[xxxxName]` /
//! `[xxxxValue]` sections, `[xxxxObjectLinks]`, `[DummyUsage]`, DOMAIN objects (ObjectType 2)
//! and DCF `ParameterValue` (which wins over `DefaultValue`). Every failure is an
//! [`EdsReadError`] naming the line and key; no input panics.
//!
//! Types the dictionary has no scalar for (UNSIGNED24/40/48/56, INTEGER24..56, REAL64,
//! TIME_OF_DAY, TIME_DIFFERENCE) are stored as a DOMAIN of the type's size holding the
//! little-endian default; OCTET_STRING and UNICODE_STRING as a DOMAIN holding the bytes.
//! Objects without a default get the CiA 301 default of the communication objects (see
//! [`cia_default`]) or zero / empty.

use crate::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use crate::CanOpenError;

/// Capacity of a DOMAIN object (bytes) unless its default is longer.
pub const DOMAIN_CAPACITY: usize = 256;

/// Why an EDS could not be read. Lines are 1-based; 0 = the file as a whole.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EdsReadError {
    /// A line that is neither a section, a `key=value`, a comment nor blank.
    #[error("line {line}: not a section, key=value or comment: {text:?}")]
    Syntax {
        /// Line number.
        line: usize,
        /// The line (shortened).
        text: String,
    },
    /// A value that does not parse as what its key needs.
    #[error("line {line}: [{section}] {key}={value:?}: {reason}")]
    Value {
        /// Line number.
        line: usize,
        /// Section name.
        section: String,
        /// Key.
        key: String,
        /// The value text.
        value: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// A key the object needs is missing.
    #[error("line {line}: [{section}] has no {key}")]
    Missing {
        /// Line of the section header.
        line: usize,
        /// Section name.
        section: String,
        /// Missing key.
        key: &'static str,
    },
    /// The object dictionary refused an entry built from the file.
    #[error("line {line}: [{section}]: {source}")]
    Od {
        /// Line of the section header.
        line: usize,
        /// Section name.
        section: String,
        /// The dictionary's error.
        source: CanOpenError,
    },
}

/// One `[section]` of the file: its keys in file order (names upper-cased) with their lines.
#[derive(Debug, Clone, Default)]
struct Section {
    name: String,
    line: usize,
    keys: Vec<(String, String, usize)>,
}

impl Section {
    fn get(&self, key: &str) -> Option<(&str, usize)> {
        self.keys
            .iter()
            .find(|(k, _, _)| k.eq_ignore_ascii_case(key))
            .map(|(_, v, l)| (v.as_str(), *l))
    }
}

/// One sub-index as the file states it (raw texts; converted by [`EdsFile::object_dictionary`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EdsSub {
    /// Subindex.
    pub sub: u8,
    /// `ParameterName`.
    pub name: String,
    /// `DataType` (the CiA 301 type index).
    pub data_type: u16,
    /// `AccessType` (rwr / rww read as rw).
    pub access: Access,
    /// `PDOMapping`.
    pub pdo_mappable: bool,
    /// `ParameterValue` (DCF) or `DefaultValue` text, if any.
    pub default: Option<String>,
    /// `default` is a DCF `ParameterValue` (a value to write at commissioning), not the
    /// EDS's `DefaultValue`.
    pub parameter_value: bool,
    /// `LowLimit` text.
    pub low: Option<String>,
    /// `HighLimit` text.
    pub high: Option<String>,
    /// Line of the value (or of the section).
    pub line: usize,
}

/// One object (index).
#[derive(Debug, Clone, PartialEq)]
pub struct EdsObject {
    /// Index.
    pub index: u16,
    /// `ParameterName`.
    pub name: String,
    /// Object code (DOMAIN objects are variables of type DOMAIN).
    pub kind: ObjectKind,
    /// Sub-indices in file order (a variable has only subindex 0).
    pub subs: Vec<EdsSub>,
    /// `[xxxxObjectLinks]`: indices this object is linked to (stored, no meaning).
    pub links: Vec<u16>,
    /// Line of the section header.
    pub line: usize,
}

/// A parsed EDS or DCF.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EdsFile {
    /// `[DeviceInfo] VendorName`.
    pub vendor_name: String,
    /// `[DeviceInfo] ProductName`.
    pub product_name: String,
    /// `[DeviceInfo] VendorNumber`, if it parses.
    pub vendor_number: Option<u32>,
    /// `[DeviceInfo] ProductNumber`, if it parses.
    pub product_number: Option<u32>,
    /// `[DeviceInfo] RevisionNumber`, if it parses.
    pub revision_number: Option<u32>,
    /// `[DummyUsage]`: dummy entry of data type 0x0001..=0x0007 allowed (index 0 unused).
    pub dummy_usage: [bool; 8],
    /// DCF `[DeviceComissioning] NodeID`.
    pub dcf_node_id: Option<u8>,
    /// The objects in index order.
    pub objects: Vec<EdsObject>,
}

/// Decodes the bytes as UTF-8, else byte-wise as Latin-1 (cp437 letters then read as Latin-1
/// ones: they only occur in names and strings).
fn decode_text(bytes: &[u8]) -> String {
    let bytes = bytes.strip_prefix(&[0xEF, 0xBB, 0xBF]).unwrap_or(bytes);
    match core::str::from_utf8(bytes) {
        Ok(s) => s.to_owned(),
        Err(_) => bytes.iter().map(|&b| char::from(b)).collect(),
    }
}

fn shorten(s: &str) -> String {
    s.chars().take(60).collect()
}

fn parse_sections(text: &str) -> Result<Vec<Section>, EdsReadError> {
    let mut out: Vec<Section> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let l = raw.trim_matches(|c: char| c.is_whitespace() || c == '\u{0}');
        if l.is_empty() || l.starts_with(';') || l.starts_with('#') {
            continue;
        }
        if let Some(rest) = l.strip_prefix('[') {
            let Some(end) = rest.find(']') else {
                return Err(EdsReadError::Syntax {
                    line,
                    text: shorten(l),
                });
            };
            out.push(Section {
                name: rest[..end].trim().to_owned(),
                line,
                keys: Vec::new(),
            });
            continue;
        }
        let Some((k, v)) = l.split_once('=') else {
            return Err(EdsReadError::Syntax {
                line,
                text: shorten(l),
            });
        };
        // Keys before any section header have nowhere to go: ignore them like a comment.
        if let Some(s) = out.last_mut() {
            s.keys
                .push((k.trim().to_owned(), v.trim().to_owned(), line));
        }
    }
    Ok(out)
}

/// What an object section's name says: `xxxx`, `xxxxsubY`, `xxxxName`, `xxxxValue`,
/// `xxxxObjectLinks`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SectionKind {
    Object(u16),
    Sub(u16, u8),
    Names(u16),
    Values(u16),
    Links(u16),
    Other,
}

fn section_kind(name: &str) -> SectionKind {
    let Some(idx) = name.get(..4) else {
        return SectionKind::Other;
    };
    if !idx.bytes().all(|b| b.is_ascii_hexdigit()) {
        return SectionKind::Other;
    }
    let Ok(index) = u16::from_str_radix(idx, 16) else {
        return SectionKind::Other;
    };
    let rest = name.get(4..).unwrap_or("");
    let lower = rest.to_ascii_lowercase();
    if rest.is_empty() {
        SectionKind::Object(index)
    } else if let Some(sub) = lower.strip_prefix("sub") {
        match u8::from_str_radix(sub, 16) {
            Ok(s) => SectionKind::Sub(index, s),
            Err(_) => SectionKind::Other,
        }
    } else if lower == "name" {
        SectionKind::Names(index)
    } else if lower == "value" {
        SectionKind::Values(index)
    } else if lower == "objectlinks" {
        SectionKind::Links(index)
    } else {
        SectionKind::Other
    }
}

/// Drops an inline `;` comment from a numeric value.
fn strip_comment(v: &str) -> &str {
    v.split(';').next().unwrap_or("").trim()
}

/// An unsigned integer in CiA 306 notation (decimal, `0x` hex, leading-`0` octal), optionally
/// negative (`-` decimal). No `$NODEID`.
fn parse_number(v: &str) -> Option<i128> {
    let v = strip_comment(v);
    let (neg, body) = match v.strip_prefix('-') {
        Some(b) => (true, b.trim()),
        None => (false, v.strip_prefix('+').unwrap_or(v).trim()),
    };
    if body.is_empty() {
        return None;
    }
    let mag = if let Some(h) = body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        u128::from_str_radix(h, 16).ok()?
    } else if body.len() > 1 && body.starts_with('0') && body.bytes().all(|b| b.is_ascii_digit()) {
        u128::from_str_radix(&body[1..], 8).ok()?
    } else {
        body.parse::<u128>().ok()?
    };
    let mag = i128::try_from(mag).ok()?;
    Some(if neg { -mag } else { mag })
}

/// A number that may contain `$NODEID` terms joined by `+` (any case, spaces allowed).
/// `Err(())` when the text is not such an expression.
fn parse_expr(v: &str, node: u8) -> Option<i128> {
    let v = strip_comment(v);
    let compact: String = v.chars().filter(|c| !c.is_whitespace()).collect();
    if !compact.to_ascii_uppercase().contains("$NODEID") {
        return parse_number(&compact);
    }
    let mut sum: i128 = 0;
    for term in compact.split('+') {
        if term.eq_ignore_ascii_case("$NODEID") {
            sum += i128::from(node);
        } else {
            sum = sum.checked_add(parse_number(term)?)?;
        }
    }
    Some(sum)
}

fn parse_access(v: &str) -> Option<Access> {
    Some(match strip_comment(v).to_ascii_lowercase().as_str() {
        "ro" => Access::Ro,
        "wo" => Access::Wo,
        "rw" | "rwr" | "rww" => Access::Rw,
        "const" => Access::Const,
        _ => return None,
    })
}

/// How a CiA 301 type is stored in the dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Storage {
    /// A type the dictionary has.
    Native(DataType),
    /// An integer of this many bytes with no native type (UNSIGNED24 ...), signed or not,
    /// stored as a DOMAIN of its size.
    WideInt { bytes: usize, signed: bool },
    /// REAL64 as a DOMAIN of 8 bytes.
    F64,
    /// OCTET_STRING / UNICODE_STRING: a DOMAIN holding the hex default's bytes.
    Octets,
    /// TIME_OF_DAY / TIME_DIFFERENCE: a DOMAIN of 6 bytes.
    Time,
}

fn storage(code: u16) -> Option<Storage> {
    if let Some(dt) = DataType::from_code(code) {
        return Some(Storage::Native(dt));
    }
    let wide = |bytes, signed| Some(Storage::WideInt { bytes, signed });
    match code {
        0x0010 => wide(3, true),
        0x0012 => wide(5, true),
        0x0013 => wide(6, true),
        0x0014 => wide(7, true),
        0x0016 => wide(3, false),
        0x0018 => wide(5, false),
        0x0019 => wide(6, false),
        0x001A => wide(7, false),
        0x0011 => Some(Storage::F64),
        0x000A | 0x000B => Some(Storage::Octets),
        0x000C | 0x000D => Some(Storage::Time),
        _ => None,
    }
}

/// The CiA 301 default of a communication object the file gives no default for; `None` for
/// anything else (which then reads zero / empty).
///
/// 0x1005 = 0x80; 0x1014 = 0x80 + node; RPDO n (0x1400 + n, n < 4) sub 1 = 0x200 + 0x100 n +
/// node, TPDO n (0x1800 + n) sub 1 = 0x180 + 0x100 n + node, later PDOs 0x8000_0000 (invalid);
/// PDO transmission type (sub 2) = 0xFF (event-driven, manufacturer-specific).
pub fn cia_default(index: u16, sub: u8, node: u8) -> Option<i128> {
    let node = i128::from(node);
    Some(match (index, sub) {
        (0x1005, 0) => 0x80,
        (0x1014, 0) => 0x80 + node,
        (0x1400..=0x1403, 1) => 0x200 + 0x100 * i128::from(index - 0x1400) + node,
        (0x1800..=0x1803, 1) => 0x180 + 0x100 * i128::from(index - 0x1800) + node,
        (0x1404..=0x15FF, 1) | (0x1804..=0x19FF, 1) => 0x8000_0000,
        (0x1400..=0x15FF, 2) | (0x1800..=0x19FF, 2) => 0xFF,
        _ => return None,
    })
}

/// A scalar of `dt` from an integer, taking a signed type's unsigned bit pattern too.
fn int_value(dt: DataType, n: i128) -> Option<Value> {
    // Unsigned pattern of a signed type: reinterpret the low bits.
    fn signed(n: i128, bits: u32) -> Option<i128> {
        let min = -(1i128 << (bits - 1));
        let umax = (1i128 << bits) - 1;
        if n < min || n > umax {
            None
        } else if n >= 1i128 << (bits - 1) {
            Some(n - (1i128 << bits))
        } else {
            Some(n)
        }
    }
    Some(match dt {
        DataType::Bool => Value::Bool(n != 0),
        DataType::U8 => Value::U8(u8::try_from(n).ok()?),
        DataType::U16 => Value::U16(u16::try_from(n).ok()?),
        DataType::U32 => Value::U32(u32::try_from(n).ok()?),
        DataType::U64 => Value::U64(u64::try_from(n).ok()?),
        DataType::I8 => Value::I8(i8::try_from(signed(n, 8)?).ok()?),
        DataType::I16 => Value::I16(i16::try_from(signed(n, 16)?).ok()?),
        DataType::I32 => Value::I32(i32::try_from(signed(n, 32)?).ok()?),
        DataType::I64 => Value::I64(i64::try_from(signed(n, 64)?).ok()?),
        DataType::F32 => Value::F32(f32::from_bits(u32::try_from(n).ok()?)),
        DataType::VisibleString | DataType::Domain => return None,
    })
}

/// A fixed-size value from its EDS text (a REAL32 as a decimal or its `0x` bit pattern).
fn scalar(dt: DataType, text: &str, node: u8) -> Option<Value> {
    let t = strip_comment(text);
    if dt == DataType::F32 && !t.starts_with("0x") && !t.starts_with("0X") {
        return t.parse::<f32>().ok().map(Value::F32);
    }
    int_value(dt, parse_expr(t, node)?)
}

fn hex_bytes(text: &str) -> Option<Vec<u8>> {
    let t: String = strip_comment(text)
        .chars()
        .filter(|c| !c.is_whitespace())
        .collect();
    let t = t
        .strip_prefix("0x")
        .or_else(|| t.strip_prefix("0X"))
        .unwrap_or(&t);
    if t.len() % 2 != 0 {
        return None;
    }
    (0..t.len())
        .step_by(2)
        .map(|i| t.get(i..i + 2).and_then(|h| u8::from_str_radix(h, 16).ok()))
        .collect()
}

impl EdsFile {
    /// Parses an EDS or DCF. Never panics; see [`EdsReadError`].
    pub fn parse(bytes: &[u8]) -> Result<Self, EdsReadError> {
        let text = decode_text(bytes);
        let sections = parse_sections(&text)?;
        let mut f = EdsFile::default();
        let find = |name: &str| sections.iter().find(|s| s.name.eq_ignore_ascii_case(name));
        if let Some(d) = find("DeviceInfo") {
            let num = |k| d.get(k).and_then(|(v, _)| parse_number(v)?.try_into().ok());
            f.vendor_name = d.get("VendorName").map_or("", |v| v.0).to_owned();
            f.product_name = d.get("ProductName").map_or("", |v| v.0).to_owned();
            f.vendor_number = num("VendorNumber");
            f.product_number = num("ProductNumber");
            f.revision_number = num("RevisionNumber");
        }
        if let Some(d) = find("DummyUsage") {
            for (k, v, _) in &d.keys {
                let k = k.to_ascii_lowercase();
                if let Some(i) = k
                    .strip_prefix("dummy")
                    .and_then(|h| u16::from_str_radix(h, 16).ok())
                {
                    if let Some(slot) = f.dummy_usage.get_mut(usize::from(i)) {
                        *slot = parse_number(v).is_some_and(|n| n != 0);
                    }
                }
            }
        }
        if let Some(d) = find("DeviceComissioning").or_else(|| find("DeviceCommissioning")) {
            f.dcf_node_id = d
                .get("NodeID")
                .and_then(|(v, _)| parse_number(v)?.try_into().ok());
        }
        for s in &sections {
            if let SectionKind::Object(index) = section_kind(&s.name) {
                let obj = read_object(s, index, &sections)?;
                if let Some(obj) = obj {
                    f.objects.push(obj);
                }
            }
        }
        f.objects.sort_by_key(|o| o.index);
        f.objects.dedup_by_key(|o| o.index);
        Ok(f)
    }

    /// The object with this index.
    pub fn object(&self, index: u16) -> Option<&EdsObject> {
        self.objects
            .binary_search_by_key(&index, |o| o.index)
            .ok()
            .and_then(|p| self.objects.get(p))
    }

    /// The default of (index, sub) as a fixed-size value for `node`: the file's default, else
    /// [`cia_default`], else zero. `None` if the entry is missing or not fixed-size.
    pub fn default_value(&self, index: u16, sub: u8, node: u8) -> Option<Value> {
        let s = self.object(index)?.subs.iter().find(|s| s.sub == sub)?;
        let Some(Storage::Native(dt)) = storage(s.data_type) else {
            return None;
        };
        dt.size()?;
        match &s.default {
            Some(t) if !t.trim().is_empty() => scalar(dt, t, node),
            _ => int_value(dt, cia_default(index, sub, node).unwrap_or(0)),
        }
    }

    /// The object dictionary of this file for `node`: every object and sub-index with its
    /// type, access, limits and default. Not RT-safe.
    pub fn object_dictionary(&self, node: u8) -> Result<ObjectDictionary, EdsReadError> {
        let mut od = ObjectDictionary::new();
        for o in &self.objects {
            let section = format!("{:04X}", o.index);
            let od_err = |source| EdsReadError::Od {
                line: o.line,
                section: section.clone(),
                source,
            };
            if o.kind != ObjectKind::Var {
                od.declare_object(o.index, o.kind, o.name.clone())
                    .map_err(od_err)?;
            }
            for s in &o.subs {
                let e = entry(o.index, s, node)?;
                od.insert(e).map_err(od_err)?;
            }
        }
        Ok(od)
    }
}

fn value_err(s: &EdsSub, index: u16, key: &str, value: &str, reason: &'static str) -> EdsReadError {
    EdsReadError::Value {
        line: s.line,
        section: format!("{index:04X}sub{:X}", s.sub),
        key: key.to_owned(),
        value: value.to_owned(),
        reason,
    }
}

fn entry(index: u16, s: &EdsSub, node: u8) -> Result<Entry, EdsReadError> {
    let st = storage(s.data_type).ok_or_else(|| {
        value_err(
            s,
            index,
            "DataType",
            &format!("0x{:04X}", s.data_type),
            "unsupported data type",
        )
    })?;
    let text = s.default.as_deref().map(str::trim).unwrap_or("");
    let bad = |reason| value_err(s, index, "DefaultValue", text, reason);
    let e = match st {
        Storage::Native(DataType::VisibleString) => Entry::string(index, s.sub, s.access, text),
        Storage::Native(DataType::Domain) => {
            let data = if text.is_empty() {
                Vec::new()
            } else {
                hex_bytes(text).ok_or_else(|| bad("not hex bytes"))?
            };
            domain(index, s.sub, s.access, data)
        }
        Storage::Native(dt) => {
            let v = if text.is_empty() {
                int_value(dt, cia_default(index, s.sub, node).unwrap_or(0))
            } else {
                scalar(dt, text, node)
            }
            .ok_or_else(|| bad("not a value of the data type"))?;
            let mut e = Entry::new(index, s.sub, dt, s.access, v).pdo_mappable(s.pdo_mappable);
            let lim = |key: &str, t: &Option<String>| -> Result<Option<Value>, EdsReadError> {
                match t.as_deref().map(str::trim) {
                    None | Some("") => Ok(None),
                    Some(t) => scalar(dt, t, node)
                        .map(Some)
                        .ok_or_else(|| value_err(s, index, key, t, "not a value of the data type")),
                }
            };
            let (lo, hi) = (lim("LowLimit", &s.low)?, lim("HighLimit", &s.high)?);
            // Both limits or none: a missing one is the type's extreme.
            if lo.is_some() || hi.is_some() {
                let lo = lo.or_else(|| type_extreme(dt, false));
                let hi = hi.or_else(|| type_extreme(dt, true));
                if let (Some(lo), Some(hi)) = (lo, hi) {
                    if lo.compare(hi) != Some(core::cmp::Ordering::Greater) {
                        e = e.range(lo, hi);
                    }
                }
            }
            e
        }
        Storage::WideInt { bytes, signed } => {
            let n = if text.is_empty() {
                0
            } else {
                parse_expr(text, node).ok_or_else(|| bad("not an integer"))?
            };
            let bits = 8 * bytes as u32;
            let fits = if signed {
                n >= -(1i128 << (bits - 1)) && n < (1i128 << bits)
            } else {
                (0..(1i128 << bits)).contains(&n)
            };
            if !fits {
                return Err(bad("out of the data type's range"));
            }
            let le = n.to_le_bytes();
            domain_fixed(
                index,
                s.sub,
                s.access,
                le.get(..bytes).unwrap_or(&[]).to_vec(),
            )
        }
        Storage::F64 => {
            let v = if text.is_empty() {
                0.0
            } else if let Some(h) = text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
                f64::from_bits(
                    u64::from_str_radix(strip_comment(h), 16).map_err(|_| bad("not a REAL64"))?,
                )
            } else {
                strip_comment(text)
                    .parse::<f64>()
                    .map_err(|_| bad("not a REAL64"))?
            };
            domain_fixed(index, s.sub, s.access, v.to_le_bytes().to_vec())
        }
        Storage::Octets => {
            let data = if text.is_empty() {
                Vec::new()
            } else {
                hex_bytes(text).ok_or_else(|| bad("not hex bytes"))?
            };
            domain(index, s.sub, s.access, data)
        }
        Storage::Time => domain_fixed(index, s.sub, s.access, vec![0; 6]),
    };
    Ok(e.name(s.name.clone()))
}

fn domain(index: u16, sub: u8, access: Access, data: Vec<u8>) -> Entry {
    let cap = data.len().max(DOMAIN_CAPACITY);
    domain_with(index, sub, access, data, cap)
}

fn domain_fixed(index: u16, sub: u8, access: Access, data: Vec<u8>) -> Entry {
    let cap = data.len();
    domain_with(index, sub, access, data, cap)
}

fn domain_with(index: u16, sub: u8, access: Access, data: Vec<u8>, cap: usize) -> Entry {
    Entry::domain_with(index, sub, access, data, cap)
}

fn type_extreme(dt: DataType, high: bool) -> Option<Value> {
    Some(match (dt, high) {
        (DataType::U8, h) => Value::U8(if h { u8::MAX } else { 0 }),
        (DataType::U16, h) => Value::U16(if h { u16::MAX } else { 0 }),
        (DataType::U32, h) => Value::U32(if h { u32::MAX } else { 0 }),
        (DataType::U64, h) => Value::U64(if h { u64::MAX } else { 0 }),
        (DataType::I8, h) => Value::I8(if h { i8::MAX } else { i8::MIN }),
        (DataType::I16, h) => Value::I16(if h { i16::MAX } else { i16::MIN }),
        (DataType::I32, h) => Value::I32(if h { i32::MAX } else { i32::MIN }),
        (DataType::I64, h) => Value::I64(if h { i64::MAX } else { i64::MIN }),
        (DataType::F32, h) => Value::F32(if h { f32::MAX } else { f32::MIN }),
        _ => return None,
    })
}

/// Reads one object section (and its sub, name, value and link sections). `None` for data
/// type definitions (DEFTYPE, DEFSTRUCT) and the NULL object.
fn read_object(
    s: &Section,
    index: u16,
    all: &[Section],
) -> Result<Option<EdsObject>, EdsReadError> {
    let num = |sec: &Section, key: &str| -> Result<Option<i128>, EdsReadError> {
        match sec.get(key) {
            None => Ok(None),
            Some((v, _)) if strip_comment(v).is_empty() => Ok(None),
            Some((v, line)) => parse_number(v)
                .map(Some)
                .ok_or_else(|| EdsReadError::Value {
                    line,
                    section: sec.name.clone(),
                    key: key.to_owned(),
                    value: v.to_owned(),
                    reason: "not a number",
                }),
        }
    };
    let code = num(s, "ObjectType")?.unwrap_or(7);
    let kind = match code {
        0x7 | 0x2 => ObjectKind::Var,
        0x8 => ObjectKind::Array,
        0x9 => ObjectKind::Record,
        0x0 | 0x5 | 0x6 => return Ok(None),
        _ => {
            let (v, line) = s.get("ObjectType").unwrap_or(("", s.line));
            return Err(EdsReadError::Value {
                line,
                section: s.name.clone(),
                key: "ObjectType".into(),
                value: v.into(),
                reason: "unknown object code",
            });
        }
    };
    let name = s.get("ParameterName").map_or("", |v| v.0).to_owned();
    let mut links = Vec::new();
    if let Some(l) = all
        .iter()
        .find(|x| section_kind(&x.name) == SectionKind::Links(index))
    {
        for (k, v, _) in &l.keys {
            if !k.eq_ignore_ascii_case("ObjectLinks") {
                if let Some(n) = parse_number(v).and_then(|n| u16::try_from(n).ok()) {
                    links.push(n);
                }
            }
        }
    }
    let mut obj = EdsObject {
        index,
        name,
        kind,
        subs: Vec::new(),
        links,
        line: s.line,
    };
    if kind == ObjectKind::Var {
        let mut sub = read_sub(s, 0, code == 0x2)?;
        if sub.name.is_empty() {
            sub.name = obj.name.clone();
        }
        obj.subs.push(sub);
        return Ok(Some(obj));
    }
    let compact = num(s, "CompactSubObj")?.unwrap_or(0);
    if compact > 0 {
        let n = u8::try_from(compact.min(254)).unwrap_or(254);
        let template = read_sub(s, 0, false)?;
        let names = all
            .iter()
            .find(|x| section_kind(&x.name) == SectionKind::Names(index));
        let values = all
            .iter()
            .find(|x| section_kind(&x.name) == SectionKind::Values(index));
        obj.subs.push(EdsSub {
            sub: 0,
            name: "Number of entries".into(),
            data_type: DataType::U8.code(),
            access: Access::Ro,
            pdo_mappable: false,
            default: Some(n.to_string()),
            parameter_value: false,
            low: None,
            high: None,
            line: s.line,
        });
        for i in 1..=n {
            let key = i.to_string();
            let name = names
                .and_then(|x| x.get(&key))
                .map_or_else(|| format!("{}{i}", obj.name), |v| v.0.to_owned());
            let default = values
                .and_then(|x| x.get(&key).map(|v| v.0.to_owned()))
                .or_else(|| template.default.clone());
            obj.subs.push(EdsSub {
                sub: i,
                name,
                default,
                ..template.clone()
            });
        }
        return Ok(Some(obj));
    }
    for x in all {
        if let SectionKind::Sub(i, sub) = section_kind(&x.name) {
            if i == index && !obj.subs.iter().any(|s| s.sub == sub) {
                obj.subs.push(read_sub(x, sub, false)?);
            }
        }
    }
    obj.subs.sort_by_key(|s| s.sub);
    Ok(Some(obj))
}

fn read_sub(s: &Section, sub: u8, domain_object: bool) -> Result<EdsSub, EdsReadError> {
    let err = |key: &str, v: &str, line, reason| EdsReadError::Value {
        line,
        section: s.name.clone(),
        key: key.to_owned(),
        value: v.to_owned(),
        reason,
    };
    let data_type = match s.get("DataType") {
        Some((v, line)) => parse_number(v)
            .and_then(|n| u16::try_from(n).ok())
            .ok_or_else(|| err("DataType", v, line, "not a data type index"))?,
        None if domain_object => DataType::Domain.code(),
        None => {
            return Err(EdsReadError::Missing {
                line: s.line,
                section: s.name.clone(),
                key: "DataType",
            })
        }
    };
    let access = match s.get("AccessType") {
        Some((v, line)) => {
            parse_access(v).ok_or_else(|| err("AccessType", v, line, "unknown access type"))?
        }
        None if domain_object => Access::Rw,
        None => {
            return Err(EdsReadError::Missing {
                line: s.line,
                section: s.name.clone(),
                key: "AccessType",
            })
        }
    };
    let pdo_mappable = match s.get("PDOMapping") {
        Some((v, line)) => {
            parse_number(v).ok_or_else(|| err("PDOMapping", v, line, "not 0 or 1"))? != 0
        }
        None => false,
    };
    let value = s.get("ParameterValue").or_else(|| s.get("DefaultValue"));
    Ok(EdsSub {
        sub,
        name: s.get("ParameterName").map_or("", |v| v.0).to_owned(),
        data_type,
        access,
        pdo_mappable,
        default: value.map(|v| v.0.to_owned()),
        parameter_value: s.get("ParameterValue").is_some(),
        low: s.get("LowLimit").map(|v| v.0.to_owned()),
        high: s.get("HighLimit").map(|v| v.0.to_owned()),
        line: value.map_or(s.line, |v| v.1),
    })
}

#[cfg(test)]
mod tests;
