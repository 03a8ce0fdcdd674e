//! The CiA 301 side every emulated node shares: object dictionary, NMT slave, SDO server,
//! heartbeat producer and consumer, SYNC and RPDO deadline supervision, EMCY bookkeeping
//! (0x1001, 0x1003), synchronous and event-driven TPDOs and the synchronous RPDO latch.
//! Sans-I/O.
//!
//! Every public method is RT-safe (no allocation, no locks) unless its doc says otherwise; the
//! SDO write rules of the communication area are those of [`rig_canopen::rules`], enforced by
//! the dictionary for every download (expedited or segmented) before the application's hook.

use rig_can::{CanFrame, Outbox};
use rig_canopen::emcy::{self, register, Emcy};
use rig_canopen::heartbeat::{HeartbeatConsumer, HeartbeatProducer, CONSUMER_CAPACITY};
use rig_canopen::nmt::{NmtAction, NmtCommand, NmtSlave, NmtState};
use rig_canopen::objects::{
    COB_ID_SYNC, COMMUNICATION_CYCLE_PERIOD, CONSUMER_HEARTBEAT, ERROR_BEHAVIOUR, ERROR_FIELD,
    ERROR_FIELD_DEPTH, ERROR_REGISTER, PRODUCER_HEARTBEAT,
};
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
    /// Communication losses detected (heartbeat consumer, SYNC, RPDO deadline).
    pub comm_losses: u64,
    /// Events that did not fit the event queue (the caller did not poll for a long time).
    pub events_dropped: u64,
}

/// A communication loss the node detected (CiA 301 supervision).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CommLoss {
    /// No heartbeat from `producer` within its 0x1016 consumer time (EMCY 0x8130).
    Heartbeat { producer: u8 },
    /// No SYNC for more than 1.5 x 0x1006 (EMCY 0x8100, manufacturer byte 0x18).
    Sync,
    /// RPDO number `rpdo` (1..=4, object 0x1400 + rpdo - 1) missed its event-timer deadline
    /// (EMCY 0x8250).
    RpdoTimeout { rpdo: u8 },
}

/// What a received frame or a poll did to the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeEvent {
    /// Nothing the application must react to.
    None,
    /// The NMT state changed (NMT command).
    NmtChanged(NmtState),
    /// NMT reset application (re-initialise application objects, then boot).
    ResetApplication,
    /// An event-driven RPDO was written into the OD now (slot 0..4).
    RpdoApplied(usize),
    /// An SDO download to (index, sub) completed (the value is in the OD). The changed flags
    /// of application objects (outside 0x1000..=0x1FFF) stay set for the application; the
    /// communication area's flags are consumed by the node.
    SdoWrite { index: u16, sub: u8 },
    /// A communication loss was detected; the EMCY is sent, 0x1001 bit 4 set, 0x1003 holds
    /// the code. `nmt` is the new NMT state when the 0x1029 reaction changed it (treat it as
    /// [`NodeEvent::NmtChanged`]).
    CommunicationLost {
        loss: CommLoss,
        nmt: Option<NmtState>,
    },
}

/// Condition bits of [`NodeCore::comm_errors`].
const COND_HEARTBEAT: u8 = 0x01;
const COND_SYNC: u8 = 0x02;
const fn cond_rpdo(slot: usize) -> u8 {
    0x04 << slot
}

#[derive(Clone, Copy)]
struct TpdoSlot {
    comm: PdoComm,
    mapping: PdoMapping,
    trigger: TpdoTrigger,
    /// The payload last sent (for change detection of types 0, 254, 255).
    last: [u8; 8],
    last_len: usize,
    sent: bool,
}

impl TpdoSlot {
    fn new(comm: PdoComm, mapping: PdoMapping) -> Self {
        TpdoSlot {
            comm,
            mapping,
            trigger: TpdoTrigger::from_comm(&comm),
            last: [0; 8],
            last_len: 0,
            sent: false,
        }
    }
    fn restart(&mut self) {
        self.trigger.reset();
        self.sent = false;
    }
    fn changed(&self, buf: &[u8]) -> bool {
        !self.sent || self.last.get(..self.last_len) != Some(buf)
    }
}

#[derive(Clone, Copy)]
struct RpdoSlot {
    comm: PdoComm,
    mapping: PdoMapping,
    /// Time of the last correct RPDO in Operational (deadline monitoring runs once set).
    last_rx_us: Option<u64>,
    timed_out: bool,
}

const EVENT_QUEUE: usize = 16;

/// Latched events returned one per [`NodeCore::poll`]. Fixed capacity.
struct Events {
    buf: [NodeEvent; EVENT_QUEUE],
    head: usize,
    len: usize,
}

impl Events {
    const fn new() -> Self {
        Events {
            buf: [NodeEvent::None; EVENT_QUEUE],
            head: 0,
            len: 0,
        }
    }
    fn push(&mut self, e: NodeEvent) -> bool {
        if self.len >= EVENT_QUEUE {
            return false;
        }
        if let Some(slot) = self.buf.get_mut((self.head + self.len) % EVENT_QUEUE) {
            *slot = e;
        }
        self.len += 1;
        true
    }
    fn pop(&mut self) -> Option<NodeEvent> {
        if self.len == 0 {
            return None;
        }
        let e = self.buf.get(self.head).copied();
        self.head = (self.head + 1) % EVENT_QUEUE;
        self.len -= 1;
        e
    }
    fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }
}

/// (producer, consumer time ms) of a 0x1016 entry, `None` when unused.
fn consumer_entry(v: u32) -> Option<(NodeId, u16)> {
    let ms = (v & 0xFFFF) as u16;
    if ms == 0 {
        return None;
    }
    NodeId::new(((v >> 16) & 0xFF) as u8).ok().map(|n| (n, ms))
}

/// CiA 301 node core.
pub struct NodeCore {
    id: NodeId,
    pub od: ObjectDictionary,
    nmt: NmtSlave,
    sdo: SdoServer,
    heartbeat: HeartbeatProducer,
    consumer: HeartbeatConsumer,
    /// The 0x1016 entries the consumer is configured with.
    consumer_cfg: [u32; CONSUMER_CAPACITY],
    tpdos: [Option<TpdoSlot>; 4],
    rpdos: [Option<RpdoSlot>; 4],
    latch: RpdoLatch<4>,
    /// Time of the last SYNC received in Pre-operational or Operational.
    last_sync_us: Option<u64>,
    sync_timed_out: bool,
    /// Active communication-loss conditions (`COND_*`).
    comm_errors: u8,
    last_emcy: u16,
    events: Events,
    pub stats: NodeStats,
}

impl NodeCore {
    /// A node around a fully built object dictionary (it must hold the communication and PDO
    /// objects). Not RT-safe (allocates the SDO buffer).
    pub fn new(id: NodeId, od: ObjectDictionary) -> Result<Self, CanOpenError> {
        let hb = od.get_u16(PRODUCER_HEARTBEAT, 0).unwrap_or(0);
        let mut n = Self {
            id,
            od,
            nmt: NmtSlave::new(id),
            sdo: SdoServer::new(id),
            heartbeat: HeartbeatProducer::new(id, hb),
            consumer: HeartbeatConsumer::new(),
            consumer_cfg: [0; CONSUMER_CAPACITY],
            tpdos: [None; 4],
            rpdos: [None; 4],
            latch: RpdoLatch::new([255; 4]),
            last_sync_us: None,
            sync_timed_out: false,
            comm_errors: 0,
            last_emcy: 0,
            events: Events::new(),
            stats: NodeStats::default(),
        };
        n.reload_pdos()?;
        n.reload_consumers();
        Ok(n)
    }

    /// The node id. RT-safe.
    pub fn id(&self) -> NodeId {
        self.id
    }
    /// The NMT state. RT-safe.
    pub fn nmt_state(&self) -> NmtState {
        self.nmt.state()
    }
    /// The error register 0x1001. RT-safe.
    pub fn error_register(&self) -> u8 {
        self.od.get_u8(ERROR_REGISTER, 0).unwrap_or(0)
    }
    /// The last non-zero EMCY code this node raised; 0 before any and after an error reset
    /// that left 0x1001 at 0. RT-safe.
    pub fn last_emcy(&self) -> u16 {
        self.last_emcy
    }
    /// True while a communication loss (heartbeat, SYNC or RPDO deadline) is active. RT-safe.
    pub fn has_communication_error(&self) -> bool {
        self.comm_errors != 0
    }
    /// The SYNC COB-ID (0x1005 bits 0..10; 0x080 if the object is missing). RT-safe.
    pub fn sync_cob_id(&self) -> u16 {
        (self.od.get_u32(COB_ID_SYNC, 0).unwrap_or(0x80) & 0x7FF) as u16
    }
    /// True when `f` is a classic data frame with the SYNC COB-ID of 0x1005 (its payload is
    /// not checked: decode it with [`rig_canopen::sync::decode_sync_with_cob`] and
    /// [`NodeCore::sync_cob_id`]). RT-safe.
    pub fn is_sync(&self, f: &CanFrame) -> bool {
        !f.is_error()
            && !f.is_extended()
            && !f.is_remote()
            && !f.is_fd()
            && f.id() == u32::from(self.sync_cob_id())
    }

    /// Re-reads all PDO communication and mapping objects (after an application change of the
    /// OD). A broken PDO is left out and reported. RT-safe.
    pub fn reload_pdos(&mut self) -> Result<(), CanOpenError> {
        let mut result = Ok(());
        for slot in 0..4 {
            if let Err(e) = self.reload_tpdo(slot) {
                result = Err(e);
            }
            if let Err(e) = self.reload_rpdo(slot) {
                result = Err(e);
            }
        }
        result
    }

    fn reload_tpdo(&mut self, slot: usize) -> Result<(), CanOpenError> {
        let num = slot as u8 + 1;
        let comm_index = PdoKind::Tpdo.comm_index(num)?;
        let Some(t) = self.tpdos.get_mut(slot) else {
            return Err(CanOpenError::InvalidPdoNumber(num));
        };
        *t = None;
        if !self.od.contains_object(comm_index) {
            return Ok(());
        }
        let comm = PdoComm::from_od(&self.od, comm_index)?;
        let mapping = PdoMapping::from_od(&self.od, PdoKind::Tpdo.mapping_index(num)?)?;
        *t = Some(TpdoSlot::new(comm, mapping));
        Ok(())
    }

    fn reload_rpdo(&mut self, slot: usize) -> Result<(), CanOpenError> {
        let num = slot as u8 + 1;
        let comm_index = PdoKind::Rpdo.comm_index(num)?;
        let Some(r) = self.rpdos.get_mut(slot) else {
            return Err(CanOpenError::InvalidPdoNumber(num));
        };
        *r = None;
        // Until it is valid again, nothing is received; a latched payload is dropped.
        self.latch.set_transmission_type(slot, 255)?;
        if !self.od.contains_object(comm_index) {
            return Ok(());
        }
        let comm = PdoComm::from_od(&self.od, comm_index)?;
        let mapping = PdoMapping::from_od(&self.od, PdoKind::Rpdo.mapping_index(num)?)?;
        self.latch
            .set_transmission_type(slot, comm.transmission_type)?;
        *r = Some(RpdoSlot {
            comm,
            mapping,
            last_rx_us: None,
            timed_out: false,
        });
        Ok(())
    }

    /// Reconfigures the heartbeat consumer from every 0x1016 entry (supervision of each
    /// producer restarts with its next heartbeat).
    fn reload_consumers(&mut self) {
        self.consumer = HeartbeatConsumer::new();
        self.consumer_cfg = [0; CONSUMER_CAPACITY];
        let n = self.od.get_u8(CONSUMER_HEARTBEAT, 0).unwrap_or(0);
        for sub in 1..=n.min(CONSUMER_CAPACITY as u8) {
            self.reload_consumer(sub);
        }
    }

    /// Reconfigures the consumer entry 0x1016:`sub` (1-based).
    fn reload_consumer(&mut self, sub: u8) {
        let Some(cfg) = self.consumer_cfg.get_mut(usize::from(sub).wrapping_sub(1)) else {
            return;
        };
        let new = self.od.get_u32(CONSUMER_HEARTBEAT, sub).unwrap_or(0);
        if let Some((node, _)) = consumer_entry(*cfg) {
            self.consumer.remove(node);
        }
        *cfg = new;
        if let Some((node, ms)) = consumer_entry(new) {
            // At most CONSUMER_CAPACITY entries and no duplicates (0x1016 rules): fits.
            let _ = self.consumer.add(node, ms);
        }
    }

    /// Consumer time of `producer` in 0x1016, if monitored.
    fn consumer_time_of(&self, producer: u8) -> Option<(NodeId, u16)> {
        self.consumer_cfg
            .iter()
            .filter_map(|v| consumer_entry(*v))
            .find(|(n, _)| n.get() == producer)
    }

    fn all_producers_alive(&self) -> bool {
        self.consumer_cfg
            .iter()
            .filter_map(|v| consumer_entry(*v))
            .all(|(n, _)| self.consumer.is_alive(n.get()))
    }

    /// Forgets what supervision has seen (heartbeats, SYNC, RPDOs): each restarts with its
    /// next message.
    fn restart_supervision(&mut self) {
        for cfg in self.consumer_cfg {
            if let Some((node, ms)) = consumer_entry(cfg) {
                let _ = self.consumer.add(node, ms);
            }
        }
        self.last_sync_us = None;
        self.sync_timed_out = false;
        for r in self.rpdos.iter_mut().flatten() {
            r.last_rx_us = None;
            r.timed_out = false;
        }
    }

    /// Boots (after power-on or an NMT reset): re-reads the communication objects (the OD may
    /// have been replaced), forgets errors, latched events and supervision state, and sends
    /// the boot-up message. RT-safe.
    pub fn boot(&mut self, now_us: u64, out: &mut Outbox) {
        out.push(self.nmt.boot());
        let hb = self.od.get_u16(PRODUCER_HEARTBEAT, 0).unwrap_or(0);
        self.heartbeat.set_period_ms(hb);
        let _ = self.heartbeat.poll(now_us, self.nmt.state());
        self.latch.clear();
        for t in self.tpdos.iter_mut().flatten() {
            t.restart();
        }
        self.reload_consumers();
        self.restart_supervision();
        self.comm_errors = 0;
        self.last_emcy = 0;
        self.events.clear();
        self.sdo.reset();
        self.stats.boots += 1;
    }

    /// Sends an EMCY without manufacturer data: see [`NodeCore::emcy_with`]. RT-safe.
    pub fn emcy(&mut self, code: u16, register_bits: u8, out: &mut Outbox) {
        self.emcy_with(code, register_bits, [0; 5], out);
    }

    /// Raises an error (`code` != 0) or resets errors (`code` == 0x0000) and sends the EMCY
    /// (in Pre-operational and Operational only; the bookkeeping happens in any state).
    ///
    /// An error pushes `code` (with `manufacturer[0]` in bits 24..31, as CANopenNode) into
    /// 0x1003 (depth 8, newest at sub 1, the count saturates), ORs `register_bits` and bit 0
    /// (generic) into 0x1001 and becomes [`NodeCore::last_emcy`]. An error reset sets 0x1001
    /// to `register_bits`, keeping bit 4 while a communication loss is still active (bit 0
    /// whenever anything remains); [`NodeCore::last_emcy`] becomes 0 if 0x1001 does. RT-safe.
    pub fn emcy_with(
        &mut self,
        code: u16,
        register_bits: u8,
        manufacturer: [u8; 5],
        out: &mut Outbox,
    ) {
        let reg = if code == emcy::NO_ERROR {
            let mut reg = register_bits;
            if self.comm_errors != 0 {
                reg |= register::COMMUNICATION;
            }
            if reg != 0 {
                reg |= register::GENERIC;
            } else {
                self.last_emcy = 0;
            }
            reg
        } else {
            self.push_error_history(u32::from(code) | u32::from(manufacturer[0]) << 24);
            self.last_emcy = code;
            self.error_register() | register_bits | register::GENERIC
        };
        let _ = self.od.set_u8(ERROR_REGISTER, 0, reg);
        self.send_emcy(
            Emcy {
                code,
                register: reg,
                manufacturer,
            },
            out,
        );
    }

    fn send_emcy(&mut self, e: Emcy, out: &mut Outbox) {
        if self.nmt.state().emcy_allowed() {
            out.push(e.encode(self.id));
            self.stats.emcys += 1;
        }
    }

    /// 0x1003: newest at sub 1, older ones shift down, the oldest falls off at depth 8.
    fn push_error_history(&mut self, entry: u32) {
        let n = self
            .od
            .get_u8(ERROR_FIELD, 0)
            .unwrap_or(0)
            .min(ERROR_FIELD_DEPTH);
        let top = (n + 1).min(ERROR_FIELD_DEPTH);
        for sub in (2..=top).rev() {
            let older = self.od.get_u32(ERROR_FIELD, sub - 1).unwrap_or(0);
            let _ = self.od.set_u32(ERROR_FIELD, sub, older);
        }
        let _ = self.od.set_u32(ERROR_FIELD, 1, entry);
        let _ = self.od.set_u8(ERROR_FIELD, 0, top);
    }

    fn clear_error_history(&mut self) {
        for sub in 1..=ERROR_FIELD_DEPTH {
            let _ = self.od.set_u32(ERROR_FIELD, sub, 0);
        }
        let _ = self.od.set_u8(ERROR_FIELD, 0, 0);
    }

    /// Clears every active communication-loss condition: 0x1001 bit 4 (and bit 0 if nothing
    /// else remains) and, if any was active, sends the error-reset EMCY 0x0000 with the
    /// remaining register. Supervision re-arms for each producer when it is heard again (the
    /// node does this itself per condition, as CANopenNode: a heartbeat from every monitored
    /// producer, the next SYNC, the next RPDO). RT-safe.
    pub fn clear_communication_error(&mut self, out: &mut Outbox) {
        self.clear_conditions(0xFF, out);
    }

    fn clear_conditions(&mut self, bits: u8, out: &mut Outbox) {
        if self.comm_errors & bits == 0 {
            return;
        }
        self.comm_errors &= !bits;
        if self.comm_errors != 0 {
            return;
        }
        let mut reg = self.error_register() & !register::COMMUNICATION;
        if reg & !register::GENERIC == 0 {
            reg = 0;
            self.last_emcy = 0;
        }
        let _ = self.od.set_u8(ERROR_REGISTER, 0, reg);
        self.send_emcy(Emcy::new(emcy::NO_ERROR, reg), out);
    }

    /// A supervision timeout: EMCY, 0x1001 bit 4, 0x1003, the 0x1029 reaction, and the event.
    fn raise_loss(&mut self, loss: CommLoss, cond: u8, out: &mut Outbox, info: u32) {
        let (code, tag) = match loss {
            CommLoss::Heartbeat { .. } => (
                emcy::HEARTBEAT_ERROR,
                emcy::manufacturer::HEARTBEAT_CONSUMER,
            ),
            CommLoss::Sync => (emcy::COMMUNICATION, emcy::manufacturer::SYNC_TIMEOUT),
            CommLoss::RpdoTimeout { .. } => (emcy::RPDO_TIMEOUT, emcy::manufacturer::RPDO_TIMEOUT),
        };
        let i = info.to_le_bytes();
        self.comm_errors |= cond;
        self.emcy_with(
            code,
            register::COMMUNICATION,
            [tag, i[0], i[1], i[2], i[3]],
            out,
        );
        let nmt = self.error_reaction();
        self.stats.comm_losses += 1;
        if !self.events.push(NodeEvent::CommunicationLost { loss, nmt }) {
            self.stats.events_dropped += 1;
        }
    }

    /// 0x1029 sub 1: 0 = Pre-operational if Operational, 1 = no change, 2 = Stopped (other
    /// values: no change).
    fn error_reaction(&mut self) -> Option<NmtState> {
        let cmd = match self.od.get_u8(ERROR_BEHAVIOUR, 1).unwrap_or(0) {
            0 if self.nmt.state() == NmtState::Operational => NmtCommand::EnterPreOperational,
            2 => NmtCommand::Stop,
            _ => return None,
        };
        match self.nmt.on_command(cmd) {
            NmtAction::StateChanged(s) => {
                self.on_state_changed(s);
                Some(s)
            }
            _ => None,
        }
    }

    /// Side effects of entering `s`.
    fn on_state_changed(&mut self, s: NmtState) {
        match s {
            NmtState::Operational => {
                for t in self.tpdos.iter_mut().flatten() {
                    t.restart();
                }
            }
            NmtState::PreOperational => {
                self.latch.clear();
                for r in self.rpdos.iter_mut().flatten() {
                    r.last_rx_us = None;
                }
            }
            NmtState::Stopped | NmtState::Initialising => {
                self.latch.clear();
                self.restart_supervision();
            }
        }
    }

    /// Handles one frame addressed to anyone (not the SYNC: see [`NodeCore::is_sync`] and
    /// [`NodeCore::on_sync`]). `hook` may veto SDO writes after the CiA 301 rules passed.
    /// RT-safe if `hook` is.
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
        if f.is_error() || f.is_extended() || f.is_remote() || f.is_fd() || self.is_sync(f) {
            return NodeEvent::None;
        }
        if let Some(slot) = self.rpdo_slot_of(f.id()) {
            return self.on_rpdo(slot, f, now_us, out);
        }
        let Some(func) = u16::try_from(f.id()).ok().and_then(classify) else {
            return NodeEvent::None;
        };
        match func {
            CobFunction::Nmt => match self.nmt.on_frame(f) {
                Some(action) => {
                    self.stats.nmt_commands += 1;
                    match action {
                        NmtAction::None => NodeEvent::None,
                        NmtAction::StateChanged(s) => {
                            self.on_state_changed(s);
                            NodeEvent::NmtChanged(s)
                        }
                        NmtAction::ResetApplication => NodeEvent::ResetApplication,
                        NmtAction::ResetCommunication => {
                            self.restore_communication_defaults();
                            let _ = self.reload_pdos();
                            self.boot(now_us, out);
                            NodeEvent::NmtChanged(NmtState::PreOperational)
                        }
                    }
                }
                None => NodeEvent::None,
            },
            CobFunction::SdoRx(node) if node == self.id.get() => self.on_sdo(f, now_us, out, hook),
            CobFunction::Heartbeat(node) if node != self.id.get() => {
                self.on_heartbeat(f, now_us, out);
                NodeEvent::None
            }
            _ => NodeEvent::None,
        }
    }

    fn on_sdo<H>(&mut self, f: &CanFrame, now_us: u64, out: &mut Outbox, hook: &mut H) -> NodeEvent
    where
        H: FnMut(u16, u8, &[u8]) -> Result<(), SdoAbort>,
    {
        if !self.nmt.sdo_allowed() {
            return NodeEvent::None;
        }
        self.stats.sdo_requests += 1;
        if let Some(reply) = self.sdo.handle(&mut self.od, f, now_us, hook) {
            if reply.data().first().is_some_and(|b| b >> 5 == 4) {
                self.stats.sdo_aborts_sent += 1;
            }
            out.push(reply);
        }
        match self.sdo.take_completed_download() {
            Some((index, sub)) => {
                if (0x1000..=0x1FFF).contains(&index) {
                    self.od.take_changed(index, sub);
                    self.after_comm_write(index, sub);
                }
                NodeEvent::SdoWrite { index, sub }
            }
            None => NodeEvent::None,
        }
    }

    /// Applies an SDO write of the communication area.
    fn after_comm_write(&mut self, index: u16, sub: u8) {
        match index {
            ERROR_FIELD if sub == 0 => self.clear_error_history(),
            PRODUCER_HEARTBEAT => {
                let ms = self.od.get_u16(PRODUCER_HEARTBEAT, 0).unwrap_or(0);
                self.heartbeat.set_period_ms(ms);
            }
            CONSUMER_HEARTBEAT if sub >= 1 => self.reload_consumer(sub),
            0x1400..=0x1403 | 0x1600..=0x1603 => {
                // A mapping the rules let through always loads; if not, the PDO stays off.
                let _ = self.reload_rpdo(usize::from(index & 0x3));
            }
            0x1800..=0x1803 | 0x1A00..=0x1A03 => {
                let _ = self.reload_tpdo(usize::from(index & 0x3));
            }
            // 0x1005, 0x1006, 0x1029 are read where they are used.
            _ => {}
        }
    }

    fn on_heartbeat(&mut self, f: &CanFrame, now_us: u64, out: &mut Outbox) {
        if !matches!(
            self.nmt.state(),
            NmtState::PreOperational | NmtState::Operational
        ) {
            return;
        }
        match self.consumer.on_frame(f, now_us) {
            Some((producer, NmtState::Initialising)) => {
                // A boot-up is no heartbeat: supervision restarts with the next one.
                if let Some((node, ms)) = self.consumer_time_of(producer) {
                    let _ = self.consumer.add(node, ms);
                }
            }
            Some(_) => {
                if self.comm_errors & COND_HEARTBEAT != 0 && self.all_producers_alive() {
                    self.clear_conditions(COND_HEARTBEAT, out);
                }
            }
            None => {}
        }
    }

    fn rpdo_slot_of(&self, id: u32) -> Option<usize> {
        self.rpdos
            .iter()
            .position(|r| r.is_some_and(|r| r.comm.is_valid() && u32::from(r.comm.can_id()) == id))
    }

    fn on_rpdo(&mut self, slot: usize, f: &CanFrame, now_us: u64, out: &mut Outbox) -> NodeEvent {
        if !self.nmt.pdo_allowed() {
            return NodeEvent::None;
        }
        let Some(r) = self.rpdos.get(slot).copied().flatten() else {
            return NodeEvent::None;
        };
        self.stats.rpdos += 1;
        if f.len() != r.mapping.byte_len() {
            self.stats.rpdo_length_errors += 1;
            let code = if f.len() < r.mapping.byte_len() {
                emcy::PDO_LENGTH_ERROR
            } else {
                emcy::PDO_LENGTH_EXCEEDED
            };
            self.emcy(code, register::COMMUNICATION, out);
            return NodeEvent::None;
        }
        if let Some(Some(r)) = self.rpdos.get_mut(slot) {
            r.last_rx_us = Some(now_us);
            r.timed_out = false;
        }
        self.clear_conditions(cond_rpdo(slot), out);
        match self.latch.on_rpdo(slot, f.data()) {
            Ok(Some(now)) => {
                if r.mapping.unpack(&mut self.od, now.as_slice()).is_ok() {
                    NodeEvent::RpdoApplied(slot)
                } else {
                    NodeEvent::None
                }
            }
            Ok(None) | Err(_) => NodeEvent::None,
        }
    }

    /// NMT reset communication: the fixed-size objects of the communication area
    /// (0x1000..=0x1FFF) return to their power-on values, in place. RT-safe (no allocation).
    fn restore_communication_defaults(&mut self) {
        self.od.restore_defaults(0x1000..=0x1FFF);
    }

    /// At SYNC: writes the latched synchronous RPDOs into the OD. Returns true if any was
    /// applied. RT-safe.
    pub fn apply_latched_rpdos(&mut self) -> bool {
        let latched: [Option<RpdoPayload>; 4] = self.latch.on_sync();
        let mut any = false;
        for (slot, p) in latched.iter().enumerate() {
            if let (Some(p), Some(Some(r))) = (p, self.rpdos.get(slot)) {
                if r.mapping.unpack(&mut self.od, p.as_slice()).is_ok() {
                    any = true;
                }
            }
        }
        any
    }

    /// A SYNC was received at `now_us`: notes it for SYNC supervision (Pre-operational and
    /// Operational; a SYNC after a SYNC timeout clears that error) and, in Operational, sends
    /// the synchronous TPDOs due: type 0 when the mapped data changed since it was last sent,
    /// types 1..=240 at every n-th SYNC. Does not apply latched RPDOs (see
    /// [`NodeCore::apply_latched_rpdos`]). RT-safe.
    pub fn on_sync(&mut self, now_us: u64, out: &mut Outbox) {
        if matches!(
            self.nmt.state(),
            NmtState::PreOperational | NmtState::Operational
        ) {
            self.last_sync_us = Some(now_us);
            if self.sync_timed_out {
                self.sync_timed_out = false;
                self.clear_conditions(COND_SYNC, out);
            }
        }
        self.send_sync_tpdos_inner(out);
    }

    /// Old name of the TPDO part of [`NodeCore::on_sync`] (no SYNC supervision: without
    /// `on_sync` the SYNC timeout never starts). Kept for callers not yet ported; to be
    /// removed. RT-safe.
    pub fn send_sync_tpdos(&mut self, out: &mut Outbox) {
        self.send_sync_tpdos_inner(out);
    }

    fn send_sync_tpdos_inner(&mut self, out: &mut Outbox) {
        if !self.nmt.pdo_allowed() {
            return;
        }
        for t in self.tpdos.iter_mut().flatten() {
            if !t.comm.is_valid() {
                continue;
            }
            let mut buf = [0u8; 8];
            let due = match t.comm.transmission_type {
                0 => match t.mapping.pack(&self.od, &mut buf) {
                    Ok(len) => t.changed(&buf[..len]),
                    Err(_) => false,
                },
                1..=240 => t.trigger.on_sync(),
                _ => false,
            };
            if !due {
                continue;
            }
            if let Ok(len) = t.mapping.pack(&self.od, &mut buf) {
                if let Ok(f) = CanFrame::new(t.comm.can_id(), &buf[..len]) {
                    out.push(f);
                    t.last = buf;
                    t.last_len = len;
                    t.sent = true;
                    self.stats.tpdos += 1;
                }
            }
        }
    }

    /// Event-driven TPDOs (types 254/255, Operational): sent when the mapped data differs from
    /// the last sent payload, not before the inhibit time (sub 3, 100 us) has passed since the
    /// last one, and when the event timer (sub 5, ms) expires.
    fn send_event_tpdos(&mut self, now_us: u64, out: &mut Outbox) {
        if !self.nmt.pdo_allowed() {
            return;
        }
        for t in self.tpdos.iter_mut().flatten() {
            if !t.comm.is_valid() || t.comm.transmission_type < 254 {
                continue;
            }
            let mut buf = [0u8; 8];
            let Ok(len) = t.mapping.pack(&self.od, &mut buf) else {
                continue;
            };
            if t.changed(&buf[..len]) {
                t.trigger.on_event();
            }
            if !t.trigger.poll(now_us) {
                continue;
            }
            if let Ok(f) = CanFrame::new(t.comm.can_id(), &buf[..len]) {
                out.push(f);
                t.last = buf;
                t.last_len = len;
                t.sent = true;
                self.stats.tpdos += 1;
            }
        }
    }

    /// Heartbeat consumer, SYNC and RPDO deadline supervision at `now_us`.
    fn supervise(&mut self, now_us: u64, out: &mut Outbox) {
        let state = self.nmt.state();
        if !matches!(state, NmtState::PreOperational | NmtState::Operational) {
            return;
        }
        let lost = self.consumer.check(now_us);
        for producer in lost.iter() {
            self.raise_loss(
                CommLoss::Heartbeat { producer },
                COND_HEARTBEAT,
                out,
                u32::from(producer),
            );
        }
        let period = u64::from(self.od.get_u32(COMMUNICATION_CYCLE_PERIOD, 0).unwrap_or(0));
        if let (Some(last), false, true) = (self.last_sync_us, self.sync_timed_out, period > 0) {
            let since = now_us.saturating_sub(last);
            if since > period + period / 2 {
                self.sync_timed_out = true;
                let info = u32::try_from(since).unwrap_or(u32::MAX);
                self.raise_loss(CommLoss::Sync, COND_SYNC, out, info);
            }
        }
        for slot in 0..self.rpdos.len() {
            if self.nmt.state() != NmtState::Operational {
                break;
            }
            let Some(Some(r)) = self.rpdos.get_mut(slot) else {
                continue;
            };
            let deadline_us = u64::from(r.comm.event_timer) * 1000;
            let Some(last) = r.last_rx_us else { continue };
            if deadline_us == 0 || r.timed_out || !r.comm.is_valid() {
                continue;
            }
            if now_us.saturating_sub(last) > deadline_us {
                r.timed_out = true;
                let rpdo = slot as u8 + 1;
                self.raise_loss(
                    CommLoss::RpdoTimeout { rpdo },
                    cond_rpdo(slot),
                    out,
                    u32::from(rpdo),
                );
            }
        }
    }

    /// Time-driven services at `now_us`: heartbeat producer, SDO server timeout, event-driven
    /// TPDOs, heartbeat consumer / SYNC / RPDO deadline supervision. Returns at most one
    /// event (a [`NodeEvent::CommunicationLost`]); further ones stay latched for the next
    /// calls: call it until it returns [`NodeEvent::None`]. RT-safe.
    pub fn poll(&mut self, now_us: u64, out: &mut Outbox) -> NodeEvent {
        if let Some(f) = self.heartbeat.poll(now_us, self.nmt.state()) {
            out.push(f);
        }
        if let Some(f) = self.sdo.poll(now_us) {
            self.stats.sdo_aborts_sent += 1;
            out.push(f);
        }
        self.send_event_tpdos(now_us, out);
        self.supervise(now_us, out);
        self.events.pop().unwrap_or(NodeEvent::None)
    }
}
