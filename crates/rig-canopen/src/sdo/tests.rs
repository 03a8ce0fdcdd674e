use super::*;
use crate::cob::NodeId;
use crate::od::{accept_all, Access, DataType, Entry, ObjectDictionary, Value};
use crate::testutil::Rng;

type Hook<'a> = &'a mut dyn FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort>;

const NODE: u8 = 5;
const DEVICE_NAME: &str = "rig emulated drive axis 1 (30)";

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

fn od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.insert(Entry::new(
        0x1000,
        0,
        DataType::U32,
        Access::Ro,
        Value::U32(0x0002_0192),
    ))
    .unwrap();
    od.insert_string(0x1008, 0, Access::Const, DEVICE_NAME)
        .unwrap();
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
    od.insert(
        Entry::new(0x2002, 0, DataType::U16, Access::Rw, Value::U16(0))
            .range(Value::U16(10), Value::U16(1000)),
    )
    .unwrap();
    od.insert(Entry::new(
        0x2003,
        0,
        DataType::Bool,
        Access::Rw,
        Value::Bool(false),
    ))
    .unwrap();
    od.insert(Entry::new(
        0x2004,
        0,
        DataType::U32,
        Access::Wo,
        Value::U32(0),
    ))
    .unwrap();
    od.insert(Entry::string(0x2005, 0, Access::Rw, "abc").capacity(100))
        .unwrap();
    od.insert(Entry::new(0x6060, 0, DataType::I8, Access::Rw, Value::I8(0)).pdo_mappable(true))
        .unwrap();
    od.insert(Entry::new(
        0x2006,
        0,
        DataType::U64,
        Access::Rw,
        Value::U64(0),
    ))
    .unwrap();
    od.insert_record(
        0x2010,
        crate::od::ObjectKind::Record,
        "rec",
        [Entry::new(
            0x2010,
            1,
            DataType::U32,
            Access::Rw,
            Value::U32(1),
        )],
    )
    .unwrap();
    od
}

fn req(d: [u8; 8]) -> CanFrame {
    CanFrame::new(0x600 + u16::from(NODE), &d).unwrap()
}

fn srv() -> SdoServer {
    SdoServer::new(node())
}

fn handle(s: &mut SdoServer, od: &mut ObjectDictionary, d: [u8; 8]) -> [u8; 8] {
    let f = s
        .handle(od, &req(d), 0, &mut accept_all)
        .expect("a response");
    assert_eq!(f.id(), 0x580 + u32::from(NODE));
    f.data().try_into().unwrap()
}

fn abort_code(r: &[u8; 8]) -> u32 {
    assert_eq!(r[0], 0x80, "expected an abort, got {r:02X?}");
    u32::from_le_bytes([r[4], r[5], r[6], r[7]])
}

fn write_expedited(
    s: &mut SdoServer,
    od: &mut ObjectDictionary,
    index: u16,
    sub: u8,
    data: &[u8],
) -> [u8; 8] {
    let i = index.to_le_bytes();
    let mut d = [
        0x23 | (((4 - data.len()) as u8) << 2),
        i[0],
        i[1],
        sub,
        0,
        0,
        0,
        0,
    ];
    d[4..4 + data.len()].copy_from_slice(data);
    handle(s, od, d)
}

#[test]
fn expedited_upload() {
    let (mut s, mut od) = (srv(), od());
    let r = handle(&mut s, &mut od, [0x40, 0x00, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(r, [0x43, 0x00, 0x10, 0, 0x92, 0x01, 0x02, 0x00]);
    let r = handle(&mut s, &mut od, [0x40, 0x17, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(r, [0x4B, 0x17, 0x10, 0, 100, 0, 0, 0]);
    let r = handle(&mut s, &mut od, [0x40, 0x01, 0x20, 0, 0, 0, 0, 0]);
    assert_eq!(r, [0x4F, 0x01, 0x20, 0, 7, 0, 0, 0]);
    // Strings of up to 4 bytes go expedited too.
    let r = handle(&mut s, &mut od, [0x40, 0x05, 0x20, 0, 0, 0, 0, 0]);
    assert_eq!(r, [0x47, 0x05, 0x20, 0, b'a', b'b', b'c', 0]);
    assert!(!s.is_busy());
}

#[test]
fn expedited_download_and_changed_flag() {
    let (mut s, mut od) = (srv(), od());
    let r = write_expedited(&mut s, &mut od, 0x1017, 0, &[0xF4, 0x01]);
    assert_eq!(r, [0x60, 0x17, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(od.get_u16(0x1017, 0).unwrap(), 500);
    assert!(od.has_changes());
    assert_eq!(od.take_next_changed(), Some((0x1017, 0)));
    assert!(!od.has_changes());
    // Without the size bit the object's size is used (0x22 = e, no s).
    let r = handle(&mut s, &mut od, [0x22, 0x01, 0x20, 0, 42, 0xEE, 0xEE, 0xEE]);
    assert_eq!(r[0], 0x60);
    assert_eq!(od.get_u8(0x2001, 0).unwrap(), 42);
}

#[test]
fn segmented_upload_30_bytes_with_toggle() {
    let (mut s, mut od) = (srv(), od());
    let r = handle(&mut s, &mut od, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(r, [0x41, 0x08, 0x10, 0, 30, 0, 0, 0]);
    let mut got = Vec::new();
    let mut toggle = 0u8;
    let mut last = false;
    // 30 bytes are 5 segments of at most 7: a server that never ends the transfer fails
    // here instead of hanging the test.
    for _ in 0..5 {
        let r = handle(&mut s, &mut od, [0x60 | toggle, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(r[0] & 0xE0, 0x00);
        assert_eq!(r[0] & 0x10, toggle);
        let n = 7 - usize::from((r[0] >> 1) & 7);
        got.extend_from_slice(&r[1..1 + n]);
        toggle ^= 0x10;
        if r[0] & 1 != 0 {
            last = true;
            break;
        }
    }
    assert!(last, "the 5th segment of 30 bytes is the last");
    assert_eq!(got, DEVICE_NAME.as_bytes());
    assert!(!s.is_busy());
}

#[test]
fn segmented_upload_toggle_error() {
    let (mut s, mut od) = (srv(), od());
    handle(&mut s, &mut od, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
    handle(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0]);
    // Second segment must have toggle 1.
    let r = handle(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(abort_code(&r), 0x0503_0000);
    assert_eq!(&r[1..4], &[0x08, 0x10, 0]);
    assert!(!s.is_busy());
}

fn segmented_download(
    s: &mut SdoServer,
    od: &mut ObjectDictionary,
    index: u16,
    data: &[u8],
    toggle_err_at: Option<usize>,
) -> [u8; 8] {
    let i = index.to_le_bytes();
    let size = (data.len() as u32).to_le_bytes();
    let r = handle(
        s,
        od,
        [0x21, i[0], i[1], 0, size[0], size[1], size[2], size[3]],
    );
    if r[0] != 0x60 {
        return r;
    }
    let chunks: Vec<&[u8]> = data.chunks(7).collect();
    let mut toggle = 0u8;
    for (k, c) in chunks.iter().enumerate() {
        let last = k + 1 == chunks.len();
        let t = if toggle_err_at == Some(k) {
            toggle ^ 0x10
        } else {
            toggle
        };
        let mut d = [0u8; 8];
        d[0] = t | (((7 - c.len()) as u8) << 1) | u8::from(last);
        d[1..1 + c.len()].copy_from_slice(c);
        let r = handle(s, od, d);
        if r[0] == 0x80 {
            return r;
        }
        assert_eq!(r[0], 0x20 | toggle);
        toggle ^= 0x10;
    }
    [0x20; 8]
}

#[test]
fn segmented_download_string() {
    let (mut s, mut od) = (srv(), od());
    let text = b"a much longer visible string of 45 characters";
    let r = segmented_download(&mut s, &mut od, 0x2005, text, None);
    assert_ne!(r[0], 0x80, "{r:02X?}");
    assert_eq!(od.get_str(0x2005, 0).unwrap().as_bytes(), text);
    assert!(od.take_changed(0x2005, 0));
}

#[test]
fn segmented_download_toggle_error_aborts_and_keeps_value() {
    let (mut s, mut od) = (srv(), od());
    let r = segmented_download(&mut s, &mut od, 0x2005, b"0123456789abcdefghij", Some(1));
    assert_eq!(abort_code(&r), 0x0503_0000);
    assert_eq!(od.get_str(0x2005, 0).unwrap(), "abc");
    assert!(!s.is_busy());
    // A segment without a transfer is an unknown command.
    let r = handle(&mut s, &mut od, [0x00, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(abort_code(&r), 0x0504_0001);
}

#[test]
fn segmented_download_size_mismatch_and_capacity() {
    let (mut s, mut od) = (srv(), od());
    // Indicated 10 but sends 3 and ends.
    handle(&mut s, &mut od, [0x21, 0x05, 0x20, 0, 10, 0, 0, 0]);
    let r = handle(
        &mut s,
        &mut od,
        [(4 << 1) | 1, b'x', b'y', b'z', 0, 0, 0, 0],
    );
    assert_eq!(abort_code(&r), 0x0607_0010);
    // Larger than the object's capacity: too long.
    let long = [b'q'; 120];
    let r = segmented_download(&mut s, &mut od, 0x2005, &long, None);
    assert_eq!(abort_code(&r), 0x0607_0012);
    // Larger than the server buffer.
    let r = handle(&mut s, &mut od, [0x21, 0x05, 0x20, 0, 0x00, 0x04, 0, 0]);
    assert_eq!(abort_code(&r), 0x0504_0005);
    // Segmented to a fixed-size object with the wrong indicated size.
    let r = handle(&mut s, &mut od, [0x21, 0x06, 0x20, 0, 9, 0, 0, 0]);
    assert_eq!(abort_code(&r), 0x0607_0012);
    let r = handle(&mut s, &mut od, [0x21, 0x06, 0x20, 0, 5, 0, 0, 0]);
    assert_eq!(abort_code(&r), 0x0607_0013);
    // Segmented to a fixed-size object with the right size works (U64 = 8 bytes).
    let r = segmented_download(&mut s, &mut od, 0x2006, &[1, 2, 3, 4, 5, 6, 7, 8], None);
    assert_ne!(r[0], 0x80);
    assert_eq!(od.get_u64(0x2006, 0).unwrap(), 0x0807_0605_0403_0201);
}

#[test]
fn every_od_abort_code_over_sdo() {
    let (mut s, mut od) = (srv(), od());
    // Object missing.
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0x40, 0x99, 0x29, 0, 0, 0, 0, 0])),
        0x0602_0000
    );
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x2999, 0, &[1])),
        0x0602_0000
    );
    // Subindex missing.
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0x40, 0x10, 0x20, 7, 0, 0, 0, 0])),
        0x0609_0011
    );
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0x40, 0x01, 0x20, 1, 0, 0, 0, 0])),
        0x0609_0011
    );
    // Read-only and const.
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x1000, 0, &[1, 2, 3, 4])),
        0x0601_0002
    );
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x1008, 0, &[1])),
        0x0601_0002
    );
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0x21, 0x08, 0x10, 0, 10, 0, 0, 0])),
        0x0601_0002
    );
    // Write-only.
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0x40, 0x04, 0x20, 0, 0, 0, 0, 0])),
        0x0601_0001
    );
    // Length too high / too low.
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x2001, 0, &[1, 2])),
        0x0607_0012
    );
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x1017, 0, &[1])),
        0x0607_0013
    );
    // Range.
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x2002, 0, &[0xE9, 0x03])),
        0x0609_0031
    );
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x2002, 0, &[9, 0])),
        0x0609_0032
    );
    assert_eq!(
        write_expedited(&mut s, &mut od, 0x2002, 0, &[0xE8, 0x03])[0],
        0x60
    );
    assert_eq!(
        abort_code(&write_expedited(&mut s, &mut od, 0x2003, 0, &[2])),
        0x0609_0030
    );
    assert_eq!(write_expedited(&mut s, &mut od, 0x2003, 0, &[1])[0], 0x60);
    // Values are unchanged by refused writes.
    assert_eq!(od.get_u16(0x2002, 0).unwrap(), 1000);
    assert_eq!(od.get_u8(0x2001, 0).unwrap(), 7);
}

#[test]
fn hook_vetoes_write() {
    let (mut s, mut od) = (srv(), od());
    let mut hook = |index: u16, _sub: u8, data: &[u8]| {
        if index == 0x6060 && data != [1] && data != [8] {
            Err(SdoAbort::VALUE_RANGE)
        } else if index == 0x2001 {
            Err(SdoAbort::DEVICE_STATE)
        } else {
            Ok(())
        }
    };
    let w = |s: &mut SdoServer, od: &mut ObjectDictionary, hook: Hook<'_>, idx: u16, v: u8| {
        let i = idx.to_le_bytes();
        let f = s
            .handle(od, &req([0x2F, i[0], i[1], 0, v, 0, 0, 0]), 0, hook)
            .unwrap();
        <[u8; 8]>::try_from(f.data()).unwrap()
    };
    assert_eq!(
        abort_code(&w(&mut s, &mut od, &mut hook, 0x6060, 3)),
        0x0609_0030
    );
    assert_eq!(w(&mut s, &mut od, &mut hook, 0x6060, 8)[0], 0x60);
    assert_eq!(od.get_i8(0x6060, 0).unwrap(), 8);
    assert_eq!(
        abort_code(&w(&mut s, &mut od, &mut hook, 0x2001, 3)),
        0x0800_0022
    );
    assert_eq!(od.get_u8(0x2001, 0).unwrap(), 7);
}

#[test]
fn block_transfer_and_unknown_commands_abort() {
    let (mut s, mut od) = (srv(), od());
    let r = handle(&mut s, &mut od, [0xC6, 0x08, 0x10, 0, 30, 0, 0, 0]);
    assert_eq!(abort_code(&r), 0x0504_0001);
    assert_eq!(&r[1..4], &[0x08, 0x10, 0]);
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0xA4, 0x08, 0x10, 0, 0, 0, 0, 0])),
        0x0504_0001
    );
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0xE0, 0, 0, 0, 0, 0, 0, 0])),
        0x0504_0001
    );
    // Upload segment without a transfer.
    assert_eq!(
        abort_code(&handle(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0])),
        0x0504_0001
    );
    // Short frame.
    let f = s
        .handle(
            &mut od,
            &CanFrame::new(0x605, &[0x40, 0, 0x10]).unwrap(),
            0,
            &mut accept_all,
        )
        .unwrap();
    assert_eq!(abort_code(&f.data().try_into().unwrap()), 0x0504_0001);
    // Not for this node / remote: ignored.
    assert!(s
        .handle(
            &mut od,
            &CanFrame::new(0x606, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]).unwrap(),
            0,
            &mut accept_all
        )
        .is_none());
    assert!(s
        .handle(
            &mut od,
            &CanFrame::new_remote(0x605, 8).unwrap(),
            0,
            &mut accept_all
        )
        .is_none());
}

#[test]
fn client_abort_ends_transfer_and_timeout() {
    let (mut s, mut od) = (srv(), od());
    handle(&mut s, &mut od, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
    assert!(s.is_busy());
    assert!(s
        .handle(
            &mut od,
            &req([0x80, 0x08, 0x10, 0, 0, 0, 0x04, 0x05]),
            0,
            &mut accept_all
        )
        .is_none());
    assert!(!s.is_busy());
    // Timeout: 1 s idle mid-transfer.
    s.handle(
        &mut od,
        &req([0x40, 0x08, 0x10, 0, 0, 0, 0, 0]),
        1_000,
        &mut accept_all,
    )
    .unwrap();
    assert!(s.poll(1_001_000).is_none());
    let f = s.poll(1_001_001).unwrap();
    let r: [u8; 8] = f.data().try_into().unwrap();
    assert_eq!(abort_code(&r), 0x0504_0000);
    assert_eq!(&r[1..4], &[0x08, 0x10, 0]);
    assert!(!s.is_busy());
    assert!(s.poll(9_000_000).is_none());
}

/// Runs a client transfer against the server in-process until it completes.
fn exchange(
    client: &mut SdoClient,
    server: &mut SdoServer,
    od: &mut ObjectDictionary,
    first: CanFrame,
) -> SdoClientEvent {
    let mut out = first;
    for step in 0..100u64 {
        let resp = server
            .handle(od, &out, step, &mut accept_all)
            .expect("server answers");
        match client.on_frame(&resp, step) {
            SdoClientEvent::Send(f) => out = f,
            other => return other,
        }
    }
    panic!("transfer did not finish");
}

#[test]
fn client_against_server_1_2_4_30_bytes() {
    let (mut s, mut od) = (srv(), od());
    let mut c = SdoClient::new();
    for (index, want) in [
        (0x2001u16, vec![7u8]),
        (0x1017, vec![100, 0]),
        (0x1000, vec![0x92, 0x01, 0x02, 0x00]),
        (0x1008, DEVICE_NAME.as_bytes().to_vec()),
    ] {
        let f = c.upload(node(), index, 0, 0);
        assert_eq!(f.id(), 0x605);
        match exchange(&mut c, &mut s, &mut od, f) {
            SdoClientEvent::UploadDone { data } => {
                assert_eq!(data.as_slice(), &want[..], "{index:04X}")
            }
            e => panic!("{e:?}"),
        }
        assert!(!c.is_busy());
    }
    // Downloads of 1, 2, 4 and 30 bytes.
    for (index, data) in [
        (0x2001u16, vec![9u8]),
        (0x1017, vec![0x34, 0x12]),
        (0x2010, vec![1, 2, 3, 4]),
    ] {
        let sub = if index == 0x2010 { 1 } else { 0 };
        let f = c.download(node(), index, sub, &data, 0).unwrap();
        assert_eq!(
            exchange(&mut c, &mut s, &mut od, f),
            SdoClientEvent::DownloadDone
        );
        assert_eq!(od.get_bytes(index, sub).unwrap(), &data[..]);
    }
    let text = b"thirty bytes of visible text!!";
    assert_eq!(text.len(), 30);
    let f = c.download(node(), 0x2005, 0, text, 0).unwrap();
    assert_eq!(
        exchange(&mut c, &mut s, &mut od, f),
        SdoClientEvent::DownloadDone
    );
    assert_eq!(od.get_str(0x2005, 0).unwrap().as_bytes(), text);
    let f = c.upload(node(), 0x2005, 0, 0);
    match exchange(&mut c, &mut s, &mut od, f) {
        SdoClientEvent::UploadDone { data } => assert_eq!(data.as_slice(), text),
        e => panic!("{e:?}"),
    }
    // Server aborts reach the client.
    let f = c.download(node(), 0x1000, 0, &[1, 2, 3, 4], 0).unwrap();
    assert_eq!(
        exchange(&mut c, &mut s, &mut od, f),
        SdoClientEvent::Aborted(SdoAbort::READ_ONLY)
    );
    let f = c.upload(node(), 0x3333, 0, 0);
    assert_eq!(
        exchange(&mut c, &mut s, &mut od, f),
        SdoClientEvent::Aborted(SdoAbort::NO_OBJECT)
    );
    assert!(c.download(node(), 0x2005, 0, &[0; 300], 0).is_err());
}

#[test]
fn client_accepts_expedited_without_size_and_times_out() {
    let mut c = SdoClient::new();
    c.upload(node(), 0x6041, 0, 0);
    // 0x42: expedited, size not indicated.
    let r = CanFrame::new(0x585, &[0x42, 0x41, 0x60, 0, 0x37, 0x02, 0, 0]).unwrap();
    match c.on_frame(&r, 10) {
        SdoClientEvent::UploadDone { data } => {
            assert_eq!(data.as_slice(), &[0x37, 0x02, 0, 0]);
            assert_eq!(data.as_u64(), Some(0x237));
        }
        e => panic!("{e:?}"),
    }
    // Frames from another node or with another multiplexer.
    c.upload(node(), 0x6041, 0, 0);
    assert_eq!(
        c.on_frame(
            &CanFrame::new(0x586, &[0x4F, 0x41, 0x60, 0, 1, 0, 0, 0]).unwrap(),
            0
        ),
        SdoClientEvent::None
    );
    match c.on_frame(
        &CanFrame::new(0x585, &[0x4F, 0x40, 0x60, 0, 1, 0, 0, 0]).unwrap(),
        0,
    ) {
        SdoClientEvent::Failed { abort, send } => {
            assert_eq!(abort, SdoAbort::GENERAL);
            assert_eq!(send.id(), 0x605);
            assert_eq!(send.data()[0], 0x80);
        }
        e => panic!("{e:?}"),
    }
    // Timeout.
    c.upload(node(), 0x6041, 0, 1_000);
    assert_eq!(c.poll(1_001_000), SdoClientEvent::None);
    match c.poll(1_001_001) {
        SdoClientEvent::Failed { abort, send } => {
            assert_eq!(abort, SdoAbort::TIMEOUT);
            assert_eq!(
                u32::from_le_bytes(send.data()[4..8].try_into().unwrap()),
                0x0504_0000
            );
        }
        e => panic!("{e:?}"),
    }
    assert!(!c.is_busy());
    assert_eq!(c.poll(9_000_000), SdoClientEvent::None);
}

#[test]
fn client_detects_toggle_error() {
    let mut c = SdoClient::new();
    c.upload(node(), 0x1008, 0, 0);
    let r = c.on_frame(
        &CanFrame::new(0x585, &[0x41, 0x08, 0x10, 0, 20, 0, 0, 0]).unwrap(),
        0,
    );
    assert!(matches!(r, SdoClientEvent::Send(_)));
    let r = c.on_frame(
        &CanFrame::new(0x585, &[0x00, 1, 2, 3, 4, 5, 6, 7]).unwrap(),
        0,
    );
    assert!(matches!(r, SdoClientEvent::Send(f) if f.data()[0] == 0x70));
    // Toggle should be 1 now.
    let r = c.on_frame(
        &CanFrame::new(0x585, &[0x00, 1, 2, 3, 4, 5, 6, 7]).unwrap(),
        0,
    );
    assert!(matches!(
        r,
        SdoClientEvent::Failed {
            abort: SdoAbort::TOGGLE_BIT,
            ..
        }
    ));
}

#[test]
fn fuzz_server_and_client_no_panic() {
    let mut rng = Rng(0xDEAD_BEEF_1234_5678);
    let (mut s, mut od) = (srv(), od());
    let mut c = SdoClient::new();
    for i in 0..100_000u64 {
        let len = rng.below(9) as usize;
        let mut d = rng.next_u64().to_le_bytes();
        // Point the multiplexer at existing objects half of the time.
        if rng.below(2) == 0 {
            let idx = [
                0x1000u16, 0x1008, 0x1017, 0x2001, 0x2002, 0x2003, 0x2004, 0x2005, 0x2010,
            ][rng.below(9) as usize];
            d[1..3].copy_from_slice(&idx.to_le_bytes());
            d[3] = rng.below(3) as u8;
        }
        let id = if rng.below(4) == 0 {
            rng.below(0x800) as u16
        } else {
            0x605
        };
        let f = CanFrame::new(id, &d[..len]).unwrap();
        if let Some(resp) = s.handle(&mut od, &f, i, &mut accept_all) {
            assert_eq!(resp.id(), 0x585);
            assert_eq!(resp.len(), 8);
            let _ = c.on_frame(&resp, i);
        }
        let _ = s.poll(i * 1000);
        let g = CanFrame::new(if rng.below(2) == 0 { 0x585 } else { id }, &d[..len]).unwrap();
        let _ = c.on_frame(&g, i);
        if !c.is_busy() && rng.below(10) == 0 {
            let _ = c.upload(node(), 0x1008, 0, i);
        }
        let _ = c.poll(i * 1000);
        let _ = crate::nmt::decode_nmt(&f);
        let _ = crate::sync::decode_sync(&f);
        let _ = crate::emcy::Emcy::decode(&f);
        let _ = crate::heartbeat::decode_heartbeat(&f);
        let _ = crate::cob::classify_frame(&f);
    }
}

#[test]
fn request_encoders_give_the_cia301_bytes() {
    // Expedited download: 0x2F / 0x2B / 0x27 / 0x23 for 1..=4 bytes, index LE, sub, data.
    for (data, cmd) in [
        (&[0x11][..], 0x2F),
        (&[0x11, 0x22][..], 0x2B),
        (&[0x11, 0x22, 0x33][..], 0x27),
        (&[0x11, 0x22, 0x33, 0x44][..], 0x23),
    ] {
        let f = expedited_download_request(node(), 0x6040, 2, data).unwrap();
        assert_eq!(f.id(), 0x600 + u32::from(NODE));
        let mut want = [cmd, 0x40, 0x60, 2, 0, 0, 0, 0];
        want[4..4 + data.len()].copy_from_slice(data);
        assert_eq!(f.data(), want);
        // The client sends the same frame.
        let mut c = SdoClient::new();
        assert_eq!(c.download(node(), 0x6040, 2, data, 0).unwrap(), f);
    }
    assert!(expedited_download_request(node(), 0x6040, 0, &[]).is_err());
    assert!(expedited_download_request(node(), 0x6040, 0, &[0; 5]).is_err());
    let f = upload_request(node(), 0x1017, 0);
    assert_eq!(f.id(), 0x600 + u32::from(NODE));
    assert_eq!(f.data(), [0x40, 0x17, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(SdoClient::new().upload(node(), 0x1017, 0, 0), f);
    // And the server takes it.
    let (mut s, mut od) = (srv(), od());
    let r = s
        .handle(
            &mut od,
            &upload_request(node(), 0x1017, 0),
            0,
            &mut accept_all,
        )
        .expect("a response");
    assert_eq!(r.data()[0] & 0xE0, 0x40);
}
