//! The CiA 301 side every emulated node shares: object dictionary, NMT slave, SDO server,
//! heartbeat producer, TPDO triggers and the synchronous RPDO latch. Sans-I/O.

use rig_can::{CanFrame, Outbox};
use rig_canopen::emcy::Emcy;
use rig_canopen::heartbeat::HeartbeatProducer;
use rig_canopen::nmt::{NmtAction, NmtSlave, NmtState};
use rig_canopen::od::ObjectDictionary;
use rig_canopen::pdo::{PdoComm, PdoKind, PdoMapping, RpdoLatch, RpdoPayload, TpdoTrigger};
use rig_canopen::sdo::SdoServer;
use rig_canopen::{classify, CanOpenError, CobFunction, NodeId, SdoAbort};

/// Counters of one node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NodeStats {
    pub sdo_requests: u64,
    pub sdo_aborts_sent: u64,
    pub rpdos: u64,
    pub rpdo_length_errors: u64,
    pub tpdos: u64,
    pub emcys: u64,
    pub nmt_commands: u64,
    pub boots: u64,
}

#[derive(Clone, Copy)]
struct TpdoSlot {
    comm: PdoComm,
    mapping: PdoMapping,
    trigger: TpdoTrigger,
}

#[derive(Clone, Copy)]
struct RpdoSlot {
    comm: PdoComm,
    mapping: PdoMapping,
}

/// What a received frame did to the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeEvent {
    /// Nothing the application must react to.
    None,
    /// The NMT state changed.
    NmtChanged(NmtState),
    /// NMT reset application (re-initialise application objects, then boot).
    ResetApplication,
    /// An event-driven RPDO was written into the OD now (slot 0..4).
    RpdoApplied(usize),
    /// An SDO download changed the OD (the application may re-read objects).
    SdoWrite,
}

/// CiA 301 node core.
pub struct NodeCore {
    id: NodeId,
    pub od: ObjectDictionary,
    nmt: NmtSlave,
    sdo: SdoServer,
    heartbeat: HeartbeatProducer,
    tpdos: [Option<TpdoSlot>; 4],
    rpdos: [Option<RpdoSlot>; 4],
    latch: RpdoLatch<4>,
    pub stats: NodeStats,
}

impl NodeCore {
    /// A node around a fully built object dictionary (it must hold the communication and PDO
    /// objects).
    pub fn new(id: NodeId, od: ObjectDictionary) -> Result<Self, CanOpenError> {
        let hb = od.get_u16(0x1017, 0).unwrap_or(0);
        let mut n = Self {
            id,
            od,
            nmt: NmtSlave::new(id),
            sdo: SdoServer::new(id),
            heartbeat: HeartbeatProducer::new(id, hb),
            tpdos: [None; 4],
            rpdos: [None; 4],
            latch: RpdoLatch::new([255; 4]),
            stats: NodeStats::default(),
        };
        n.reload_pdos()?;
        Ok(n)
    }

    /// The node id.
    pub fn id(&self) -> NodeId {
        self.id
    }
    /// The NMT state.
    pub fn nmt_state(&self) -> NmtState {
        self.nmt.state()
    }

    /// Re-reads PDO communication and mapping objects (after SDO changes). RT-safe.
    pub fn reload_pdos(&mut self) -> Result<(), CanOpenError> {
        for i in 0..4u16 {
            let num = i as u8 + 1;
            let t_comm = PdoKind::Tpdo.comm_index(num)?;
            self.tpdos[usize::from(i)] = if self.od.contains_object(t_comm) {
                let comm = PdoComm::from_od(&self.od, t_comm)?;
                let mapping = PdoMapping::from_od(&self.od, PdoKind::Tpdo.mapping_index(num)?)?;
                Some(TpdoSlot {
                    comm,
                    mapping,
                    trigger: TpdoTrigger::from_comm(&comm),
                })
            } else {
                None
            };
            let r_comm = PdoKind::Rpdo.comm_index(num)?;
            self.rpdos[usize::from(i)] = if self.od.contains_object(r_comm) {
                let comm = PdoComm::from_od(&self.od, r_comm)?;
                let mapping = PdoMapping::from_od(&self.od, PdoKind::Rpdo.mapping_index(num)?)?;
                self.latch
                    .set_transmission_type(usize::from(i), comm.transmission_type)?;
                Some(RpdoSlot { comm, mapping })
            } else {
                None
            };
        }
        Ok(())
    }

    /// Boots (after power-on or an NMT reset): sends the boot-up message. RT-safe.
    pub fn boot(&mut self, now_us: u64, out: &mut Outbox) {
        out.push(self.nmt.boot());
        self.heartbeat.restart();
        let _ = self.heartbeat.poll(now_us, self.nmt.state());
        self.latch.clear();
        for t in self.tpdos.iter_mut().flatten() {
            t.trigger.reset();
        }
        self.sdo.reset();
        self.stats.boots += 1;
    }

    /// Sends an EMCY (allowed in pre-operational and operational). RT-safe.
    pub fn emcy(&mut self, code: u16, register: u8, out: &mut Outbox) {
        let _ = self.od.set_u8(0x1001, 0, register);
        if matches!(
            self.nmt.state(),
            NmtState::PreOperational | NmtState::Operational
        ) {
            out.push(Emcy::new(code, register).encode(self.id));
            self.stats.emcys += 1;
        }
    }

    /// Handles one frame addressed to anyone. `hook` may veto SDO writes. RT-safe if `hook` is.
    pub fn on_frame<H>(
        &mut self,
        f: &CanFrame,
        now_us: u64,
        out: &mut Outbox,
        hook: &mut H,
    ) -> NodeEvent
    where
        H: FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort>,
    {
        if f.is_error() || f.is_extended() || f.is_remote() || f.is_fd() {
            return NodeEvent::None;
        }
        let Some(func) = classify(f.id() as u16) else {
            return NodeEvent::None;
        };
        match func {
            CobFunction::Nmt => match self.nmt.on_frame(f) {
                Some(action) => {
                    self.stats.nmt_commands += 1;
                    match action {
                        NmtAction::None => NodeEvent::None,
                        NmtAction::StateChanged(s) => {
                            if s == NmtState::Operational {
                                for t in self.tpdos.iter_mut().flatten() {
                                    t.trigger.reset();
                                }
                            }
                            NodeEvent::NmtChanged(s)
                        }
                        NmtAction::ResetApplication => NodeEvent::ResetApplication,
                        NmtAction::ResetCommunication => {
                            self.restore_communication_defaults();
                            let _ = self.reload_pdos();
                            let hb = self.od.get_u16(0x1017, 0).unwrap_or(0);
                            self.heartbeat.set_period_ms(hb);
                            self.boot(now_us, out);
                            NodeEvent::NmtChanged(NmtState::PreOperational)
                        }
                    }
                }
                None => NodeEvent::None,
            },
            CobFunction::SdoRx(node) if node == self.id.get() => {
                if !self.nmt.sdo_allowed() {
                    return NodeEvent::None;
                }
                self.stats.sdo_requests += 1;
                if let Some(abort) = self.refuse_valid_pdo_cob_change(f) {
                    out.push(abort);
                    self.stats.sdo_aborts_sent += 1;
                    return NodeEvent::None;
                }
                let had_changes = self.od.has_changes();
                if let Some(reply) = self.sdo.handle(&mut self.od, f, now_us, hook) {
                    if reply.data().first().is_some_and(|b| b >> 5 == 4) {
                        self.stats.sdo_aborts_sent += 1;
                    }
                    out.push(reply);
                }
                if !had_changes && self.od.has_changes() {
                    self.after_sdo_write();
                    NodeEvent::SdoWrite
                } else {
                    NodeEvent::None
                }
            }
            CobFunction::Rpdo(num, node) if node == self.id.get() => {
                self.on_rpdo(usize::from(num.saturating_sub(1)), f, out)
            }
            _ => NodeEvent::None,
        }
    }

    /// CiA 301: the COB-ID of a PDO may only change while the PDO is invalid (bit 31 set);
    /// an expedited download that changes the CAN id of a valid PDO gets abort 0x06090030.
    fn refuse_valid_pdo_cob_change(&self, f: &CanFrame) -> Option<CanFrame> {
        let d = f.data();
        if d.len() != 8 || d[0] >> 5 != 1 || d[0] & 0x02 == 0 {
            return None;
        }
        let index = u16::from_le_bytes([d[1], d[2]]);
        let sub = d[3];
        let is_comm = (0x1400..=0x15FF).contains(&index) || (0x1800..=0x19FF).contains(&index);
        if !is_comm || sub != 1 {
            return None;
        }
        let current = self.od.get_u32(index, 1).ok()?;
        let new = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
        let both_valid = current & 0x8000_0000 == 0 && new & 0x8000_0000 == 0;
        if both_valid && (current & 0x7FF) != (new & 0x7FF) {
            let mut reply = [0x80, d[1], d[2], d[3], 0, 0, 0, 0];
            reply[4..8].copy_from_slice(&SdoAbort::VALUE_RANGE.code().to_le_bytes());
            return CanFrame::new(0x580 + u16::from(self.id.get()), &reply).ok();
        }
        None
    }

    /// NMT reset communication: the communication area (0x1000..0x1FFF) returns to its
    /// power-on values. Allocates a small list (rare, off the hot path).
    fn restore_communication_defaults(&mut self) {
        let defaults: Vec<(u16, u8, [u8; 8], usize)> = self
            .od
            .entries()
            .filter(|e| (0x1000..=0x1FFF).contains(&e.index) && e.default.len() <= 8)
            .map(|e| {
                let mut b = [0u8; 8];
                b[..e.default.len()].copy_from_slice(e.default);
                (e.index, e.sub, b, e.default.len())
            })
            .collect();
        for (index, sub, bytes, len) in defaults {
            let _ = self.od.set_bytes(index, sub, &bytes[..len]);
        }
        while self.od.take_next_changed().is_some() {}
    }

    fn after_sdo_write(&mut self) {
        if self.od.take_changed(0x1017, 0) {
            let ms = self.od.get_u16(0x1017, 0).unwrap_or(0);
            self.heartbeat.set_period_ms(ms);
        }
        let mut pdo_changed = false;
        while let Some((index, _)) = self.od.take_next_changed() {
            if (0x1400..=0x1BFF).contains(&index) {
                pdo_changed = true;
            }
        }
        if pdo_changed {
            // A broken mapping written by SDO leaves that PDO unusable, as on a real drive.
            let _ = self.reload_pdos();
        }
    }

    fn on_rpdo(&mut self, slot: usize, f: &CanFrame, out: &mut Outbox) -> NodeEvent {
        if !self.nmt.pdo_allowed() {
            return NodeEvent::None;
        }
        let Some(r) = self.rpdos.get(slot).copied().flatten() else {
            return NodeEvent::None;
        };
        if !r.comm.is_valid() || r.comm.can_id() != f.id() as u16 {
            return NodeEvent::None;
        }
        self.stats.rpdos += 1;
        if f.len() != r.mapping.byte_len() {
            self.stats.rpdo_length_errors += 1;
            let code = if f.len() < r.mapping.byte_len() {
                0x8210
            } else {
                0x8220
            };
            self.emcy(code, 0x10, out);
            return NodeEvent::None;
        }
        match self.latch.on_rpdo(slot, f.data()) {
            Ok(Some(now)) => {
                if r.mapping.unpack(&mut self.od, now.as_slice()).is_ok() {
                    NodeEvent::RpdoApplied(slot)
                } else {
                    NodeEvent::None
                }
            }
            Ok(None) => NodeEvent::None,
            Err(_) => NodeEvent::None,
        }
    }

    /// At SYNC: writes the latched synchronous RPDOs into the OD. Returns true if any was
    /// applied. RT-safe.
    pub fn apply_latched_rpdos(&mut self) -> bool {
        let latched: [Option<RpdoPayload>; 4] = self.latch.on_sync();
        let mut any = false;
        for (slot, p) in latched.iter().enumerate() {
            if let (Some(p), Some(r)) = (p, self.rpdos[slot]) {
                if r.mapping.unpack(&mut self.od, p.as_slice()).is_ok() {
                    any = true;
                }
            }
        }
        any
    }

    /// At SYNC: sends the synchronous TPDOs due now (Operational only). RT-safe.
    pub fn send_sync_tpdos(&mut self, out: &mut Outbox) {
        if !self.nmt.pdo_allowed() {
            return;
        }
        for t in self.tpdos.iter_mut().flatten() {
            if !t.comm.is_valid() || !t.trigger.on_sync() {
                continue;
            }
            let mut buf = [0u8; 8];
            if let Ok(len) = t.mapping.pack(&self.od, &mut buf) {
                if let Ok(f) = CanFrame::new(t.comm.can_id(), &buf[..len]) {
                    out.push(f);
                    self.stats.tpdos += 1;
                }
            }
        }
    }

    /// Time-driven services (heartbeat, SDO timeout). RT-safe.
    pub fn poll(&mut self, now_us: u64, out: &mut Outbox) {
        if let Some(f) = self.heartbeat.poll(now_us, self.nmt.state()) {
            out.push(f);
        }
        if let Some(f) = self.sdo.poll(now_us) {
            out.push(f);
        }
    }
}
