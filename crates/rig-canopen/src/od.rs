//! The object dictionary: built once at start (allocation allowed then), then read and
//! written without allocation.
//!
//! Entries are keyed by (index, subindex) in a sorted `Vec` searched by binary search. Each
//! entry owns a byte buffer sized when it is inserted (the type's size, or a string's or
//! domain's capacity), so no later write allocates. Application accessors (`get_*`, `set_*`)
//! bypass access rights; SDO accessors ([`ObjectDictionary::read_bytes`],
//! [`ObjectDictionary::write_bytes_from_sdo`]) enforce them and the CiA 301 abort codes.

use crate::CanOpenError;
use crate::SdoAbort;
use core::cmp::Ordering;

/// Capacity a visible string gets when none is given: its initial length, but at least this.
pub const DEFAULT_STRING_CAPACITY: usize = 32;

/// CiA 301 basic data types this dictionary stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DataType {
    /// BOOLEAN (0x0001), one byte 0 or 1.
    Bool,
    /// UNSIGNED8 (0x0005).
    U8,
    /// UNSIGNED16 (0x0006).
    U16,
    /// UNSIGNED32 (0x0007).
    U32,
    /// UNSIGNED64 (0x001B).
    U64,
    /// INTEGER8 (0x0002).
    I8,
    /// INTEGER16 (0x0003).
    I16,
    /// INTEGER32 (0x0004).
    I32,
    /// INTEGER64 (0x0015).
    I64,
    /// REAL32 (0x0008).
    F32,
    /// VISIBLE_STRING (0x0009).
    VisibleString,
    /// DOMAIN (0x000F).
    Domain,
}

impl DataType {
    /// The CiA 301 data type index (the EDS `DataType` value). RT-safe.
    pub const fn code(self) -> u16 {
        match self {
            DataType::Bool => 0x0001,
            DataType::I8 => 0x0002,
            DataType::I16 => 0x0003,
            DataType::I32 => 0x0004,
            DataType::U8 => 0x0005,
            DataType::U16 => 0x0006,
            DataType::U32 => 0x0007,
            DataType::F32 => 0x0008,
            DataType::VisibleString => 0x0009,
            DataType::Domain => 0x000F,
            DataType::I64 => 0x0015,
            DataType::U64 => 0x001B,
        }
    }

    /// The type of a CiA 301 data type index. RT-safe.
    pub const fn from_code(code: u16) -> Option<Self> {
        Some(match code {
            0x0001 => DataType::Bool,
            0x0002 => DataType::I8,
            0x0003 => DataType::I16,
            0x0004 => DataType::I32,
            0x0005 => DataType::U8,
            0x0006 => DataType::U16,
            0x0007 => DataType::U32,
            0x0008 => DataType::F32,
            0x0009 => DataType::VisibleString,
            0x000F => DataType::Domain,
            0x0015 => DataType::I64,
            0x001B => DataType::U64,
            _ => return None,
        })
    }

    /// Size in bytes of a fixed-size type; `None` for strings and domains. RT-safe.
    pub const fn size(self) -> Option<usize> {
        match self {
            DataType::Bool | DataType::U8 | DataType::I8 => Some(1),
            DataType::U16 | DataType::I16 => Some(2),
            DataType::U32 | DataType::I32 | DataType::F32 => Some(4),
            DataType::U64 | DataType::I64 => Some(8),
            DataType::VisibleString | DataType::Domain => None,
        }
    }
}

/// Access rights of an entry over SDO.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Access {
    /// Read only (the application may still change it).
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Constant.
    Const,
}

impl Access {
    /// SDO upload allowed. RT-safe.
    pub const fn readable(self) -> bool {
        !matches!(self, Access::Wo)
    }
    /// SDO download allowed. RT-safe.
    pub const fn writable(self) -> bool {
        matches!(self, Access::Rw | Access::Wo)
    }
    /// The EDS `AccessType` text.
    pub const fn eds_name(self) -> &'static str {
        match self {
            Access::Ro => "ro",
            Access::Wo => "wo",
            Access::Rw => "rw",
            Access::Const => "const",
        }
    }
}

/// A value of a fixed-size type.
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(missing_docs)]
pub enum Value {
    Bool(bool),
    U8(u8),
    U16(u16),
    U32(u32),
    U64(u64),
    I8(i8),
    I16(i16),
    I32(i32),
    I64(i64),
    F32(f32),
}

impl Value {
    /// The data type of this value. RT-safe.
    pub const fn data_type(self) -> DataType {
        match self {
            Value::Bool(_) => DataType::Bool,
            Value::U8(_) => DataType::U8,
            Value::U16(_) => DataType::U16,
            Value::U32(_) => DataType::U32,
            Value::U64(_) => DataType::U64,
            Value::I8(_) => DataType::I8,
            Value::I16(_) => DataType::I16,
            Value::I32(_) => DataType::I32,
            Value::I64(_) => DataType::I64,
            Value::F32(_) => DataType::F32,
        }
    }

    /// Little-endian bytes and their count. RT-safe.
    pub fn to_le(self) -> ([u8; 8], usize) {
        let mut b = [0u8; 8];
        let n = match self {
            Value::Bool(v) => {
                b[0] = u8::from(v);
                1
            }
            Value::U8(v) => put(&mut b, &v.to_le_bytes()),
            Value::U16(v) => put(&mut b, &v.to_le_bytes()),
            Value::U32(v) => put(&mut b, &v.to_le_bytes()),
            Value::U64(v) => put(&mut b, &v.to_le_bytes()),
            Value::I8(v) => put(&mut b, &v.to_le_bytes()),
            Value::I16(v) => put(&mut b, &v.to_le_bytes()),
            Value::I32(v) => put(&mut b, &v.to_le_bytes()),
            Value::I64(v) => put(&mut b, &v.to_le_bytes()),
            Value::F32(v) => put(&mut b, &v.to_le_bytes()),
        };
        (b, n)
    }

    /// Decodes little-endian bytes of exactly the type's size. RT-safe.
    pub fn from_le(dt: DataType, b: &[u8]) -> Option<Value> {
        Some(match dt {
            DataType::Bool => Value::Bool(*arr::<1>(b)?.first()? != 0),
            DataType::U8 => Value::U8(u8::from_le_bytes(arr(b)?)),
            DataType::U16 => Value::U16(u16::from_le_bytes(arr(b)?)),
            DataType::U32 => Value::U32(u32::from_le_bytes(arr(b)?)),
            DataType::U64 => Value::U64(u64::from_le_bytes(arr(b)?)),
            DataType::I8 => Value::I8(i8::from_le_bytes(arr(b)?)),
            DataType::I16 => Value::I16(i16::from_le_bytes(arr(b)?)),
            DataType::I32 => Value::I32(i32::from_le_bytes(arr(b)?)),
            DataType::I64 => Value::I64(i64::from_le_bytes(arr(b)?)),
            DataType::F32 => Value::F32(f32::from_le_bytes(arr(b)?)),
            DataType::VisibleString | DataType::Domain => return None,
        })
    }

    /// Numeric comparison of two values of the same type (`None` across types or for NaN).
    /// RT-safe.
    pub fn compare(self, other: Value) -> Option<Ordering> {
        match (self, other) {
            (Value::F32(a), Value::F32(b)) => a.partial_cmp(&b),
            (a, b) if a.data_type() == b.data_type() => Some(a.as_i128()?.cmp(&b.as_i128()?)),
            _ => None,
        }
    }

    fn as_i128(self) -> Option<i128> {
        Some(match self {
            Value::Bool(v) => i128::from(v),
            Value::U8(v) => i128::from(v),
            Value::U16(v) => i128::from(v),
            Value::U32(v) => i128::from(v),
            Value::U64(v) => i128::from(v),
            Value::I8(v) => i128::from(v),
            Value::I16(v) => i128::from(v),
            Value::I32(v) => i128::from(v),
            Value::I64(v) => i128::from(v),
            Value::F32(_) => return None,
        })
    }
}

fn put(b: &mut [u8; 8], src: &[u8]) -> usize {
    b[..src.len()].copy_from_slice(src);
    src.len()
}

fn arr<const N: usize>(b: &[u8]) -> Option<[u8; N]> {
    b.try_into().ok()
}

/// Object code of an index (the EDS `ObjectType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    /// A single variable at subindex 0 (0x7).
    Var,
    /// An array: subindex 0 = count, subs of one type (0x8).
    Array,
    /// A record: subindex 0 = highest subindex, subs of any type (0x9).
    Record,
}

impl ObjectKind {
    /// The CiA 301 object code. RT-safe.
    pub const fn code(self) -> u8 {
        match self {
            ObjectKind::Var => 0x7,
            ObjectKind::Array => 0x8,
            ObjectKind::Record => 0x9,
        }
    }
}

#[derive(Clone, Debug)]
enum Init {
    Scalar(Value),
    Bytes {
        data: Vec<u8>,
        capacity: Option<usize>,
    },
}

/// An entry to insert: built with [`Entry::new`], [`Entry::string`] or [`Entry::domain`] and
/// the builder methods.
#[derive(Clone, Debug)]
pub struct Entry {
    index: u16,
    sub: u8,
    name: String,
    data_type: DataType,
    access: Access,
    pdo_mappable: bool,
    low: Option<Value>,
    high: Option<Value>,
    init: Init,
}

impl Entry {
    /// A fixed-size entry with its initial (and EDS default) value. The value's type must be
    /// `data_type` (checked at insert).
    pub fn new(index: u16, sub: u8, data_type: DataType, access: Access, value: Value) -> Self {
        Entry {
            index,
            sub,
            name: String::new(),
            data_type,
            access,
            pdo_mappable: false,
            low: None,
            high: None,
            init: Init::Scalar(value),
        }
    }

    /// A visible string with capacity `max(text.len(), DEFAULT_STRING_CAPACITY)` unless
    /// [`Entry::capacity`] says otherwise.
    pub fn string(index: u16, sub: u8, access: Access, text: &str) -> Self {
        Entry {
            init: Init::Bytes {
                data: text.as_bytes().to_vec(),
                capacity: None,
            },
            data_type: DataType::VisibleString,
            ..Entry::new(index, sub, DataType::VisibleString, access, Value::U8(0))
        }
    }

    /// A domain of at most `capacity` bytes, initially empty.
    pub fn domain(index: u16, sub: u8, access: Access, capacity: usize) -> Self {
        Entry {
            init: Init::Bytes {
                data: Vec::new(),
                capacity: Some(capacity),
            },
            data_type: DataType::Domain,
            ..Entry::new(index, sub, DataType::Domain, access, Value::U8(0))
        }
    }

    /// A domain of at most `capacity` bytes holding `data` (its EDS default; the insert
    /// refuses data longer than the capacity).
    pub fn domain_with(
        index: u16,
        sub: u8,
        access: Access,
        data: Vec<u8>,
        capacity: usize,
    ) -> Self {
        Entry {
            init: Init::Bytes {
                data,
                capacity: Some(capacity),
            },
            ..Entry::domain(index, sub, access, capacity)
        }
    }

    /// Sets the parameter name (EDS `ParameterName`).
    pub fn name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// Limits enforced on SDO writes (same type as the entry, `min <= max`; checked at insert).
    pub fn range(mut self, min: Value, max: Value) -> Self {
        self.low = Some(min);
        self.high = Some(max);
        self
    }

    /// Whether the entry may be mapped into a PDO.
    pub fn pdo_mappable(mut self, mappable: bool) -> Self {
        self.pdo_mappable = mappable;
        self
    }

    /// Byte capacity of a string or domain (ignored for fixed-size types).
    pub fn capacity(mut self, capacity: usize) -> Self {
        if let Init::Bytes { capacity: c, .. } = &mut self.init {
            *c = Some(capacity);
        }
        self
    }

    /// Index of this entry.
    pub fn index(&self) -> u16 {
        self.index
    }
    /// Subindex of this entry.
    pub fn sub(&self) -> u8 {
        self.sub
    }
}

#[derive(Clone, Debug)]
struct Slot {
    index: u16,
    sub: u8,
    name: String,
    data_type: DataType,
    access: Access,
    pdo_mappable: bool,
    low: Option<Value>,
    high: Option<Value>,
    /// Fixed length: the type size, or the capacity of a string/domain.
    buf: Vec<u8>,
    len: usize,
    default: Vec<u8>,
    changed: bool,
}

impl Slot {
    fn key(&self) -> (u16, u8) {
        (self.index, self.sub)
    }
    fn bytes(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or(&[])
    }
}

#[derive(Clone, Debug)]
struct ObjectDecl {
    index: u16,
    kind: ObjectKind,
    name: String,
}

/// A read-only view of one entry.
#[derive(Clone, Copy, Debug)]
pub struct EntryInfo<'a> {
    /// Index.
    pub index: u16,
    /// Subindex.
    pub sub: u8,
    /// Parameter name.
    pub name: &'a str,
    /// Data type.
    pub data_type: DataType,
    /// SDO access rights.
    pub access: Access,
    /// May be mapped into a PDO.
    pub pdo_mappable: bool,
    /// Lower limit for SDO writes.
    pub low: Option<Value>,
    /// Upper limit for SDO writes.
    pub high: Option<Value>,
    /// Current value bytes (little-endian).
    pub value: &'a [u8],
    /// Value at insert time (the EDS default).
    pub default: &'a [u8],
    /// Byte capacity (the type size for fixed-size types).
    pub capacity: usize,
}

impl<'a> EntryInfo<'a> {
    fn of(s: &'a Slot) -> Self {
        EntryInfo {
            index: s.index,
            sub: s.sub,
            name: &s.name,
            data_type: s.data_type,
            access: s.access,
            pdo_mappable: s.pdo_mappable,
            low: s.low,
            high: s.high,
            value: s.bytes(),
            default: &s.default,
            capacity: s.buf.len(),
        }
    }
}

/// A read-only view of one object (index).
#[derive(Clone, Copy, Debug)]
pub struct ObjectInfo<'a> {
    /// Index.
    pub index: u16,
    /// Object name (declared, or the name of subindex 0).
    pub name: &'a str,
    /// Object code.
    pub kind: ObjectKind,
}

/// The object dictionary.
#[derive(Clone, Debug, Default)]
pub struct ObjectDictionary {
    slots: Vec<Slot>,
    objects: Vec<ObjectDecl>,
    changed: usize,
    /// Open-addressing hash table of (key, position in `slots`), key [`lookup_key`] (a free
    /// bucket has [`FREE_BUCKET`]), at most half full; rebuilt by every insert. A lookup is
    /// one or two probes instead of a binary search (the drives read and write a few dozen
    /// entries per SYNC).
    lookup: Vec<(u32, u32)>,
}

/// The key of a free bucket: no (index, sub) has it (a key uses 24 bits).
const FREE_BUCKET: u32 = u32::MAX;

/// (index, sub) as one key of the lookup table.
fn lookup_key(index: u16, sub: u8) -> u32 {
    (u32::from(index) << 8) | u32::from(sub)
}

/// Home bucket of `key` in a table of `mask + 1` buckets (Fibonacci hashing).
fn lookup_home(key: u32, mask: usize) -> usize {
    (key.wrapping_mul(0x9E37_79B9) >> 8) as usize & mask
}

fn od_err(index: u16, sub: u8, reason: &'static str) -> CanOpenError {
    CanOpenError::InvalidEntry { index, sub, reason }
}

/// True for a PDO mapping parameter index (RPDO 0x1600..=0x17FF, TPDO 0x1A00..=0x1BFF).
pub const fn is_pdo_mapping_index(index: u16) -> bool {
    matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF)
}

impl ObjectDictionary {
    /// An empty dictionary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Inserts one entry. Not RT-safe (allocates). Errors on duplicates and on values or
    /// limits whose type differs from the entry's.
    pub fn insert(&mut self, e: Entry) -> Result<(), CanOpenError> {
        let (index, sub) = (e.index, e.sub);
        let (buf, len) = match e.init {
            Init::Scalar(v) => {
                if v.data_type() != e.data_type {
                    return Err(od_err(index, sub, "value type differs from data type"));
                }
                let (b, n) = v.to_le();
                (b[..n].to_vec(), n)
            }
            Init::Bytes { data, capacity } => {
                if e.data_type.size().is_some() {
                    return Err(od_err(
                        index,
                        sub,
                        "string or domain value for a fixed-size type",
                    ));
                }
                let cap = capacity.unwrap_or(data.len().max(DEFAULT_STRING_CAPACITY));
                if data.len() > cap {
                    return Err(od_err(index, sub, "initial value longer than capacity"));
                }
                let mut buf = vec![0u8; cap];
                buf[..data.len()].copy_from_slice(&data);
                (buf, data.len())
            }
        };
        for lim in [e.low, e.high].into_iter().flatten() {
            if lim.data_type() != e.data_type {
                return Err(od_err(index, sub, "limit type differs from data type"));
            }
        }
        if let (Some(lo), Some(hi)) = (e.low, e.high) {
            if lo.compare(hi) != Some(Ordering::Less) && lo.compare(hi) != Some(Ordering::Equal) {
                return Err(od_err(index, sub, "low limit above high limit"));
            }
        }
        let pos = match self.slots.binary_search_by(|s| s.key().cmp(&(index, sub))) {
            Ok(_) => return Err(CanOpenError::DuplicateEntry { index, sub }),
            Err(p) => p,
        };
        let default = buf[..len].to_vec();
        self.slots.insert(
            pos,
            Slot {
                index,
                sub,
                name: e.name,
                data_type: e.data_type,
                access: e.access,
                pdo_mappable: e.pdo_mappable,
                low: e.low,
                high: e.high,
                buf,
                len,
                default,
                changed: false,
            },
        );
        self.rebuild_lookup();
        Ok(())
    }

    // Positions after an insert shift: the table is rebuilt (construction time, O(n)).
    fn rebuild_lookup(&mut self) {
        let buckets = (self.slots.len() * 2).next_power_of_two().max(16);
        let mask = buckets - 1;
        self.lookup.clear();
        self.lookup.resize(buckets, (FREE_BUCKET, 0));
        for (p, s) in self.slots.iter().enumerate() {
            let key = lookup_key(s.index, s.sub);
            let mut b = lookup_home(key, mask);
            while self.lookup[b].0 != FREE_BUCKET {
                b = (b + 1) & mask;
            }
            self.lookup[b] = (key, p as u32);
        }
    }

    /// Inserts a visible string at (index, sub). Not RT-safe.
    pub fn insert_string(
        &mut self,
        index: u16,
        sub: u8,
        access: Access,
        text: &str,
    ) -> Result<(), CanOpenError> {
        self.insert(Entry::string(index, sub, access, text))
    }

    /// Declares the object code and name of `index` (for records and arrays; a plain variable
    /// needs no declaration). Not RT-safe.
    pub fn declare_object(
        &mut self,
        index: u16,
        kind: ObjectKind,
        name: impl Into<String>,
    ) -> Result<(), CanOpenError> {
        let decl = ObjectDecl {
            index,
            kind,
            name: name.into(),
        };
        match self.objects.binary_search_by_key(&index, |o| o.index) {
            Ok(p) => self.objects[p] = decl,
            Err(p) => self.objects.insert(p, decl),
        }
        Ok(())
    }

    /// Inserts a record or array: declares it, inserts `subs` (whose index must be `index`)
    /// and, unless `subs` has one, a read-only UNSIGNED8 subindex 0 holding the highest
    /// subindex. Not RT-safe.
    pub fn insert_record(
        &mut self,
        index: u16,
        kind: ObjectKind,
        name: impl Into<String>,
        subs: impl IntoIterator<Item = Entry>,
    ) -> Result<(), CanOpenError> {
        self.declare_object(index, kind, name)?;
        let mut highest = 0u8;
        let mut has_sub0 = false;
        for e in subs {
            if e.index != index {
                return Err(od_err(e.index, e.sub, "record member with another index"));
            }
            highest = highest.max(e.sub);
            has_sub0 |= e.sub == 0;
            self.insert(e)?;
        }
        if !has_sub0 {
            self.insert(
                Entry::new(index, 0, DataType::U8, Access::Ro, Value::U8(highest))
                    .name("Highest sub-index supported"),
            )?;
        }
        Ok(())
    }

    /// Number of entries. RT-safe.
    pub fn len(&self) -> usize {
        self.slots.len()
    }
    /// True when the dictionary has no entries. RT-safe.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Position of (index, sub), or the abort an SDO access gets. RT-safe.
    fn find(&self, index: u16, sub: u8) -> Result<usize, SdoAbort> {
        let mask = self.lookup.len().wrapping_sub(1);
        if !self.lookup.is_empty() {
            // At most half full: the probe ends at a free bucket.
            let key = lookup_key(index, sub);
            let mut b = lookup_home(key, mask);
            while let Some(&(k, p)) = self.lookup.get(b) {
                if k == key {
                    return Ok(p as usize);
                }
                if k == FREE_BUCKET {
                    break;
                }
                b = (b + 1) & mask;
            }
        }
        // Absent (or no table yet): the sorted slots tell which abort it is.
        match self.slots.binary_search_by(|s| s.key().cmp(&(index, sub))) {
            Ok(p) => Ok(p),
            Err(p) => {
                // The neighbours tell whether the index exists at all.
                let has_index = p
                    .checked_sub(1)
                    .and_then(|q| self.slots.get(q))
                    .is_some_and(|s| s.index == index)
                    || self.slots.get(p).is_some_and(|s| s.index == index);
                Err(if has_index {
                    SdoAbort::NO_SUBINDEX
                } else {
                    SdoAbort::NO_OBJECT
                })
            }
        }
    }

    fn slot(&self, index: u16, sub: u8) -> Result<&Slot, SdoAbort> {
        let p = self.find(index, sub)?;
        self.slots.get(p).ok_or(SdoAbort::NO_OBJECT)
    }

    fn slot_mut(&mut self, index: u16, sub: u8) -> Result<&mut Slot, SdoAbort> {
        let p = self.find(index, sub)?;
        self.slots.get_mut(p).ok_or(SdoAbort::NO_OBJECT)
    }

    /// True when (index, sub) exists. RT-safe.
    pub fn contains(&self, index: u16, sub: u8) -> bool {
        self.find(index, sub).is_ok()
    }

    /// True when any subindex of `index` exists. RT-safe.
    pub fn contains_object(&self, index: u16) -> bool {
        !matches!(self.find(index, 0), Err(SdoAbort::NO_OBJECT))
    }

    /// Metadata and value of one entry. RT-safe.
    pub fn entry(&self, index: u16, sub: u8) -> Result<EntryInfo<'_>, SdoAbort> {
        self.slot(index, sub).map(EntryInfo::of)
    }

    /// All entries in (index, sub) order.
    pub fn entries(&self) -> impl Iterator<Item = EntryInfo<'_>> + '_ {
        self.slots.iter().map(EntryInfo::of)
    }

    /// The entries of one index in subindex order.
    pub fn entries_of(&self, index: u16) -> impl Iterator<Item = EntryInfo<'_>> + '_ {
        let start = self.slots.partition_point(|s| s.index < index);
        let end = self.slots.partition_point(|s| s.index <= index);
        self.slots
            .get(start..end)
            .unwrap_or(&[])
            .iter()
            .map(EntryInfo::of)
    }

    /// All objects (distinct indices) in index order, with their object code: declared, or
    /// `Var` for an undeclared index holding only subindex 0, else `Record`.
    pub fn objects(&self) -> impl Iterator<Item = ObjectInfo<'_>> + '_ {
        let mut last: Option<u16> = None;
        self.slots.iter().filter_map(move |s| {
            if last == Some(s.index) {
                return None;
            }
            last = Some(s.index);
            Some(self.object(s.index))
        })
    }

    fn object(&self, index: u16) -> ObjectInfo<'_> {
        if let Ok(p) = self.objects.binary_search_by_key(&index, |o| o.index) {
            if let Some(d) = self.objects.get(p) {
                return ObjectInfo {
                    index,
                    name: &d.name,
                    kind: d.kind,
                };
            }
        }
        let mut subs = self.entries_of(index);
        let first = subs.next();
        let only_sub0 = first.is_some_and(|e| e.sub == 0) && subs.next().is_none();
        ObjectInfo {
            index,
            name: first.map_or("", |e| e.name),
            kind: if only_sub0 {
                ObjectKind::Var
            } else {
                ObjectKind::Record
            },
        }
    }

    // ---- application access (bypasses access rights) ----

    fn get_value(&self, index: u16, sub: u8, dt: DataType) -> Result<Value, SdoAbort> {
        let s = self.slot(index, sub)?;
        if s.data_type != dt {
            return Err(SdoAbort::LENGTH_MISMATCH);
        }
        Value::from_le(dt, s.bytes()).ok_or(SdoAbort::LENGTH_MISMATCH)
    }

    /// Sets a fixed-size value from the application (no access or range check; the type must
    /// match: else 0x06070010). Does not mark the entry changed. RT-safe.
    pub fn set_value(&mut self, index: u16, sub: u8, v: Value) -> Result<(), SdoAbort> {
        let s = self.slot_mut(index, sub)?;
        if s.data_type != v.data_type() {
            return Err(SdoAbort::LENGTH_MISMATCH);
        }
        let (b, n) = v.to_le();
        let dst = s.buf.get_mut(..n).ok_or(SdoAbort::LENGTH_MISMATCH)?;
        dst.copy_from_slice(&b[..n]);
        s.len = n;
        Ok(())
    }

    /// The current value of a fixed-size entry. RT-safe.
    pub fn get_value_any(&self, index: u16, sub: u8) -> Result<Value, SdoAbort> {
        let s = self.slot(index, sub)?;
        Value::from_le(s.data_type, s.bytes()).ok_or(SdoAbort::LENGTH_MISMATCH)
    }

    /// The current value bytes of any entry, without access check. RT-safe.
    pub fn get_bytes(&self, index: u16, sub: u8) -> Result<&[u8], SdoAbort> {
        self.slot(index, sub).map(Slot::bytes)
    }

    /// A visible string's text (0x06070010 if it is not a string or not UTF-8). RT-safe.
    pub fn get_str(&self, index: u16, sub: u8) -> Result<&str, SdoAbort> {
        let s = self.slot(index, sub)?;
        if s.data_type != DataType::VisibleString {
            return Err(SdoAbort::LENGTH_MISMATCH);
        }
        core::str::from_utf8(s.bytes()).map_err(|_| SdoAbort::LENGTH_MISMATCH)
    }

    /// Replaces the raw bytes of any entry from the application (no access or range check).
    /// A fixed-size entry needs exactly its size; a string or domain at most its capacity.
    /// Does not mark the entry changed. RT-safe.
    pub fn set_bytes(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        let s = self.slot_mut(index, sub)?;
        check_len(s, data.len())?;
        store(s, data)
    }

    /// Sets a visible string from the application (at most its capacity). RT-safe.
    pub fn set_str(&mut self, index: u16, sub: u8, text: &str) -> Result<(), SdoAbort> {
        let s = self.slot_mut(index, sub)?;
        if s.data_type != DataType::VisibleString {
            return Err(SdoAbort::LENGTH_MISMATCH);
        }
        check_len(s, text.len())?;
        store(s, text.as_bytes())
    }

    // ---- SDO access (enforces access rights, lengths and limits) ----

    /// SDO upload: copies the value of (index, sub) into `out` and returns its length.
    /// Aborts: 0x06020000, 0x06090011, 0x06010001 (write-only), 0x05040005 (`out` too
    /// small). RT-safe.
    pub fn read_bytes(&self, index: u16, sub: u8, out: &mut [u8]) -> Result<usize, SdoAbort> {
        let s = self.slot(index, sub)?;
        if !s.access.readable() {
            return Err(SdoAbort::WRITE_ONLY);
        }
        let b = s.bytes();
        let dst = out.get_mut(..b.len()).ok_or(SdoAbort::OUT_OF_MEMORY)?;
        dst.copy_from_slice(b);
        Ok(b.len())
    }

    /// Checks that (index, sub) exists and is writable over SDO, as an SDO server does when
    /// a segmented download starts. RT-safe.
    pub fn check_sdo_writable(&self, index: u16, sub: u8) -> Result<(), SdoAbort> {
        let s = self.slot(index, sub)?;
        if s.access.writable() {
            Ok(())
        } else {
            Err(SdoAbort::READ_ONLY)
        }
    }

    /// Checks that (index, sub) exists and is readable over SDO, and returns its current
    /// length. RT-safe.
    pub fn check_sdo_readable(&self, index: u16, sub: u8) -> Result<usize, SdoAbort> {
        let s = self.slot(index, sub)?;
        if s.access.readable() {
            Ok(s.len)
        } else {
            Err(SdoAbort::WRITE_ONLY)
        }
    }

    /// The SDO-side size of a fixed-size entry (`None` for strings and domains, or when the
    /// entry is missing). RT-safe.
    pub fn fixed_size(&self, index: u16, sub: u8) -> Option<usize> {
        self.slot(index, sub).ok().and_then(|s| s.data_type.size())
    }

    /// SDO download without an application hook: see
    /// [`ObjectDictionary::write_bytes_from_sdo_checked`]. RT-safe.
    pub fn write_bytes_from_sdo(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), SdoAbort> {
        self.write_bytes_from_sdo_checked(index, sub, data, &mut accept_all)
    }

    /// SDO download: validates `data` for (index, sub), lets `hook` veto it, stores it and
    /// marks the entry changed. In order: 0x06020000 no object, 0x06090011 no subindex,
    /// 0x06010002 read-only/const, 0x06070012/0x06070013 too long/short, 0x06090030 invalid
    /// boolean, 0x06090031/0x06090032 above/below the limits, then the CiA 301 rules of the
    /// communication area ([`crate::rules::check_sdo_write`]: PDO configuration, 0x1003,
    /// 0x1005, 0x1016, 0x1029), then whatever `hook` returns (e.g. 0x06090030 or
    /// 0x08000022). RT-safe if `hook` is.
    pub fn write_bytes_from_sdo_checked<H>(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
        hook: &mut H,
    ) -> Result<(), SdoAbort>
    where
        H: FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort> + ?Sized,
    {
        let s = self.slot(index, sub)?;
        if !s.access.writable() {
            return Err(SdoAbort::READ_ONLY);
        }
        check_len(s, data.len())?;
        if let Some(v) = Value::from_le(s.data_type, data) {
            if let Value::Bool(_) = v {
                if data.first().is_some_and(|b| *b > 1) {
                    return Err(SdoAbort::VALUE_RANGE);
                }
            }
            if let Some(hi) = s.high {
                if v.compare(hi) == Some(Ordering::Greater) {
                    return Err(SdoAbort::VALUE_TOO_HIGH);
                }
            }
            if let Some(lo) = s.low {
                if v.compare(lo) == Some(Ordering::Less) {
                    return Err(SdoAbort::VALUE_TOO_LOW);
                }
            }
        }
        crate::rules::check_sdo_write(self, index, sub, data)?;
        hook(index, sub, data)?;
        let s = self.slot_mut(index, sub)?;
        store(s, data)?;
        if !s.changed {
            s.changed = true;
            self.changed += 1;
        }
        Ok(())
    }

    // ---- change tracking (SDO writes only) ----

    /// True when an SDO write changed (index, sub) since the flag was last taken. RT-safe.
    pub fn is_changed(&self, index: u16, sub: u8) -> bool {
        self.slot(index, sub).is_ok_and(|s| s.changed)
    }

    /// Returns and clears the changed flag of (index, sub). RT-safe.
    pub fn take_changed(&mut self, index: u16, sub: u8) -> bool {
        match self.slot_mut(index, sub) {
            Ok(s) if s.changed => {
                s.changed = false;
                self.changed = self.changed.saturating_sub(1);
                true
            }
            _ => false,
        }
    }

    /// Restores every fixed-size entry with an index in `indices` to its value at insert time
    /// (the EDS default) and clears the changed flags of all entries in the range, in place
    /// (NMT reset communication for 0x1000..=0x1FFF). Strings and domains keep their value
    /// (identity texts the application set). RT-safe: no allocation, a binary search and one
    /// pass over the range.
    pub fn restore_defaults(&mut self, indices: core::ops::RangeInclusive<u16>) {
        let start = self.slots.partition_point(|s| s.index < *indices.start());
        let end = self.slots.partition_point(|s| s.index <= *indices.end());
        let mut cleared = 0usize;
        for s in self.slots.get_mut(start..end).unwrap_or(&mut []) {
            let n = s.default.len().min(s.buf.len());
            if s.data_type.size().is_none() {
                // Strings and domains keep their value.
            } else if let (Some(dst), Some(src)) = (s.buf.get_mut(..n), s.default.get(..n)) {
                dst.copy_from_slice(src);
                s.len = n;
            }
            if s.changed {
                s.changed = false;
                cleared += 1;
            }
        }
        self.changed = self.changed.saturating_sub(cleared);
    }

    /// True when any entry is marked changed (O(1)). RT-safe.
    pub fn has_changes(&self) -> bool {
        self.changed > 0
    }

    /// Returns and clears the first changed entry in (index, sub) order. O(n) scan; call it
    /// only when [`ObjectDictionary::has_changes`] is true. RT-safe.
    pub fn take_next_changed(&mut self) -> Option<(u16, u8)> {
        if self.changed == 0 {
            return None;
        }
        let s = self.slots.iter_mut().find(|s| s.changed)?;
        s.changed = false;
        self.changed = self.changed.saturating_sub(1);
        Some((s.index, s.sub))
    }
}

/// Length rules shared by application and SDO writes.
fn check_len(s: &Slot, len: usize) -> Result<(), SdoAbort> {
    match s.data_type.size() {
        Some(n) if len > n => Err(SdoAbort::LENGTH_TOO_HIGH),
        Some(n) if len < n => Err(SdoAbort::LENGTH_TOO_LOW),
        Some(_) => Ok(()),
        None if len > s.buf.len() => Err(SdoAbort::LENGTH_TOO_HIGH),
        None => Ok(()),
    }
}

fn store(s: &mut Slot, data: &[u8]) -> Result<(), SdoAbort> {
    let dst = s
        .buf
        .get_mut(..data.len())
        .ok_or(SdoAbort::LENGTH_TOO_HIGH)?;
    dst.copy_from_slice(data);
    s.len = data.len();
    Ok(())
}

/// A write hook that accepts everything.
pub fn accept_all(_index: u16, _sub: u8, _data: &[u8]) -> Result<(), SdoAbort> {
    Ok(())
}

macro_rules! typed {
    ($get:ident, $set:ident, $t:ty, $var:ident, $dt:ident) => {
        impl ObjectDictionary {
            #[doc = concat!("Reads a ", stringify!($dt), " entry (0x06070010 on a type mismatch). RT-safe.")]
            pub fn $get(&self, index: u16, sub: u8) -> Result<$t, SdoAbort> {
                match self.get_value(index, sub, DataType::$dt)? {
                    Value::$var(v) => Ok(v),
                    _ => Err(SdoAbort::LENGTH_MISMATCH),
                }
            }
            #[doc = concat!("Writes a ", stringify!($dt), " entry from the application (no access or range check). RT-safe.")]
            pub fn $set(&mut self, index: u16, sub: u8, v: $t) -> Result<(), SdoAbort> {
                self.set_value(index, sub, Value::$var(v))
            }
        }
    };
}

typed!(get_bool, set_bool, bool, Bool, Bool);
typed!(get_u8, set_u8, u8, U8, U8);
typed!(get_u16, set_u16, u16, U16, U16);
typed!(get_u32, set_u32, u32, U32, U32);
typed!(get_u64, set_u64, u64, U64, U64);
typed!(get_i8, set_i8, i8, I8, I8);
typed!(get_i16, set_i16, i16, I16, I16);
typed!(get_i32, set_i32, i32, I32, I32);
typed!(get_i64, set_i64, i64, I64, I64);
typed!(get_f32, set_f32, f32, F32, F32);

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(
            Entry::new(0x6040, 0, DataType::U16, Access::Rw, Value::U16(0))
                .name("Controlword")
                .range(Value::U16(0), Value::U16(0x7FFF))
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6041, 0, DataType::U16, Access::Ro, Value::U16(0)).pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6064, 0, DataType::I32, Access::Ro, Value::I32(0)).pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x2000, 0, DataType::F32, Access::Rw, Value::F32(1.5))
                .range(Value::F32(-2.0), Value::F32(2.0)),
        )
        .unwrap();
        od.insert(
            Entry::new(0x2001, 0, DataType::I16, Access::Rw, Value::I16(0))
                .range(Value::I16(-100), Value::I16(100)),
        )
        .unwrap();
        od.insert_string(0x1008, 0, Access::Const, "drive").unwrap();
        od.insert(Entry::domain(0x2002, 0, Access::Rw, 16)).unwrap();
        od
    }

    #[test]
    fn every_entry_is_found_after_inserts_in_any_order() {
        // 600 entries in a scrambled order (collisions and wrapped probes in the table):
        // after each insert every entry so far reads its own value, absent ones the right
        // abort.
        let mut od = ObjectDictionary::new();
        let mut keys: Vec<(u16, u8)> = (0..600u32)
            .map(|i| (0x2000 + (i / 40) as u16 * 0x11, (i % 40) as u8 * 3))
            .collect();
        let mut x = 12345u32;
        for i in (1..keys.len()).rev() {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            keys.swap(i, (x >> 8) as usize % (i + 1));
        }
        let value = |index: u16, sub: u8| (u32::from(index) << 8) | u32::from(sub);
        for (n, &(index, sub)) in keys.iter().enumerate() {
            od.insert(Entry::new(
                index,
                sub,
                DataType::U32,
                Access::Rw,
                Value::U32(value(index, sub)),
            ))
            .unwrap();
            if n % 97 == 0 || n == keys.len() - 1 {
                for &(i, s) in &keys[..=n] {
                    assert_eq!(od.get_u32(i, s), Ok(value(i, s)), "0x{i:04X}:{s}");
                }
            }
        }
        assert_eq!(od.len(), 600);
        assert_eq!(od.get_u32(0x2000, 1), Err(SdoAbort::NO_SUBINDEX));
        assert_eq!(od.get_u32(0x2001, 0), Err(SdoAbort::NO_OBJECT));
        assert_eq!(
            ObjectDictionary::new().get_u32(0x1000, 0),
            Err(SdoAbort::NO_OBJECT)
        );
        // A copy finds the same entries.
        let copy = od.clone();
        for &(i, s) in &keys {
            assert_eq!(copy.get_u32(i, s), Ok(value(i, s)));
        }
    }

    #[test]
    fn insert_validation() {
        let mut od = od();
        assert_eq!(
            od.insert(Entry::new(
                0x6040,
                0,
                DataType::U16,
                Access::Rw,
                Value::U16(0)
            )),
            Err(CanOpenError::DuplicateEntry {
                index: 0x6040,
                sub: 0
            })
        );
        assert!(od
            .insert(Entry::new(
                0x3000,
                0,
                DataType::U16,
                Access::Rw,
                Value::U8(0)
            ))
            .is_err());
        assert!(od
            .insert(
                Entry::new(0x3000, 0, DataType::U16, Access::Rw, Value::U16(0))
                    .range(Value::U16(5), Value::U16(1))
            )
            .is_err());
        assert!(od
            .insert(
                Entry::new(0x3000, 0, DataType::U16, Access::Rw, Value::U16(0))
                    .range(Value::U8(0), Value::U8(1))
            )
            .is_err());
        assert!(od
            .insert(Entry::string(0x3001, 0, Access::Rw, "too long").capacity(3))
            .is_err());
        // Inserting out of order keeps lookups working.
        od.insert(Entry::new(
            0x1000,
            0,
            DataType::U32,
            Access::Ro,
            Value::U32(0x192),
        ))
        .unwrap();
        assert_eq!(od.get_u32(0x1000, 0).unwrap(), 0x192);
        let keys: Vec<_> = od.entries().map(|e| (e.index, e.sub)).collect();
        let mut sorted = keys.clone();
        sorted.sort();
        assert_eq!(keys, sorted);
    }

    #[test]
    fn typed_access_and_mismatch() {
        let mut od = od();
        od.set_u16(0x6041, 0, 0x0237).unwrap(); // application bypasses Ro
        assert_eq!(od.get_u16(0x6041, 0).unwrap(), 0x0237);
        assert_eq!(od.get_u32(0x6041, 0), Err(SdoAbort::LENGTH_MISMATCH));
        assert_eq!(od.set_u8(0x6041, 0, 1), Err(SdoAbort::LENGTH_MISMATCH));
        assert_eq!(od.get_f32(0x2000, 0).unwrap(), 1.5);
        od.set_i32(0x6064, 0, -7).unwrap();
        assert_eq!(od.get_bytes(0x6064, 0).unwrap(), &(-7i32).to_le_bytes());
        assert_eq!(od.get_u16(0x7000, 0), Err(SdoAbort::NO_OBJECT));
        assert_eq!(od.get_u16(0x6040, 1), Err(SdoAbort::NO_SUBINDEX));
        assert_eq!(od.get_str(0x1008, 0).unwrap(), "drive");
        od.set_str(0x1008, 0, "drive two").unwrap();
        assert_eq!(od.get_str(0x1008, 0).unwrap(), "drive two");
        assert_eq!(
            od.set_str(0x1008, 0, &"x".repeat(33)),
            Err(SdoAbort::LENGTH_TOO_HIGH)
        );
        assert!(!od.has_changes(), "application writes do not mark changes");
    }

    #[test]
    fn sdo_read_write_rules() {
        let mut od = od();
        let mut buf = [0u8; 8];
        assert_eq!(od.read_bytes(0x1008, 0, &mut buf), Ok(5));
        assert_eq!(&buf[..5], b"drive");
        assert_eq!(
            od.read_bytes(0x1008, 0, &mut buf[..2]),
            Err(SdoAbort::OUT_OF_MEMORY)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1008, 0, b"x"),
            Err(SdoAbort::READ_ONLY)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x6041, 0, &[0, 0]),
            Err(SdoAbort::READ_ONLY)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x6040, 0, &[0, 0x80]),
            Err(SdoAbort::VALUE_TOO_HIGH)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x2001, 0, &(-101i16).to_le_bytes()),
            Err(SdoAbort::VALUE_TOO_LOW)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x2001, 0, &(101i16).to_le_bytes()),
            Err(SdoAbort::VALUE_TOO_HIGH)
        );
        od.write_bytes_from_sdo(0x2001, 0, &(-100i16).to_le_bytes())
            .unwrap();
        assert_eq!(od.get_i16(0x2001, 0).unwrap(), -100);
        assert_eq!(
            od.write_bytes_from_sdo(0x2000, 0, &2.5f32.to_le_bytes()),
            Err(SdoAbort::VALUE_TOO_HIGH)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x2000, 0, &(-3.0f32).to_le_bytes()),
            Err(SdoAbort::VALUE_TOO_LOW)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x2002, 0, &[0; 17]),
            Err(SdoAbort::LENGTH_TOO_HIGH)
        );
        od.write_bytes_from_sdo(0x2002, 0, &[1, 2, 3]).unwrap();
        assert_eq!(od.get_bytes(0x2002, 0).unwrap(), &[1, 2, 3]);
        // Changed flags.
        assert!(od.is_changed(0x2001, 0));
        assert!(od.take_changed(0x2001, 0));
        assert!(!od.take_changed(0x2001, 0));
        assert_eq!(od.take_next_changed(), Some((0x2002, 0)));
        assert_eq!(od.take_next_changed(), None);
        // A vetoing hook leaves the value alone.
        let mut veto = |_: u16, _: u8, _: &[u8]| Err(SdoAbort::DEVICE_STATE);
        assert_eq!(
            od.write_bytes_from_sdo_checked(0x2001, 0, &[5, 0], &mut veto),
            Err(SdoAbort::DEVICE_STATE)
        );
        assert_eq!(od.get_i16(0x2001, 0).unwrap(), -100);
        assert!(!od.has_changes());
    }

    #[test]
    fn records_and_objects() {
        let mut od = od();
        od.insert_record(
            0x1018,
            ObjectKind::Record,
            "Identity",
            (1..=4).map(|s| {
                Entry::new(
                    0x1018,
                    s,
                    DataType::U32,
                    Access::Ro,
                    Value::U32(u32::from(s)),
                )
            }),
        )
        .unwrap();
        assert_eq!(od.get_u8(0x1018, 0).unwrap(), 4);
        assert_eq!(od.get_u32(0x1018, 3).unwrap(), 3);
        assert_eq!(od.get_u32(0x1018, 5), Err(SdoAbort::NO_SUBINDEX));
        let o: Vec<_> = od.objects().map(|o| (o.index, o.kind)).collect();
        assert!(o.contains(&(0x1018, ObjectKind::Record)));
        assert!(o.contains(&(0x6040, ObjectKind::Var)));
        assert_eq!(od.entries_of(0x1018).count(), 5);
        assert!(od.contains_object(0x1018) && !od.contains_object(0x1019));
        assert!(od
            .insert_record(
                0x2100,
                ObjectKind::Array,
                "x",
                [Entry::new(
                    0x2101,
                    1,
                    DataType::U8,
                    Access::Ro,
                    Value::U8(0)
                )]
            )
            .is_err());
    }

    #[test]
    fn pdo_mapping_writes_checked() {
        let mut od = od();
        let node = crate::NodeId::new(1).unwrap();
        crate::pdo::insert_pdo_objects(&mut od, node, &[], &[]).unwrap();
        // Mappable object: ok.
        od.write_bytes_from_sdo(0x1A00, 1, &0x6041_0010u32.to_le_bytes())
            .unwrap();
        // Not mappable / missing / too long / not byte-aligned.
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 2, &0x2001_0010u32.to_le_bytes()),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 2, &0x6FFF_0010u32.to_le_bytes()),
            Err(SdoAbort::NO_OBJECT)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 2, &0x6041_0020u32.to_le_bytes()),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 2, &0x6064_000Cu32.to_le_bytes()),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        // Read-only object in an RPDO; dummy only in an RPDO.
        assert_eq!(
            od.write_bytes_from_sdo(0x1600, 1, &0x6041_0010u32.to_le_bytes()),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        od.write_bytes_from_sdo(0x1600, 1, &0x0006_0010u32.to_le_bytes())
            .unwrap();
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 2, &0x0006_0010u32.to_le_bytes()),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        // Count: more than 64 bits, more than 8 entries.
        for sub in 2..=5 {
            od.write_bytes_from_sdo(0x1A00, sub, &0x6064_0020u32.to_le_bytes())
                .unwrap();
        }
        od.write_bytes_from_sdo(0x1A00, 0, &[2]).unwrap();
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 0, &[3]),
            Err(SdoAbort::PDO_LENGTH_EXCEEDED)
        );
        assert_eq!(
            od.write_bytes_from_sdo(0x1A00, 0, &[9]),
            Err(SdoAbort::VALUE_TOO_HIGH)
        );
        assert_eq!(od.get_u8(0x1A00, 0).unwrap(), 2);
    }

    #[test]
    fn data_type_codes() {
        for dt in [
            DataType::Bool,
            DataType::U8,
            DataType::U16,
            DataType::U32,
            DataType::U64,
            DataType::I8,
            DataType::I16,
            DataType::I32,
            DataType::I64,
            DataType::F32,
            DataType::VisibleString,
            DataType::Domain,
        ] {
            assert_eq!(DataType::from_code(dt.code()), Some(dt));
        }
        assert_eq!(DataType::U32.code(), 7);
        assert_eq!(DataType::VisibleString.code(), 9);
    }
}
