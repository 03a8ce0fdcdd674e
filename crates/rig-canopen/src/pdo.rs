//! PDOs: mapping and communication parameters, packing without allocation, transmission-type
//! semantics ([`TpdoTrigger`]) and the synchronous RPDO latch ([`RpdoLatch`]).
//!
//! Only byte-aligned mapping entries (8, 16, 24, ... bits, at most the object's size) are
//! supported. Dummy entries (index 0x0001..=0x0007) are skipped on receive and sent as zeros.

use crate::cob::{self, NodeId};
use crate::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use crate::{CanOpenError, SdoAbort};

/// Most entries one PDO maps.
pub const MAX_MAPPED: usize = 8;

/// Receive or transmit PDO.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PdoKind {
    /// Received by this node (0x1400.. / 0x1600..).
    Rpdo,
    /// Transmitted by this node (0x1800.. / 0x1A00..).
    Tpdo,
}

impl PdoKind {
    /// Communication parameter index of PDO `num` (1..=4). RT-safe.
    pub const fn comm_index(self, num: u8) -> Result<u16, CanOpenError> {
        if num < 1 || num > 4 {
            return Err(CanOpenError::InvalidPdoNumber(num));
        }
        Ok(match self {
            PdoKind::Rpdo => 0x1400,
            PdoKind::Tpdo => 0x1800,
        } + (num as u16 - 1))
    }
    /// Mapping parameter index of PDO `num` (1..=4). RT-safe.
    pub const fn mapping_index(self, num: u8) -> Result<u16, CanOpenError> {
        match self.comm_index(num) {
            Ok(i) => Ok(i + 0x200),
            Err(e) => Err(e),
        }
    }
    /// Default COB-ID of PDO `num` (1..=4) of `node` in the predefined connection set.
    pub const fn default_cob_id(self, num: u8, node: NodeId) -> Result<u16, CanOpenError> {
        let id = match self {
            PdoKind::Rpdo => cob::rpdo(num, node),
            PdoKind::Tpdo => cob::tpdo(num, node),
        };
        match id {
            Some(i) => Ok(i),
            None => Err(CanOpenError::InvalidPdoNumber(num)),
        }
    }
}

/// One mapping entry: object (index, sub) and its length in bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct MapEntry {
    /// Mapped object index (0x0001..=0x0007: dummy of that data type).
    pub index: u16,
    /// Mapped subindex.
    pub sub: u8,
    /// Length in bits (a multiple of 8 here).
    pub bits: u8,
}

impl MapEntry {
    /// An entry.
    pub const fn new(index: u16, sub: u8, bits: u8) -> Self {
        MapEntry { index, sub, bits }
    }
    /// The standard encoding `index << 16 | sub << 8 | bits`. RT-safe.
    pub const fn encode(self) -> u32 {
        (self.index as u32) << 16 | (self.sub as u32) << 8 | self.bits as u32
    }
    /// Decodes the standard encoding. RT-safe.
    pub const fn decode(v: u32) -> Self {
        MapEntry {
            index: (v >> 16) as u16,
            sub: (v >> 8) as u8,
            bits: v as u8,
        }
    }
    /// True for a dummy entry (index 0x0001..=0x0007). RT-safe.
    pub const fn is_dummy(self) -> bool {
        self.index >= 1 && self.index <= 7
    }
    fn bytes(self) -> usize {
        usize::from(self.bits / 8)
    }
}

/// The mapping of one PDO: up to [`MAX_MAPPED`] entries, at most 64 bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct PdoMapping {
    entries: [MapEntry; MAX_MAPPED],
    count: u8,
}

impl PdoMapping {
    /// An empty mapping.
    pub const fn new() -> Self {
        PdoMapping {
            entries: [MapEntry::new(0, 0, 0); MAX_MAPPED],
            count: 0,
        }
    }

    /// A mapping of `(index, sub, bits)` triples.
    pub fn from_entries(entries: &[(u16, u8, u8)]) -> Result<Self, CanOpenError> {
        let mut m = PdoMapping::new();
        for &(i, s, b) in entries {
            m.push(MapEntry::new(i, s, b))?;
        }
        Ok(m)
    }

    /// Appends an entry (byte-aligned, total at most 64 bits, at most 8 entries). RT-safe.
    pub fn push(&mut self, e: MapEntry) -> Result<(), CanOpenError> {
        if e.bits == 0 || e.bits & 7 != 0 {
            return Err(CanOpenError::InvalidPdoMapping(
                "entry not a whole number of bytes",
            ));
        }
        if self.total_bits() + u32::from(e.bits) > 64 {
            return Err(CanOpenError::InvalidPdoMapping("more than 64 bits"));
        }
        let slot = self
            .entries
            .get_mut(usize::from(self.count))
            .ok_or(CanOpenError::InvalidPdoMapping("more than 8 entries"))?;
        *slot = e;
        self.count += 1;
        Ok(())
    }

    /// The entries. RT-safe.
    pub fn entries(&self) -> &[MapEntry] {
        self.entries.get(..usize::from(self.count)).unwrap_or(&[])
    }
    /// Number of entries. RT-safe.
    pub fn len(&self) -> usize {
        usize::from(self.count)
    }
    /// True without entries. RT-safe.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }
    /// Sum of the entries' bit lengths. RT-safe.
    pub fn total_bits(&self) -> u32 {
        self.entries().iter().map(|e| u32::from(e.bits)).sum()
    }
    /// PDO payload length in bytes. RT-safe.
    pub fn byte_len(&self) -> usize {
        self.entries().iter().map(|e| e.bytes()).sum()
    }

    /// Reads the mapping at `mapping_index` (0x1600.. or 0x1A00..): sub 0 = count, subs
    /// 1..=count = encoded entries. RT-safe.
    pub fn from_od(od: &ObjectDictionary, mapping_index: u16) -> Result<Self, CanOpenError> {
        let odr = |sub, abort| CanOpenError::Od {
            index: mapping_index,
            sub,
            abort,
        };
        let n = od.get_u8(mapping_index, 0).map_err(|a| odr(0, a))?;
        let mut m = PdoMapping::new();
        for sub in 1..=n {
            let v = od.get_u32(mapping_index, sub).map_err(|a| odr(sub, a))?;
            m.push(MapEntry::decode(v))?;
        }
        Ok(m)
    }

    /// Writes this mapping to `mapping_index` from the application (count to sub 0, entries
    /// to subs 1.., unused subs to 0). RT-safe.
    pub fn to_od(&self, od: &mut ObjectDictionary, mapping_index: u16) -> Result<(), CanOpenError> {
        let odr = |sub, abort| CanOpenError::Od {
            index: mapping_index,
            sub,
            abort,
        };
        for sub in 1..=MAX_MAPPED as u8 {
            let v = self
                .entries()
                .get(usize::from(sub - 1))
                .map_or(0, |e| e.encode());
            match od.set_u32(mapping_index, sub, v) {
                Ok(()) => {}
                // A mapping object with fewer subs is fine as long as nothing is lost.
                Err(_) if v == 0 => {}
                Err(a) => return Err(odr(sub, a)),
            }
        }
        od.set_u8(mapping_index, 0, self.count)
            .map_err(|a| odr(0, a))
    }

    /// Checks every entry against `od`: it exists, is PDO-mappable, is at most the object's
    /// size and is accessible in the PDO's direction. RT-safe.
    pub fn validate(&self, od: &ObjectDictionary, kind: PdoKind) -> Result<(), CanOpenError> {
        for e in self.entries() {
            if e.is_dummy() {
                let size = DataType::from_code(e.index).and_then(DataType::size);
                if kind == PdoKind::Tpdo || size.is_none_or(|n| n * 8 != usize::from(e.bits)) {
                    return Err(CanOpenError::InvalidPdoMapping("invalid dummy entry"));
                }
                continue;
            }
            let info = od.entry(e.index, e.sub).map_err(|abort| CanOpenError::Od {
                index: e.index,
                sub: e.sub,
                abort,
            })?;
            let size = info.data_type.size().unwrap_or(0);
            let dir_ok = match kind {
                PdoKind::Rpdo => info.access.writable(),
                PdoKind::Tpdo => info.access.readable(),
            };
            if !info.pdo_mappable || !dir_ok || e.bytes() > size {
                return Err(CanOpenError::Od {
                    index: e.index,
                    sub: e.sub,
                    abort: SdoAbort::NOT_MAPPABLE,
                });
            }
        }
        Ok(())
    }

    /// Packs the mapped objects' current values into `out`; returns the payload length.
    /// RT-safe.
    pub fn pack(&self, od: &ObjectDictionary, out: &mut [u8; 8]) -> Result<usize, CanOpenError> {
        let mut off = 0usize;
        for e in self.entries() {
            let n = e.bytes();
            let dst = out
                .get_mut(off..off + n)
                .ok_or(CanOpenError::InvalidPdoMapping("more than 64 bits"))?;
            if e.is_dummy() {
                dst.fill(0);
            } else {
                let src = od
                    .get_bytes(e.index, e.sub)
                    .map_err(|abort| CanOpenError::Od {
                        index: e.index,
                        sub: e.sub,
                        abort,
                    })?;
                let src = src.get(..n).ok_or(CanOpenError::InvalidPdoMapping(
                    "entry longer than its object",
                ))?;
                dst.copy_from_slice(src);
            }
            off += n;
        }
        Ok(off)
    }

    /// Unpacks a received payload into the mapped objects (application writes: no access
    /// check, no changed flag). All-or-nothing: nothing is written unless the length matches
    /// exactly ([`CanOpenError::PdoLength`], which the caller reports as EMCY 0x8210/0x8220)
    /// and every entry fits its object. A shorter entry than its object is zero-extended.
    /// RT-safe.
    pub fn unpack(&self, od: &mut ObjectDictionary, data: &[u8]) -> Result<(), CanOpenError> {
        let expected = self.byte_len();
        if data.len() != expected {
            return Err(CanOpenError::PdoLength {
                expected,
                got: data.len(),
            });
        }
        for e in self.entries().iter().filter(|e| !e.is_dummy()) {
            match od.fixed_size(e.index, e.sub) {
                Some(size) if e.bytes() <= size => {}
                Some(_) => {
                    return Err(CanOpenError::InvalidPdoMapping(
                        "entry longer than its object",
                    ))
                }
                None => {
                    return Err(CanOpenError::Od {
                        index: e.index,
                        sub: e.sub,
                        abort: SdoAbort::NOT_MAPPABLE,
                    })
                }
            }
        }
        let mut off = 0usize;
        for e in self.entries() {
            let n = e.bytes();
            let src = data.get(off..off + n).unwrap_or(&[]);
            off += n;
            if e.is_dummy() {
                continue;
            }
            let size = od.fixed_size(e.index, e.sub).unwrap_or(n).min(8);
            let mut tmp = [0u8; 8];
            if let Some(t) = tmp.get_mut(..src.len()) {
                t.copy_from_slice(src);
            }
            od.set_bytes(e.index, e.sub, &tmp[..size])
                .map_err(|abort| CanOpenError::Od {
                    index: e.index,
                    sub: e.sub,
                    abort,
                })?;
        }
        Ok(())
    }
}

/// COB-ID bit 31: PDO does not exist / is not valid.
pub const COB_ID_INVALID: u32 = 1 << 31;
/// COB-ID bit 30: no RTR allowed on this PDO.
pub const COB_ID_NO_RTR: u32 = 1 << 30;
/// COB-ID bit 29: 29-bit identifier.
pub const COB_ID_EXTENDED: u32 = 1 << 29;

/// Communication parameters of one PDO (0x1400.. / 0x1800..).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoComm {
    /// COB-ID (sub 1); bit 31 set = invalid.
    pub cob_id: u32,
    /// Transmission type (sub 2): 0 acyclic sync, 1..=240 every n-th SYNC, 252/253 RTR,
    /// 254/255 event-driven.
    pub transmission_type: u8,
    /// Inhibit time in 100 us (sub 3).
    pub inhibit_time: u16,
    /// Event timer in ms (sub 5; 0 = off).
    pub event_timer: u16,
}

impl PdoComm {
    /// True when bit 31 of the COB-ID is clear. RT-safe.
    pub const fn is_valid(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }
    /// The 11-bit CAN id. RT-safe.
    pub const fn can_id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }
    /// True for synchronous transmission types (0..=240). RT-safe.
    pub const fn is_synchronous(&self) -> bool {
        self.transmission_type <= 240
    }

    /// Reads sub 1 and 2 (required) and 3 and 5 (0 when absent) of `comm_index`. RT-safe.
    pub fn from_od(od: &ObjectDictionary, comm_index: u16) -> Result<Self, CanOpenError> {
        let odr = |sub, abort| CanOpenError::Od {
            index: comm_index,
            sub,
            abort,
        };
        Ok(PdoComm {
            cob_id: od.get_u32(comm_index, 1).map_err(|a| odr(1, a))?,
            transmission_type: od.get_u8(comm_index, 2).map_err(|a| odr(2, a))?,
            inhibit_time: od.get_u16(comm_index, 3).unwrap_or(0),
            event_timer: od.get_u16(comm_index, 5).unwrap_or(0),
        })
    }

    /// Writes these parameters to `comm_index` from the application. RT-safe.
    pub fn to_od(&self, od: &mut ObjectDictionary, comm_index: u16) -> Result<(), CanOpenError> {
        let odr = |sub, abort| CanOpenError::Od {
            index: comm_index,
            sub,
            abort,
        };
        od.set_u32(comm_index, 1, self.cob_id)
            .map_err(|a| odr(1, a))?;
        od.set_u8(comm_index, 2, self.transmission_type)
            .map_err(|a| odr(2, a))?;
        if od.contains(comm_index, 3) {
            od.set_u16(comm_index, 3, self.inhibit_time)
                .map_err(|a| odr(3, a))?;
        }
        if od.contains(comm_index, 5) {
            od.set_u16(comm_index, 5, self.event_timer)
                .map_err(|a| odr(5, a))?;
        }
        Ok(())
    }
}

/// Defaults of one PDO for [`insert_pdo_objects`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoDefault {
    /// Communication parameters.
    pub comm: PdoComm,
    /// Mapping.
    pub mapping: PdoMapping,
}

impl PdoDefault {
    /// PDO `num` of `node` with the predefined COB-ID, valid when `mapping` is not empty.
    pub fn standard(
        kind: PdoKind,
        num: u8,
        node: NodeId,
        transmission_type: u8,
        mapping: &[(u16, u8, u8)],
    ) -> Result<Self, CanOpenError> {
        let mapping = PdoMapping::from_entries(mapping)?;
        let mut cob_id = u32::from(kind.default_cob_id(num, node)?);
        if mapping.is_empty() {
            cob_id |= COB_ID_INVALID;
        }
        if kind == PdoKind::Tpdo {
            cob_id |= COB_ID_NO_RTR;
        }
        Ok(PdoDefault {
            comm: PdoComm {
                cob_id,
                transmission_type,
                inhibit_time: 0,
                event_timer: 0,
            },
            mapping,
        })
    }
}

fn insert_one(
    od: &mut ObjectDictionary,
    kind: PdoKind,
    num: u8,
    d: &PdoDefault,
) -> Result<(), CanOpenError> {
    let (dir, who) = match kind {
        PdoKind::Rpdo => ("RPDO", "RPDO"),
        PdoKind::Tpdo => ("TPDO", "TPDO"),
    };
    let ci = kind.comm_index(num)?;
    let c = d.comm;
    od.insert_record(
        ci,
        ObjectKind::Record,
        format!("{dir}{num} communication parameter"),
        [
            Entry::new(ci, 0, DataType::U8, Access::Ro, Value::U8(5))
                .name("Highest sub-index supported"),
            Entry::new(ci, 1, DataType::U32, Access::Rw, Value::U32(c.cob_id))
                .name(format!("COB-ID used by {who}")),
            Entry::new(
                ci,
                2,
                DataType::U8,
                Access::Rw,
                Value::U8(c.transmission_type),
            )
            .name("Transmission type"),
            Entry::new(ci, 3, DataType::U16, Access::Rw, Value::U16(c.inhibit_time))
                .name("Inhibit time"),
            Entry::new(ci, 5, DataType::U16, Access::Rw, Value::U16(c.event_timer))
                .name("Event timer"),
        ],
    )?;
    d.mapping.validate(od, kind)?;
    let mi = kind.mapping_index(num)?;
    let mut subs = vec![
        Entry::new(mi, 0, DataType::U8, Access::Rw, Value::U8(d.mapping.count))
            .name("Number of mapped application objects")
            .range(Value::U8(0), Value::U8(MAX_MAPPED as u8)),
    ];
    for sub in 1..=MAX_MAPPED as u8 {
        let v = d
            .mapping
            .entries()
            .get(usize::from(sub - 1))
            .map_or(0, |e| e.encode());
        subs.push(
            Entry::new(mi, sub, DataType::U32, Access::Rw, Value::U32(v))
                .name(format!("Application object {sub}")),
        );
    }
    od.insert_record(
        mi,
        ObjectKind::Record,
        format!("{dir}{num} mapping parameter"),
        subs,
    )
}

/// Inserts the communication and mapping objects of RPDO1..4 (0x1400..0x1403,
/// 0x1600..0x1603) and TPDO1..4 (0x1800..0x1803, 0x1A00..0x1A03). `rpdos[i]` / `tpdos[i]`
/// give PDO i+1's defaults; missing ones get the predefined COB-ID marked invalid, type 255
/// and no mapping. Mapped objects must already be in `od` and be mappable. Not RT-safe.
pub fn insert_pdo_objects(
    od: &mut ObjectDictionary,
    node: NodeId,
    rpdos: &[PdoDefault],
    tpdos: &[PdoDefault],
) -> Result<(), CanOpenError> {
    if rpdos.len() > 4 || tpdos.len() > 4 {
        return Err(CanOpenError::InvalidPdoNumber(5));
    }
    for (kind, list) in [(PdoKind::Rpdo, rpdos), (PdoKind::Tpdo, tpdos)] {
        for num in 1..=4u8 {
            let d = match list.get(usize::from(num - 1)) {
                Some(d) => *d,
                None => PdoDefault::standard(kind, num, node, 255, &[])?,
            };
            insert_one(od, kind, num, &d)?;
        }
    }
    Ok(())
}

/// Decides when a TPDO is sent, from its transmission type.
///
/// Type 0: at the next SYNC after [`TpdoTrigger::on_event`]. Types 1..=240: at every n-th
/// SYNC (not every SYNC). Types 254/255: on event ([`TpdoTrigger::on_event`], respecting the
/// inhibit time) or when the event timer expires ([`TpdoTrigger::poll`]). Types 252/253
/// (RTR only) never fire here.
#[derive(Clone, Copy, Debug)]
pub struct TpdoTrigger {
    transmission_type: u8,
    syncs: u8,
    event_pending: bool,
    inhibit_us: u64,
    event_timer_us: u64,
    last_sent_us: Option<u64>,
}

impl TpdoTrigger {
    /// A trigger for `transmission_type` without inhibit time or event timer.
    pub const fn new(transmission_type: u8) -> Self {
        TpdoTrigger {
            transmission_type,
            syncs: 0,
            event_pending: false,
            inhibit_us: 0,
            event_timer_us: 0,
            last_sent_us: None,
        }
    }

    /// A trigger configured from communication parameters (inhibit time in 100 us, event
    /// timer in ms).
    pub fn from_comm(c: &PdoComm) -> Self {
        TpdoTrigger {
            inhibit_us: u64::from(c.inhibit_time) * 100,
            event_timer_us: u64::from(c.event_timer) * 1000,
            ..TpdoTrigger::new(c.transmission_type)
        }
    }

    /// The transmission type. RT-safe.
    pub fn transmission_type(&self) -> u8 {
        self.transmission_type
    }

    /// Restarts the SYNC count and drops pending events (e.g. after a re-configuration or
    /// entering Operational). RT-safe.
    pub fn reset(&mut self) {
        self.syncs = 0;
        self.event_pending = false;
        self.last_sent_us = None;
    }

    /// Marks the application data as changed (for types 0, 254 and 255). RT-safe.
    pub fn on_event(&mut self) {
        self.event_pending = true;
    }

    /// A SYNC was received (or sent): true when this TPDO must be sent now. RT-safe.
    pub fn on_sync(&mut self) -> bool {
        match self.transmission_type {
            0 => core::mem::take(&mut self.event_pending),
            n @ 1..=240 => {
                self.syncs += 1;
                if self.syncs >= n {
                    self.syncs = 0;
                    true
                } else {
                    false
                }
            }
            _ => false,
        }
    }

    /// For types 254/255: true when the TPDO must be sent at `now_us` (a pending event once
    /// the inhibit time has passed, or the event timer expired). Call it every cycle. RT-safe.
    pub fn poll(&mut self, now_us: u64) -> bool {
        if self.transmission_type < 254 {
            return false;
        }
        let since = self.last_sent_us.map(|t| now_us.saturating_sub(t));
        let inhibited = since.is_some_and(|s| s < self.inhibit_us);
        let timer_due = self.event_timer_us > 0 && since.is_none_or(|s| s >= self.event_timer_us);
        if !inhibited && (self.event_pending || timer_due) {
            self.event_pending = false;
            self.last_sent_us = Some(now_us);
            true
        } else {
            false
        }
    }
}

/// A received RPDO payload (at most 8 bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RpdoPayload {
    data: [u8; 8],
    len: u8,
}

impl RpdoPayload {
    /// Copies up to 8 bytes (longer input is an error). RT-safe.
    pub fn new(data: &[u8]) -> Result<Self, CanOpenError> {
        let mut p = RpdoPayload::default();
        let dst = p
            .data
            .get_mut(..data.len())
            .ok_or(CanOpenError::WrongLength {
                expected: 8,
                got: data.len(),
            })?;
        dst.copy_from_slice(data);
        p.len = data.len() as u8;
        Ok(p)
    }
    /// The bytes. RT-safe.
    pub fn as_slice(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&[])
    }
}

/// Holds the last received payload of each synchronous RPDO until the next SYNC.
///
/// CiA 301: a synchronous RPDO (type 0..=240) received between two SYNCs is applied at the
/// next SYNC; an event-driven one (254/255) at once. A later frame before the SYNC replaces
/// the latched one.
#[derive(Clone, Copy, Debug)]
pub struct RpdoLatch<const N: usize = 4> {
    types: [u8; N],
    latched: [Option<RpdoPayload>; N],
}

impl<const N: usize> RpdoLatch<N> {
    /// A latch with the transmission type of each RPDO slot.
    pub const fn new(types: [u8; N]) -> Self {
        RpdoLatch {
            types,
            latched: [None; N],
        }
    }

    /// Changes the transmission type of `slot` (0-based) and drops its latched payload.
    /// RT-safe.
    pub fn set_transmission_type(
        &mut self,
        slot: usize,
        transmission_type: u8,
    ) -> Result<(), CanOpenError> {
        let t = self
            .types
            .get_mut(slot)
            .ok_or(CanOpenError::InvalidPdoNumber(slot as u8))?;
        *t = transmission_type;
        if let Some(l) = self.latched.get_mut(slot) {
            *l = None;
        }
        Ok(())
    }

    /// An RPDO for `slot` arrived: `Some(payload)` = apply it now (types 241..=255), `None`
    /// = latched until [`RpdoLatch::on_sync`]. RT-safe.
    pub fn on_rpdo(
        &mut self,
        slot: usize,
        data: &[u8],
    ) -> Result<Option<RpdoPayload>, CanOpenError> {
        let t = *self
            .types
            .get(slot)
            .ok_or(CanOpenError::InvalidPdoNumber(slot as u8))?;
        let p = RpdoPayload::new(data)?;
        if t <= 240 {
            if let Some(l) = self.latched.get_mut(slot) {
                *l = Some(p);
            }
            Ok(None)
        } else {
            Ok(Some(p))
        }
    }

    /// A SYNC arrived: returns and clears the latched payloads, by slot. RT-safe.
    pub fn on_sync(&mut self) -> [Option<RpdoPayload>; N] {
        core::mem::replace(&mut self.latched, [None; N])
    }

    /// Drops all latched payloads (e.g. when leaving Operational). RT-safe.
    pub fn clear(&mut self) {
        self.latched = [None; N];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od_with_app_objects() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(
            Entry::new(0x6040, 0, DataType::U16, Access::Rw, Value::U16(0))
                .name("Controlword")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6041, 0, DataType::U16, Access::Ro, Value::U16(0x0237))
                .name("Statusword")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6064, 0, DataType::I32, Access::Ro, Value::I32(-5))
                .name("Position")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x607A, 0, DataType::I32, Access::Rw, Value::I32(0))
                .name("Target")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6060, 0, DataType::I8, Access::Rw, Value::I8(0))
                .name("Mode")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x2000, 0, DataType::U32, Access::Rw, Value::U32(0)).name("Not mappable"),
        )
        .unwrap();
        od
    }

    #[test]
    fn map_entry_encoding() {
        let e = MapEntry::new(0x6041, 0, 16);
        assert_eq!(e.encode(), 0x6041_0010);
        assert_eq!(MapEntry::decode(0x6064_0020), MapEntry::new(0x6064, 0, 32));
        assert_eq!(MapEntry::decode(0x1A00_0208).sub, 2);
    }

    #[test]
    fn mapping_limits() {
        assert!(PdoMapping::from_entries(&[(0x6064, 0, 32), (0x6064, 0, 32)]).is_ok());
        assert!(
            PdoMapping::from_entries(&[(0x6064, 0, 32), (0x6064, 0, 32), (0x6060, 0, 8)]).is_err()
        );
        assert!(PdoMapping::from_entries(&[(0x6064, 0, 12)]).is_err());
        let nine = [(0x6060u16, 0u8, 8u8); 9];
        assert!(PdoMapping::from_entries(&nine[..8]).is_ok());
        assert!(PdoMapping::from_entries(&nine).is_err());
    }

    #[test]
    fn pack_unpack_round_trip() {
        let mut od = od_with_app_objects();
        let tx = PdoMapping::from_entries(&[(0x6041, 0, 16), (0x6064, 0, 32)]).unwrap();
        tx.validate(&od, PdoKind::Tpdo).unwrap();
        let mut out = [0u8; 8];
        assert_eq!(tx.pack(&od, &mut out).unwrap(), 6);
        assert_eq!(&out[..6], &[0x37, 0x02, 0xFB, 0xFF, 0xFF, 0xFF]);

        let rx =
            PdoMapping::from_entries(&[(0x6040, 0, 16), (0x607A, 0, 32), (0x6060, 0, 8)]).unwrap();
        rx.validate(&od, PdoKind::Rpdo).unwrap();
        rx.unpack(&mut od, &[0x0F, 0x00, 0x40, 0x42, 0x0F, 0x00, 0x08])
            .unwrap();
        assert_eq!(od.get_u16(0x6040, 0).unwrap(), 0x000F);
        assert_eq!(od.get_i32(0x607A, 0).unwrap(), 1_000_000);
        assert_eq!(od.get_i8(0x6060, 0).unwrap(), 8);
        // RPDO writes are application writes: no changed flag.
        assert!(!od.has_changes());
        let mut out = [0u8; 8];
        assert_eq!(rx.pack(&od, &mut out).unwrap(), 7);
        assert_eq!(&out[..7], &[0x0F, 0x00, 0x40, 0x42, 0x0F, 0x00, 0x08]);
    }

    #[test]
    fn unpack_wrong_length_writes_nothing() {
        let mut od = od_with_app_objects();
        let rx = PdoMapping::from_entries(&[(0x6040, 0, 16), (0x607A, 0, 32)]).unwrap();
        let e = rx.unpack(&mut od, &[1, 2, 3]).unwrap_err();
        assert_eq!(
            e,
            CanOpenError::PdoLength {
                expected: 6,
                got: 3
            }
        );
        assert_eq!(e.emcy_code(), Some(0x8210));
        assert_eq!(
            rx.unpack(&mut od, &[0; 8]).unwrap_err().emcy_code(),
            Some(0x8220)
        );
        assert_eq!(od.get_u16(0x6040, 0).unwrap(), 0);
        // A missing object fails before anything is written.
        let bad = PdoMapping::from_entries(&[(0x6040, 0, 16), (0x6FFF, 0, 16)]).unwrap();
        assert!(bad.unpack(&mut od, &[9, 9, 9, 9]).is_err());
        assert_eq!(od.get_u16(0x6040, 0).unwrap(), 0);
    }

    #[test]
    fn dummy_and_partial_entries() {
        let mut od = od_with_app_objects();
        od.set_i32(0x607A, 0, -1).unwrap();
        // 8-bit dummy, then the low 16 bits of a 32-bit object (zero-extended).
        let rx = PdoMapping::from_entries(&[(0x0005, 0, 8), (0x607A, 0, 16)]).unwrap();
        rx.validate(&od, PdoKind::Rpdo).unwrap();
        assert!(rx.validate(&od, PdoKind::Tpdo).is_err());
        rx.unpack(&mut od, &[0xAA, 0x34, 0x12]).unwrap();
        assert_eq!(od.get_i32(0x607A, 0).unwrap(), 0x1234);
        let mut out = [0xFF; 8];
        assert_eq!(rx.pack(&od, &mut out).unwrap(), 3);
        assert_eq!(&out[..3], &[0, 0x34, 0x12]);
    }

    #[test]
    fn validate_rejects_unmappable_and_wrong_direction() {
        let od = od_with_app_objects();
        let m = PdoMapping::from_entries(&[(0x2000, 0, 32)]).unwrap();
        assert!(matches!(
            m.validate(&od, PdoKind::Tpdo),
            Err(CanOpenError::Od {
                abort: SdoAbort::NOT_MAPPABLE,
                ..
            })
        ));
        let m = PdoMapping::from_entries(&[(0x6041, 0, 16)]).unwrap();
        assert!(m.validate(&od, PdoKind::Rpdo).is_err()); // read-only in an RPDO
        let m = PdoMapping::from_entries(&[(0x6041, 0, 32)]).unwrap();
        assert!(m.validate(&od, PdoKind::Tpdo).is_err()); // longer than the object
        let m = PdoMapping::from_entries(&[(0x6FFF, 0, 8)]).unwrap();
        assert!(m.validate(&od, PdoKind::Tpdo).is_err());
    }

    #[test]
    fn standard_objects_and_od_round_trip() {
        let mut od = od_with_app_objects();
        let node = NodeId::new(3).unwrap();
        let r1 = PdoDefault::standard(
            PdoKind::Rpdo,
            1,
            node,
            1,
            &[(0x6040, 0, 16), (0x607A, 0, 32)],
        )
        .unwrap();
        let t1 = PdoDefault::standard(
            PdoKind::Tpdo,
            1,
            node,
            1,
            &[(0x6041, 0, 16), (0x6064, 0, 32)],
        )
        .unwrap();
        insert_pdo_objects(&mut od, node, &[r1], &[t1]).unwrap();
        for i in [
            0x1400, 0x1403, 0x1600, 0x1603, 0x1800, 0x1803, 0x1A00, 0x1A03,
        ] {
            assert!(od.contains_object(i), "{i:04X}");
        }
        let c = PdoComm::from_od(&od, 0x1400).unwrap();
        assert_eq!(
            c,
            PdoComm {
                cob_id: 0x203,
                transmission_type: 1,
                inhibit_time: 0,
                event_timer: 0
            }
        );
        assert!(c.is_valid());
        let c4 = PdoComm::from_od(&od, 0x1803).unwrap();
        assert!(!c4.is_valid());
        assert_eq!(c4.can_id(), 0x483);
        assert_eq!(PdoMapping::from_od(&od, 0x1A00).unwrap(), t1.mapping);
        assert_eq!(od.get_u8(0x1A00, 0).unwrap(), 2);
        assert_eq!(od.get_u32(0x1A00, 2).unwrap(), 0x6064_0020);
        assert!(PdoMapping::from_od(&od, 0x1A01).unwrap().is_empty());
        // to_od then from_od gives the same mapping.
        let m = PdoMapping::from_entries(&[(0x6064, 0, 32)]).unwrap();
        m.to_od(&mut od, 0x1A00).unwrap();
        assert_eq!(PdoMapping::from_od(&od, 0x1A00).unwrap(), m);
        assert_eq!(od.get_u32(0x1A00, 2).unwrap(), 0);
        let mut c = PdoComm::from_od(&od, 0x1800).unwrap();
        c.event_timer = 100;
        c.to_od(&mut od, 0x1800).unwrap();
        assert_eq!(PdoComm::from_od(&od, 0x1800).unwrap().event_timer, 100);
        // An unmappable default is refused.
        let mut od2 = od_with_app_objects();
        let bad = PdoDefault::standard(PdoKind::Tpdo, 1, node, 1, &[(0x2000, 0, 32)]).unwrap();
        assert!(insert_pdo_objects(&mut od2, node, &[], &[bad]).is_err());
    }

    #[test]
    fn tpdo_every_nth_sync() {
        let mut t = TpdoTrigger::new(3);
        let fired: Vec<bool> = (0..9).map(|_| t.on_sync()).collect();
        assert_eq!(
            fired,
            [false, false, true, false, false, true, false, false, true]
        );
        let mut t1 = TpdoTrigger::new(1);
        assert!((0..5).all(|_| t1.on_sync()));
        let mut t0 = TpdoTrigger::new(0);
        assert!(!t0.on_sync());
        t0.on_event();
        assert!(t0.on_sync());
        assert!(!t0.on_sync());
        let mut t255 = TpdoTrigger::new(255);
        t255.on_event();
        assert!(!t255.on_sync());
        assert!(!TpdoTrigger::new(252).on_sync());
    }

    #[test]
    fn tpdo_event_inhibit_and_timer() {
        let c = PdoComm {
            cob_id: 0x181,
            transmission_type: 255,
            inhibit_time: 100,
            event_timer: 50,
        };
        let mut t = TpdoTrigger::from_comm(&c); // inhibit 10 ms, timer 50 ms
        assert!(t.poll(0)); // timer never ran: due at once
        assert!(!t.poll(1_000));
        t.on_event();
        assert!(!t.poll(5_000)); // inhibited
        assert!(t.poll(10_000));
        assert!(!t.poll(59_999));
        assert!(t.poll(60_000)); // event timer
        let mut sync_type = TpdoTrigger::new(1);
        sync_type.on_event();
        assert!(!sync_type.poll(1_000_000));
    }

    #[test]
    fn rpdo_latch_semantics() {
        let mut l: RpdoLatch = RpdoLatch::new([1, 255, 0, 240]);
        // Synchronous: latched, not applied.
        assert_eq!(l.on_rpdo(0, &[1, 2]).unwrap(), None);
        assert_eq!(l.on_rpdo(0, &[3, 4]).unwrap(), None); // replaces
        assert_eq!(l.on_rpdo(2, &[9]).unwrap(), None);
        // Event-driven: at once.
        assert_eq!(l.on_rpdo(1, &[7]).unwrap().unwrap().as_slice(), &[7]);
        let rel = l.on_sync();
        assert_eq!(rel[0].unwrap().as_slice(), &[3, 4]);
        assert_eq!(rel[1], None);
        assert_eq!(rel[2].unwrap().as_slice(), &[9]);
        assert_eq!(rel[3], None);
        // Released once only.
        assert!(l.on_sync().iter().all(Option::is_none));
        assert!(l.on_rpdo(4, &[1]).is_err());
        assert!(l.on_rpdo(0, &[0; 9]).is_err());
        l.on_rpdo(3, &[1]).unwrap();
        l.set_transmission_type(3, 254).unwrap();
        assert!(l.on_sync()[3].is_none());
        assert!(l.on_rpdo(3, &[1]).unwrap().is_some());
        l.on_rpdo(0, &[5]).unwrap();
        l.clear();
        assert!(l.on_sync()[0].is_none());
    }
}
