//! A node built from a vendor's EDS or DCF (`plant-emulator --node ID=FILE.eds`).
//!
//! The object dictionary is the file's, every object and sub-index
//! ([`rig_canopen::eds_read`]), served by the CiA 301 core of [`rig_canopen::node`] (SDO, PDO
//! mapping rules, NMT, heartbeat, EMCY, SYNC, supervision). What the node adds:
//!
//! - 0x6060 accepts only the modes 0x6502 claims (else SDO abort 0x06090030, value range);
//!   0x6061 follows 0x6060. See [`supported_modes`] for where the claim comes from.
//! - Defaults the file lacks: 0x1000 = 0x0002_0192 for a CiA 402 file (0x6040 and 0x6041
//!   present), 0x1018 sub 1..3 from `[DeviceInfo]`, 0x6502 from [`supported_modes`],
//!   0x6065 / 0x6067 = 0xFFFFFFFF (check off, CiA 402).
//!
//! A file with 0x6040 and 0x6041 gets an [`EdsAxis`]: the CiA 402 state machine, its own
//! physics axis and the modes PP, PV, CSP, CSV (see there), stepped by [`EdsNode::tick`].

use rig_can::{CanFrame, Outbox};
use rig_canopen::eds_read::{EdsFile, EdsReadError};
use rig_canopen::od::Value;
use rig_canopen::{CanOpenError, NodeId, SdoAbort};

use crate::eds_axis::EdsAxis;
use crate::quirks::{ms_to_us, Quirks, QuirksError};
use rig_canopen::node::{NodeCore, NodeEvent};

/// SDO responses a node with an SDO response delay holds at once (one server: one is the
/// most a well-behaved client has outstanding; beyond it they go out at once).
const HELD_CAPACITY: usize = 4;

/// Modes of operation (0x6060 values) and their 0x6502 bits (CiA 402).
pub const MODE_BITS: [(i8, u32); 10] = [
    (1, 1 << 0),  // profile position
    (2, 1 << 1),  // velocity
    (3, 1 << 2),  // profile velocity
    (4, 1 << 3),  // profile torque
    (6, 1 << 5),  // homing
    (7, 1 << 6),  // interpolated position
    (8, 1 << 7),  // cyclic synchronous position
    (9, 1 << 8),  // cyclic synchronous velocity
    (10, 1 << 9), // cyclic synchronous torque
    (11, 1 << 10),
];

/// The modes claimed when neither 0x6502 has a default nor 0x6060 has limits: PP, PV, HM,
/// CSP, CSV, CST (0x3A5, what drives for cyclic masters commonly support).
pub const DEFAULT_SUPPORTED_MODES: u32 = 0x3A5;

/// Why a node could not be built from its file.
#[derive(Debug, thiserror::Error)]
pub enum EdsNodeError {
    /// The file could not be read.
    #[error("reading {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error (in the message, so not a `source`: no doubled chain).
        error: std::io::Error,
    },
    /// The file is not a usable EDS.
    #[error("{path}: {error}")]
    Eds {
        /// The file.
        path: String,
        /// The reader's error.
        error: EdsReadError,
    },
    /// The dictionary lacks what the CiA 301 core needs.
    #[error("{path}: {error}")]
    CanOpen {
        /// The file.
        path: String,
        /// The stack's error.
        error: CanOpenError,
    },
    /// The quirk profile is not usable.
    #[error(transparent)]
    Quirks(#[from] QuirksError),
    /// A quirk profile names an object the file does not have.
    #[error("{path}: the quirk profile names 0x{index:04X}sub{sub}, which the file does not have")]
    QuirkObject {
        /// The EDS.
        path: String,
        /// The object.
        index: u16,
        /// Its sub-index.
        sub: u8,
    },
    /// Another node already has this id.
    #[error("node id {0} is already in use")]
    IdInUse(u8),
}

/// The 0x6502 value of a file: its default; else the positive 0x6060 values between
/// 0x6060's limits; else [`DEFAULT_SUPPORTED_MODES`].
pub fn supported_modes(f: &EdsFile, node: u8) -> u32 {
    let has_default = |i: u16| {
        f.object(i)
            .and_then(|o| o.subs.first())
            .is_some_and(|s| s.default.as_deref().is_some_and(|d| !d.trim().is_empty()))
    };
    if has_default(0x6502) {
        if let Some(Value::U32(v)) = f.default_value(0x6502, 0, node) {
            return v;
        }
    }
    let limits = f.object(0x6060).and_then(|o| o.subs.first()).and_then(|s| {
        let num = |t: &Option<String>| {
            let t = t.as_deref()?.trim();
            let n = if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
                i64::from_str_radix(h, 16).ok()?
            } else {
                t.parse::<i64>().ok()?
            };
            // INTEGER8 limits may be written as unsigned hex.
            Some(if n > 127 { n - 256 } else { n })
        };
        Some((num(&s.low)?, num(&s.high)?))
    });
    match limits {
        Some((lo, hi)) if hi >= 1 && !(lo <= -128 && hi >= 127) => MODE_BITS
            .iter()
            .filter(|(m, _)| (lo..=hi).contains(&i64::from(*m)))
            .fold(0, |acc, (_, b)| acc | b),
        _ => DEFAULT_SUPPORTED_MODES,
    }
}

/// Sets the default of (index, sub) if the file has the entry without one.
fn fill_default(f: &mut EdsFile, index: u16, sub: u8, text: String) {
    let entry = f
        .objects
        .iter_mut()
        .find(|o| o.index == index)
        .and_then(|o| o.subs.iter_mut().find(|s| s.sub == sub));
    if let Some(s) = entry {
        if s.default.as_deref().is_none_or(|d| d.trim().is_empty()) {
            s.default = Some(text);
        }
    }
}

/// True if 0x6060 may take `mode` on a node claiming `supported` (0 = no mode, always).
/// Manufacturer modes (negative) are refused: 0x6502 has no standard bit for them. RT-safe.
pub fn mode_allowed(supported: u32, mode: i8) -> bool {
    mode == 0
        || MODE_BITS
            .iter()
            .any(|&(m, b)| m == mode && supported & b != 0)
}

/// A node whose dictionary comes from an EDS.
#[derive(Clone, Debug)]
pub struct EdsNode {
    /// The CiA 301 core serving the file's dictionary.
    pub core: NodeCore,
    /// 0x6502 in force.
    supported: u32,
    /// The file it came from (for messages).
    label: String,
    /// The CiA 402 axis of a file with 0x6040 and 0x6041.
    axis: Option<EdsAxis>,
    /// Boot delay, late boot-up, SDO delay (µs) and the halt quirk of the profile.
    boot_delay_us: u64,
    late_boot_up_us: u64,
    sdo_delay_us: u64,
    halt_blocks_mode_change: bool,
    /// Silent (booting) until this time: then the boot-up goes out.
    silent_until: Option<u64>,
    /// The boot-up message is due at this time (late boot-up).
    boot_up_at: Option<u64>,
    /// Delayed SDO responses and when they are due.
    held: [Option<(u64, CanFrame)>; HELD_CAPACITY],
    /// Added to the time the node is given, for its quirk timers only (boot delay, late
    /// boot-up, SDO response delay): lockstep's bring-up clock ([`Self::set_quirk_offset_us`]).
    quirk_offset_us: u64,
}

impl EdsNode {
    /// Reads `path` and builds node `id`. Not RT-safe.
    pub fn from_file(id: NodeId, path: &std::path::Path) -> Result<Self, EdsNodeError> {
        let label = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|error| EdsNodeError::Io {
            path: label.clone(),
            error,
        })?;
        Self::from_bytes(id, &bytes, &label)
    }

    /// Builds node `id` from the bytes of an EDS or DCF; `label` names it in errors. Not
    /// RT-safe.
    pub fn from_bytes(id: NodeId, bytes: &[u8], label: &str) -> Result<Self, EdsNodeError> {
        let eds = |error| EdsNodeError::Eds {
            path: label.to_owned(),
            error,
        };
        let mut f = EdsFile::parse(bytes).map_err(eds)?;
        let supported = supported_modes(&f, id.get());
        let is_402 = f.object(0x6040).is_some() && f.object(0x6041).is_some();
        // Defaults the file leaves open, where the file or CiA 402 says what they are:
        // written into the file's defaults, so that a reset restores them too.
        if is_402 {
            fill_default(&mut f, 0x1000, 0, "0x00020192".into());
        }
        for (sub, v) in [
            (1, f.vendor_number),
            (2, f.product_number),
            (3, f.revision_number),
        ] {
            if let Some(v) = v {
                fill_default(&mut f, 0x1018, sub, format!("0x{v:08X}"));
            }
        }
        fill_default(&mut f, 0x6502, 0, format!("0x{supported:08X}"));
        // CiA 402: 0xFFFFFFFF switches the following-error and position-window checks off;
        // a file that states no default gets that rather than a window of 0.
        if is_402 {
            fill_default(&mut f, 0x6065, 0, "0xFFFFFFFF".into());
            fill_default(&mut f, 0x6067, 0, "0xFFFFFFFF".into());
        }
        // The mode check replaces 0x6060's limits, so that every unclaimed mode gets the
        // same abort (0x06090030) rather than "too high" for some.
        if let Some(s) = f
            .objects
            .iter_mut()
            .find(|o| o.index == 0x6060)
            .and_then(|o| o.subs.first_mut())
        {
            s.low = None;
            s.high = None;
        }
        let od = f.object_dictionary(id.get()).map_err(eds)?;
        let core = NodeCore::new(id, od).map_err(|error| EdsNodeError::CanOpen {
            path: label.to_owned(),
            error,
        })?;
        let axis = if is_402 { EdsAxis::new(&core.od) } else { None };
        Ok(Self {
            core,
            supported,
            label: label.to_owned(),
            axis,
            boot_delay_us: 0,
            late_boot_up_us: 0,
            sdo_delay_us: 0,
            halt_blocks_mode_change: false,
            silent_until: None,
            boot_up_at: None,
            held: [None; HELD_CAPACITY],
            quirk_offset_us: 0,
        })
    }

    /// Applies a quirk profile (before [`Self::boot`]); refuses one naming an object the
    /// file lacks (a required object nobody can write would keep the drive disabled for
    /// ever). Not RT-safe.
    pub fn with_quirks(mut self, q: Quirks) -> Result<Self, EdsNodeError> {
        let objects = q
            .required_before_enable
            .iter()
            .map(|r| (r.index, r.sub))
            .chain(q.switch_on_disabled_until.iter().map(|v| (v.index, v.sub)))
            .chain(q.sto.iter().map(|s| (s.index, s.sub)));
        for (index, sub) in objects {
            if self.core.od.entry(index, sub).is_err() {
                return Err(EdsNodeError::QuirkObject {
                    path: self.label.clone(),
                    index,
                    sub,
                });
            }
        }
        self.boot_delay_us = ms_to_us(q.boot_delay_ms);
        self.late_boot_up_us = ms_to_us(q.late_boot_up_ms);
        self.sdo_delay_us = ms_to_us(q.sdo_response_delay_ms);
        self.halt_blocks_mode_change = q.halt_blocks_mode_change;
        if let Some(a) = self.axis.as_mut() {
            a.set_quirks(q);
        }
        Ok(self)
    }

    /// Reads a quirk profile and applies it. Not RT-safe.
    pub fn with_quirks_file(self, path: &std::path::Path) -> Result<Self, EdsNodeError> {
        self.with_quirks(Quirks::from_file(path)?)
    }

    /// Power-on or application reset: the boot-up goes out now, or after the profile's boot
    /// delay (silent until then) or late boot-up (serving, without the boot-up). RT-safe.
    pub fn boot(&mut self, now_us: u64, out: &mut Outbox) {
        self.held = [None; HELD_CAPACITY];
        if let Some(a) = self.axis.as_mut() {
            a.on_boot();
        }
        if self.boot_delay_us > 0 {
            self.silent_until = Some(self.quirk_now(now_us).saturating_add(self.boot_delay_us));
            return;
        }
        self.core_boot(now_us, out);
    }

    /// Sets the offset of the quirk timers' clock over the time the node is given: lockstep
    /// runs the plant clock only on SYNCs, so before the first SYNC the emulator adds the
    /// monotonic time since start (frozen from the first SYNC on; docs/canopen.md, "Quirk
    /// timers in lockstep"). Only ever grows; the CiA 301 core keeps the plant time. RT-safe.
    pub fn set_quirk_offset_us(&mut self, offset_us: u64) {
        self.quirk_offset_us = self.quirk_offset_us.max(offset_us);
    }

    /// The quirk timers' time at node time `now_us`.
    fn quirk_now(&self, now_us: u64) -> u64 {
        now_us.saturating_add(self.quirk_offset_us)
    }

    /// True while a quirk timer (boot delay, late boot-up, a held SDO answer) is pending: the
    /// bus loop then wakes often enough to release it on time. RT-safe.
    pub fn quirk_timer_pending(&self) -> bool {
        self.silent_until.is_some()
            || self.boot_up_at.is_some()
            || self.held.iter().any(Option::is_some)
    }

    fn core_boot(&mut self, now_us: u64, out: &mut Outbox) {
        self.silent_until = None;
        if self.late_boot_up_us == 0 {
            self.core.boot(now_us, out);
            return;
        }
        let mut tmp = Outbox::default();
        self.core.boot(now_us, &mut tmp);
        let boot_up = 0x700 + u32::from(self.core.id().get());
        for f in tmp.iter() {
            if !(f.id() == boot_up && f.data() == [0]) {
                out.push(*f);
            }
        }
        self.boot_up_at = Some(self.quirk_now(now_us).saturating_add(self.late_boot_up_us));
    }

    /// True while the node is silent after power-on (the profile's boot delay).
    pub fn booting(&self) -> bool {
        self.silent_until.is_some()
    }

    /// Time-driven services at `now_us`: the CiA 301 core's, a due boot-up, due SDO
    /// responses. RT-safe.
    pub fn poll(&mut self, now_us: u64, out: &mut Outbox) {
        self.release(now_us, out);
        if self.silent_until.is_none() {
            self.core.poll(now_us, out);
        }
    }

    /// Sends what the quirk delays have made due by `now_us`. RT-safe.
    pub fn release(&mut self, now_us: u64, out: &mut Outbox) {
        let q = self.quirk_now(now_us);
        if self.silent_until.is_some_and(|t| q >= t) {
            self.core_boot(now_us, out);
        }
        if self.boot_up_at.is_some_and(|t| q >= t) {
            self.boot_up_at = None;
            if let Ok(f) = CanFrame::new(0x700 + u16::from(self.core.id().get()), &[0]) {
                out.push(f);
            }
        }
        // Earliest due first (the order they were queued in: one delay for all).
        while let Some(slot) = self
            .held
            .iter_mut()
            .filter(|s| s.is_some_and(|(due, _)| q >= due))
            .min_by_key(|s| s.map_or(u64::MAX, |(due, _)| due))
        {
            if let Some((_, f)) = slot.take() {
                out.push(f);
            }
        }
    }

    /// The modes this node accepts in 0x6060 (0x6502 bits). RT-safe.
    pub fn supported_modes(&self) -> u32 {
        self.supported
    }

    /// The CiA 402 axis, if the file is a drive's.
    pub fn axis(&self) -> Option<&EdsAxis> {
        self.axis.as_ref()
    }

    /// Holds the drive's STO input low or releases it (the online parameter
    /// `node.<id>.sto_low`; nothing for a file without a CiA 402 axis). RT-safe.
    pub fn set_sto_low(&mut self, low: bool) {
        if let Some(a) = self.axis.as_mut() {
            a.set_sto_low(low);
        }
    }

    /// The CiA 402 axis, mutable (to move its emulated switches before a run).
    pub fn axis_mut(&mut self) -> Option<&mut EdsAxis> {
        self.axis.as_mut()
    }

    /// One servo period of `dt` s of the CiA 402 axis (nothing for other files); a fault
    /// raised in it is sent as EMCY (error register bit 0, generic). RT-safe.
    pub fn tick(&mut self, dt: f64, out: &mut Outbox) {
        if self.booting() {
            return;
        }
        if let Some(a) = self.axis.as_mut() {
            if let Some(code) = a.tick(&mut self.core.od, dt) {
                self.core.emcy(code, 0x01, out);
            }
        }
    }

    /// The file this node was built from.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// One frame (not the SYNC). RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64, out: &mut Outbox) -> NodeEvent {
        if self.booting() {
            return NodeEvent::None;
        }
        let supported = self.supported;
        let halt_blocks = self.halt_blocks_mode_change && self.halted();
        let mut mode_written = false;
        let mut written = None;
        let mut hook = |index: u16, sub: u8, data: &[u8]| -> Result<(), SdoAbort> {
            if (index, sub) == (0x6060, 0) {
                let mode = data.first().map_or(0, |&b| b as i8);
                if !mode_allowed(supported, mode) {
                    return Err(SdoAbort::VALUE_RANGE);
                }
                if halt_blocks {
                    return Err(SdoAbort::DEVICE_STATE);
                }
                mode_written = true;
            }
            // Interpolation sub-mode: only 0 (linear) is emulated.
            if (index, sub) == (0x60C0, 0) && data.iter().any(|&b| b != 0) {
                return Err(SdoAbort::VALUE_RANGE);
            }
            // Motion profile type: 0 (linear) and 1 (sin²) are emulated; the file's own
            // limits on 0x6086 were checked before (the claim).
            if (index, sub) == (0x6086, 0) {
                let t = match data {
                    [lo, hi, ..] => i16::from_le_bytes([*lo, *hi]),
                    [lo] => i16::from(*lo as i8),
                    [] => 0,
                };
                if crate::profile_modes::RampShape::from_profile_type(i64::from(t)).is_none() {
                    return Err(SdoAbort::VALUE_RANGE);
                }
            }
            written = Some((index, sub));
            Ok(())
        };
        let mut tmp = Outbox::default();
        let ev = self.core.on_frame(f, now_us, &mut tmp, &mut hook);
        let sdo_tx = 0x580 + u32::from(self.core.id().get());
        let mut aborted = false;
        let due = self.quirk_now(now_us).saturating_add(self.sdo_delay_us);
        for r in tmp.iter() {
            if r.id() != sdo_tx {
                out.push(*r);
                continue;
            }
            aborted |= r.data().first() == Some(&0x80);
            let free = self.held.iter_mut().find(|s| s.is_none());
            match free {
                Some(slot) if self.sdo_delay_us > 0 => {
                    *slot = Some((due, *r));
                }
                _ => out.push(*r),
            }
        }
        if let (Some((index, sub)), false, Some(a)) = (written, aborted, self.axis.as_mut()) {
            a.on_written(index, sub);
        }
        match ev {
            NodeEvent::ResetApplication => {
                self.core.od.restore_defaults(0x0000..=0xFFFF);
                let _ = self.core.reload_pdos();
                self.boot(now_us, out);
            }
            _ if mode_written => self.follow_mode(),
            _ => {}
        }
        ev
    }

    /// Controlword bit 8 (halt) is set.
    fn halted(&self) -> bool {
        self.core
            .od
            .get_u16(0x6040, 0)
            .is_ok_and(|c| c & crate::profile_modes::CW_HALT != 0)
    }

    /// 0x6061 shows the mode 0x6060 selected (no transition delay is modelled yet).
    fn follow_mode(&mut self) {
        if let Ok(Value::I8(m)) = self.core.od.get_value_any(0x6060, 0) {
            let _ = self.core.od.set_value(0x6061, 0, Value::I8(m));
        }
    }

    /// A SYNC: synchronous TPDOs go out, latched RPDOs apply. RT-safe.
    pub fn on_sync(&mut self, now_us: u64, out: &mut Outbox) {
        if self.booting() {
            return;
        }
        self.core.on_sync(now_us, out);
        let halt_blocks = self.halt_blocks_mode_change && self.halted();
        // An RPDO-mapped 0x6060 is not vetted by the SDO hook: an unclaimed mode is ignored.
        let before = self.core.od.get_value_any(0x6060, 0).ok();
        if self.core.apply_latched_rpdos() {
            if let Ok(Value::I8(m)) = self.core.od.get_value_any(0x6060, 0) {
                if mode_allowed(self.supported, m) && !(halt_blocks && Some(Value::I8(m)) != before)
                {
                    self.follow_mode();
                } else if let Some(v) = before {
                    let _ = self.core.od.set_value(0x6060, 0, v);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
