//! rig-can: the python-can `udp_multicast` msgpack codec and the `cansend` / candump text.

use rig_can::text::{format_candump, parse_cansend};
use rig_can::udp::codec::{decode, encode, validate_outgoing, MAX_ENCODED_LEN};

/// A datagram from the bus: decoding never panics and never allocates (it is on the cycle
/// thread); a frame it accepts passes python-can's checks, encodes, and decodes back equal.
pub fn msgpack(data: &[u8]) {
    let (n, decoded) = crate::support::allocations(|| decode(data));
    assert_eq!(n, 0, "decode allocated {n} times");
    let Ok(frame) = decoded else { return };
    validate_outgoing(&frame).expect("a decoded frame passes python-can's checks");
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let len = encode(&frame, 1.5, &mut buf).expect("a decoded frame encodes");
    let again = decode(&buf[..len]).expect("an encoded frame decodes");
    assert_eq!(again, frame, "msgpack round trip");
}

/// A `cansend` string (CLI and tools): parsing never panics; a frame it accepts formats as
/// candump text and, written back in `cansend` syntax, parses to the same frame.
pub fn text(data: &[u8]) {
    let Ok(s) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(frame) = parse_cansend(s) else { return };
    let dump = format_candump(&frame);
    assert!(dump.contains(&format!("{:X}", frame.id() & 0x1FFF_FFFF)));
    if frame.is_error() {
        return;
    }
    let id = if frame.is_extended() {
        format!("{:08X}", frame.id())
    } else {
        format!("{:03X}", frame.id())
    };
    let hex: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
    let back = if frame.is_remote() {
        format!("{id}#R{}", frame.len())
    } else if frame.is_fd() {
        format!("{id}##0{hex}")
    } else {
        format!("{id}#{hex}")
    };
    let again = parse_cansend(&back).unwrap_or_else(|e| panic!("{back:?} ({s:?}): {e}"));
    assert_eq!(again, frame, "{s:?} -> {back:?}");
}
