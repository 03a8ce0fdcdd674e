//! Sans-I/O codec for python-can's `udp_multicast` datagrams.
//!
//! Each datagram is `msgpack.packb(dict, use_bin_type=True)` of a python-can `Message`: a map of
//! 11 str keys in the order of [`KEYS`]. [`encode`] writes exactly those bytes (same key order,
//! smallest integer encodings, `float64` timestamp, `bin8` data); [`decode`] accepts what any
//! python-can peer may send (keys in any order, missing keys take python-can's defaults,
//! `channel` nil/str/int, `timestamp` float or int) and applies the checks python-can applies
//! with `Message(check=True)`, so that what we accept is exactly what python-can accepts
//! (except CAN FD lengths no DLC can express and FD error frames, which [`CanFrame`] cannot
//! hold, and duplicate keys).

use rmp::Marker;

use crate::frame::{CLASSIC_MAX_LEN, EXTENDED_ID_MAX, FD_MAX_LEN, STANDARD_ID_MAX};
use crate::{BusError, CanFrame};

/// The keys python-can writes, in its order.
pub const KEYS: [&str; 11] = [
    "timestamp",
    "arbitration_id",
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "channel",
    "dlc",
    "data",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
];

/// A buffer this large holds any encoded frame (a 64-byte CAN FD frame needs 228 bytes).
pub const MAX_ENCODED_LEN: usize = 256;

const OVERFLOW: BusError = BusError::InvalidFrame("encode buffer too small");

/// Writes `frame` as python-can would, with `timestamp_s` (seconds) in the `timestamp` field.
/// Returns the number of bytes written into `buf`. RT-safe (no allocation).
///
/// An error frame whose class bits do not fit 11 bits is written with `is_extended_id = true`,
/// because python-can rejects a standard id >= 0x800 even on error frames.
pub fn encode(frame: &CanFrame, timestamp_s: f64, buf: &mut [u8]) -> Result<usize, BusError> {
    validate_outgoing(frame)?;
    let extended = frame.is_extended() || (frame.is_error() && frame.id() > STANDARD_ID_MAX);
    let total = buf.len();
    let mut w: &mut [u8] = buf;
    // Writing into `&mut [u8]` fails only when it is full.
    rmp::encode::write_map_len(&mut w, KEYS.len() as u32).map_err(|_| OVERFLOW)?;
    key(&mut w, "timestamp")?;
    rmp::encode::write_f64(&mut w, timestamp_s).map_err(|_| OVERFLOW)?;
    key(&mut w, "arbitration_id")?;
    rmp::encode::write_uint(&mut w, u64::from(frame.id())).map_err(|_| OVERFLOW)?;
    key(&mut w, "is_extended_id")?;
    boolean(&mut w, extended)?;
    key(&mut w, "is_remote_frame")?;
    boolean(&mut w, frame.is_remote())?;
    key(&mut w, "is_error_frame")?;
    boolean(&mut w, frame.is_error())?;
    key(&mut w, "channel")?;
    rmp::encode::write_nil(&mut w).map_err(|_| OVERFLOW)?;
    key(&mut w, "dlc")?;
    rmp::encode::write_uint(&mut w, frame.len() as u64).map_err(|_| OVERFLOW)?;
    key(&mut w, "data")?;
    let data = frame.data();
    rmp::encode::write_bin(&mut w, data).map_err(|_| OVERFLOW)?;
    key(&mut w, "is_fd")?;
    boolean(&mut w, frame.is_fd())?;
    key(&mut w, "bitrate_switch")?;
    boolean(&mut w, false)?;
    key(&mut w, "error_state_indicator")?;
    boolean(&mut w, false)?;
    Ok(total - w.len())
}

fn key(w: &mut &mut [u8], k: &str) -> Result<(), BusError> {
    rmp::encode::write_str(w, k).map_err(|_| OVERFLOW)
}

fn boolean(w: &mut &mut [u8], v: bool) -> Result<(), BusError> {
    rmp::encode::write_bool(w, v).map_err(|_| OVERFLOW)
}

/// The checks python-can's `Message(check=True)` makes, on our side of the wire: one bad
/// datagram stops every python `canopen` Network on the group. RT-safe.
pub fn validate_outgoing(frame: &CanFrame) -> Result<(), BusError> {
    if frame.is_remote() && frame.is_error() {
        return Err(BusError::InvalidFrame("a frame cannot be remote and error"));
    }
    if frame.is_remote() && frame.is_fd() {
        return Err(BusError::InvalidFrame("CAN FD has no remote frames"));
    }
    let max_id = if frame.is_extended() || frame.is_error() {
        EXTENDED_ID_MAX
    } else {
        STANDARD_ID_MAX
    };
    if frame.id() > max_id {
        return Err(BusError::InvalidFrame("identifier out of range"));
    }
    let max_len = if frame.is_fd() {
        FD_MAX_LEN
    } else {
        CLASSIC_MAX_LEN
    };
    if frame.len() > max_len {
        return Err(BusError::InvalidFrame("payload too long"));
    }
    Ok(())
}

/// A cursor over untrusted bytes: every read is bounds-checked.
struct Reader<'a> {
    b: &'a [u8],
}

const TRUNCATED: BusError = BusError::InvalidFrame("truncated msgpack datagram");

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], BusError> {
        if n > self.b.len() {
            return Err(TRUNCATED);
        }
        let (head, rest) = self.b.split_at(n);
        self.b = rest;
        Ok(head)
    }
    fn byte(&mut self) -> Result<u8, BusError> {
        Ok(self.take(1)?[0])
    }
    fn be(&mut self, n: usize) -> Result<u64, BusError> {
        Ok(self
            .take(n)?
            .iter()
            .fold(0u64, |acc, b| (acc << 8) | u64::from(*b)))
    }
    fn marker(&mut self) -> Result<Marker, BusError> {
        Ok(Marker::from_u8(self.byte()?))
    }
    /// Length of a str/bin/array/map with a 1-, 2- or 4-byte length prefix.
    fn len(&mut self, bytes: usize) -> Result<usize, BusError> {
        usize::try_from(self.be(bytes)?).map_err(|_| TRUNCATED)
    }
}

/// A decoded msgpack scalar: only the kinds python-can's fields can hold.
enum Value<'a> {
    Nil,
    Bool(bool),
    Uint(u64),
    /// A negative int (its value never matters here).
    Int,
    Float,
    Str,
    Bin(&'a [u8]),
    /// An array of small unsigned ints (python `data` given as a list), copied out.
    Bytes([u8; FD_MAX_LEN], usize),
}

fn read_value<'a>(r: &mut Reader<'a>) -> Result<Value<'a>, BusError> {
    let bad = BusError::InvalidFrame("unsupported msgpack value type");
    Ok(match r.marker()? {
        Marker::Null => Value::Nil,
        Marker::True => Value::Bool(true),
        Marker::False => Value::Bool(false),
        Marker::FixPos(v) => Value::Uint(u64::from(v)),
        Marker::U8 => Value::Uint(r.be(1)?),
        Marker::U16 => Value::Uint(r.be(2)?),
        Marker::U32 => Value::Uint(r.be(4)?),
        Marker::U64 => Value::Uint(r.be(8)?),
        Marker::FixNeg(_) => Value::Int,
        // Signed markers: python's msgpack uses them only for negative values (a non-negative
        // one would come as uint), so their value can never be a valid id or dlc.
        Marker::I8 => int(r, 1)?,
        Marker::I16 => int(r, 2)?,
        Marker::I32 => int(r, 4)?,
        Marker::I64 => int(r, 8)?,
        Marker::F32 => {
            r.take(4)?;
            Value::Float
        }
        Marker::F64 => {
            r.take(8)?;
            Value::Float
        }
        Marker::FixStr(n) => {
            str_body(r, usize::from(n))?;
            Value::Str
        }
        Marker::Str8 => {
            let n = r.len(1)?;
            str_body(r, n)?;
            Value::Str
        }
        Marker::Str16 => {
            let n = r.len(2)?;
            str_body(r, n)?;
            Value::Str
        }
        Marker::Str32 => {
            let n = r.len(4)?;
            str_body(r, n)?;
            Value::Str
        }
        Marker::Bin8 => {
            let n = r.len(1)?;
            Value::Bin(r.take(n)?)
        }
        Marker::Bin16 => {
            let n = r.len(2)?;
            Value::Bin(r.take(n)?)
        }
        Marker::Bin32 => {
            let n = r.len(4)?;
            Value::Bin(r.take(n)?)
        }
        Marker::FixArray(n) => byte_array(r, usize::from(n))?,
        Marker::Array16 => {
            let n = r.len(2)?;
            byte_array(r, n)?
        }
        Marker::Array32 => {
            let n = r.len(4)?;
            byte_array(r, n)?
        }
        _ => return Err(bad),
    })
}

fn int<'a>(r: &mut Reader<'a>, n: usize) -> Result<Value<'a>, BusError> {
    r.take(n)?;
    Ok(Value::Int)
}

fn str_body<'a>(r: &mut Reader<'a>, n: usize) -> Result<&'a [u8], BusError> {
    let s = r.take(n)?;
    // msgpack.unpackb(raw=False) fails on invalid UTF-8, so python-can would reject it too.
    core::str::from_utf8(s).map_err(|_| BusError::InvalidFrame("str is not UTF-8"))?;
    Ok(s)
}

fn byte_array<'a>(r: &mut Reader<'a>, n: usize) -> Result<Value<'a>, BusError> {
    if n > FD_MAX_LEN {
        return Err(BusError::InvalidFrame("data longer than 64 bytes"));
    }
    let mut out = [0u8; FD_MAX_LEN];
    for slot in out.iter_mut().take(n) {
        *slot = match read_value(r)? {
            Value::Uint(v) => {
                u8::try_from(v).map_err(|_| BusError::InvalidFrame("data byte above 255"))?
            }
            _ => return Err(BusError::InvalidFrame("data array holds a non-byte")),
        };
    }
    Ok(Value::Bytes(out, n))
}

fn read_key<'a>(r: &mut Reader<'a>) -> Result<&'a [u8], BusError> {
    let n = match r.marker()? {
        Marker::FixStr(n) => usize::from(n),
        Marker::Str8 => r.len(1)?,
        Marker::Str16 => r.len(2)?,
        Marker::Str32 => r.len(4)?,
        _ => return Err(BusError::InvalidFrame("map key is not a str")),
    };
    str_body(r, n)
}

fn flag(v: Value<'_>) -> Result<bool, BusError> {
    match v {
        Value::Bool(b) => Ok(b),
        _ => Err(BusError::InvalidFrame("flag is not a bool")),
    }
}

/// Parses one datagram into a frame, applying python-can's checks. Never panics, whatever the
/// bytes. RT-safe (no allocation).
pub fn decode(bytes: &[u8]) -> Result<CanFrame, BusError> {
    let mut r = Reader { b: bytes };
    let entries = match r.marker()? {
        Marker::FixMap(n) => usize::from(n),
        Marker::Map16 => r.len(2)?,
        Marker::Map32 => r.len(4)?,
        _ => return Err(BusError::InvalidFrame("datagram is not a msgpack map")),
    };
    if entries > KEYS.len() {
        return Err(BusError::InvalidFrame("too many keys"));
    }

    // python-can's Message defaults for absent keys.
    let mut id: u64 = 0;
    let mut extended = true;
    let mut remote = false;
    let mut error = false;
    let mut dlc: Option<u64> = None;
    let mut data = [0u8; FD_MAX_LEN];
    let mut data_len = 0usize;
    let mut fd = false;
    let mut brs = false;
    let mut esi = false;
    let mut seen = 0u16;

    for _ in 0..entries {
        let k = read_key(&mut r)?;
        let idx = KEYS
            .iter()
            .position(|known| known.as_bytes() == k)
            .ok_or(BusError::InvalidFrame("unknown key"))?;
        if seen & (1 << idx) != 0 {
            return Err(BusError::InvalidFrame("duplicate key"));
        }
        seen |= 1 << idx;
        let v = read_value(&mut r)?;
        match idx {
            // The receiver replaces the timestamp with its own; any number will do.
            0 => match v {
                Value::Float | Value::Uint(_) | Value::Int => {}
                _ => return Err(BusError::InvalidFrame("timestamp is not a number")),
            },
            1 => match v {
                Value::Uint(u) => id = u,
                _ => {
                    return Err(BusError::InvalidFrame(
                        "arbitration_id is not an unsigned int",
                    ))
                }
            },
            2 => extended = flag(v)?,
            3 => remote = flag(v)?,
            4 => error = flag(v)?,
            5 => match v {
                Value::Nil | Value::Str | Value::Uint(_) | Value::Int => {}
                _ => return Err(BusError::InvalidFrame("channel is not nil, str or int")),
            },
            6 => match v {
                Value::Uint(u) => dlc = Some(u),
                Value::Nil => dlc = None,
                _ => return Err(BusError::InvalidFrame("dlc is not an unsigned int")),
            },
            7 => match v {
                Value::Bin(b) => {
                    if b.len() > FD_MAX_LEN {
                        return Err(BusError::InvalidFrame("data longer than 64 bytes"));
                    }
                    data[..b.len()].copy_from_slice(b);
                    data_len = b.len();
                }
                Value::Bytes(b, n) => {
                    data = b;
                    data_len = n;
                }
                Value::Nil => data_len = 0,
                _ => return Err(BusError::InvalidFrame("data is not bin")),
            },
            8 => fd = flag(v)?,
            9 => brs = flag(v)?,
            _ => esi = flag(v)?,
        }
    }
    if !r.b.is_empty() {
        return Err(BusError::InvalidFrame("trailing bytes after the map"));
    }

    // python-can's Message._check, in its order.
    if remote && error {
        return Err(BusError::InvalidFrame("a frame cannot be remote and error"));
    }
    if remote && fd {
        return Err(BusError::InvalidFrame("CAN FD has no remote frames"));
    }
    if extended {
        if id > u64::from(EXTENDED_ID_MAX) {
            return Err(BusError::InvalidFrame("extended id above 0x1FFFFFFF"));
        }
    } else if id > u64::from(STANDARD_ID_MAX) {
        return Err(BusError::InvalidFrame("standard id above 0x7FF"));
    }
    // In range by the checks above.
    let id = id as u32;
    let dlc = dlc.unwrap_or(data_len as u64);
    let max_len = if fd { FD_MAX_LEN } else { CLASSIC_MAX_LEN };
    if dlc > max_len as u64 {
        return Err(BusError::InvalidFrame("dlc too large"));
    }
    if remote {
        if data_len != 0 {
            return Err(BusError::InvalidFrame("remote frame carries data"));
        }
    } else if dlc != data_len as u64 {
        return Err(BusError::InvalidFrame("dlc differs from the data length"));
    }
    if !fd && (brs || esi) {
        return Err(BusError::InvalidFrame(
            "bitrate_switch/error_state_indicator without is_fd",
        ));
    }

    let data = &data[..data_len];
    if error {
        if fd {
            return Err(BusError::InvalidFrame(
                "CAN FD error frames are not supported",
            ));
        }
        return CanFrame::new_error(id, data);
    }
    if remote {
        // At most 8 by the dlc check above.
        return CanFrame::new_remote_with(id, extended, dlc as u8);
    }
    CanFrame::build(id, extended, false, fd, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Produced once by python-can 4.6.1's `pack_message` (msgpack 1.x, use_bin_type=True).
    //   std4:   Message(timestamp=0.0, arbitration_id=0x123, is_extended_id=False, data=DEADBEEF)
    //   ext8:   Message(timestamp=1234.5, arbitration_id=0x1ABCDEF0, is_extended_id=True, data=00..07)
    //   empty:  Message(timestamp=1e-3, arbitration_id=0x7F, is_extended_id=False, data=b"")
    //   remote: Message(timestamp=1700000000.25, arbitration_id=0x701, is_extended_id=False,
    //           is_remote_frame=True, dlc=1)
    //   u8id:   Message(timestamp=2.0, arbitration_id=0x80, is_extended_id=False, data=05)
    //   fd12:   Message(timestamp=3.0, arbitration_id=0x12345, is_extended_id=True, is_fd=True,
    //           data=00..0B)
    //   intts_strchan: Message(channel="vcan0", timestamp=5, arbitration_id=1, is_extended_id=False)
    const STD4: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\xcb\x00\x00\x00\x00\x00\x00\x00\x00\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\xcd\x01\x23\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc2\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc2\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xc0\xa3\x64\x6c\x63\x04\xa4\x64\x61\x74\x61\xc4\x04\xde\xad\xbe\xef\xa5\x69\x73\x5f\x66\x64\xc2\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";
    const EXT8: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\xcb\x40\x93\x4a\x00\x00\x00\x00\x00\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\xce\x1a\xbc\xde\xf0\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc3\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc2\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xc0\xa3\x64\x6c\x63\x08\xa4\x64\x61\x74\x61\xc4\x08\x00\x01\x02\x03\x04\x05\x06\x07\xa5\x69\x73\x5f\x66\x64\xc2\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";
    const EMPTY: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\xcb\x3f\x50\x62\x4d\xd2\xf1\xa9\xfc\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\x7f\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc2\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc2\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xc0\xa3\x64\x6c\x63\x00\xa4\x64\x61\x74\x61\xc4\x00\xa5\x69\x73\x5f\x66\x64\xc2\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";
    const REMOTE: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\xcb\x41\xd9\x54\xfc\x40\x10\x00\x00\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\xcd\x07\x01\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc2\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc3\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xc0\xa3\x64\x6c\x63\x01\xa4\x64\x61\x74\x61\xc4\x00\xa5\x69\x73\x5f\x66\x64\xc2\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";
    const U8ID: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\xcb\x40\x00\x00\x00\x00\x00\x00\x00\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\xcc\x80\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc2\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc2\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xc0\xa3\x64\x6c\x63\x01\xa4\x64\x61\x74\x61\xc4\x01\x05\xa5\x69\x73\x5f\x66\x64\xc2\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";
    const FD12: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\xcb\x40\x08\x00\x00\x00\x00\x00\x00\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\xce\x00\x01\x23\x45\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc3\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc2\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xc0\xa3\x64\x6c\x63\x0c\xa4\x64\x61\x74\x61\xc4\x0c\x00\x01\x02\x03\x04\x05\x06\x07\x08\x09\x0a\x0b\xa5\x69\x73\x5f\x66\x64\xc3\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";
    const INTTS_STRCHAN: &[u8] = b"\x8b\xa9\x74\x69\x6d\x65\x73\x74\x61\x6d\x70\x05\xae\x61\x72\x62\x69\x74\x72\x61\x74\x69\x6f\x6e\x5f\x69\x64\x01\xae\x69\x73\x5f\x65\x78\x74\x65\x6e\x64\x65\x64\x5f\x69\x64\xc2\xaf\x69\x73\x5f\x72\x65\x6d\x6f\x74\x65\x5f\x66\x72\x61\x6d\x65\xc2\xae\x69\x73\x5f\x65\x72\x72\x6f\x72\x5f\x66\x72\x61\x6d\x65\xc2\xa7\x63\x68\x61\x6e\x6e\x65\x6c\xa5\x76\x63\x61\x6e\x30\xa3\x64\x6c\x63\x00\xa4\x64\x61\x74\x61\xc4\x00\xa5\x69\x73\x5f\x66\x64\xc2\xae\x62\x69\x74\x72\x61\x74\x65\x5f\x73\x77\x69\x74\x63\x68\xc2\xb5\x65\x72\x72\x6f\x72\x5f\x73\x74\x61\x74\x65\x5f\x69\x6e\x64\x69\x63\x61\x74\x6f\x72\xc2";

    fn roundtrip(frame: &CanFrame, ts: f64, expected: &[u8]) {
        let mut buf = [0u8; MAX_ENCODED_LEN];
        let n = encode(frame, ts, &mut buf).unwrap();
        assert_eq!(
            &buf[..n],
            expected,
            "encode({frame:?}) differs from python-can"
        );
        assert_eq!(decode(expected).unwrap(), *frame);
    }

    #[test]
    fn encode_matches_python_can_bytes() {
        roundtrip(
            &CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap(),
            0.0,
            STD4,
        );
        let ext = CanFrame::new_extended(0x1ABC_DEF0, &[0, 1, 2, 3, 4, 5, 6, 7]).unwrap();
        roundtrip(&ext, 1234.5, EXT8);
        roundtrip(&CanFrame::new(0x7F, &[]).unwrap(), 1.0e-3, EMPTY);
        roundtrip(
            &CanFrame::new_remote(0x701, 1).unwrap(),
            1_700_000_000.25,
            REMOTE,
        );
        roundtrip(&CanFrame::new(0x80, &[5]).unwrap(), 2.0, U8ID);
        let data: Vec<u8> = (0..12).collect();
        roundtrip(&CanFrame::new_fd(0x12345, true, &data).unwrap(), 3.0, FD12);
    }

    #[test]
    fn decodes_int_timestamp_and_str_channel() {
        assert_eq!(
            decode(INTTS_STRCHAN).unwrap(),
            CanFrame::new(1, &[]).unwrap()
        );
    }

    #[test]
    fn largest_frame_fits_max_encoded_len() {
        let frame = CanFrame::new_fd(EXTENDED_ID_MAX, true, &[0xFF; 64]).unwrap();
        let mut buf = [0u8; MAX_ENCODED_LEN];
        let n = encode(&frame, f64::MAX, &mut buf).unwrap();
        assert!(n <= MAX_ENCODED_LEN);
        assert_eq!(decode(&buf[..n]).unwrap(), frame);
        // And a short buffer is an error, not a panic.
        assert!(encode(&frame, 0.0, &mut buf[..n - 1]).is_err());
        assert!(encode(&frame, 0.0, &mut []).is_err());
    }

    #[test]
    fn extended_remote_and_error_frames_roundtrip() {
        let mut buf = [0u8; MAX_ENCODED_LEN];
        let rtr = CanFrame::new_remote_with(0x1234_5678, true, 8).unwrap();
        let n = encode(&rtr, 0.0, &mut buf).unwrap();
        let back = decode(&buf[..n]).unwrap();
        assert_eq!(back, rtr);
        assert!(back.is_remote() && back.is_extended());
        assert_eq!(back.len(), 8);

        let err = CanFrame::new_error(0x0000_0040, &[0, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        let n = encode(&err, 0.0, &mut buf).unwrap();
        assert_eq!(decode(&buf[..n]).unwrap(), err);
        // Class bits above 0x7FF must go out as an extended id, or python-can rejects the frame.
        let err = CanFrame::new_error(0x0000_0800, &[]).unwrap();
        let n = encode(&err, 0.0, &mut buf).unwrap();
        let ext_true = b"\xaeis_extended_id\xc3";
        assert!(buf[..n].windows(ext_true.len()).any(|w| w == ext_true));
        assert!(decode(&buf[..n]).unwrap().is_error());
    }

    /// Builds a python-can-like map with some fields overridden or added.
    fn map(fields: &[(&str, &[u8])]) -> Vec<u8> {
        let mut out = Vec::new();
        rmp::encode::write_map_len(&mut out, fields.len() as u32).unwrap();
        for (k, v) in fields {
            rmp::encode::write_str(&mut out, k).unwrap();
            out.extend_from_slice(v);
        }
        out
    }

    const NIL: &[u8] = b"\xc0";
    const T: &[u8] = b"\xc3";
    const F: &[u8] = b"\xc2";

    #[test]
    fn accepts_keys_in_any_order_and_missing_keys_with_python_defaults() {
        let bytes = map(&[
            ("data", b"\xc4\x02\x01\x02"),
            ("is_extended_id", F),
            ("arbitration_id", b"\xcd\x01\x23"),
            ("channel", b"\x07"),
            ("timestamp", b"\xca\x3f\x80\x00\x00"),
        ]);
        assert_eq!(
            decode(&bytes).unwrap(),
            CanFrame::new(0x123, &[1, 2]).unwrap()
        );
        // python-can's default is_extended_id is True.
        let bytes = map(&[("arbitration_id", b"\xce\x00\x01\x00\x00")]);
        assert_eq!(
            decode(&bytes).unwrap(),
            CanFrame::new_extended(0x10000, &[]).unwrap()
        );
        // data as a list of ints, dlc as nil.
        let bytes = map(&[
            ("is_extended_id", F),
            ("data", b"\x92\x05\xcc\xff"),
            ("dlc", NIL),
        ]);
        assert_eq!(
            decode(&bytes).unwrap(),
            CanFrame::new(0, &[5, 255]).unwrap()
        );
    }

    #[test]
    fn rejects_what_python_can_rejects() {
        let cases: &[(&str, Vec<u8>)] = &[
            (
                "unknown key",
                map(&[("is_extended_id", F), ("colour", NIL)]),
            ),
            ("duplicate key", map(&[("is_fd", F), ("is_fd", F)])),
            (
                "dlc != len",
                map(&[
                    ("is_extended_id", F),
                    ("dlc", b"\x03"),
                    ("data", b"\xc4\x02\x01\x02"),
                ]),
            ),
            (
                "std id 0x800",
                map(&[("is_extended_id", F), ("arbitration_id", b"\xcd\x08\x00")]),
            ),
            (
                "ext id 2^29",
                map(&[("arbitration_id", b"\xce\x20\x00\x00\x00")]),
            ),
            ("negative id", map(&[("arbitration_id", b"\xff")])),
            (
                "remote with data",
                map(&[("is_remote_frame", T), ("data", b"\xc4\x01\x00")]),
            ),
            (
                "remote and error",
                map(&[("is_remote_frame", T), ("is_error_frame", T)]),
            ),
            ("remote fd", map(&[("is_remote_frame", T), ("is_fd", T)])),
            (
                "classic dlc 9",
                map(&[("dlc", b"\x09"), ("data", b"\xc4\x09\0\0\0\0\0\0\0\0\0")]),
            ),
            ("brs without fd", map(&[("bitrate_switch", T)])),
            ("esi without fd", map(&[("error_state_indicator", T)])),
            ("flag as int", map(&[("is_fd", b"\x01")])),
            ("data as str", map(&[("data", b"\xa1x")])),
            ("timestamp as str", map(&[("timestamp", b"\xa1x")])),
            ("channel as bin", map(&[("channel", b"\xc4\x00")])),
            ("key not str", b"\x81\x01\xc0".to_vec()),
            ("not a map", b"\x93\x01\x02\x03".to_vec()),
            ("trailing", [map(&[("is_fd", F)]), vec![0xc0]].concat()),
            ("too many entries", b"\x8c".to_vec()),
            ("empty", Vec::new()),
        ];
        for (what, bytes) in cases {
            assert!(decode(bytes).is_err(), "{what} should be rejected");
        }
        // The same maps without the defect are accepted (so the cases test what they say).
        assert!(decode(&map(&[
            ("is_extended_id", F),
            ("arbitration_id", b"\xcd\x07\xff")
        ]))
        .is_ok());
        assert!(decode(&map(&[("is_remote_frame", T), ("dlc", b"\x08")])).is_ok());
        assert!(decode(&map(&[
            ("is_fd", T),
            ("bitrate_switch", T),
            ("error_state_indicator", T)
        ]))
        .is_ok());
    }

    /// xorshift64*: deterministic, no dependency.
    fn rng(state: &mut u64) -> u64 {
        *state ^= *state >> 12;
        *state ^= *state << 25;
        *state ^= *state >> 27;
        state.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    #[test]
    fn never_panics_on_random_or_truncated_or_mutated_input() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut buf = [0u8; 300];
        let valid: [&[u8]; 7] = [STD4, EXT8, EMPTY, REMOTE, U8ID, FD12, INTTS_STRCHAN];
        let mut accepted = 0usize;
        for round in 0..200_000 {
            let len = (rng(&mut s) % 300) as usize;
            for b in buf.iter_mut().take(len) {
                *b = rng(&mut s) as u8;
            }
            if round % 2 == 0 {
                // Mostly-valid input reaches deeper: a python datagram with a few bytes flipped.
                let v = valid[round % valid.len()];
                let n = v.len().min(buf.len());
                buf[..n].copy_from_slice(&v[..n]);
                for _ in 0..(rng(&mut s) % 4) {
                    let i = (rng(&mut s) as usize) % n;
                    buf[i] = rng(&mut s) as u8;
                }
                let cut = (rng(&mut s) as usize) % (n + 1);
                accepted += usize::from(decode(&buf[..cut]).is_ok());
            } else {
                let _ = decode(&buf[..len]);
            }
        }
        // Unmutated, uncut datagrams appear now and then: the decoder is not rejecting everything.
        assert!(accepted > 0);
        for v in valid {
            for cut in 0..v.len() {
                assert!(
                    decode(&v[..cut]).is_err(),
                    "truncated at {cut} must be rejected"
                );
            }
        }
    }
}
