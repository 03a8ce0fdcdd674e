//! PDO mappings as the master writes or reads them back, and decoding / encoding by them.
//!
//! Plain fixed-size data (no allocation): layouts are built once at bring-up and used on the
//! cycle.

use rig_profile::objects as obj;

/// Most entries of one PDO mapping (CiA 301: sub 1..8 for 8-bit entries, 64 bits in all).
pub const MAX_ENTRIES: usize = rig_canopen::pdo::MAX_MAPPED;

/// One mapping entry (object, sub-index, length in bits): the CiA 301 type of rig-canopen,
/// shared with the plant's object dictionary.
pub use rig_canopen::pdo::MapEntry;

/// Why a mapping cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MapError {
    /// More than [`MAX_ENTRIES`] entries.
    #[error("more than {MAX_ENTRIES} entries")]
    TooManyEntries,
    /// An entry of 0 bits, more than 32, or not a multiple of 8.
    #[error("entry {0} is not a whole number of bytes (1..=32 bits)")]
    NotBytes(MapEntry),
    /// The entries add up to more than the 8 bytes of a CAN frame.
    #[error("the entries exceed 64 bits")]
    TooLong,
    /// An RPDO entry for an object outside [`RPDO_OBJECTS`] and not a dummy (the index).
    #[error("object 0x{0:04X} is not one target-rt can fill in an RPDO")]
    UnknownRpdoObject(u16),
    /// A required object is not mapped (its name and index, e.g. `statusword 0x6041`).
    #[error("the mapping has no {0}")]
    Missing(&'static str),
}

/// A PDO mapping: up to 8 entries, at most 64 bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PdoMap {
    entries: [MapEntry; MAX_ENTRIES],
    len: u8,
}

impl PdoMap {
    /// Checks counts and lengths. RT-safe.
    pub fn new(entries: &[MapEntry]) -> Result<Self, MapError> {
        if entries.len() > MAX_ENTRIES {
            return Err(MapError::TooManyEntries);
        }
        let mut m = Self::default();
        let mut bits = 0u32;
        for (k, e) in entries.iter().enumerate() {
            if e.bits == 0 || e.bits > 32 || e.bits % 8 != 0 {
                return Err(MapError::NotBytes(*e));
            }
            bits += u32::from(e.bits);
            m.entries[k] = *e;
        }
        if bits > 64 {
            return Err(MapError::TooLong);
        }
        m.len = entries.len() as u8;
        Ok(m)
    }
    /// The entries in mapping order (sub 1 first). RT-safe.
    pub fn entries(&self) -> &[MapEntry] {
        &self.entries[..usize::from(self.len)]
    }
    /// Bytes of the mapped payload. RT-safe.
    pub fn byte_len(&self) -> usize {
        self.entries().iter().map(|e| usize::from(e.bits / 8)).sum()
    }
    /// Where (byte offset, bytes) the first entry for `index:sub` lies. RT-safe.
    pub fn find(&self, index: u16, sub: u8) -> Option<Field> {
        let mut off = 0usize;
        for e in self.entries() {
            if e.index == index && e.sub == sub {
                return Some(Field {
                    offset: off as u8,
                    bytes: e.bits / 8,
                });
            }
            off += usize::from(e.bits / 8);
        }
        None
    }
}

/// Byte position of one mapped value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// Byte offset of the value in the PDO payload.
    pub offset: u8,
    /// Length of the value in bytes (1..=4).
    pub bytes: u8,
}

impl Field {
    /// The little-endian value, zero-extended. RT-safe.
    pub fn unsigned(self, data: &[u8]) -> u32 {
        let mut v = 0u32;
        for k in (0..usize::from(self.bytes)).rev() {
            v = (v << 8) | u32::from(data.get(usize::from(self.offset) + k).copied().unwrap_or(0));
        }
        v
    }
    /// The little-endian value, sign-extended. RT-safe.
    pub fn signed(self, data: &[u8]) -> i32 {
        let shift = 32 - 8 * u32::from(self.bytes.clamp(1, 4));
        ((self.unsigned(data) << shift) as i32) >> shift
    }
    /// Writes the low bytes of `v` (little endian). RT-safe.
    pub fn put(self, buf: &mut [u8; 8], v: u32) {
        for k in 0..usize::from(self.bytes) {
            if let Some(b) = buf.get_mut(usize::from(self.offset) + k) {
                *b = (v >> (8 * k)) as u8;
            }
        }
    }
}

/// Statusword.
pub const OBJ_STATUSWORD: u16 = obj::STATUSWORD;
/// Position actual value (user / position units, scaled by 0x608F, 0x6091, 0x6092).
pub const OBJ_POSITION_ACTUAL: u16 = obj::POSITION_ACTUAL;
/// Position actual internal value (increments, 0x608F only).
pub const OBJ_POSITION_INTERNAL: u16 = obj::POSITION_INTERNAL;
/// Current actual value (per mille of 0x6075).
pub const OBJ_CURRENT_ACTUAL: u16 = obj::CURRENT_ACTUAL;
/// Torque actual value (per mille of 0x6076).
pub const OBJ_TORQUE_ACTUAL: u16 = obj::TORQUE_ACTUAL;
/// Velocity actual value (velocity units).
pub const OBJ_VELOCITY_ACTUAL: u16 = obj::VELOCITY_ACTUAL;

/// How the master reads a drive's feedback TPDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveTpdoLayout {
    /// Payload length in bytes: a TPDO of any other length is malformed.
    pub len: u8,
    /// Where the statusword 0x6041 lies.
    pub statusword: Field,
    /// Where the position lies (0x6064, or 0x6063 when `position_internal`).
    pub position: Field,
    /// Position is 0x6063 (increments) rather than 0x6064 (position units).
    pub position_internal: bool,
    /// Where the current actual value 0x6078 lies, if mapped.
    pub current: Option<Field>,
    /// Where the torque actual value 0x6077 lies, if mapped.
    pub torque: Option<Field>,
}

/// One decoded drive feedback TPDO.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveFeedbackRaw {
    /// Statusword 0x6041.
    pub statusword: u16,
    /// Position actual 0x6064 (position units) or 0x6063 (increments), as the layout says.
    pub position: i32,
    /// Current actual 0x6078 (per mille of rated current 0x6075), 0 when not mapped.
    pub current: i16,
    /// Torque actual 0x6077 (per mille of rated torque 0x6076) when mapped.
    pub torque: Option<i16>,
}

impl DriveTpdoLayout {
    /// From a mapping: it must hold the statusword and 0x6064 or 0x6063.
    pub fn from_map(map: &PdoMap) -> Result<Self, MapError> {
        let statusword = map
            .find(OBJ_STATUSWORD, 0)
            .ok_or(MapError::Missing("statusword 0x6041"))?;
        let (position, position_internal) = match map.find(OBJ_POSITION_ACTUAL, 0) {
            Some(f) => (f, false),
            None => (
                map.find(OBJ_POSITION_INTERNAL, 0)
                    .ok_or(MapError::Missing("position 0x6064 or 0x6063"))?,
                true,
            ),
        };
        Ok(Self {
            len: map.byte_len() as u8,
            statusword,
            position,
            position_internal,
            current: map.find(OBJ_CURRENT_ACTUAL, 0),
            torque: map.find(OBJ_TORQUE_ACTUAL, 0),
        })
    }
    /// Decodes a payload of exactly `len` bytes. RT-safe.
    pub fn decode(&self, data: &[u8]) -> Option<DriveFeedbackRaw> {
        if data.len() != usize::from(self.len) {
            return None;
        }
        Some(DriveFeedbackRaw {
            statusword: self.statusword.unsigned(data) as u16,
            position: self.position.signed(data),
            current: self.current.map_or(0, |f| f.signed(data) as i16),
            torque: self.torque.map(|f| f.signed(data) as i16),
        })
    }
}

/// What the master puts into a drive's RPDO; values the mapping does not carry are left out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveCommandRaw {
    /// Controlword 0x6040.
    pub controlword: u16,
    /// Target torque 0x6071 (per mille of rated torque 0x6076).
    pub target_torque: i16,
    /// Modes of operation 0x6060 (CiA 402 code, e.g. 10 cyclic synchronous torque).
    pub mode: i8,
    /// Target position 0x607A (position units).
    pub target_position: i32,
    /// Target velocity 0x60FF (velocity units).
    pub target_velocity: i32,
    /// Velocity offset 0x60B1 (velocity units, as 0x60FF).
    pub velocity_offset: i32,
    /// Torque offset 0x60B2 (per mille of rated torque, as 0x6071).
    pub torque_offset: i16,
}

/// Velocity offset (CiA 402; CSP velocity feed-forward, CSV added to 0x60FF).
pub const OBJ_VELOCITY_OFFSET: u16 = 0x60B1;
/// Torque offset (CiA 402; torque feed-forward of CSP / CSV, added to 0x6071 in CST).
pub const OBJ_TORQUE_OFFSET: u16 = 0x60B2;

/// Objects an RPDO may map (plus dummies 0x0001..0x0007, sent as 0).
pub const RPDO_OBJECTS: [u16; 7] = [
    obj::CONTROLWORD,
    obj::TARGET_TORQUE,
    obj::MODES_OF_OPERATION,
    obj::TARGET_POSITION,
    obj::TARGET_VELOCITY,
    OBJ_VELOCITY_OFFSET,
    OBJ_TORQUE_OFFSET,
];

/// Encodes a drive RPDO by its mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveRpdoLayout {
    map: PdoMap,
}

impl DriveRpdoLayout {
    /// Every entry must be a controlword, target, offset, mode or a dummy; the controlword
    /// is required.
    pub fn from_map(map: &PdoMap) -> Result<Self, MapError> {
        let l = Self::second(map)?;
        map.find(obj::CONTROLWORD, 0)
            .ok_or(MapError::Missing("controlword 0x6040"))?;
        Ok(l)
    }
    /// A second RPDO (RPDO2: offsets that do not fit RPDO1): no controlword required.
    pub fn second(map: &PdoMap) -> Result<Self, MapError> {
        for e in map.entries() {
            if !(RPDO_OBJECTS.contains(&e.index) || (1..=7).contains(&e.index)) {
                return Err(MapError::UnknownRpdoObject(e.index));
            }
        }
        Ok(Self { map: *map })
    }
    /// True when the mapping carries `index`.
    pub fn has(&self, index: u16) -> bool {
        self.map.entries().iter().any(|e| e.index == index)
    }
    /// The payload and its length. RT-safe.
    pub fn encode(&self, c: &DriveCommandRaw) -> ([u8; 8], usize) {
        let mut buf = [0u8; 8];
        let mut off = 0u8;
        for e in self.map.entries() {
            let f = Field {
                offset: off,
                bytes: e.bits / 8,
            };
            let v = match e.index {
                obj::CONTROLWORD => u32::from(c.controlword),
                obj::TARGET_TORQUE => c.target_torque as u16 as u32,
                obj::MODES_OF_OPERATION => c.mode as u8 as u32,
                obj::TARGET_POSITION => c.target_position as u32,
                obj::TARGET_VELOCITY => c.target_velocity as u32,
                OBJ_VELOCITY_OFFSET => c.velocity_offset as u32,
                OBJ_TORQUE_OFFSET => c.torque_offset as u16 as u32,
                _ => 0,
            };
            f.put(&mut buf, v);
            off += e.bits / 8;
        }
        (buf, usize::from(off))
    }
}

/// Up to three force channels of a sensor TPDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SensorTpdoLayout {
    /// Payload length in bytes: a TPDO of any other length is malformed.
    pub len: u8,
    /// Fx, Fy, Fz in mapping order: the mapped object and where it lies (`None`: not
    /// mapped).
    pub channels: [Option<(MapEntry, Field)>; 3],
}

impl SensorTpdoLayout {
    /// Every entry of the mapping that is not a dummy is a force channel (Fx, Fy, Fz in
    /// order); at most three are used.
    pub fn from_map(map: &PdoMap) -> Result<Self, MapError> {
        let mut l = Self {
            len: map.byte_len() as u8,
            channels: [None; 3],
        };
        let mut k = 0;
        let mut off = 0u8;
        for e in map.entries() {
            if e.index > 7 && k < 3 {
                l.channels[k] = Some((
                    *e,
                    Field {
                        offset: off,
                        bytes: e.bits / 8,
                    },
                ));
                k += 1;
            }
            off += e.bits / 8;
        }
        if k == 0 {
            return Err(MapError::Missing("force channel"));
        }
        Ok(l)
    }
    /// Raw channel values of a payload of exactly `len` bytes. RT-safe.
    pub fn decode(&self, data: &[u8]) -> Option<[i32; 3]> {
        if data.len() != usize::from(self.len) {
            return None;
        }
        let mut v = [0i32; 3];
        for (k, c) in self.channels.iter().enumerate() {
            if let Some((_, f)) = c {
                v[k] = f.signed(data);
            }
        }
        Some(v)
    }
}

/// plant-emulator's drive TPDO1 (also what target-rt writes by default).
pub const DEFAULT_DRIVE_TPDO1: [MapEntry; 3] = [
    MapEntry::new(obj::STATUSWORD, 0, 16),
    MapEntry::new(obj::POSITION_ACTUAL, 0, 32),
    MapEntry::new(obj::CURRENT_ACTUAL, 0, 16),
];
/// plant-emulator's drive RPDO1 (also what target-rt writes by default).
pub const DEFAULT_DRIVE_RPDO1: [MapEntry; 3] = [
    MapEntry::new(obj::CONTROLWORD, 0, 16),
    MapEntry::new(obj::TARGET_TORQUE, 0, 16),
    MapEntry::new(obj::MODES_OF_OPERATION, 0, 8),
];

#[cfg(test)]
mod tests {
    use super::*;
    use rig_profile::{DriveRpdo1, DriveTpdo1};

    #[test]
    fn default_layouts_match_the_profile_codecs() {
        let t = DriveTpdoLayout::from_map(&PdoMap::new(&DEFAULT_DRIVE_TPDO1).unwrap()).unwrap();
        let fb = DriveTpdo1 {
            statusword: 0x1237,
            position: -123_456,
            current: -321,
        };
        let d = t.decode(&fb.encode()).unwrap();
        assert_eq!(
            (d.statusword, d.position, d.current),
            (0x1237, -123_456, -321)
        );
        assert!(t.decode(&fb.encode()[..6]).is_none());
        let r = DriveRpdoLayout::from_map(&PdoMap::new(&DEFAULT_DRIVE_RPDO1).unwrap()).unwrap();
        let c = DriveRpdo1 {
            controlword: 0x0F,
            target_torque: -1000,
            mode: 10,
        };
        let (buf, len) = r.encode(&DriveCommandRaw {
            controlword: 0x0F,
            target_torque: -1000,
            mode: 10,
            ..Default::default()
        });
        assert_eq!(&buf[..len], &c.encode()[..]);
    }

    #[test]
    fn maps_are_checked_and_parsed() {
        assert_eq!(
            MapEntry::parse("6064:00:32"),
            Some(MapEntry::new(0x6064, 0, 32))
        );
        assert_eq!(
            MapEntry::parse("0x7130:01:16").unwrap().encode(),
            0x7130_0110
        );
        assert!(MapEntry::parse("6064:00").is_none());
        let too_long = [MapEntry::new(0x6064, 0, 32); 3];
        assert_eq!(PdoMap::new(&too_long), Err(MapError::TooLong));
        let no_sw = PdoMap::new(&[MapEntry::new(0x6064, 0, 32)]).unwrap();
        assert!(matches!(
            DriveTpdoLayout::from_map(&no_sw),
            Err(MapError::Missing(_))
        ));
        // Vendor default: statusword + position only, 6 bytes, no current.
        let vendor = PdoMap::new(&DEFAULT_DRIVE_TPDO1[..2]).unwrap();
        let l = DriveTpdoLayout::from_map(&vendor).unwrap();
        assert_eq!(l.len, 6);
        assert!(l.current.is_none());
    }

    #[test]
    fn sensor_channels_sign_extend() {
        let m = PdoMap::new(&[
            MapEntry::new(0x7130, 1, 16),
            MapEntry::new(0x7130, 2, 16),
            MapEntry::new(0x7130, 3, 16),
        ])
        .unwrap();
        let l = SensorTpdoLayout::from_map(&m).unwrap();
        let mut d = Vec::new();
        for v in [-5i16, 300, -32768] {
            d.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(l.decode(&d), Some([-5, 300, -32768]));
    }
}
