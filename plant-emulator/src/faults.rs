//! Fault injection: the one place for the plant's impairments, from a time-stamped scenario
//! file (`--faults FILE`) and from the online parameters (`fault_*`, `tpdo_drop_probability`).
//!
//! Kinds: frame faults per COB-ID or class (drop with a probability or every frame, delay by
//! N SYNCs / ms, duplicate), a plant stall, force sensor faults (stuck, bias step, noise burst,
//! spike), an encoder count jump, and a drive fault with a given EMCY code.
//!
//! Determinism: in lockstep every scenario time is converted to a SYNC index at start
//! ([`FaultScenario::bind`]), so entries start and end at exact SYNCs and a run with the same
//! seed and the same scenario is byte-identical. In realtime, times are plant time (checked at
//! every SYNC and servo tick). Everything here after [`FaultEngine::configure`] is RT-safe: no
//! allocation (fixed slots and a fixed ring for delayed frames).
//!
//! The scenario format is documented in `docs/safety.md` ("Fault injection (plant-emulator)").

use rig_can::outbox::OUTBOX_CAPACITY;
use rig_can::{CanFrame, Outbox};
use serde::de::Error as _;
use serde::{Deserialize, Deserializer};

/// Most axes (same as the emulator's).
pub const AXES: usize = crate::emulator::MAX_AXES;
/// Scenario faults in force at once at most (more are counted in `fault_slots_full`).
pub const MAX_ACTIVE: usize = 32;
/// Delayed frames held at once at most (more are sent at once, counted in `delay_overflow`).
pub const DELAY_QUEUE: usize = 256;

/// Bits of the truth's `faults` column (active faults at that row).
pub mod bits {
    /// A frame drop rule (scenario or `fault_drop_cob_id`).
    pub const DROP: u32 = 1 << 0;
    /// A frame delay rule, or delayed frames still held.
    pub const DELAY: u32 = 1 << 1;
    /// A frame duplicate rule.
    pub const DUPLICATE: u32 = 1 << 2;
    /// The plant is stalled (answers nothing).
    pub const STALL: u32 = 1 << 3;
    /// The force sensor is stuck.
    pub const SENSOR_STUCK: u32 = 1 << 4;
    /// A force sensor bias step is in force.
    pub const SENSOR_BIAS: u32 = 1 << 5;
    /// A force sensor noise burst is in force.
    pub const SENSOR_NOISE: u32 = 1 << 6;
    /// A force sensor spike is in this sample (one row).
    pub const SENSOR_SPIKE: u32 = 1 << 7;
    /// An encoder reading is offset from the true angle (a jump that has not been undone).
    pub const ENCODER_JUMP: u32 = 1 << 8;
    /// A drive fault was injected at this SYNC (one row).
    pub const DRIVE_FAULT: u32 = 1 << 9;
    /// The `tpdo_drop_probability` impairment is non-zero.
    pub const TPDO_DROP_PROBABILITY: u32 = 1 << 10;
}

/// Which frames a frame fault acts on (the plant's own transmissions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frames {
    /// One COB-ID.
    CobId(u16),
    /// Every TPDO (0x180/0x280/0x380/0x480 + node) of one node.
    NodeTpdos(u8),
    /// Every TPDO of the force sensor node.
    SensorTpdo,
    /// Every TPDO of every node.
    AllTpdos,
    /// EMCY (0x080 + node) of one node, or of every node.
    Emcy(Option<u8>),
    /// Heartbeat and boot-up (0x700 + node) of one node, or of every node.
    Heartbeat(Option<u8>),
}

fn is_tpdo(id: u16) -> bool {
    matches!(id & 0x780, 0x180 | 0x280 | 0x380 | 0x480) && id & 0x7F != 0
}

impl Frames {
    /// True if the frame with COB-ID `id` is selected. RT-safe.
    pub fn matches(&self, id: u16) -> bool {
        let node = (id & 0x7F) as u8;
        match *self {
            Frames::CobId(c) => c == id,
            Frames::NodeTpdos(n) => is_tpdo(id) && node == n,
            Frames::SensorTpdo => is_tpdo(id) && node == rig_profile::NODE_FORCE_SENSOR,
            Frames::AllTpdos => is_tpdo(id),
            Frames::Emcy(n) => id & 0x780 == 0x080 && node != 0 && n.is_none_or(|n| n == node),
            Frames::Heartbeat(n) => id & 0x780 == 0x700 && node != 0 && n.is_none_or(|n| n == node),
        }
    }

    fn node(&self) -> Option<u8> {
        match *self {
            Frames::NodeTpdos(n) | Frames::Emcy(Some(n)) | Frames::Heartbeat(Some(n)) => Some(n),
            _ => None,
        }
    }

    /// Parses the scenario form: a COB-ID (`0x181`, `385`), `tpdos:NODE`, `tpdos`,
    /// `sensor_tpdo`, `emcy`, `emcy:NODE`, `heartbeat`, `heartbeat:NODE`.
    pub fn parse(s: &str) -> Result<Self, FramesError> {
        let bad = || FramesError::Syntax {
            spec: s.to_string(),
        };
        let node = |v: &str| -> Result<u8, FramesError> {
            let n = parse_u64(v).ok_or_else(bad)?;
            if (1..=127).contains(&n) {
                Ok(n as u8)
            } else {
                Err(FramesError::Node {
                    spec: s.to_string(),
                    node: n,
                })
            }
        };
        let s = s.trim();
        Ok(match s.split_once(':') {
            None => match s {
                "tpdos" => Frames::AllTpdos,
                "sensor_tpdo" => Frames::SensorTpdo,
                "emcy" => Frames::Emcy(None),
                "heartbeat" => Frames::Heartbeat(None),
                _ => {
                    let id = parse_u64(s).ok_or_else(bad)?;
                    cob_id(id).map_err(|range| FramesError::CobId {
                        spec: s.to_string(),
                        range,
                    })?
                }
            },
            Some(("tpdos", n)) => Frames::NodeTpdos(node(n)?),
            Some(("emcy", n)) => Frames::Emcy(Some(node(n)?)),
            Some(("heartbeat", n)) => Frames::Heartbeat(Some(node(n)?)),
            Some(_) => return Err(bad()),
        })
    }
}

/// A `frames` selector that does not parse ([`Frames::parse`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FramesError {
    /// None of the accepted forms.
    #[error(
        "frames \"{spec}\": expected a COB-ID (e.g. \"0x181\"), \"tpdos:NODE\", \"tpdos\", \
         \"sensor_tpdo\", \"emcy\", \"emcy:NODE\", \"heartbeat\" or \"heartbeat:NODE\""
    )]
    Syntax {
        /// The selector as given.
        spec: String,
    },
    /// A node id outside 1..=127.
    #[error("frames \"{spec}\": node {node} is not in 1..=127")]
    Node {
        /// The selector as given.
        spec: String,
        /// The node id.
        node: u64,
    },
    /// A COB-ID outside 0x001..=0x7FF.
    #[error("frames \"{spec}\": {range}")]
    CobId {
        /// The selector as given.
        spec: String,
        /// The COB-ID.
        range: CobIdOutOfRange,
    },
}

/// A COB-ID outside 0x001..=0x7FF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("COB-ID 0x{0:X} is not in 0x001..=0x7FF")]
pub struct CobIdOutOfRange(pub u64);

fn cob_id(id: u64) -> Result<Frames, CobIdOutOfRange> {
    if (1..=0x7FF).contains(&id) {
        Ok(Frames::CobId(id as u16))
    } else {
        Err(CobIdOutOfRange(id))
    }
}

fn parse_u64(s: &str) -> Option<u64> {
    let s = s.trim();
    match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(h) => u64::from_str_radix(h, 16).ok(),
        None => s.parse().ok(),
    }
}

/// How long a delayed frame is held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Delay {
    /// Sent with the answers of the N-th SYNC after the one it was due at.
    Syncs(u32),
    /// Sent at the first output at least this long (plant time, ms) after it was due.
    Ms(f64),
}

/// One fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Frames not sent: each selected frame with `probability` (1 = every frame).
    Drop {
        /// The plant's transmissions it acts on.
        frames: Frames,
        /// Chance that each selected frame is dropped (0..=1; seeded RNG).
        probability: f64,
    },
    /// Frames held and sent later, in the order they were due.
    Delay {
        /// The plant's transmissions it acts on.
        frames: Frames,
        /// How much later they go out (SYNCs or ms).
        delay: Delay,
    },
    /// Frames sent twice.
    Duplicate {
        /// The plant's transmissions it acts on.
        frames: Frames,
    },
    /// The plant answers nothing for `ms` (lockstep: that many periods' SYNCs, rounded).
    Stall {
        /// Length of the stall (plant time, ms).
        ms: f64,
    },
    /// The force reading holds its last value (one axis' channel or all).
    SensorStuck {
        /// Axis index (0 = X); `None`: every channel.
        axis: Option<usize>,
    },
    /// The force reading is offset by `n` N.
    SensorBias {
        /// Axis index (0 = X); `None`: every channel.
        axis: Option<usize>,
        /// The offset added (N).
        n: f64,
    },
    /// Extra Gaussian noise of `std_n` N rms on the force reading.
    SensorNoise {
        /// Axis index (0 = X); `None`: every channel.
        axis: Option<usize>,
        /// Standard deviation of the added noise (N; seeded RNG).
        std_n: f64,
    },
    /// One sample (the next SYNC's) of +`n` N.
    SensorSpike {
        /// Axis index (0 = X); `None`: every channel.
        axis: Option<usize>,
        /// Size of the spike added to that one sample (N).
        n: f64,
    },
    /// The encoder reading of `axis` jumps by `counts` (the physics keeps its true angle).
    EncoderJump {
        /// Axis index (0 = X).
        axis: usize,
        /// Offset added to the reported encoder position (counts, may be negative).
        counts: i32,
    },
    /// The drive `node` faults with EMCY `code` ([`crate::drive::DriveNode::fault`]).
    DriveFault {
        /// CANopen node-ID of the drive.
        node: u8,
        /// The EMCY error code it reports (e.g. 0x2310 overcurrent).
        code: u16,
    },
}

impl Fault {
    /// The truth bit of this kind.
    pub fn bit(&self) -> u32 {
        match self {
            Fault::Drop { .. } => bits::DROP,
            Fault::Delay { .. } => bits::DELAY,
            Fault::Duplicate { .. } => bits::DUPLICATE,
            Fault::Stall { .. } => bits::STALL,
            Fault::SensorStuck { .. } => bits::SENSOR_STUCK,
            Fault::SensorBias { .. } => bits::SENSOR_BIAS,
            Fault::SensorNoise { .. } => bits::SENSOR_NOISE,
            Fault::SensorSpike { .. } => bits::SENSOR_SPIKE,
            Fault::EncoderJump { .. } => bits::ENCODER_JUMP,
            Fault::DriveFault { .. } => bits::DRIVE_FAULT,
        }
    }

    // Kinds that happen once (no duration).
    fn is_instant(&self) -> bool {
        matches!(
            self,
            Fault::Stall { .. } | Fault::SensorSpike { .. } | Fault::DriveFault { .. }
        )
    }

    fn axis(&self) -> Option<usize> {
        match *self {
            Fault::SensorStuck { axis }
            | Fault::SensorBias { axis, .. }
            | Fault::SensorNoise { axis, .. }
            | Fault::SensorSpike { axis, .. } => axis,
            Fault::EncoderJump { axis, .. } => Some(axis),
            _ => None,
        }
    }
}

/// When a scenario entry starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    /// Plant time (s).
    Time(f64),
    /// SYNC index (the truth's `sync` column; the first SYNC is 1).
    Sync(u64),
}

/// How long a scenario entry lasts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Span {
    /// Plant time (s).
    Time(f64),
    /// SYNCs.
    Syncs(u64),
}

/// One scenario entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Entry {
    /// When the fault starts (plant time, or a SYNC index).
    pub start: Start,
    /// What happens.
    pub fault: Fault,
    /// `None`: until the end of the run (instant kinds have none).
    pub duration: Option<Span>,
}

/// A parsed, validated scenario.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultScenario {
    /// The entries in file order; [`FaultScenario::bind`] sorts them by start.
    pub entries: Vec<Entry>,
}

// ---- the file format (serde) ----

/// A number, or a string holding a decimal or 0x-hex number.
struct Num(u64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match serde_json::Value::deserialize(d)? {
            serde_json::Value::Number(n) => n
                .as_u64()
                .map(Num)
                .ok_or_else(|| D::Error::custom(format!("{n} is not a non-negative integer"))),
            serde_json::Value::String(s) => parse_u64(&s)
                .map(Num)
                .ok_or_else(|| D::Error::custom(format!("\"{s}\" is not a number (e.g. 0x2310)"))),
            v => Err(D::Error::custom(format!("{v} is not a number"))),
        }
    }
}

struct FramesField(Frames);

impl<'de> Deserialize<'de> for FramesField {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match serde_json::Value::deserialize(d)? {
            serde_json::Value::Number(n) => match n.as_u64() {
                Some(id) => cob_id(id).map(FramesField).map_err(D::Error::custom),
                None => Err(D::Error::custom(format!("frames {n}: not a COB-ID"))),
            },
            serde_json::Value::String(s) => {
                Frames::parse(&s).map(FramesField).map_err(D::Error::custom)
            }
            v => Err(D::Error::custom(format!(
                "frames {v}: expected a COB-ID or a class name"
            ))),
        }
    }
}

struct AxisField(usize);

impl<'de> Deserialize<'de> for AxisField {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = serde_json::Value::deserialize(d)?;
        let a = match &v {
            serde_json::Value::String(s) => match s.as_str() {
                "x" | "X" => Some(0),
                "y" | "Y" => Some(1),
                "z" | "Z" => Some(2),
                _ => None,
            },
            serde_json::Value::Number(n) => {
                n.as_u64().filter(|&a| a < AXES as u64).map(|a| a as usize)
            }
            _ => None,
        };
        a.map(AxisField).ok_or_else(|| {
            D::Error::custom(format!("axis {v}: expected \"x\", \"y\", \"z\" or 0..=2"))
        })
    }
}

fn finite<E: serde::de::Error>(name: &str, v: f64, min: f64, max: f64) -> Result<f64, E> {
    if v.is_finite() && (min..=max).contains(&v) {
        Ok(v)
    } else {
        Err(E::custom(format!("{name} {v} is not in [{min}, {max}]")))
    }
}

#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum RawFault {
    Drop {
        frames: FramesField,
        probability: Option<f64>,
    },
    Delay {
        frames: FramesField,
        syncs: Option<u32>,
        ms: Option<f64>,
    },
    Duplicate {
        frames: FramesField,
    },
    Stall {
        ms: f64,
    },
    SensorStuck {
        axis: Option<AxisField>,
    },
    SensorBias {
        axis: Option<AxisField>,
        n: f64,
    },
    SensorNoise {
        axis: Option<AxisField>,
        std_n: f64,
    },
    SensorSpike {
        axis: Option<AxisField>,
        n: f64,
    },
    EncoderJump {
        axis: AxisField,
        counts: i64,
    },
    DriveFault {
        node: Num,
        emcy: Num,
    },
}

impl RawFault {
    fn check<E: serde::de::Error>(self) -> Result<Fault, E> {
        let ax = |a: Option<AxisField>| a.map(|a| a.0);
        Ok(match self {
            RawFault::Drop {
                frames,
                probability,
            } => Fault::Drop {
                frames: frames.0,
                probability: finite("probability", probability.unwrap_or(1.0), 0.0, 1.0)?,
            },
            RawFault::Delay { frames, syncs, ms } => Fault::Delay {
                frames: frames.0,
                delay: match (syncs, ms) {
                    (Some(n), None) if (1..=10_000).contains(&n) => Delay::Syncs(n),
                    (Some(n), None) => {
                        return Err(E::custom(format!("delay syncs {n} is not in 1..=10000")))
                    }
                    (None, Some(ms)) => Delay::Ms(finite("delay ms", ms, 0.001, 60_000.0)?),
                    _ => return Err(E::custom("delay: give exactly one of `syncs` and `ms`")),
                },
            },
            RawFault::Duplicate { frames } => Fault::Duplicate { frames: frames.0 },
            RawFault::Stall { ms } => Fault::Stall {
                ms: finite("stall ms", ms, 0.001, 600_000.0)?,
            },
            RawFault::SensorStuck { axis } => Fault::SensorStuck { axis: ax(axis) },
            RawFault::SensorBias { axis, n } => Fault::SensorBias {
                axis: ax(axis),
                n: finite("sensor_bias n", n, -1e4, 1e4)?,
            },
            RawFault::SensorNoise { axis, std_n } => Fault::SensorNoise {
                axis: ax(axis),
                std_n: finite("sensor_noise std_n", std_n, 0.0, 1e4)?,
            },
            RawFault::SensorSpike { axis, n } => Fault::SensorSpike {
                axis: ax(axis),
                n: finite("sensor_spike n", n, -1e5, 1e5)?,
            },
            RawFault::EncoderJump { axis, counts } => Fault::EncoderJump {
                axis: axis.0,
                counts: i32::try_from(counts)
                    .map_err(|_| E::custom(format!("encoder_jump counts {counts} out of range")))?,
            },
            RawFault::DriveFault { node, emcy } => {
                if !(1..=127).contains(&node.0) {
                    return Err(E::custom(format!(
                        "drive_fault node {} is not in 1..=127",
                        node.0
                    )));
                }
                if !(1..=0xFFFF).contains(&emcy.0) {
                    return Err(E::custom(format!(
                        "drive_fault emcy 0x{:X} is not in 0x0001..=0xFFFF",
                        emcy.0
                    )));
                }
                Fault::DriveFault {
                    node: node.0 as u8,
                    code: emcy.0 as u16,
                }
            }
        })
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEntry {
    at: Option<serde_json::Value>,
    sync: Option<u64>,
    fault: RawFault,
    duration: Option<f64>,
    duration_syncs: Option<u64>,
    #[serde(default)]
    #[allow(dead_code)]
    note: Option<String>,
}

impl<'de> Deserialize<'de> for Entry {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let r = RawEntry::deserialize(d)?;
        let start = match (r.at, r.sync) {
            (Some(serde_json::Value::Number(n)), None) => {
                let t = n.as_f64().unwrap_or(f64::NAN);
                Start::Time(finite("at", t, 0.0, 1e7)?)
            }
            (Some(serde_json::Value::Object(o)), None) => match (o.len(), o.get("sync")) {
                (1, Some(k)) => Start::Sync(k.as_u64().filter(|&k| k >= 1).ok_or_else(|| {
                    D::Error::custom(format!("at.sync {k}: expected a SYNC index >= 1"))
                })?),
                _ => {
                    return Err(D::Error::custom(
                        "at: expected seconds of plant time or {\"sync\": k}",
                    ))
                }
            },
            (None, Some(k)) if k >= 1 => Start::Sync(k),
            (None, Some(_)) => return Err(D::Error::custom("sync: the first SYNC is 1")),
            (Some(v), None) => {
                return Err(D::Error::custom(format!(
                    "at {v}: expected seconds of plant time or {{\"sync\": k}}"
                )))
            }
            (None, None) => {
                return Err(D::Error::custom(
                    "entry: missing `at` (s) or `sync` (index)",
                ))
            }
            (Some(_), Some(_)) => {
                return Err(D::Error::custom("entry: give `at` or `sync`, not both"))
            }
        };
        let fault = r.fault.check::<D::Error>()?;
        let duration = match (r.duration, r.duration_syncs) {
            (Some(s), None) => Some(Span::Time(finite("duration", s, 1e-6, 1e7)?)),
            (None, Some(n)) if n >= 1 => Some(Span::Syncs(n)),
            (None, Some(_)) => return Err(D::Error::custom("duration_syncs must be >= 1")),
            (None, None) => None,
            (Some(_), Some(_)) => {
                return Err(D::Error::custom(
                    "entry: give `duration` (s) or `duration_syncs`, not both",
                ))
            }
        };
        if duration.is_some() && fault.is_instant() {
            return Err(D::Error::custom(
                "entry: stall, sensor_spike and drive_fault take no duration (a stall has `ms`)",
            ));
        }
        Ok(Entry {
            start,
            fault,
            duration,
        })
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    #[allow(dead_code)]
    description: Option<String>,
    faults: Vec<Entry>,
}

/// A fault scenario that cannot be read, does not parse or does not fit the rig.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Not a valid scenario; the message names the line, column and field.
    #[error("{0}")]
    Parse(serde_json::Error),
    /// The file cannot be read.
    #[error("{}: {error}", path.display())]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        error: std::io::Error,
    },
    /// The file is not a valid scenario.
    #[error("{}: {error}", path.display())]
    ParseFile {
        /// The file.
        path: std::path::PathBuf,
        /// Why, naming the line, column and field.
        error: serde_json::Error,
    },
    /// An entry does not fit the rig ([`FaultScenario::bind`]).
    #[error("faults[{index}] ({fault:?}): {problem}")]
    Bind {
        /// The entry's index in the file.
        index: usize,
        /// Its fault.
        fault: Fault,
        /// What the rig lacks.
        problem: BindProblem,
    },
}

/// Why an entry does not fit the rig ([`ScenarioError::Bind`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BindProblem {
    /// The axis is not on the rig.
    #[error("axis {axis} is not on this rig ({axes} axes)")]
    NoSuchAxis {
        /// The axis.
        axis: usize,
        /// The rig's axes.
        axes: usize,
    },
    /// A drive fault on a node that is no drive.
    #[error("node {node} is not a drive of this rig {drives:?}")]
    NotADrive {
        /// The node.
        node: u8,
        /// The rig's drives.
        drives: Vec<u8>,
    },
    /// A sensor fault on a plant without the force sensor.
    #[error("the plant runs without the force sensor")]
    NoSensor,
    /// Frames of a node the rig does not have.
    #[error("node {node} is not on this rig")]
    NoSuchNode {
        /// The node.
        node: u8,
    },
}

impl FaultScenario {
    /// Parses a scenario (JSON). Errors name the line and column and the field. Not RT-safe.
    pub fn parse(text: &str) -> Result<Self, ScenarioError> {
        let f: RawFile = serde_json::from_str(text).map_err(ScenarioError::Parse)?;
        Ok(Self { entries: f.faults })
    }

    /// Reads and parses a scenario file. Not RT-safe.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|error| ScenarioError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        serde_json::from_str::<RawFile>(&text)
            .map(|f| Self { entries: f.faults })
            .map_err(|error| ScenarioError::ParseFile {
                path: path.to_path_buf(),
                error,
            })
    }

    /// Checks the entries against the rig (`axes` drive axes with nodes `drives`, a sensor
    /// or not) and, in lockstep (`lockstep_period_s`), converts every time to SYNCs so that
    /// the run is reproducible: `at` = t starts at SYNC round(t / period) (the truth row
    /// whose `t_s` is t), durations and stall times become round(d / period) SYNCs (at least
    /// 1), delays in ms become SYNCs likewise. Sorts by start (stable). Not RT-safe.
    pub fn bind(
        mut self,
        drives: &[u8],
        with_sensor: bool,
        lockstep_period_s: Option<f64>,
    ) -> Result<Self, ScenarioError> {
        let axes = drives.len();
        for (i, e) in self.entries.iter_mut().enumerate() {
            let fault = e.fault;
            let unfit = |problem| ScenarioError::Bind {
                index: i,
                fault,
                problem,
            };
            if let Some(a) = e.fault.axis() {
                if a >= axes {
                    return Err(unfit(BindProblem::NoSuchAxis { axis: a, axes }));
                }
            }
            if let Fault::DriveFault { node, .. } = e.fault {
                if !drives.contains(&node) {
                    return Err(unfit(BindProblem::NotADrive {
                        node,
                        drives: drives.to_vec(),
                    }));
                }
            }
            let sensor_kind = matches!(
                e.fault,
                Fault::SensorStuck { .. }
                    | Fault::SensorBias { .. }
                    | Fault::SensorNoise { .. }
                    | Fault::SensorSpike { .. }
            );
            if sensor_kind && !with_sensor {
                return Err(unfit(BindProblem::NoSensor));
            }
            if let Fault::Drop { frames, .. }
            | Fault::Delay { frames, .. }
            | Fault::Duplicate { frames } = e.fault
            {
                if let Some(n) = frames.node() {
                    let known =
                        drives.contains(&n) || (with_sensor && n == rig_profile::NODE_FORCE_SENSOR);
                    if !known {
                        return Err(unfit(BindProblem::NoSuchNode { node: n }));
                    }
                }
            }
            if let Some(p) = lockstep_period_s {
                let syncs = |s: f64| ((s / p).round() as u64).max(1);
                if let Start::Time(t) = e.start {
                    e.start = Start::Sync(syncs(t));
                }
                if let Some(Span::Time(d)) = e.duration {
                    e.duration = Some(Span::Syncs(syncs(d)));
                }
                if let Fault::Delay {
                    delay: Delay::Ms(ms),
                    frames,
                } = e.fault
                {
                    e.fault = Fault::Delay {
                        frames,
                        delay: Delay::Syncs(syncs(ms * 1e-3).min(u64::from(u32::MAX)) as u32),
                    };
                }
            }
        }
        let key = |e: &Entry| match e.start {
            Start::Sync(k) => (k as f64, 0u8),
            Start::Time(t) => (t, 1u8),
        };
        self.entries.sort_by(|a, b| {
            let (ka, kb) = (key(a), key(b));
            ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1))
        });
        Ok(self)
    }
}

// ---- the engine ----

/// SplitMix64: a tiny seeded generator (deterministic per seed). RT-safe.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SplitMix64(pub(crate) u64);

impl SplitMix64 {
    // A uniform draw in [0, 1). RT-safe.
    pub(crate) fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    // A standard normal draw (Box-Muller). RT-safe.
    fn gauss(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

const DROP_SEED: u64 = 0x0005_EED0_FB05;
const NOISE_SEED: u64 = 0x00F0_15E0_B0B5;

/// When something ends (or a held frame is due).
#[derive(Debug, Clone, Copy, PartialEq)]
enum When {
    Never,
    /// At the handling of this SYNC index.
    Sync(u64),
    /// At this plant time.
    Time(f64),
}

impl When {
    fn reached(self, sync: u64, t: f64) -> bool {
        match self {
            When::Never => false,
            When::Sync(k) => sync >= k,
            When::Time(at) => t >= at - 1e-9,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Slot {
    fault: Fault,
    until: When,
    /// Sensor stuck: the values held.
    held: [f64; AXES],
}

/// The fault-related online parameters in force (see [`crate::params`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
/// Each field mirrors one `fault_*` parameter (or `tpdo_drop_probability`).
pub struct OnlineFaults {
    /// Chance that the plant does not send a TPDO (0..=1; `tpdo_drop_probability`).
    pub tpdo_drop_probability: f64,
    /// COB-ID whose frames are dropped (0 = none).
    pub drop_cob_id: u16,
    /// Chance of each drop of `drop_cob_id` (0..=1; 1 = every frame).
    pub drop_probability: f64,
    /// COB-ID whose frames are held and sent later (0 = none).
    pub delay_cob_id: u16,
    /// Delay of `delay_cob_id`: sent with the answers of the N-th SYNC after (SYNCs).
    pub delay_syncs: u32,
    /// COB-ID whose frames are sent twice (0 = none).
    pub duplicate_cob_id: u16,
    /// Every force channel holds its last value.
    pub sensor_stuck: bool,
    /// Bias step on every force channel (N).
    pub sensor_bias_n: f64,
    /// Extra force noise on every channel (N rms).
    pub sensor_noise_std_n: f64,
    /// Encoder reading offset per axis (counts; a change is a jump by the difference).
    pub encoder_offset_counts: [i32; AXES],
    /// One-shot (as the fields after it: a change to a non-zero value fires once): stall the
    /// plant this long (ms).
    pub stall_ms: f64,
    /// One-shot: a spike added to the next SYNC's force sample (N).
    pub sensor_spike_n: f64,
    /// One-shot with `drive_fault_emcy`: the drive node to fault (0 = none).
    pub drive_fault_node: u8,
    /// The EMCY code of that drive fault; the pair firing when it changes to non-zero.
    pub drive_fault_emcy: u16,
}

/// Counters of the fault engine.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultStats {
    /// TPDOs not sent because of `tpdo_drop_probability`.
    pub tpdo_dropped: u64,
    /// Frames not sent because of a drop fault.
    pub dropped: u64,
    /// Frames held by a delay fault.
    pub delayed: u64,
    /// Extra copies sent by a duplicate fault.
    pub duplicated: u64,
    /// Frames not sent (and received frames not read) because the plant was stalled.
    pub swallowed: u64,
    /// Scenario entries started.
    pub activated: u64,
    /// Scenario entries lost because [`MAX_ACTIVE`] were in force.
    pub slots_full: u64,
    /// Delayed frames sent at once because the queue was full.
    pub delay_overflow: u64,
}

/// The fault engine of one emulator.
#[derive(Clone)]
pub struct FaultEngine {
    scenario: Vec<Entry>,
    next: usize,
    slots: [Option<Slot>; MAX_ACTIVE],
    online: OnlineFaults,
    online_stuck_held: Option<[f64; AXES]>,
    pending_stall_ms: f64,
    pending_spike: [f64; AXES],
    pending_drive: [(u8, u16); 4],
    pending_drive_len: usize,
    queue: [(When, Option<CanFrame>); DELAY_QUEUE],
    q_head: usize,
    q_len: usize,
    stall_until: Option<When>,
    enc_offset: [i32; AXES],
    last_force: [f64; AXES],
    drop_rng: SplitMix64,
    noise_rng: SplitMix64,
    lockstep_period_s: Option<f64>,
    /// One-row bits (spike, drive fault) of the SYNC being handled.
    events: u32,
    stats: FaultStats,
}

// By hand: the delay ring holds DELAY_QUEUE frames; its fill level says enough.
impl std::fmt::Debug for FaultEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FaultEngine")
            .field("scenario_entries", &self.scenario.len())
            .field("next", &self.next)
            .field("active", &self.slots.iter().flatten().count())
            .field("online", &self.online)
            .field("queued", &self.q_len)
            .field("stall_until", &self.stall_until)
            .field("enc_offset", &self.enc_offset)
            .field("lockstep_period_s", &self.lockstep_period_s)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Default for FaultEngine {
    fn default() -> Self {
        Self {
            scenario: Vec::new(),
            next: 0,
            slots: [None; MAX_ACTIVE],
            online: OnlineFaults::default(),
            online_stuck_held: None,
            pending_stall_ms: 0.0,
            pending_spike: [0.0; AXES],
            pending_drive: [(0, 0); 4],
            pending_drive_len: 0,
            queue: [(When::Never, None); DELAY_QUEUE],
            q_head: 0,
            q_len: 0,
            stall_until: None,
            enc_offset: [0; AXES],
            last_force: [0.0; AXES],
            drop_rng: SplitMix64(DROP_SEED),
            noise_rng: SplitMix64(NOISE_SEED),
            lockstep_period_s: None,
            events: 0,
            stats: FaultStats::default(),
        }
    }
}

impl FaultEngine {
    /// Seeds the generators (drops with a probability, noise bursts). The drop generator is
    /// the one `tpdo_drop_probability` always used (same seed, same drops).
    pub fn seed(&mut self, seed: u64) {
        self.drop_rng = SplitMix64(seed ^ DROP_SEED);
        self.noise_rng = SplitMix64(seed ^ NOISE_SEED);
    }

    /// Installs a bound scenario ([`FaultScenario::bind`]) and the timing mode. Not RT-safe.
    pub fn configure(&mut self, scenario: FaultScenario, lockstep_period_s: Option<f64>) {
        self.scenario = scenario.entries;
        self.next = 0;
        self.lockstep_period_s = lockstep_period_s;
    }

    /// Notes the lockstep period seen on the bus loop (for online stall times). RT-safe.
    pub fn note_period(&mut self, lockstep_period_s: Option<f64>) {
        self.lockstep_period_s = lockstep_period_s;
    }

    /// Counters so far.
    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// Scenario entries not started yet.
    pub fn scenario_remaining(&self) -> usize {
        self.scenario.len() - self.next
    }

    /// Sets the online faults (at a SYNC boundary). One-shot triggers fire when they change to
    /// a non-zero value; they take effect at the next SYNC. RT-safe.
    pub fn set_online(&mut self, o: OnlineFaults) {
        let prev = self.online;
        if o.stall_ms > 0.0 && o.stall_ms != prev.stall_ms {
            self.pending_stall_ms = o.stall_ms;
        }
        if o.sensor_spike_n != 0.0 && o.sensor_spike_n != prev.sensor_spike_n {
            for s in self.pending_spike.iter_mut() {
                *s += o.sensor_spike_n;
            }
        }
        let drive = (o.drive_fault_node, o.drive_fault_emcy);
        if drive.0 != 0 && drive.1 != 0 && drive != (prev.drive_fault_node, prev.drive_fault_emcy) {
            self.push_drive(drive);
        }
        self.online = o;
    }

    /// The online faults in force.
    pub fn online(&self) -> &OnlineFaults {
        &self.online
    }

    fn push_drive(&mut self, d: (u8, u16)) {
        if self.pending_drive_len < self.pending_drive.len() {
            self.pending_drive[self.pending_drive_len] = d;
            self.pending_drive_len += 1;
        }
    }

    /// Drive faults due now (node, EMCY code), one per call. RT-safe.
    pub fn take_drive_fault(&mut self) -> Option<(u8, u16)> {
        if self.pending_drive_len == 0 {
            return None;
        }
        let d = self.pending_drive[0];
        self.pending_drive.copy_within(1.., 0);
        self.pending_drive_len -= 1;
        self.events |= bits::DRIVE_FAULT;
        Some(d)
    }

    fn stall_syncs(&self, ms: f64) -> When {
        When::Sync(((ms * 1e-3 / self.lockstep_period_s.unwrap_or(1e-3)).round() as u64).max(1))
    }

    /// Starts and ends faults. `sync` is the index of the SYNC being handled (`in_sync`) or
    /// of the last one (between SYNCs: a servo tick or a poll); `t` the plant time. SYNC-based
    /// starts and ends are only taken at a SYNC. RT-safe.
    pub fn advance(&mut self, sync: u64, in_sync: bool, t: f64) {
        if in_sync {
            self.events = 0;
        }
        // Ends first: an entry ending at k and one starting at k do not overlap.
        for i in 0..MAX_ACTIVE {
            if let Some(s) = self.slots[i] {
                if (in_sync || !matches!(s.until, When::Sync(_))) && s.until.reached(sync, t) {
                    if let Fault::EncoderJump { axis, counts } = s.fault {
                        self.enc_offset[axis] = self.enc_offset[axis].wrapping_sub(counts);
                    }
                    self.slots[i] = None;
                }
            }
        }
        if let Some(w) = self.stall_until {
            if (in_sync || !matches!(w, When::Sync(_))) && w.reached(sync, t) {
                self.stall_until = None;
            }
        }
        // The index a SYNC-counted fault started now counts from.
        let first = if in_sync { sync } else { sync + 1 };
        if in_sync && self.pending_stall_ms > 0.0 {
            let ms = self.pending_stall_ms;
            self.pending_stall_ms = 0.0;
            self.start_stall(ms, first, t);
        }
        while self.next < self.scenario.len() {
            let e = self.scenario[self.next];
            let due = match e.start {
                Start::Sync(k) => in_sync && sync >= k,
                Start::Time(at) => t >= at - 1e-9,
            };
            if !due {
                break;
            }
            self.next += 1;
            self.stats.activated += 1;
            self.start(e, first, t);
        }
        // Online stuck: hold the value of the moment it was switched on.
        match (self.online.sensor_stuck, self.online_stuck_held) {
            (true, None) => self.online_stuck_held = Some(self.last_force),
            (false, Some(_)) => self.online_stuck_held = None,
            _ => {}
        }
    }

    fn start_stall(&mut self, ms: f64, first: u64, t: f64) {
        let until = match self.lockstep_period_s {
            Some(_) => match self.stall_syncs(ms) {
                When::Sync(n) => When::Sync(first + n),
                w => w,
            },
            None => When::Time(t + ms * 1e-3),
        };
        // Overlapping stalls: the later end wins.
        self.stall_until = Some(match (self.stall_until, until) {
            (Some(When::Sync(a)), When::Sync(b)) => When::Sync(a.max(b)),
            (Some(When::Time(a)), When::Time(b)) => When::Time(a.max(b)),
            _ => until,
        });
    }

    fn start(&mut self, e: Entry, first: u64, t: f64) {
        match e.fault {
            Fault::Stall { ms } => return self.start_stall(ms, first, t),
            Fault::SensorSpike { axis, n } => {
                for (a, s) in self.pending_spike.iter_mut().enumerate() {
                    if axis.is_none_or(|x| x == a) {
                        *s += n;
                    }
                }
                return;
            }
            Fault::DriveFault { node, code } => return self.push_drive((node, code)),
            Fault::EncoderJump { axis, counts } => {
                self.enc_offset[axis] = self.enc_offset[axis].wrapping_add(counts);
                if e.duration.is_none() {
                    // A permanent slip: nothing to undo, no slot.
                    return;
                }
            }
            _ => {}
        }
        let until = match e.duration {
            None => When::Never,
            Some(Span::Syncs(n)) => When::Sync(first + n),
            Some(Span::Time(d)) => When::Time(t + d),
        };
        let slot = Slot {
            fault: e.fault,
            until,
            held: self.last_force,
        };
        match self.slots.iter_mut().find(|s| s.is_none()) {
            Some(free) => *free = Some(slot),
            None => {
                self.stats.slots_full += 1;
                if let Fault::EncoderJump { axis, counts } = e.fault {
                    self.enc_offset[axis] = self.enc_offset[axis].wrapping_sub(counts);
                }
            }
        }
    }

    /// True while the plant is stalled: it answers nothing and reads nothing. RT-safe.
    pub fn stalled(&self) -> bool {
        self.stall_until.is_some()
    }

    /// Counts a received frame not read because of a stall. RT-safe.
    pub fn note_swallowed(&mut self) {
        self.stats.swallowed += 1;
    }

    /// The encoder offset of `axis` (counts). RT-safe.
    pub fn encoder_offset(&self, axis: usize) -> i32 {
        let online = self
            .online
            .encoder_offset_counts
            .get(axis)
            .copied()
            .unwrap_or(0);
        self.enc_offset
            .get(axis)
            .copied()
            .unwrap_or(0)
            .wrapping_add(online)
    }

    /// The force reading of `axis` as the faulty sensor gives it, from the model's `raw`
    /// reading. `at_sync`: this is the sample the sensor sends (a pending spike goes into
    /// it). RT-safe.
    pub fn sensor(&mut self, axis: usize, raw: f64, at_sync: bool) -> f64 {
        if axis >= AXES {
            return raw;
        }
        let mut v = raw + self.online.sensor_bias_n;
        if self.online.sensor_noise_std_n > 0.0 {
            v += self.online.sensor_noise_std_n * self.noise_rng.gauss();
        }
        let mut stuck = self.online_stuck_held.map(|h| h[axis]);
        for s in self.slots.iter().flatten() {
            match s.fault {
                Fault::SensorBias { axis: a, n } if a.is_none_or(|a| a == axis) => v += n,
                Fault::SensorNoise { axis: a, std_n } if a.is_none_or(|a| a == axis) => {
                    v += std_n * self.noise_rng.gauss();
                }
                Fault::SensorStuck { axis: a } if a.is_none_or(|a| a == axis) => {
                    stuck = stuck.or(Some(s.held[axis]));
                }
                _ => {}
            }
        }
        if at_sync && self.pending_spike[axis] != 0.0 {
            v += self.pending_spike[axis];
            self.pending_spike[axis] = 0.0;
            self.events |= bits::SENSOR_SPIKE;
        }
        if let Some(h) = stuck {
            v = h;
        }
        self.last_force[axis] = v;
        v
    }

    /// The `faults` bits of the current row. RT-safe.
    pub fn mask(&self) -> u32 {
        let mut m = self.events;
        for s in self.slots.iter().flatten() {
            m |= s.fault.bit();
        }
        let o = &self.online;
        if o.tpdo_drop_probability > 0.0 {
            m |= bits::TPDO_DROP_PROBABILITY;
        }
        if o.drop_cob_id != 0 && o.drop_probability > 0.0 {
            m |= bits::DROP;
        }
        if (o.delay_cob_id != 0 && o.delay_syncs > 0) || self.q_len > 0 {
            m |= bits::DELAY;
        }
        if o.duplicate_cob_id != 0 {
            m |= bits::DUPLICATE;
        }
        if o.sensor_stuck {
            m |= bits::SENSOR_STUCK;
        }
        if o.sensor_bias_n != 0.0 {
            m |= bits::SENSOR_BIAS;
        }
        if o.sensor_noise_std_n > 0.0 {
            m |= bits::SENSOR_NOISE;
        }
        if (0..AXES).any(|a| self.encoder_offset(a) != 0) {
            m |= bits::ENCODER_JUMP;
        }
        if self.stalled() {
            m |= bits::STALL;
        }
        m
    }

    /// Sends the plant's frames in `from` to `out` through the faults in force: nothing while
    /// stalled; first the delayed frames now due, then each frame dropped, held, duplicated or
    /// passed. `sync` is the last SYNC handled (this one at a SYNC), `t` the plant time.
    /// RT-safe.
    pub fn emit(&mut self, from: &Outbox, out: &mut Outbox, sync: u64, t: f64) {
        if self.stalled() {
            self.stats.swallowed += from.len() as u64;
            return;
        }
        self.release(out, sync, t);
        for f in from.iter() {
            self.route(*f, out, sync, t);
        }
    }

    /// Sends the delayed frames now due (also between outputs: call it at a poll). RT-safe.
    pub fn release(&mut self, out: &mut Outbox, sync: u64, t: f64) {
        if self.stalled() {
            return;
        }
        while self.q_len > 0 && out.len() < OUTBOX_CAPACITY {
            let (due, f) = self.queue[self.q_head];
            if !due.reached(sync, t) {
                break;
            }
            if let Some(f) = f {
                out.push(f);
            }
            self.queue[self.q_head] = (When::Never, None);
            self.q_head = (self.q_head + 1) % DELAY_QUEUE;
            self.q_len -= 1;
        }
    }

    fn route(&mut self, f: CanFrame, out: &mut Outbox, sync: u64, t: f64) {
        let id = f.id() as u16;
        let o = self.online;
        // The historical impairment: one draw per TPDO while it is non-zero.
        if o.tpdo_drop_probability > 0.0
            && is_tpdo(id)
            && self.drop_rng.next_f64() < o.tpdo_drop_probability
        {
            self.stats.tpdo_dropped += 1;
            return;
        }
        if o.drop_cob_id == id && o.drop_probability > 0.0 && self.draw(o.drop_probability) {
            self.stats.dropped += 1;
            return;
        }
        let mut delay: Option<Delay> =
            (o.delay_cob_id == id && o.delay_syncs > 0).then_some(Delay::Syncs(o.delay_syncs));
        let mut copies = 1 + u32::from(o.duplicate_cob_id == id);
        for i in 0..MAX_ACTIVE {
            let Some(s) = self.slots[i] else { continue };
            match s.fault {
                Fault::Drop {
                    frames,
                    probability,
                } if frames.matches(id) && self.draw(probability) => {
                    self.stats.dropped += 1;
                    return;
                }
                Fault::Delay { frames, delay: d } if frames.matches(id) => {
                    delay = delay.or(Some(d));
                }
                Fault::Duplicate { frames } if frames.matches(id) => copies = 2,
                _ => {}
            }
        }
        // Frames of a COB-ID with frames still held queue behind them (order kept).
        let behind = self.q_len > 0
            && (0..self.q_len).any(|k| {
                self.queue[(self.q_head + k) % DELAY_QUEUE]
                    .1
                    .is_some_and(|q| q.id() == f.id())
            });
        if delay.is_some() || behind {
            let mut due = match delay {
                Some(Delay::Syncs(n)) => When::Sync(sync + u64::from(n)),
                Some(Delay::Ms(ms)) => When::Time(t + ms * 1e-3),
                None => When::Sync(sync),
            };
            if behind || self.q_len > 0 {
                // Non-decreasing dues keep the queue in order.
                let tail = self.queue[(self.q_head + self.q_len - 1) % DELAY_QUEUE].0;
                due = match (tail, due) {
                    (When::Sync(a), When::Sync(b)) => When::Sync(a.max(b)),
                    (When::Time(a), When::Time(b)) => When::Time(a.max(b)),
                    (tail, When::Sync(_)) if behind => tail,
                    (_, d) => d,
                };
            }
            for _ in 0..copies {
                if self.q_len < DELAY_QUEUE {
                    let at = (self.q_head + self.q_len) % DELAY_QUEUE;
                    self.queue[at] = (due, Some(f));
                    self.q_len += 1;
                    self.stats.delayed += 1;
                } else {
                    self.stats.delay_overflow += 1;
                    out.push(f);
                }
            }
            if copies > 1 {
                self.stats.duplicated += 1;
            }
            return;
        }
        for _ in 0..copies {
            out.push(f);
        }
        if copies > 1 {
            self.stats.duplicated += 1;
        }
    }

    fn draw(&mut self, p: f64) -> bool {
        p >= 1.0 || (p > 0.0 && self.drop_rng.next_f64() < p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        FaultScenario::parse(text).unwrap_err().to_string()
    }

    #[test]
    fn the_example_file_parses_and_binds_to_sync_indices() {
        let text = include_str!("../../tests/data/faults/example.json");
        let s = FaultScenario::parse(text).unwrap();
        assert_eq!(s.entries.len(), 10);
        assert_eq!(
            s.entries[9].fault,
            Fault::DriveFault {
                node: 1,
                code: 0x2310
            }
        );
        let b = s.bind(&[1, 2], true, Some(1e-3)).unwrap();
        assert_eq!(b.entries[0].start, Start::Sync(1000));
        assert_eq!(b.entries[0].duration, Some(Span::Syncs(500)));
        assert!(b.entries.iter().all(
            |e| matches!(e.start, Start::Sync(_)) && !matches!(e.duration, Some(Span::Time(_)))
        ));
        // Realtime keeps plant times.
        let r = FaultScenario::parse(text)
            .unwrap()
            .bind(&[1, 2], true, None)
            .unwrap();
        assert_eq!(r.entries[0].start, Start::Time(1.0));
    }

    #[test]
    fn bad_files_are_refused_naming_line_and_field() {
        let e = err("{\"faults\": [\n {\"at\": 1, \"fault\": {\"kind\": \"drp\"}}\n]}");
        assert!(e.contains("drp") && e.contains("line 2"), "{e}");
        let e = err("{\"faults\": [\n\n {\"at\": 1, \"fault\": {\"kind\": \"drop\", \"frames\": \"tpdo:1\"}}]}");
        assert!(
            e.contains("frames \"tpdo:1\"") && e.contains("line 3"),
            "{e}"
        );
        let e = err(
            r#"{"faults": [{"at": 1, "fault": {"kind": "drop", "frames": 385, "probability": 2}}]}"#,
        );
        assert!(e.contains("probability 2"), "{e}");
        let e = err(r#"{"faults": [{"fault": {"kind": "stall", "ms": 5}}]}"#);
        assert!(e.contains("missing `at`"), "{e}");
        let e =
            err(r#"{"faults": [{"sync": 3, "fault": {"kind": "stall", "ms": 5}, "duration": 1}]}"#);
        assert!(e.contains("no duration"), "{e}");
        let e = err(
            r#"{"faults": [{"sync": 3, "fault": {"kind": "sensor_bias", "n": 1, "gain": 2}}]}"#,
        );
        assert!(e.contains("gain"), "{e}");
        let e = err(
            r#"{"faults": [{"sync": 3, "fault": {"kind": "drive_fault", "node": 1, "emcy": "0xZZ"}}]}"#,
        );
        assert!(e.contains("0xZZ"), "{e}");
        let e = err(
            r#"{"faults": [{"sync": 1, "fault": {"kind": "delay", "frames": "emcy", "syncs": 1, "ms": 2}}]}"#,
        );
        assert!(e.contains("exactly one"), "{e}");
        assert!(err("{\"faults\": [").contains("EOF"));
        assert!(err("[]").contains("expected"));
        // Against the rig.
        let s = FaultScenario::parse(
            r#"{"faults": [{"sync": 1, "fault": {"kind": "encoder_jump", "axis": "z", "counts": 1}}]}"#,
        )
        .unwrap();
        let e = s.bind(&[1, 2], true, None).unwrap_err();
        assert!(
            matches!(
                e,
                ScenarioError::Bind {
                    index: 0,
                    problem: BindProblem::NoSuchAxis { axis: 2, axes: 2 },
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with("faults[0] (EncoderJump { axis: 2, counts: 1 }): axis 2 is not on this rig (2 axes)"),
            "{e}"
        );
        let s = FaultScenario::parse(
            r#"{"faults": [{"sync": 1, "fault": {"kind": "drive_fault", "node": 3, "emcy": 8976}}]}"#,
        )
        .unwrap();
        let e = s.bind(&[1, 2], true, None).unwrap_err().to_string();
        assert!(
            e.contains("node 3 is not a drive of this rig [1, 2]"),
            "{e}"
        );
        let s =
            FaultScenario::parse(r#"{"faults": [{"sync": 1, "fault": {"kind": "sensor_stuck"}}]}"#)
                .unwrap();
        assert!(matches!(
            s.bind(&[1, 2], false, None),
            Err(ScenarioError::Bind {
                problem: BindProblem::NoSensor,
                ..
            })
        ));
    }

    #[test]
    fn frame_classes_select_the_right_cob_ids() {
        assert!(Frames::NodeTpdos(1).matches(0x181) && Frames::NodeTpdos(1).matches(0x281));
        assert!(!Frames::NodeTpdos(1).matches(0x182) && !Frames::NodeTpdos(1).matches(0x081));
        assert!(Frames::SensorTpdo.matches(0x190) && !Frames::SensorTpdo.matches(0x181));
        assert!(Frames::AllTpdos.matches(0x482) && !Frames::AllTpdos.matches(0x582));
        assert!(Frames::Emcy(None).matches(0x081) && !Frames::Emcy(None).matches(0x080));
        assert!(Frames::Emcy(Some(2)).matches(0x082) && !Frames::Emcy(Some(2)).matches(0x081));
        assert!(Frames::Heartbeat(None).matches(0x710));
        assert_eq!(Frames::parse("0x181"), Ok(Frames::CobId(0x181)));
        assert_eq!(
            Frames::parse("heartbeat:16"),
            Ok(Frames::Heartbeat(Some(16)))
        );
        assert!(Frames::parse("0x800").is_err() && Frames::parse("emcy:0").is_err());
        assert_eq!(
            Frames::parse("0x800"),
            Err(FramesError::CobId {
                spec: "0x800".into(),
                range: CobIdOutOfRange(0x800)
            })
        );
        assert_eq!(
            Frames::parse("0x800").unwrap_err().to_string(),
            "frames \"0x800\": COB-ID 0x800 is not in 0x001..=0x7FF"
        );
        assert_eq!(
            Frames::parse("emcy:0").unwrap_err().to_string(),
            "frames \"emcy:0\": node 0 is not in 1..=127"
        );
        assert!(matches!(
            Frames::parse("tpdo:1"),
            Err(FramesError::Syntax { .. })
        ));
    }

    #[test]
    fn a_full_delay_queue_sends_at_once_and_an_ended_stall_resumes() {
        let mut e = FaultEngine::default();
        e.configure(
            FaultScenario {
                entries: vec![Entry {
                    start: Start::Sync(1),
                    fault: Fault::Delay {
                        frames: Frames::AllTpdos,
                        delay: Delay::Syncs(1000),
                    },
                    duration: None,
                }],
            },
            Some(1e-3),
        );
        e.advance(1, true, 0.0);
        let mut from = Outbox::default();
        for _ in 0..OUTBOX_CAPACITY {
            from.push(CanFrame::new(0x181, &[0; 8]).unwrap());
        }
        let mut out = Outbox::default();
        for _ in 0..(DELAY_QUEUE / OUTBOX_CAPACITY + 1) {
            out.clear();
            e.emit(&from, &mut out, 1, 0.0);
        }
        assert_eq!(e.stats().delay_overflow, OUTBOX_CAPACITY as u64);
        assert_eq!(out.len(), OUTBOX_CAPACITY);
        assert_eq!(e.mask(), bits::DELAY);
    }
}
