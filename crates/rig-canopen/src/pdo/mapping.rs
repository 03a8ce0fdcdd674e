//! PDO mapping: [`MapEntry`], [`PdoMapping`] and packing without allocation.
//!
//! Only byte-aligned mapping entries (8, 16, 24, ... bits, at most the object's size) are
//! supported. Dummy entries (index 0x0001..=0x0007) are skipped on receive and sent as zeros.

use super::PdoKind;
use crate::od::{DataType, ObjectDictionary};
use crate::{CanOpenError, SdoAbort};

/// Most entries one PDO maps.
pub const MAX_MAPPED: usize = 8;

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
    /// Parses `IIII:SS:BB`: index and sub-index in hex (the index may start with `0x`), length
    /// in bits in decimal, e.g. `6064:00:32` (the notation of target-rt's drive profile file).
    /// Not checked beyond the syntax: [`PdoMapping::new`] does.
    pub fn parse(s: &str) -> Option<Self> {
        let mut it = s.split(':');
        let index = u16::from_str_radix(it.next()?.trim().trim_start_matches("0x"), 16).ok()?;
        let sub = u8::from_str_radix(it.next()?.trim(), 16).ok()?;
        let bits = it.next()?.trim().parse::<u8>().ok()?;
        if it.next().is_some() {
            return None;
        }
        Some(Self { index, sub, bits })
    }
}

impl core::fmt::Display for MapEntry {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "0x{:04X}:{:02X} ({} bit)",
            self.index, self.sub, self.bits
        )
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
    /// Number of entries as the mapping object's sub 0 holds it. RT-safe.
    pub(super) fn count(&self) -> u8 {
        self.count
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pdo::test_od::od_with_app_objects;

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
}
