//! SDO server behaviour that mutation testing found unpinned (issue 33): buffer limits at
//! their exact edge, which multiplexer an abort names, reset, the completed-download record,
//! expedited writes without a size and the transfer timer.

use rig_can::CanFrame;
use rig_canopen::od::{accept_all, Access, DataType, Entry, ObjectDictionary, Value};
use rig_canopen::sdo::SdoServer;
use rig_canopen::NodeId;

const NODE: u8 = 5;
const TIMEOUT_US: u64 = 1_000_000;

fn new_od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.insert(Entry::new(
        0x1017,
        0,
        DataType::U16,
        Access::Rw,
        Value::U16(100),
    ))
    .unwrap();
    od.insert(Entry::new(
        0x2001,
        0,
        DataType::U8,
        Access::Rw,
        Value::U8(7),
    ))
    .unwrap();
    od.insert(Entry::new(
        0x2004,
        0,
        DataType::U32,
        Access::Rw,
        Value::U32(0),
    ))
    .unwrap();
    od.insert(Entry::string(0x2005, 0, Access::Rw, "abc").capacity(100))
        .unwrap();
    // 16 and 17 characters: at and one past a 16-byte server buffer.
    od.insert(Entry::string(0x2007, 0, Access::Ro, "0123456789abcdef"))
        .unwrap();
    od.insert(Entry::string(0x2008, 0, Access::Ro, "0123456789abcdefg"))
        .unwrap();
    od.insert_record(
        0x2010,
        rig_canopen::od::ObjectKind::Record,
        "rec",
        [Entry::new(
            0x2010,
            3,
            DataType::U32,
            Access::Rw,
            Value::U32(1),
        )],
    )
    .unwrap();
    od
}

fn server(capacity: usize) -> SdoServer {
    SdoServer::with_capacity(NodeId::new(NODE).unwrap(), capacity, TIMEOUT_US)
}

/// Sends `d` at `now`; the 8-byte reply (asserting it goes to 0x580 + node).
fn ask(s: &mut SdoServer, od: &mut ObjectDictionary, d: &[u8], now: u64) -> [u8; 8] {
    let f = CanFrame::new(0x600 + u16::from(NODE), d).unwrap();
    let r = s.handle(od, &f, now, &mut accept_all).expect("a reply");
    assert_eq!(r.id(), 0x580 + u32::from(NODE));
    r.data().try_into().expect("8 bytes")
}

/// (abort code, index, sub) of an abort reply.
fn abort_of(r: &[u8; 8]) -> (u32, u16, u8) {
    assert_eq!(r[0], 0x80, "expected an abort, got {r:02X?}");
    (
        u32::from_le_bytes([r[4], r[5], r[6], r[7]]),
        u16::from_le_bytes([r[1], r[2]]),
        r[3],
    )
}

/// A download segment: toggle, data, last.
fn seg(toggle: bool, data: &[u8], last: bool) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[0] = if toggle { 0x10 } else { 0 } | (((7 - data.len()) as u8) << 1) | u8::from(last);
    d[1..1 + data.len()].copy_from_slice(data);
    d
}

/// Downloads `data` to 0x2005 in segments (size indicated or not); the last reply.
fn download(s: &mut SdoServer, od: &mut ObjectDictionary, data: &[u8], indicate: bool) -> [u8; 8] {
    let size = (data.len() as u32).to_le_bytes();
    let init = if indicate {
        [0x21, 0x05, 0x20, 0, size[0], size[1], size[2], size[3]]
    } else {
        [0x20, 0x05, 0x20, 0, 0, 0, 0, 0]
    };
    let r = ask(s, od, &init, 0);
    if r[0] != 0x60 {
        return r;
    }
    let chunks: Vec<&[u8]> = data.chunks(7).collect();
    let mut r = r;
    for (k, c) in chunks.iter().enumerate() {
        r = ask(s, od, &seg(k % 2 == 1, c, k + 1 == chunks.len()), 0);
        if r[0] == 0x80 {
            return r;
        }
    }
    r
}

#[test]
fn segmented_download_may_fill_the_buffer_exactly() {
    let data = b"ABCDEFGHIJKLMNOP"; // 16 bytes: 7 + 7 + 2
    for indicate in [true, false] {
        let (mut s, mut od) = (server(16), new_od());
        let r = download(&mut s, &mut od, data, indicate);
        assert_eq!(r[0] & 0xE0, 0x20, "indicate {indicate}: {r:02X?}");
        assert_eq!(od.get_str(0x2005, 0).unwrap().as_bytes(), data);
        assert!(!s.is_busy());
    }
}

#[test]
fn segmented_download_one_byte_past_the_buffer_is_out_of_memory() {
    // Size indicated: refused at the initiate.
    let (mut s, mut od) = (server(16), new_od());
    let r = download(&mut s, &mut od, b"ABCDEFGHIJKLMNOPQ", true);
    assert_eq!(abort_of(&r), (0x0504_0005, 0x2005, 0));
    // Not indicated: refused at the segment that overflows; the value is kept.
    let (mut s, mut od) = (server(16), new_od());
    let r = download(&mut s, &mut od, b"ABCDEFGHIJKLMNOPQRSTU", false);
    assert_eq!(abort_of(&r), (0x0504_0005, 0x2005, 0));
    assert_eq!(od.get_str(0x2005, 0).unwrap(), "abc");
    assert!(!s.is_busy());
}

#[test]
fn segmented_upload_may_fill_the_buffer_exactly() {
    let (mut s, mut od) = (server(16), new_od());
    let r = ask(&mut s, &mut od, &[0x40, 0x07, 0x20, 0, 0, 0, 0, 0], 0);
    assert_eq!(r, [0x41, 0x07, 0x20, 0, 16, 0, 0, 0]);
    let mut got = Vec::new();
    let mut toggle = 0u8;
    for _ in 0..3 {
        let r = ask(&mut s, &mut od, &[0x60 | toggle, 0, 0, 0, 0, 0, 0, 0], 0);
        let n = 7 - usize::from((r[0] >> 1) & 7);
        got.extend_from_slice(&r[1..1 + n]);
        toggle ^= 0x10;
        if r[0] & 1 != 0 {
            break;
        }
    }
    assert_eq!(got, b"0123456789abcdef");
    assert!(!s.is_busy());
    // One byte more than the buffer: out of memory, naming the object.
    let r = ask(&mut s, &mut od, &[0x40, 0x08, 0x20, 0, 0, 0, 0, 0], 0);
    assert_eq!(abort_of(&r), (0x0504_0005, 0x2008, 0));
    assert!(!s.is_busy());
}

#[test]
fn expedited_download_without_size_takes_the_objects_own_size() {
    let (mut s, mut od) = (server(256), new_od());
    // e = 1, s = 0: four data bytes on the wire, only the object's size is used.
    let r = ask(
        &mut s,
        &mut od,
        &[0x22, 0x17, 0x10, 0, 0xF4, 0x01, 0xAA, 0xBB],
        0,
    );
    assert_eq!(r, [0x60, 0x17, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(od.get_u16(0x1017, 0).unwrap(), 500);
    let r = ask(
        &mut s,
        &mut od,
        &[0x22, 0x01, 0x20, 0, 0x2A, 0xFF, 0xFF, 0xFF],
        0,
    );
    assert_eq!(r[0], 0x60);
    assert_eq!(od.get_u8(0x2001, 0).unwrap(), 0x2A);
    let r = ask(&mut s, &mut od, &[0x22, 0x04, 0x20, 0, 1, 2, 3, 4], 0);
    assert_eq!(r[0], 0x60);
    assert_eq!(od.get_u32(0x2004, 0).unwrap(), 0x0403_0201);
}

#[test]
fn expedited_download_with_size_uses_the_indicated_bytes() {
    let (mut s, mut od) = (server(256), new_od());
    // n = 2 unused bytes: a 2-byte write.
    let r = ask(
        &mut s,
        &mut od,
        &[0x2B, 0x17, 0x10, 0, 0x10, 0x27, 0xEE, 0xEE],
        0,
    );
    assert_eq!(r[0], 0x60);
    assert_eq!(od.get_u16(0x1017, 0).unwrap(), 10_000);
    // n = 0: four bytes.
    let r = ask(&mut s, &mut od, &[0x23, 0x04, 0x20, 0, 9, 8, 7, 6], 0);
    assert_eq!(r[0], 0x60);
    assert_eq!(od.get_u32(0x2004, 0).unwrap(), 0x0607_0809);
    // n = 3: one byte; too short for a U16.
    let r = ask(&mut s, &mut od, &[0x2F, 0x17, 0x10, 0, 1, 0, 0, 0], 0);
    assert_eq!(abort_of(&r), (0x0607_0013, 0x1017, 0));
    assert_eq!(od.get_u16(0x1017, 0).unwrap(), 10_000);
}

#[test]
fn completed_download_names_the_object_once() {
    let (mut s, mut od) = (server(256), new_od());
    assert_eq!(s.take_completed_download(), None);
    ask(&mut s, &mut od, &[0x23, 0x10, 0x20, 3, 5, 0, 0, 0], 0);
    assert_eq!(s.take_completed_download(), Some((0x2010, 3)));
    assert_eq!(s.take_completed_download(), None);
    // A refused write completes nothing.
    let r = ask(&mut s, &mut od, &[0x23, 0x10, 0x20, 4, 5, 0, 0, 0], 0);
    assert_eq!(r[0], 0x80);
    assert_eq!(s.take_completed_download(), None);
    // Segmented: only once the last segment is stored.
    ask(&mut s, &mut od, &[0x21, 0x05, 0x20, 0, 9, 0, 0, 0], 0);
    assert_eq!(s.take_completed_download(), None);
    ask(&mut s, &mut od, &seg(false, b"1234567", false), 0);
    assert_eq!(s.take_completed_download(), None);
    ask(&mut s, &mut od, &seg(true, b"89", true), 0);
    assert_eq!(s.take_completed_download(), Some((0x2005, 0)));
    assert_eq!(od.get_str(0x2005, 0).unwrap(), "123456789");
}

#[test]
fn reset_ends_the_transfer_and_forgets_the_completed_download() {
    let (mut s, mut od) = (server(256), new_od());
    ask(&mut s, &mut od, &[0x23, 0x10, 0x20, 3, 5, 0, 0, 0], 0);
    ask(&mut s, &mut od, &[0x21, 0x05, 0x20, 0, 9, 0, 0, 0], 0);
    assert!(s.is_busy());
    s.reset();
    assert!(!s.is_busy());
    assert_eq!(s.take_completed_download(), None);
    // No timeout abort for the transfer that was dropped.
    assert!(s.poll(10 * TIMEOUT_US).is_none());
    // A segment now belongs to no transfer.
    let r = ask(&mut s, &mut od, &seg(false, b"1234567", false), 0);
    assert_eq!(abort_of(&r), (0x0504_0001, 0, 0));
}

#[test]
fn an_abort_names_the_transfer_in_progress_or_the_request() {
    let (mut s, mut od) = (server(256), new_od());
    // Idle: a short frame is aborted with a zero multiplexer.
    let r = ask(&mut s, &mut od, &[0x40, 0x17, 0x10], 0);
    assert_eq!(abort_of(&r), (0x0504_0001, 0, 0));
    // Mid-upload: a short frame names the object being transferred.
    ask(&mut s, &mut od, &[0x40, 0x07, 0x20, 0, 0, 0, 0, 0], 0);
    assert!(s.is_busy());
    let r = ask(&mut s, &mut od, &[0x60, 1, 2], 0);
    assert_eq!(abort_of(&r), (0x0504_0001, 0x2007, 0));
    assert!(!s.is_busy());
    // Mid-download: command specifier 7 names the transfer, not its own bytes 1-3.
    ask(&mut s, &mut od, &[0x21, 0x05, 0x20, 0, 9, 0, 0, 0], 0);
    let r = ask(&mut s, &mut od, &[0xE0, 0x34, 0x12, 9, 0, 0, 0, 0], 0);
    assert_eq!(abort_of(&r), (0x0504_0001, 0x2005, 0));
    assert!(!s.is_busy());
    // Block upload (5) and block download (6) name their own request, also mid-transfer.
    ask(&mut s, &mut od, &[0x40, 0x07, 0x20, 0, 0, 0, 0, 0], 0);
    let r = ask(&mut s, &mut od, &[0xA4, 0x17, 0x10, 0, 0, 0, 0, 0], 0);
    assert_eq!(abort_of(&r), (0x0504_0001, 0x1017, 0));
    ask(&mut s, &mut od, &[0x40, 0x07, 0x20, 0, 0, 0, 0, 0], 0);
    let r = ask(&mut s, &mut od, &[0xC6, 0x01, 0x20, 0, 4, 0, 0, 0], 0);
    assert_eq!(abort_of(&r), (0x0504_0001, 0x2001, 0));
    // A toggle error names the transfer.
    ask(&mut s, &mut od, &[0x21, 0x05, 0x20, 0, 9, 0, 0, 0], 0);
    let r = ask(&mut s, &mut od, &seg(true, b"1234567", false), 0);
    assert_eq!(abort_of(&r), (0x0503_0000, 0x2005, 0));
}

#[test]
fn every_segment_restarts_the_transfer_timer() {
    // Download.
    let (mut s, mut od) = (server(256), new_od());
    ask(&mut s, &mut od, &[0x21, 0x05, 0x20, 0, 16, 0, 0, 0], 0);
    ask(&mut s, &mut od, &seg(false, b"1234567", false), 900_000);
    assert!(s.poll(900_000 + TIMEOUT_US).is_none());
    ask(&mut s, &mut od, &seg(true, b"abcdefg", false), 1_800_000);
    assert!(s.poll(1_800_000 + TIMEOUT_US).is_none());
    let a = s.poll(1_800_001 + TIMEOUT_US).expect("timeout abort");
    let r: [u8; 8] = a.data().try_into().unwrap();
    assert_eq!(abort_of(&r), (0x0504_0000, 0x2005, 0));
    assert_eq!(a.id(), 0x580 + u32::from(NODE));
    assert!(!s.is_busy());
    assert_eq!(od.get_str(0x2005, 0).unwrap(), "abc");
    // Upload.
    let (mut s, mut od) = (server(256), new_od());
    ask(&mut s, &mut od, &[0x40, 0x07, 0x20, 0, 0, 0, 0, 0], 0);
    ask(&mut s, &mut od, &[0x60, 0, 0, 0, 0, 0, 0, 0], 700_000);
    assert!(s.poll(700_000 + TIMEOUT_US).is_none());
    let a = s.poll(700_001 + TIMEOUT_US).expect("timeout abort");
    let r: [u8; 8] = a.data().try_into().unwrap();
    assert_eq!(abort_of(&r), (0x0504_0000, 0x2007, 0));
}

#[test]
fn upload_segments_carry_toggle_length_and_last_flag() {
    let (mut s, mut od) = (server(256), new_od());
    ask(&mut s, &mut od, &[0x40, 0x07, 0x20, 0, 0, 0, 0, 0], 0);
    let r = ask(&mut s, &mut od, &[0x60, 0, 0, 0, 0, 0, 0, 0], 0);
    assert_eq!(r, [0x00, b'0', b'1', b'2', b'3', b'4', b'5', b'6']);
    let r = ask(&mut s, &mut od, &[0x70, 0, 0, 0, 0, 0, 0, 0], 0);
    assert_eq!(r, [0x10, b'7', b'8', b'9', b'a', b'b', b'c', b'd']);
    // 2 bytes left: n = 5 unused, c = 1.
    let r = ask(&mut s, &mut od, &[0x60, 0, 0, 0, 0, 0, 0, 0], 0);
    assert_eq!(r, [(5 << 1) | 1, b'e', b'f', 0, 0, 0, 0, 0]);
    assert!(!s.is_busy());
    // Expedited upload: e = s = 1 and n.
    let r = ask(&mut s, &mut od, &[0x40, 0x01, 0x20, 0, 0, 0, 0, 0], 0);
    assert_eq!(r, [0x4F, 0x01, 0x20, 0, 7, 0, 0, 0]);
    let r = ask(&mut s, &mut od, &[0x40, 0x17, 0x10, 0, 0, 0, 0, 0], 0);
    assert_eq!(r, [0x4B, 0x17, 0x10, 0, 100, 0, 0, 0]);
}
