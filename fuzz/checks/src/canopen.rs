//! rig-canopen: the SDO server (expedited and segmented, server side), PDO mapping writes
//! under the CiA 301 rules, and NMT / heartbeat / EMCY decoding.

use arbitrary::{Arbitrary, Unstructured};
use rig_can::CanFrame;
use rig_canopen::emcy::Emcy;
use rig_canopen::heartbeat::{decode_heartbeat, encode_heartbeat, HeartbeatConsumer};
use rig_canopen::nmt::{decode_nmt, encode_nmt, NmtSlave};
use rig_canopen::od::{accept_all, EntryInfo, ObjectDictionary, Value};
use rig_canopen::pdo::{PdoKind, PdoMapping};
use rig_canopen::sdo::SdoServer;
use rig_canopen::{rules, NodeId};

use crate::support::classic;

const NODE: u8 = 1;

/// The drive's real object dictionary (plant-emulator), node 1.
pub fn drive_od() -> ObjectDictionary {
    let node = NodeId::new(NODE).expect("node 1");
    plant_emulator::drive::drive_od(node, &plant_emulator::drive::DriveParams::default())
        .expect("the drive OD builds")
}

/// The fresh drive dictionary, already checked, and its PDO-mappable entries: built once
/// per process (the build costs more than a whole input), cloned per input.
struct Template {
    od: ObjectDictionary,
    checker: OdChecker,
    /// (index, sub, bits) of every PDO-mappable fixed-size entry.
    mappable: Vec<(u16, u8, u8)>,
}

fn template() -> &'static Template {
    static T: std::sync::OnceLock<Template> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let od = drive_od();
        let mut checker = OdChecker::new();
        checker.check(&od);
        let mappable = od
            .entries()
            .filter(|e| e.pdo_mappable)
            .filter_map(|e| Some((e.index, e.sub, (e.data_type.size()? * 8) as u8)))
            .collect();
        Template {
            od,
            checker,
            mappable,
        }
    })
}

/// Invariants of any dictionary after any sequence of SDO writes: every value fits its
/// capacity, has its type's size, and lies within the entry's SDO limits (an SDO write is
/// range-checked, so an out-of-range value means a write went past the check); and every PDO
/// whose COB-ID is valid has a mapping that decodes, validates and fits 8 bytes (CiA 301:
/// a mapping can only be changed while its PDO is invalid, and is checked before validation).
pub fn od_invariants(od: &ObjectDictionary) {
    for e in od.entries() {
        entry_invariants(&e);
    }
    pdo_invariants(od);
}

/// The per-entry part of [`od_invariants`]: a function of the entry alone.
fn entry_invariants(e: &EntryInfo<'_>) {
    assert!(
        e.value.len() <= e.capacity,
        "{:04X}:{} overflows",
        e.index,
        e.sub
    );
    if let Some(size) = e.data_type.size() {
        assert_eq!(e.value.len(), size, "{:04X}:{} size", e.index, e.sub);
    }
    if !e.access.writable() {
        return;
    }
    if let Some(v) = Value::from_le(e.data_type, e.value) {
        if let Some(hi) = e.high {
            assert_ne!(
                v.compare(hi),
                Some(std::cmp::Ordering::Greater),
                "{:04X}:{} = {v:?} above {hi:?}",
                e.index,
                e.sub
            );
        }
        if let Some(lo) = e.low {
            assert_ne!(
                v.compare(lo),
                Some(std::cmp::Ordering::Less),
                "{:04X}:{} = {v:?} below {lo:?}",
                e.index,
                e.sub
            );
        }
    }
}

/// [`od_invariants`] made incremental, with exactly the same assertions: it remembers the
/// value bytes it last checked and re-checks only the entries whose bytes changed since, and
/// [`pdo_invariants`] only when a PDO communication or mapping object (0x1400..=0x1BFF)
/// changed. That is equivalent to the full check because an entry's invariants depend only
/// on its own metadata and value, and the PDO invariants only on those objects' values and
/// on metadata, which nothing but building a dictionary sets (a valid mapping only maps
/// fixed-size objects, whose sizes the entry check holds). Use one checker per dictionary
/// (a clone of a dictionary may take a clone of its checker); entries other than the last
/// ones seen (another layout) get a full check.
#[derive(Clone, Debug, Default)]
pub struct OdChecker {
    /// (index, sub, capacity, length of the last checked value) of every entry.
    slots: Vec<(u16, u8, usize, usize)>,
    /// The last checked values, entry after entry, `capacity` bytes each.
    bytes: Vec<u8>,
}

impl OdChecker {
    /// A checker that has seen nothing yet (its first check is a full one).
    pub fn new() -> Self {
        Self::default()
    }

    /// Asserts [`od_invariants`] on `od`; see [`OdChecker`] for what is re-checked.
    pub fn check(&mut self, od: &ObjectDictionary) {
        if od.len() == self.slots.len() && self.check_changed(od) {
            return;
        }
        od_invariants(od);
        self.remember(od);
    }

    /// Checks what changed; false (and nothing asserted on the PDOs) if the layout differs.
    fn check_changed(&mut self, od: &ObjectDictionary) -> bool {
        let mut pdo_changed = false;
        let mut off = 0;
        for (e, slot) in od.entries().zip(self.slots.iter_mut()) {
            let (index, sub, cap, len) = *slot;
            if e.index != index || e.sub != sub || e.capacity != cap {
                return false;
            }
            let region = self.bytes.get_mut(off..off + cap).unwrap_or_default();
            off += cap;
            if region.get(..len) == Some(e.value) {
                continue;
            }
            entry_invariants(&e);
            // The entry check held, so the value fits its capacity.
            if let Some(dst) = region.get_mut(..e.value.len()) {
                dst.copy_from_slice(e.value);
                slot.3 = e.value.len();
            }
            pdo_changed |= (0x1400..=0x1BFF).contains(&e.index);
        }
        if pdo_changed {
            pdo_invariants(od);
        }
        true
    }

    fn remember(&mut self, od: &ObjectDictionary) {
        self.slots.clear();
        self.bytes.clear();
        for e in od.entries() {
            let off = self.bytes.len();
            self.slots.push((e.index, e.sub, e.capacity, e.value.len()));
            self.bytes.extend_from_slice(e.value);
            self.bytes.resize(off + e.capacity, 0);
        }
    }
}

/// Every valid PDO has a consistent mapping.
pub fn pdo_invariants(od: &ObjectDictionary) {
    for (kind, comm0) in [(PdoKind::Rpdo, 0x1400u16), (PdoKind::Tpdo, 0x1800)] {
        for k in 0..4u16 {
            let comm = comm0 + k;
            if !od.contains_object(comm) || !rules::pdo_is_valid(od, comm) {
                continue;
            }
            let map = comm + 0x200;
            let m = PdoMapping::from_od(od, map)
                .unwrap_or_else(|e| panic!("valid PDO {comm:04X} has a bad mapping: {e}"));
            m.validate(od, kind)
                .unwrap_or_else(|e| panic!("valid PDO {comm:04X}: mapping invalid: {e}"));
            assert!(
                m.total_bits() <= 64,
                "valid PDO {comm:04X}: {} bits",
                m.total_bits()
            );
            let mut out = [0u8; 8];
            let n = m.pack(od, &mut out).expect("a valid mapping packs");
            assert_eq!(n, m.byte_len());
        }
    }
}

/// Indices worth hitting (the drive's communication and device objects); the fuzzer may
/// also pick any index.
const INDICES: &[u16] = &[
    0x1000, 0x1001, 0x1003, 0x1005, 0x1006, 0x1008, 0x1009, 0x100A, 0x1010, 0x1011, 0x1014, 0x1016,
    0x1017, 0x1018, 0x1029, 0x1400, 0x1401, 0x1600, 0x1601, 0x1800, 0x1801, 0x1A00, 0x1A01, 0x2110,
    0x2120, 0x2130, 0x6007, 0x6040, 0x6041, 0x605A, 0x6060, 0x6064, 0x6071, 0x6072, 0x6073, 0x6075,
    0x6076, 0x6077, 0x6078, 0x608F, 0x6091,
];

#[derive(Arbitrary, Debug)]
enum Index {
    Known(u8),
    Any(u16),
}

impl Index {
    fn get(&self) -> u16 {
        match self {
            Index::Known(i) => INDICES[usize::from(*i) % INDICES.len()],
            Index::Any(i) => *i,
        }
    }
}

#[derive(Arbitrary, Debug)]
enum SdoOp {
    /// Any 8 bytes (or fewer: a bad length).
    Raw(Vec<u8>),
    /// Initiate download; `expedited` with `n` unused bytes, else segmented with a size.
    Download {
        index: Index,
        sub: u8,
        expedited: bool,
        size_indicated: bool,
        n: u8,
        data: [u8; 4],
    },
    /// A download segment with the toggle the server expects (or the wrong one).
    Segment {
        right_toggle: bool,
        last: bool,
        unused: u8,
        data: [u8; 7],
    },
    Upload {
        index: Index,
        sub: u8,
    },
    UploadSegment {
        right_toggle: bool,
    },
    Abort,
    /// Time passes (SDO timeouts).
    Wait(u16),
}

/// Client-side model of a segmented transfer, for the oracle.
struct Model {
    toggle: u8,
    /// (index, sub, indicated size, bytes sent so far) of the download in progress.
    download: Option<(u16, u8, Option<usize>, Vec<u8>)>,
    /// (index, sub, bytes expected, bytes received) of the upload in progress.
    upload: Option<(u16, u8, Vec<u8>, Vec<u8>)>,
}

/// SDO request sequences into the drive's server: never a panic or an allocation; every
/// answer is one 8-byte frame on 0x580 + node with a valid server command; a download the
/// server confirms stored exactly the bytes sent; an upload returns exactly the stored
/// bytes; the dictionary invariants hold after every request.
pub fn sdo_server(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(ops) = Vec::<SdoOp>::arbitrary(&mut u) else {
        return;
    };
    let t = template();
    let mut od = t.od.clone();
    let mut checker = t.checker.clone();
    let mut server = SdoServer::new(NodeId::new(NODE).expect("node"));
    let mut now_us = 0u64;
    let mut m = Model {
        toggle: 0,
        download: None,
        upload: None,
    };
    for op in ops.iter().take(256) {
        let mut req = [0u8; 8];
        let mut len = 8;
        match op {
            SdoOp::Raw(b) => {
                len = b.len().min(8);
                req[..len].copy_from_slice(&b[..len]);
                m.download = None;
                m.upload = None;
            }
            SdoOp::Download {
                index,
                sub,
                expedited,
                size_indicated,
                n,
                data,
            } => {
                let i = index.get().to_le_bytes();
                let n = n % 4;
                let s = u8::from(*size_indicated);
                if *expedited {
                    req = [
                        0x22 | s | (n << 2),
                        i[0],
                        i[1],
                        *sub,
                        data[0],
                        data[1],
                        data[2],
                        data[3],
                    ];
                    m.download = None;
                } else {
                    let size = u32::from_le_bytes(*data) % 300;
                    let b = size.to_le_bytes();
                    req = [0x20 | s, i[0], i[1], *sub, b[0], b[1], b[2], b[3]];
                    let size = (*size_indicated).then_some(size as usize);
                    m.download = Some((index.get(), *sub, size, Vec::new()));
                    m.toggle = 0;
                }
                m.upload = None;
            }
            SdoOp::Segment {
                right_toggle,
                last,
                unused,
                data,
            } => {
                let t = if *right_toggle {
                    m.toggle
                } else {
                    m.toggle ^ 0x10
                };
                let unused = unused % 8;
                req[0] = t | (unused << 1) | u8::from(*last);
                req[1..].copy_from_slice(data);
                if let Some(d) = m.download.as_mut() {
                    if *right_toggle {
                        d.3.extend_from_slice(&data[..7 - usize::from(unused)]);
                    } else {
                        m.download = None;
                    }
                }
                m.upload = None;
            }
            SdoOp::Upload { index, sub } => {
                let i = index.get().to_le_bytes();
                req = [0x40, i[0], i[1], *sub, 0, 0, 0, 0];
                m.download = None;
                m.upload = od
                    .get_bytes(index.get(), *sub)
                    .ok()
                    .map(|b| (index.get(), *sub, b.to_vec(), Vec::new()));
                m.toggle = 0;
            }
            SdoOp::UploadSegment { right_toggle } => {
                let t = if *right_toggle {
                    m.toggle
                } else {
                    m.toggle ^ 0x10
                };
                req[0] = 0x60 | t;
                if !right_toggle {
                    m.upload = None;
                }
                m.download = None;
            }
            SdoOp::Abort => {
                req = [0x80, 0, 0, 0, 0, 0, 0x04, 0x05];
                m.download = None;
                m.upload = None;
            }
            SdoOp::Wait(ms) => {
                now_us += u64::from(*ms) * 1000;
                let (n, f) = crate::support::allocations(|| server.poll(now_us));
                assert_eq!(n, 0, "poll allocated");
                if let Some(f) = f {
                    check_response(&f);
                    assert_eq!(f.data()[0], 0x80, "poll only aborts (timeout)");
                    m.download = None;
                    m.upload = None;
                }
                continue;
            }
        }
        let f = CanFrame::new(0x600 + u16::from(NODE), &req[..len]).expect("frame");
        let (n, resp) =
            crate::support::allocations(|| server.handle(&mut od, &f, now_us, &mut accept_all));
        assert_eq!(n, 0, "SDO handle allocated {n} times on {op:?}");
        let Some(resp) = resp else {
            checker.check(&od);
            continue;
        };
        check_response(&resp);
        let r = resp.data();
        let scs = r[0];
        if scs == 0x80 {
            m.download = None;
            m.upload = None;
        }
        match op {
            SdoOp::Download {
                index,
                sub,
                expedited: true,
                size_indicated: true,
                n,
                data,
            } if scs == 0x60 => {
                let want = &data[..4 - usize::from(n % 4)];
                let got = od
                    .get_bytes(index.get(), *sub)
                    .expect("a confirmed write exists");
                assert_eq!(got, want, "expedited download {:04X}:{sub}", index.get());
            }
            SdoOp::Segment {
                last: true,
                right_toggle: true,
                ..
            } if scs & 0xEF == 0x20 => {
                if let Some((index, sub, size, sent)) = m.download.take() {
                    if let Some(s) = size {
                        assert_eq!(s, sent.len(), "completed with a size mismatch");
                    }
                    let got = od.get_bytes(index, sub).expect("a confirmed write exists");
                    assert_eq!(got, &sent[..], "segmented download {index:04X}:{sub}");
                }
            }
            SdoOp::Segment { .. } if scs & 0xEF == 0x20 => m.toggle ^= 0x10,
            SdoOp::Upload { .. } if scs & 0xE0 == 0x40 => {
                if let Some((_, _, want, _)) = m.upload.as_ref() {
                    if scs & 0x02 != 0 {
                        // Expedited: the bytes are in the answer.
                        let n = if scs & 0x01 != 0 {
                            4 - usize::from((scs >> 2) & 3)
                        } else {
                            4
                        };
                        assert_eq!(&r[4..4 + n], &want[..n.min(want.len())]);
                        m.upload = None;
                    } else if scs & 0x01 != 0 {
                        let size = u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as usize;
                        assert_eq!(size, want.len(), "segmented upload size");
                    }
                }
            }
            SdoOp::UploadSegment { right_toggle: true } if scs & 0xE0 == 0x00 => {
                assert_eq!(scs & 0x10, m.toggle, "upload segment toggle");
                m.toggle ^= 0x10;
                if let Some((_, _, want, got)) = m.upload.as_mut() {
                    let n = 7 - usize::from((scs >> 1) & 7);
                    got.extend_from_slice(&r[1..1 + n]);
                    assert!(got.len() <= want.len(), "upload longer than the object");
                    if scs & 0x01 != 0 {
                        assert_eq!(got, want, "segmented upload");
                        m.upload = None;
                    }
                }
            }
            _ => {}
        }
        checker.check(&od);
    }
}

fn check_response(f: &CanFrame) {
    assert_eq!(f.id(), 0x580 + u32::from(NODE));
    assert_eq!(f.len(), 8, "SDO answers have 8 bytes");
    let scs = f.data()[0] >> 5;
    assert!(matches!(scs, 0..=4), "server command {scs}");
}

#[derive(Arbitrary, Debug)]
struct PdoWrite {
    /// 0..4 picks the communication or mapping object of RPDO/TPDO 1..4.
    object: u8,
    pdo: u8,
    sub: u8,
    value: u32,
    /// A mapping entry built from a real object rather than random bits.
    entry: Option<(u8, u8, u8)>,
}

/// PDO reconfiguration by SDO writes through the object dictionary and the CiA 301 rules:
/// whatever is written and in whatever order, a valid PDO always has a valid mapping, and
/// the rules never panic or allocate.
pub fn pdo_mapping(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(writes) = Vec::<PdoWrite>::arbitrary(&mut u) else {
        return;
    };
    let t = template();
    let mappable = &t.mappable;
    // The template's checker has checked the fresh dictionary.
    let mut od = t.od.clone();
    let mut checker = t.checker.clone();
    for w in writes.iter().take(128) {
        let base = [0x1400u16, 0x1600, 0x1800, 0x1A00][usize::from(w.object % 4)];
        let index = base + u16::from(w.pdo % 4);
        let sub = w.sub % 10;
        let value = match (w.entry, base) {
            (Some((k, bits_sel, _)), 0x1600 | 0x1A00) if sub > 0 && !mappable.is_empty() => {
                let (i, s, bits) = mappable[usize::from(k) % mappable.len()];
                let bits = if bits_sel % 4 == 0 { bits_sel } else { bits };
                (u32::from(i) << 16) | (u32::from(s) << 8) | u32::from(bits)
            }
            _ => w.value,
        };
        let Some(size) = od.fixed_size(index, sub) else {
            continue;
        };
        let bytes = value.to_le_bytes();
        let bytes = &bytes[..size.min(4)];
        let (n, _) = crate::support::allocations(|| {
            let _ = rules::check_sdo_write(&od, index, sub, bytes);
            od.write_bytes_from_sdo_checked(index, sub, bytes, &mut accept_all)
        });
        assert_eq!(n, 0, "a PDO write allocated");
        checker.check(&od);
    }
}

/// NMT, heartbeat and EMCY frames (any id, any payload): decoding never panics or allocates;
/// whatever decodes encodes back to the same frame; the NMT slave and the heartbeat consumer
/// stay consistent.
pub fn nmt_hb_emcy(data: &[u8]) {
    let node = NodeId::new(NODE).expect("node");
    let mut slave = NmtSlave::new(node);
    let _ = slave.boot();
    let mut consumer = HeartbeatConsumer::new();
    consumer.add(NodeId::new(5).expect("5"), 100).expect("add");
    consumer.add(node, 50).expect("add");
    consumer.arm(0);
    let mut now_us = 0u64;
    for chunk in data.chunks(11) {
        if chunk.len() < 3 {
            break;
        }
        // Ids near the NMT / heartbeat / EMCY COB-IDs most of the time.
        let sel = chunk[0];
        let low = u16::from_le_bytes([chunk[1], chunk[2]]);
        let id = match sel % 4 {
            0 => low & 0x7FF,
            1 => low & 0x7F,
            2 => 0x700 | (low & 0x7F),
            _ => 0x080 | (low & 0x7F),
        };
        let len = usize::from(sel >> 4).min(chunk.len() - 3).min(8);
        let f = classic(id, &chunk[3..3 + len]);
        now_us += u64::from(sel & 0x0F) * 7_000;
        let (n, ()) = crate::support::allocations(|| {
            if let Ok((cmd, target)) = decode_nmt(&f) {
                assert_eq!(encode_nmt(cmd, target), f, "NMT round trip");
            }
            if let Ok((who, state)) = decode_heartbeat(&f) {
                let who = NodeId::new(who).expect("a decoded heartbeat has a valid node id");
                // Bit 7 (the node-guarding toggle) is ignored on decode, by design.
                let back = encode_heartbeat(who, state);
                assert_eq!(back.id(), f.id(), "heartbeat round trip");
                assert_eq!(back.data()[0], f.data()[0] & 0x7F, "heartbeat round trip");
            }
            if let Ok((who, e)) = Emcy::decode(&f) {
                let who = NodeId::new(who).expect("a decoded EMCY has a valid node id");
                assert_eq!(e.encode(who), f, "EMCY round trip");
                let _ = rig_canopen::emcy::code_text(e.code);
            }
            let addressed = f.id() == 0 && decode_nmt(&f).is_ok_and(|(_, t)| t == 0 || t == NODE);
            let before = slave.state();
            let action = slave.on_frame(&f);
            assert_eq!(
                action.is_some(),
                addressed,
                "NMT slave acts only on its commands"
            );
            if action.is_none() {
                assert_eq!(
                    slave.state(),
                    before,
                    "a frame not for the slave changed its state"
                );
            }
            // A reset leaves it Initialising until the node boots it again (as a node does).
            if slave.state() == rig_canopen::nmt::NmtState::Initialising {
                let _ = slave.boot();
                assert_eq!(slave.state(), rig_canopen::nmt::NmtState::PreOperational);
            }
            let _ = consumer.on_frame(&f, now_us);
            let timed_out = consumer.check(now_us);
            for who in timed_out.iter() {
                assert!(
                    who == 5 || who == NODE,
                    "timed out node {who} was never added"
                );
                assert!(!consumer.is_alive(who));
            }
        });
        assert_eq!(n, 0, "NMT/heartbeat/EMCY decoding allocated");
    }
}

/// An EDS / DCF file (`rig_canopen::eds_read`, what `plant-emulator --node ID=FILE.eds` reads;
/// any bytes: Latin-1, cp437, truncated, garbage): never a panic; an accepted file builds a
/// dictionary (or says why not) for node 1 and 127 with one entry per sub-index, every entry's value
/// fits its capacity and a fixed-size one has its type's size, and every readable entry
/// answers an SDO read of its bytes.
pub fn eds_read(data: &[u8]) {
    use rig_canopen::eds_read::EdsFile;
    let Ok(f) = EdsFile::parse(data) else {
        return;
    };
    let subs: usize = f.objects.iter().map(|o| o.subs.len()).sum();
    for node in [1u8, 127] {
        let Ok(od) = f.object_dictionary(node) else {
            return;
        };
        assert_eq!(od.len(), subs, "node {node}: one entry per sub-index");
        let mut buf = vec![0u8; 1 << 16];
        for e in od.entries() {
            assert!(
                e.value.len() <= e.capacity,
                "{:04X}:{} overflows",
                e.index,
                e.sub
            );
            if let Some(size) = e.data_type.size() {
                assert_eq!(e.value.len(), size, "{:04X}:{} size", e.index, e.sub);
            }
            if od.check_sdo_readable(e.index, e.sub).is_ok() {
                let n = od
                    .read_bytes(e.index, e.sub, &mut buf)
                    .unwrap_or_else(|a| panic!("{:04X}:{} unreadable: {a}", e.index, e.sub));
                assert_eq!(&buf[..n], e.value, "{:04X}:{}", e.index, e.sub);
            }
        }
    }
}
