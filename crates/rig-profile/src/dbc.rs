//! The rig's CAN traffic as a DBC (Vector format, as `cantools` and most CAN tools read it),
//! generated from the profile: one message per PDO of every node (signals, scale and units from
//! the layout tables below), SYNC, EMCY, heartbeats and NMT.
//!
//! The layout tables ([`DRIVE_RPDO1`], [`DRIVE_TPDO1`], ...) describe the PDO payloads as data:
//! the signals in mapping order, each with the object it maps, its width and its physical unit.
//! The tests check them against the encoders in [`crate::pdo`] (encode with the encoder, decode
//! the raw bits with the table), so a layout change that forgets one side fails there.

use core::fmt::Write as _;

/// Physical meaning of a PDO signal's raw value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phys {
    /// A plain number without a unit (words, modes).
    Raw,
    /// Encoder counts (motor side).
    Counts,
    /// Encoder counts per second (motor side).
    CountsPerSecond,
    /// Per mille of the rated current 0x6075 ([`crate::RATED_CURRENT_MA`]): written in A.
    RatedCurrentPerMille,
    /// Per mille of the rated torque 0x6076 ([`crate::RATED_TORQUE_MNM`]): written in N·m
    /// (motor side).
    RatedTorquePerMille,
    /// Millinewton: written in N.
    MilliNewton,
}

impl Phys {
    /// Divisor from the raw value to the DBC's physical unit, and that unit (ASCII: DBC files
    /// are read as cp1252).
    pub fn divisor_and_unit(self) -> (u32, &'static str) {
        match self {
            Phys::Raw => (1, ""),
            Phys::Counts => (1, "counts"),
            Phys::CountsPerSecond => (1, "counts/s"),
            // raw * rated / 1000 = mA; / 1000 = A.
            Phys::RatedCurrentPerMille => (1_000_000 / crate::RATED_CURRENT_MA, "A"),
            // raw * rated / 1000 = mN·m; / 1000 = N·m.
            Phys::RatedTorquePerMille => (1_000_000 / crate::RATED_TORQUE_MNM, "Nm"),
            Phys::MilliNewton => (1000, "N"),
        }
    }
}

/// One signal of a PDO layout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdoSignal {
    /// Signal name in the DBC.
    pub name: &'static str,
    /// The mapped object (index, subindex).
    pub object: (u16, u8),
    /// Width in bits.
    pub bits: u8,
    /// Two's complement.
    pub signed: bool,
    /// Unit and scale.
    pub phys: Phys,
    /// What it is (the DBC comment, after the object).
    pub comment: &'static str,
    /// Value table (raw value, text), empty for none.
    pub values: &'static [(i64, &'static str)],
}

/// A PDO layout: the signals in mapping order, packed little-endian from bit 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdoLayout {
    /// Message name suffix (`TPDO1`).
    pub name: &'static str,
    /// COB-ID base of the predefined connection set (0x180 for TPDO1, ...): COB-ID = base + node.
    pub cob_base: u16,
    /// Sent by the node (TPDO) or by the master (RPDO).
    pub from_node: bool,
    /// Signals in mapping order.
    pub signals: &'static [PdoSignal],
    /// What the message is for (the DBC comment).
    pub comment: &'static str,
}

impl PdoLayout {
    /// Payload length in bytes (the mapped bits rounded up).
    pub fn len(&self) -> usize {
        let bits: usize = self.signals.iter().map(|s| usize::from(s.bits)).sum();
        bits.div_ceil(8)
    }
    /// True for a layout without signals.
    pub fn is_empty(&self) -> bool {
        self.signals.is_empty()
    }
    /// Start bit of each signal (little-endian, mapping order).
    pub fn start_bits(&self) -> impl Iterator<Item = (usize, &PdoSignal)> + '_ {
        self.signals.iter().scan(0usize, |at, s| {
            let start = *at;
            *at += usize::from(s.bits);
            Some((start, s))
        })
    }
    /// The raw value of `signal` in `data` (little-endian bits, sign-extended when signed);
    /// `None` for an unknown signal or too short data.
    pub fn raw(&self, signal: &str, data: &[u8]) -> Option<i64> {
        let (start, s) = self.start_bits().find(|(_, s)| s.name == signal)?;
        let bits = usize::from(s.bits);
        if start + bits > data.len() * 8 || bits == 0 || bits > 64 {
            return None;
        }
        let mut v: u64 = 0;
        for k in 0..bits {
            let bit = start + k;
            if data[bit / 8] >> (bit % 8) & 1 == 1 {
                v |= 1 << k;
            }
        }
        if s.signed && bits < 64 && v >> (bits - 1) & 1 == 1 {
            v |= u64::MAX << bits;
        }
        Some(v as i64)
    }
}

const MODES: &[(i64, &str)] = &[
    (8, "cyclic synchronous position"),
    (9, "cyclic synchronous velocity"),
    (10, "cyclic synchronous torque"),
];

/// Drive RPDO1 ([`crate::DriveRpdo1`]): controlword, target torque, modes of operation.
pub const DRIVE_RPDO1: PdoLayout = PdoLayout {
    name: "RPDO1",
    cob_base: 0x200,
    from_node: false,
    comment: "synchronous, applied at the next SYNC",
    signals: &[
        PdoSignal {
            name: "controlword",
            object: (0x6040, 0),
            bits: 16,
            signed: false,
            phys: Phys::Raw,
            comment: "Controlword (CiA 402)",
            values: &[],
        },
        PdoSignal {
            name: "target_torque",
            object: (0x6071, 0),
            bits: 16,
            signed: true,
            phys: Phys::RatedTorquePerMille,
            comment: "Target torque, per mille of rated torque 0x6076 (motor side)",
            values: &[],
        },
        PdoSignal {
            name: "mode",
            object: (0x6060, 0),
            bits: 8,
            signed: true,
            phys: Phys::Raw,
            comment: "Modes of operation",
            values: MODES,
        },
    ],
};

/// Drive RPDO2: target position, target velocity (CSP / CSV).
pub const DRIVE_RPDO2: PdoLayout = PdoLayout {
    name: "RPDO2",
    cob_base: 0x300,
    from_node: false,
    comment: "synchronous set points of CSP / CSV",
    signals: &[
        PdoSignal {
            name: "target_position",
            object: (0x607A, 0),
            bits: 32,
            signed: true,
            phys: Phys::Counts,
            comment: "Target position (encoder counts, motor side)",
            values: &[],
        },
        PdoSignal {
            name: "target_velocity",
            object: (0x60FF, 0),
            bits: 32,
            signed: true,
            phys: Phys::CountsPerSecond,
            comment: "Target velocity (encoder counts/s, motor side)",
            values: &[],
        },
    ],
};

/// Drive TPDO1 ([`crate::DriveTpdo1`]): statusword, position actual, current actual.
pub const DRIVE_TPDO1: PdoLayout = PdoLayout {
    name: "TPDO1",
    cob_base: 0x180,
    from_node: true,
    comment: "every SYNC, sampled at the SYNC",
    signals: &[
        PdoSignal {
            name: "statusword",
            object: (0x6041, 0),
            bits: 16,
            signed: false,
            phys: Phys::Raw,
            comment: "Statusword (CiA 402)",
            values: &[],
        },
        PdoSignal {
            name: "position",
            object: (0x6064, 0),
            bits: 32,
            signed: true,
            phys: Phys::Counts,
            comment: "Position actual value (encoder counts, motor side)",
            values: &[],
        },
        PdoSignal {
            name: "current",
            object: (0x6078, 0),
            bits: 16,
            signed: true,
            phys: Phys::RatedCurrentPerMille,
            comment: "Current actual value, per mille of rated current 0x6075",
            values: &[],
        },
    ],
};

/// Drive TPDO2 (mapped, disabled by default): velocity actual, torque actual, mode display.
pub const DRIVE_TPDO2: PdoLayout = PdoLayout {
    name: "TPDO2",
    cob_base: 0x280,
    from_node: true,
    comment: "every SYNC when enabled (disabled by default: COB-ID bit 31)",
    signals: &[
        PdoSignal {
            name: "velocity",
            object: (0x606C, 0),
            bits: 32,
            signed: true,
            phys: Phys::CountsPerSecond,
            comment: "Velocity actual value (encoder counts/s, motor side)",
            values: &[],
        },
        PdoSignal {
            name: "torque_actual",
            object: (0x6077, 0),
            bits: 16,
            signed: true,
            phys: Phys::RatedTorquePerMille,
            comment: "Torque actual value, per mille of rated torque 0x6076 (motor side)",
            values: &[],
        },
        PdoSignal {
            name: "mode_display",
            object: (0x6061, 0),
            bits: 8,
            signed: true,
            phys: Phys::Raw,
            comment: "Modes of operation display",
            values: MODES,
        },
    ],
};

/// Force sensor TPDO1 ([`crate::SensorTpdo1`]): Fx, Fy.
pub const SENSOR_TPDO1: PdoLayout = PdoLayout {
    name: "TPDO1",
    cob_base: 0x180,
    from_node: true,
    comment: "every SYNC, sampled at the SYNC",
    signals: &[
        PdoSignal {
            name: "fx",
            object: (crate::OBJ_FORCE, 1),
            bits: 32,
            signed: true,
            phys: Phys::MilliNewton,
            comment: "Force Fx",
            values: &[],
        },
        PdoSignal {
            name: "fy",
            object: (crate::OBJ_FORCE, 2),
            bits: 32,
            signed: true,
            phys: Phys::MilliNewton,
            comment: "Force Fy",
            values: &[],
        },
    ],
};

/// The drives' PDOs in COB-ID order per node.
pub const DRIVE_PDOS: [PdoLayout; 4] = [DRIVE_TPDO1, DRIVE_RPDO1, DRIVE_TPDO2, DRIVE_RPDO2];
/// The sensor's PDOs.
pub const SENSOR_PDOS: [PdoLayout; 1] = [SENSOR_TPDO1];

/// EMCY error codes the rig's nodes send (value table of the EMCY messages).
pub const EMCY_CODES: &[(i64, &str)] = &[
    (0x0000, "error reset or no error"),
    (0x1000, "generic error"),
    (0x2310, "continuous over current"),
    (0x7305, "incremental sensor fault"),
    (0x8110, "CAN overrun"),
    (0x8130, "life guard or heartbeat error"),
    (0x8140, "recovered from bus off"),
    (0x8210, "PDO not processed: length error"),
    (0x8220, "PDO length exceeded"),
    (0x8611, "following error"),
    (0x8612, "reference limit"),
];

const NMT_STATES: &[(i64, &str)] = &[
    (0x00, "boot-up"),
    (0x04, "stopped"),
    (0x05, "operational"),
    (0x7F, "pre-operational"),
];

const NMT_COMMANDS: &[(i64, &str)] = &[
    (0x01, "start remote node"),
    (0x02, "stop remote node"),
    (0x80, "enter pre-operational"),
    (0x81, "reset node"),
    (0x82, "reset communication"),
];

/// What [`write_dbc`] covers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DbcOptions {
    /// Drive node ids (each gets its PDOs, EMCY and heartbeat).
    pub drive_nodes: Vec<u8>,
    /// The force sensor's node id, if any.
    pub sensor_node: Option<u8>,
    /// The master's heartbeat node id, if it sends one.
    pub master_node: Option<u8>,
}

impl Default for DbcOptions {
    /// Every node the rig can have: drives 1..3, the sensor, target-rt's heartbeat.
    fn default() -> Self {
        DbcOptions {
            drive_nodes: crate::DRIVE_NODES.to_vec(),
            sensor_node: Some(crate::NODE_FORCE_SENSOR),
            master_node: Some(crate::NODE_MASTER),
        }
    }
}

/// Name of the DBC node (ECU) of a CANopen node id.
pub fn node_name(node: u8) -> String {
    match crate::DRIVE_NODES.iter().position(|&n| n == node) {
        Some(axis) => format!("DRIVE_{}", ["X", "Y", "Z"][axis]),
        None if node == crate::NODE_FORCE_SENSOR => "FORCE_SENSOR".into(),
        None => format!("NODE_{node:02X}"),
    }
}

const MASTER: &str = "TARGET";

/// A plain signal of a non-PDO message.
struct Plain {
    name: &'static str,
    start: usize,
    bits: usize,
    comment: &'static str,
    values: &'static [(i64, &'static str)],
}

struct Message {
    id: u16,
    name: String,
    len: usize,
    sender: String,
    receiver: String,
    comment: String,
    signals: Vec<Sig>,
}

struct Sig {
    name: &'static str,
    start: usize,
    bits: usize,
    signed: bool,
    divisor: u32,
    unit: &'static str,
    comment: String,
    values: &'static [(i64, &'static str)],
}

fn plain(sigs: &[Plain]) -> Vec<Sig> {
    sigs.iter()
        .map(|p| Sig {
            name: p.name,
            start: p.start,
            bits: p.bits,
            signed: false,
            divisor: 1,
            unit: "",
            comment: p.comment.into(),
            values: p.values,
        })
        .collect()
}

fn pdo_message(node: u8, layout: &PdoLayout, what: &str) -> Message {
    let (sender, receiver) = if layout.from_node {
        (node_name(node), MASTER.to_string())
    } else {
        (MASTER.to_string(), node_name(node))
    };
    let objects: Vec<String> = layout
        .signals
        .iter()
        .map(|s| format!("0x{:04X}:{}", s.object.0, s.object.1))
        .collect();
    Message {
        id: layout.cob_base + u16::from(node),
        name: format!("{}_{}", node_name(node), layout.name),
        len: layout.len(),
        sender,
        receiver,
        comment: format!(
            "{what} node {node}, {} ({}): {}",
            layout.name,
            layout.comment,
            objects.join(", ")
        ),
        signals: layout
            .start_bits()
            .map(|(start, s)| {
                let (divisor, unit) = s.phys.divisor_and_unit();
                Sig {
                    name: s.name,
                    start,
                    bits: usize::from(s.bits),
                    signed: s.signed,
                    divisor,
                    unit,
                    comment: format!("0x{:04X}:{} {}", s.object.0, s.object.1, s.comment),
                    values: s.values,
                }
            })
            .collect(),
    }
}

fn node_messages(node: u8, pdos: &[PdoLayout], what: &str, out: &mut Vec<Message>) {
    for layout in pdos {
        out.push(pdo_message(node, layout, what));
    }
    out.push(Message {
        id: 0x080 + u16::from(node),
        name: format!("{}_EMCY", node_name(node)),
        len: 8,
        sender: node_name(node),
        receiver: MASTER.into(),
        comment: format!("{what} node {node}, emergency (CiA 301)"),
        signals: plain(&[
            Plain {
                name: "error_code",
                start: 0,
                bits: 16,
                comment: "Emergency error code",
                values: EMCY_CODES,
            },
            Plain {
                name: "error_register",
                start: 16,
                bits: 8,
                comment: "Error register 0x1001",
                values: &[],
            },
            Plain {
                name: "manufacturer",
                start: 24,
                bits: 40,
                comment: "Manufacturer-specific error field (5 bytes)",
                values: &[],
            },
        ]),
    });
    out.push(heartbeat(node, &node_name(node), what));
}

fn heartbeat(node: u8, sender: &str, what: &str) -> Message {
    Message {
        id: 0x700 + u16::from(node),
        name: format!("{sender}_HEARTBEAT"),
        len: 1,
        sender: sender.into(),
        receiver: if sender == MASTER {
            "Vector__XXX".into()
        } else {
            MASTER.into()
        },
        comment: format!("{what} node {node}, heartbeat / boot-up (NMT state)"),
        signals: plain(&[
            Plain {
                name: "nmt_state",
                start: 0,
                bits: 7,
                comment: "NMT state",
                values: NMT_STATES,
            },
            Plain {
                name: "toggle",
                start: 7,
                bits: 1,
                comment: "Toggle bit (node guarding only; 0 in heartbeats)",
                values: &[],
            },
        ]),
    }
}

fn messages(opts: &DbcOptions) -> Vec<Message> {
    let mut out = vec![
        Message {
            id: 0x000,
            name: "NMT".into(),
            len: 2,
            sender: MASTER.into(),
            receiver: "Vector__XXX".into(),
            comment: "NMT command (CiA 301)".into(),
            signals: plain(&[
                Plain {
                    name: "command",
                    start: 0,
                    bits: 8,
                    comment: "Command specifier",
                    values: NMT_COMMANDS,
                },
                Plain {
                    name: "node",
                    start: 8,
                    bits: 8,
                    comment: "Addressed node id (0 = all)",
                    values: &[],
                },
            ]),
        },
        Message {
            id: 0x080,
            name: "SYNC".into(),
            len: 1,
            sender: MASTER.into(),
            receiver: "Vector__XXX".into(),
            comment: format!(
                "SYNC with counter 1..{} (0x1019)",
                crate::SYNC_COUNTER_OVERFLOW
            ),
            signals: plain(&[Plain {
                name: "counter",
                start: 0,
                bits: 8,
                comment: "SYNC counter",
                values: &[],
            }]),
        },
    ];
    for &n in &opts.drive_nodes {
        node_messages(n, &DRIVE_PDOS, "CiA 402 drive", &mut out);
    }
    if let Some(n) = opts.sensor_node {
        node_messages(n, &SENSOR_PDOS, "force sensor", &mut out);
    }
    if let Some(n) = opts.master_node {
        out.push(heartbeat(n, MASTER, "master (target-rt)"));
    }
    out.sort_by_key(|m| m.id);
    out
}

/// `x / divisor` in the shortest decimal form that reads back as the same f64.
fn scaled(x: i128, divisor: u32) -> String {
    if divisor == 1 {
        x.to_string()
    } else {
        format!("{}", x as f64 / f64::from(divisor))
    }
}

fn dbc_string(s: &str) -> String {
    s.replace('"', "'")
}

/// The DBC text of the rig's traffic: messages of `opts`' nodes, sorted by COB-ID, with
/// signal comments naming the mapped object (`0x6041:0 Statusword ...`), value tables for modes,
/// EMCY codes, NMT states and commands. Not RT-safe.
pub fn write_dbc(opts: &DbcOptions) -> String {
    let msgs = messages(opts);
    let mut out = String::new();
    let _ = writeln!(out, "VERSION \"\"\n\n");
    let _ = writeln!(out, "NS_ :\n\tCM_\n\tVAL_\n");
    let _ = writeln!(out, "BS_:\n");
    let mut nodes = vec![MASTER.to_string()];
    for m in &msgs {
        if !nodes.contains(&m.sender) {
            nodes.push(m.sender.clone());
        }
    }
    let _ = writeln!(out, "BU_: {}\n\n", nodes.join(" "));
    for m in &msgs {
        let _ = writeln!(out, "BO_ {} {}: {} {}", m.id, m.name, m.len, m.sender);
        for s in &m.signals {
            let (lo, hi): (i128, i128) = if s.signed {
                (-(1i128 << (s.bits - 1)), (1i128 << (s.bits - 1)) - 1)
            } else {
                (0, (1i128 << s.bits) - 1)
            };
            let factor = scaled(1, s.divisor);
            let _ = writeln!(
                out,
                " SG_ {} : {}|{}@1{} ({},0) [{}|{}] \"{}\" {}",
                s.name,
                s.start,
                s.bits,
                if s.signed { '-' } else { '+' },
                factor,
                scaled(lo, s.divisor),
                scaled(hi, s.divisor),
                s.unit,
                m.receiver
            );
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(out);
    for m in &msgs {
        let _ = writeln!(out, "CM_ BO_ {} \"{}\";", m.id, dbc_string(&m.comment));
        for s in &m.signals {
            let _ = writeln!(
                out,
                "CM_ SG_ {} {} \"{}\";",
                m.id,
                s.name,
                dbc_string(&s.comment)
            );
        }
    }
    for m in &msgs {
        for s in m.signals.iter().filter(|s| !s.values.is_empty()) {
            let _ = write!(out, "VAL_ {} {}", m.id, s.name);
            for (v, text) in s.values {
                let _ = write!(out, " {v} \"{}\"", dbc_string(text));
            }
            let _ = writeln!(out, " ;");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pdo::{DriveRpdo1, DriveTpdo1, SensorTpdo1};
    use std::collections::{BTreeMap, BTreeSet};

    #[test]
    fn tables_decode_what_the_encoders_encode() {
        let t = DriveTpdo1 {
            statusword: 0x1237,
            position: -123_456,
            current: -1500,
        };
        let b = t.encode();
        assert_eq!(DRIVE_TPDO1.len(), b.len());
        assert_eq!(DRIVE_TPDO1.raw("statusword", &b), Some(0x1237));
        assert_eq!(DRIVE_TPDO1.raw("position", &b), Some(-123_456));
        assert_eq!(DRIVE_TPDO1.raw("current", &b), Some(-1500));
        for position in [i32::MIN, -1, 0, 1, i32::MAX] {
            let b = DriveTpdo1 { position, ..t }.encode();
            assert_eq!(DRIVE_TPDO1.raw("position", &b), Some(i64::from(position)));
        }
        let r = DriveRpdo1 {
            controlword: 0x008F,
            target_torque: -32768,
            mode: -3,
        };
        let b = r.encode();
        assert_eq!(DRIVE_RPDO1.len(), DriveRpdo1::LEN);
        assert_eq!(DRIVE_RPDO1.raw("controlword", &b), Some(0x008F));
        assert_eq!(DRIVE_RPDO1.raw("target_torque", &b), Some(-32768));
        assert_eq!(DRIVE_RPDO1.raw("mode", &b), Some(-3));
        let s = SensorTpdo1 {
            force_mn: [29_430, -1],
        };
        let b = s.encode();
        assert_eq!(SENSOR_TPDO1.len(), b.len());
        assert_eq!(SENSOR_TPDO1.raw("fx", &b), Some(29_430));
        assert_eq!(SENSOR_TPDO1.raw("fy", &b), Some(-1));
        assert_eq!(SENSOR_TPDO1.raw("nope", &b), None);
        assert_eq!(SENSOR_TPDO1.raw("fy", &b[..7]), None);
        // The layouts the docs name: TPDO2 7 bytes, RPDO2 8.
        assert_eq!(DRIVE_TPDO2.len(), 7);
        assert_eq!(DRIVE_RPDO2.len(), 8);
    }

    #[test]
    fn units_are_exact_divisors() {
        // The divisors must come out whole from the rated values.
        assert_eq!(1_000_000 % crate::RATED_CURRENT_MA, 0);
        assert_eq!(1_000_000 % crate::RATED_TORQUE_MNM, 0);
        assert_eq!(Phys::RatedCurrentPerMille.divisor_and_unit(), (1000, "A"));
        assert_eq!(Phys::RatedTorquePerMille.divisor_and_unit(), (10_000, "Nm"));
        assert_eq!(scaled(-32768, 1000), "-32.768");
        assert_eq!(scaled(1, 10_000), "0.0001");
    }

    /// Read back with a small DBC reader (BO_ id -> name, DLC, signals): unique ids and names,
    /// senders declared, signals inside the DLC without overlap, comments and value tables
    /// naming existing messages.
    #[test]
    fn dbc_is_well_formed() {
        let text = write_dbc(&DbcOptions::default());
        if let Some(path) = std::env::var_os("RIG_PROFILE_DBC_OUT") {
            std::fs::write(path, &text).unwrap();
        }
        assert!(text.is_ascii());
        type Signals = Vec<(String, usize, usize)>;
        let mut msgs: BTreeMap<u32, (String, usize, Signals)> = BTreeMap::new();
        let mut names = BTreeSet::new();
        let mut current = None;
        let bu: Vec<&str> = text
            .lines()
            .find_map(|l| l.strip_prefix("BU_: "))
            .unwrap()
            .split(' ')
            .collect();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("BO_ ") {
                let parts: Vec<&str> = rest.split_whitespace().collect();
                let id: u32 = parts[0].parse().unwrap();
                let name = parts[1].trim_end_matches(':').to_string();
                let dlc: usize = parts[2].parse().unwrap();
                assert!(dlc <= 8, "{name}: dlc {dlc}");
                assert!(id <= 0x7FF, "{name}: id {id}");
                assert!(
                    bu.contains(&parts[3]),
                    "{name}: sender {} not in BU_",
                    parts[3]
                );
                assert!(names.insert(name.clone()), "duplicate message name {name}");
                assert!(
                    msgs.insert(id, (name, dlc, Vec::new())).is_none(),
                    "duplicate message id {id:#x}"
                );
                current = Some(id);
            } else if let Some(rest) = line.strip_prefix(" SG_ ") {
                let (name, rest) = rest.split_once(" : ").unwrap();
                let (pos, _) = rest.split_once('@').unwrap();
                let (start, bits) = pos.split_once('|').unwrap();
                let m = msgs.get_mut(&current.unwrap()).unwrap();
                m.2.push((name.into(), start.parse().unwrap(), bits.parse().unwrap()));
            } else if line.is_empty() {
                current = None;
            } else if let Some(rest) = line
                .strip_prefix("CM_ BO_ ")
                .or_else(|| line.strip_prefix("CM_ SG_ "))
                .or_else(|| line.strip_prefix("VAL_ "))
            {
                let id: u32 = rest.split(' ').next().unwrap().parse().unwrap();
                assert!(msgs.contains_key(&id), "{line}");
                assert!(line.ends_with(';'), "{line}");
            }
        }
        for (name, dlc, sigs) in msgs.values() {
            assert!(!sigs.is_empty(), "{name}");
            let mut used = vec![false; dlc * 8];
            let mut seen = BTreeSet::new();
            for (s, start, bits) in sigs {
                assert!(seen.insert(s.clone()), "{name}: duplicate signal {s}");
                assert!(
                    *bits > 0 && start + bits <= dlc * 8,
                    "{name}.{s} outside the DLC"
                );
                for b in &mut used[*start..start + bits] {
                    assert!(!*b, "{name}.{s} overlaps");
                    *b = true;
                }
            }
        }
        // Every node's PDOs, EMCY and heartbeat, SYNC and NMT, the master's heartbeat.
        for n in crate::DRIVE_NODES {
            let n = u32::from(n);
            for (base, dlc) in [
                (0x180, 8),
                (0x200, 5),
                (0x280, 7),
                (0x300, 8),
                (0x80, 8),
                (0x700, 1),
            ] {
                assert_eq!(msgs[&(base + n)].1, dlc, "{:#x}", base + n);
            }
        }
        assert_eq!(msgs[&0x190].0, "FORCE_SENSOR_TPDO1");
        assert_eq!(msgs[&0x181].0, "DRIVE_X_TPDO1");
        assert_eq!(msgs[&0x080].1, 1);
        assert_eq!(msgs[&0x000].1, 2);
        assert!(msgs.contains_key(&(0x700 + u32::from(crate::NODE_MASTER))));
        assert!(text.contains(" SG_ current : 48|16@1- (0.001,0) [-32.768|32.767] \"A\" TARGET"));
        assert!(text.contains("VAL_ 513 mode 8 "));
    }

    #[test]
    fn options_select_the_nodes() {
        let text = write_dbc(&DbcOptions {
            drive_nodes: vec![1],
            sensor_node: None,
            master_node: None,
        });
        assert!(text.contains("BO_ 385 DRIVE_X_TPDO1: 8 DRIVE_X"));
        assert!(!text.contains("DRIVE_Y"));
        assert!(!text.contains("FORCE_SENSOR"));
        assert!(!text.contains("TARGET_HEARTBEAT"));
    }
}
