//! The text forms of can-utils: `candump` lines and `cansend` frame syntax.

use std::fmt::Write as _;

use crate::frame::{
    is_valid_fd_len, CLASSIC_MAX_LEN, EXTENDED_ID_MAX, FD_MAX_LEN, STANDARD_ID_MAX,
};
use crate::{BusError, CanFrame};

/// `cansend` syntax, for error messages.
pub const CANSEND_SYNTAX: &str = "<id>#<data> (e.g. 123#DEADBEEF, 1ABCDEF0#00.11.22; an id of 8 \
hex digits or above 7FF is extended), <id>#R[<dlc>] for a remote frame (123#R, 123#R4), \
<id>##<flags><data> for CAN FD (123##1DEADBEEF)";

/// Why a `cansend` frame string was rejected.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ParseFrameError {
    /// No `#` between id and data.
    #[error("missing '#' between id and data")]
    MissingHash,
    /// The id is not 1 to 8 hex digits.
    #[error("the id must be 1 to 8 hex digits")]
    BadId,
    /// The id is above 0x1FFFFFFF.
    #[error("the id is above 1FFFFFFF")]
    IdTooLarge,
    /// The data is not hex byte pairs (optionally separated by '.').
    #[error("the data must be pairs of hex digits, optionally separated by '.'")]
    BadData,
    /// More data than the frame type allows.
    #[error("too much data: {0} bytes (classic CAN takes 8, CAN FD 64)")]
    TooLong(usize),
    /// A remote frame dlc that is not 0..8.
    #[error("a remote frame dlc must be one digit 0..8")]
    BadDlc,
    /// The FD flags nibble is missing or not hex.
    #[error("CAN FD frames need one hex flags digit after '##'")]
    BadFlags,
    /// A CAN FD length that no DLC expresses.
    #[error("{0} bytes is not a CAN FD length (0..8, 12, 16, 20, 24, 32, 48, 64)")]
    BadFdLen(usize),
    /// The frame failed validation.
    #[error("invalid CAN frame: {0}")]
    Frame(&'static str),
}

impl From<BusError> for ParseFrameError {
    fn from(e: BusError) -> Self {
        match e {
            BusError::InvalidFrame(why) => Self::Frame(why),
            _ => Self::Frame("rejected"),
        }
    }
}

/// Parses a `cansend` frame, e.g. `123#DEADBEEF`, `1ABCDEF0#00.01`, `123#R`, `123##1AABB`.
/// (The FD flags are parsed but not kept: [`CanFrame`] has no BRS/ESI.)
pub fn parse_cansend(s: &str) -> Result<CanFrame, ParseFrameError> {
    let s = s.trim();
    let (id_str, rest) = s.split_once('#').ok_or(ParseFrameError::MissingHash)?;
    if id_str.is_empty() || id_str.len() > 8 || !id_str.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(ParseFrameError::BadId);
    }
    let id = u32::from_str_radix(id_str, 16).map_err(|_| ParseFrameError::BadId)?;
    if id > EXTENDED_ID_MAX {
        return Err(ParseFrameError::IdTooLarge);
    }
    let extended = id_str.len() == 8 || id > STANDARD_ID_MAX;

    if let Some(fd) = rest.strip_prefix('#') {
        let mut chars = fd.chars();
        let flags = chars.next().ok_or(ParseFrameError::BadFlags)?;
        if !flags.is_ascii_hexdigit() {
            return Err(ParseFrameError::BadFlags);
        }
        let (buf, n) = parse_data(chars.as_str(), FD_MAX_LEN)?;
        if !is_valid_fd_len(n) {
            return Err(ParseFrameError::BadFdLen(n));
        }
        return Ok(CanFrame::new_fd(id, extended, &buf[..n])?);
    }
    if let Some(dlc) = rest.strip_prefix(['R', 'r']) {
        let dlc = match dlc {
            "" => 0,
            d => d
                .parse::<u8>()
                .ok()
                .filter(|d| usize::from(*d) <= CLASSIC_MAX_LEN && dlc.len() == 1)
                .ok_or(ParseFrameError::BadDlc)?,
        };
        return Ok(CanFrame::new_remote_with(id, extended, dlc)?);
    }
    let (buf, n) = parse_data(rest, CLASSIC_MAX_LEN)?;
    Ok(CanFrame::build(id, extended, false, false, &buf[..n])?)
}

fn parse_data(s: &str, max: usize) -> Result<([u8; FD_MAX_LEN], usize), ParseFrameError> {
    // A '.' may only sit between whole bytes: "DE.AD" yes, "D.EAD", ".DE", "DE..AD" no.
    if s.contains('.')
        && s.split('.')
            .any(|part| part.is_empty() || part.len() % 2 != 0)
    {
        return Err(ParseFrameError::BadData);
    }
    let mut out = [0u8; FD_MAX_LEN];
    let mut n = 0;
    let hex = |c: u8| (c as char).to_digit(16).ok_or(ParseFrameError::BadData);
    let mut digits = s.bytes().filter(|b| *b != b'.');
    while let Some(hi) = digits.next() {
        let lo = digits.next().ok_or(ParseFrameError::BadData)?;
        // Two hex digits: at most 0xFF.
        let byte = (hex(hi)? << 4 | hex(lo)?) as u8;
        if n == max {
            return Err(ParseFrameError::TooLong(n + 1 + digits.count() / 2));
        }
        out[n] = byte;
        n += 1;
    }
    Ok((out, n))
}

/// One frame as `candump` prints it, without the interface column:
/// `  123   [4]  DE AD BE EF`, `  12345678   [0]`, `  123   [1]  remote request`,
/// `  123  [12]  00 ...` (CAN FD), `  20000040   [8]  00 ...   ERRORFRAME`.
pub fn format_candump(frame: &CanFrame) -> String {
    let mut s = String::with_capacity(64);
    if frame.is_error() {
        let _ = write!(s, "  {:08X}", frame.id() | 0x2000_0000);
    } else if frame.is_extended() {
        let _ = write!(s, "  {:08X}", frame.id());
    } else {
        let _ = write!(s, "  {:03X}", frame.id());
    }
    if frame.is_fd() {
        let _ = write!(s, "  [{:02}]", frame.len());
    } else {
        let _ = write!(s, "   [{}]", frame.len());
    }
    if frame.is_remote() {
        s.push_str("  remote request");
        return s;
    }
    for (i, b) in frame.data().iter().enumerate() {
        s.push_str(if i == 0 { "  " } else { " " });
        let _ = write!(s, "{b:02X}");
    }
    if frame.is_error() {
        s.push_str("   ERRORFRAME");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cansend_forms() {
        assert_eq!(
            parse_cansend("123#DEADBEEF").unwrap(),
            CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap()
        );
        assert_eq!(
            parse_cansend("7FF#").unwrap(),
            CanFrame::new(0x7FF, &[]).unwrap()
        );
        assert_eq!(
            parse_cansend("5#de.ad").unwrap(),
            CanFrame::new(5, &[0xDE, 0xAD]).unwrap()
        );
        assert_eq!(
            parse_cansend("1ABCDEF0#0011223344556677").unwrap(),
            CanFrame::new_extended(0x1ABC_DEF0, &[0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77])
                .unwrap()
        );
        // Extended when 8 digits, even for a small value, or when above 7FF.
        assert!(parse_cansend("00000123#").unwrap().is_extended());
        assert!(parse_cansend("800#").unwrap().is_extended());
        assert!(!parse_cansend("0123#").unwrap().is_extended());
        let r = parse_cansend("123#R").unwrap();
        assert!(r.is_remote() && r.is_empty() && r.id() == 0x123);
        let r = parse_cansend("12345678#R8").unwrap();
        assert!(r.is_remote() && r.is_extended() && r.len() == 8);
        let fd = parse_cansend("123##1000102030405060708090A0B").unwrap();
        assert!(fd.is_fd() && fd.len() == 12);
    }

    #[test]
    fn rejects_bad_cansend() {
        use ParseFrameError::*;
        let cases = [
            ("123DEAD", MissingHash),
            ("#00", BadId),
            ("12G#00", BadId),
            ("123456789#00", BadId),
            ("20000000#00", IdTooLarge),
            ("123#DEA", BadData),
            ("123#XY", BadData),
            ("123#D.EAD", BadData),
            ("123#.DE", BadData),
            ("123#001122334455667788", TooLong(9)),
            ("123#R9", BadDlc),
            ("123#R12", BadDlc),
            ("123##", BadFlags),
            ("123##G00", BadFlags),
            ("123##000102030405060708", BadData),
            ("123##0000102030405060708", BadFdLen(9)),
        ];
        for (s, want) in cases {
            assert_eq!(parse_cansend(s).unwrap_err(), want, "{s}");
        }
    }

    #[test]
    fn formats_like_candump() {
        let f = |s| format_candump(&parse_cansend(s).unwrap());
        assert_eq!(f("123#DEADBEEF"), "  123   [4]  DE AD BE EF");
        assert_eq!(f("001#"), "  001   [0]");
        assert_eq!(f("1ABCDEF0#01"), "  1ABCDEF0   [1]  01");
        assert_eq!(f("123#R3"), "  123   [3]  remote request");
        assert_eq!(
            f("123##0000102030405060708090A0B"),
            "  123  [12]  00 01 02 03 04 05 06 07 08 09 0A 0B"
        );
        let e = CanFrame::new_error(0x40, &[0, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(
            format_candump(&e),
            "  20000040   [8]  00 00 00 00 00 00 00 00   ERRORFRAME"
        );
    }
}
