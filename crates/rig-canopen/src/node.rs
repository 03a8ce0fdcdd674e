//! The CiA 301 side every emulated node shares: object dictionary, NMT slave, SDO server,
//! heartbeat producer and consumer, SYNC and RPDO deadline supervision, EMCY bookkeeping
//! (0x1001, 0x1003), synchronous and event-driven TPDOs and the synchronous RPDO latch.
//! Sans-I/O.
//!
//! Every public method is RT-safe (no allocation, no locks) unless its doc says otherwise; the
//! SDO write rules of the communication area are those of [`crate::rules`], enforced by
//! the dictionary for every download (expedited or segmented) before the application's hook.

use crate::emcy::{self, register, Emcy};
use crate::heartbeat::{HeartbeatConsumer, HeartbeatProducer, CONSUMER_CAPACITY};
use crate::nmt::{NmtAction, NmtCommand, NmtSlave, NmtState};
use crate::objects::{
    COB_ID_EMCY, COB_ID_SYNC, COMMUNICATION_CYCLE_PERIOD, CONSUMER_HEARTBEAT, EMCY_INVALID,
    ERROR_BEHAVIOUR, ERROR_FIELD, ERROR_FIELD_DEPTH, ERROR_REGISTER, PRODUCER_HEARTBEAT,
    SYNC_TIMEOUT,
};
use crate::od::ObjectDictionary;
use crate::pdo::{PdoComm, PdoKind, PdoMapping, RpdoLatch, RpdoPayload, TpdoTrigger};
use crate::sdo::SdoServer;
use crate::{classify, CanOpenError, CobFunction, NodeId, SdoAbort};
use rig_can::{CanFrame, Outbox};

/// Counters of one node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NodeStats {
    /// SDO request frames received for this node while SDO was allowed.
    pub sdo_requests: u64,
    /// SDO abort frames this node sent (a refused request or a timed-out transfer).
    pub sdo_aborts_sent: u64,
    /// RPDOs received while PDOs were allowed (Operational), wrong lengths included.
    pub rpdos: u64,
    /// Of those, RPDOs whose length did not match the mapping (EMCY 0x8210 / 0x8220 sent).
    pub rpdo_length_errors: u64,
    /// TPDOs sent (synchronous and event-driven).
    pub tpdos: u64,
    /// EMCY frames sent (only in states that allow them).
    pub emcys: u64,
    /// Valid NMT commands for this node or for all nodes.
    pub nmt_commands: u64,
    /// Boot-ups: initialisations, the first one and every NMT reset.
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
    Heartbeat {
        /// Node-ID of the silent heartbeat producer (the master).
        producer: u8,
    },
    /// No SYNC for longer than 0x2120 (default 1.5 x 0x1006) (EMCY 0x8100, manufacturer byte
    /// 0x18).
    Sync,
    /// RPDO number `rpdo` (1..=4, object 0x1400 + rpdo - 1) missed its event-timer deadline
    /// (EMCY 0x8250).
    RpdoTimeout {
        /// The RPDO's number (1..=4).
        rpdo: u8,
    },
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
    SdoWrite {
        /// Object index written.
        index: u16,
        /// Sub-index written.
        sub: u8,
    },
    /// A communication loss was detected; the EMCY is sent, 0x1001 bit 4 set, 0x1003 holds
    /// the code. `nmt` is the new NMT state when the 0x1029 reaction changed it (treat it as
    /// [`NodeEvent::NmtChanged`]).
    CommunicationLost {
        /// Which supervision fired.
        loss: CommLoss,
        /// The NMT state the 0x1029 error behaviour switched to (`None`: unchanged).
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
/// EMCYs raised in Stopped that wait for the node to leave it (the newest are kept).
const DEFERRED_EMCY: usize = 4;

/// Latched events returned one per [`NodeCore::poll`]. Fixed capacity.
#[derive(Clone)]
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
#[derive(Clone)]
pub struct NodeCore {
    id: NodeId,
    /// The node's object dictionary: communication objects plus the application's.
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
    /// Latest time [`NodeCore::poll`] saw: its clock never runs backwards (the emulator polls
    /// at servo ticks in plant time and between them at the loop's time).
    last_poll_us: u64,
    sync_timed_out: bool,
    /// Active communication-loss conditions (`COND_*`).
    comm_errors: u8,
    last_emcy: u16,
    /// EMCYs raised while Stopped (CiA 301: no EMCY there), sent on leaving Stopped.
    deferred: [Emcy; DEFERRED_EMCY],
    deferred_len: usize,
    events: Events,
    /// What the node received and sent so far.
    pub stats: NodeStats,
}

// By hand: the object dictionary and the PDO slots would print hundreds of lines.
impl std::fmt::Debug for NodeCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NodeCore")
            .field("id", &self.id)
            .field("nmt", &self.nmt.state())
            .field("last_sync_us", &self.last_sync_us)
            .field("sync_timed_out", &self.sync_timed_out)
            .field("comm_errors", &self.comm_errors)
            .field("last_emcy", &self.last_emcy)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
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
            last_poll_us: 0,
            sync_timed_out: false,
            comm_errors: 0,
            last_emcy: 0,
            deferred: [Emcy::new(0, 0); DEFERRED_EMCY],
            deferred_len: 0,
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
    /// not checked: decode it with [`crate::sync::decode_sync_with_cob`] and
    /// [`NodeCore::sync_cob_id`]). RT-safe.
    pub fn is_sync(&self, f: &CanFrame) -> bool {
        f.is_classic_data() && f.id() == u32::from(self.sync_cob_id())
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
        self.deferred_len = 0;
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

    /// The EMCY COB-ID of 0x1014, `None` while bit 31 says the EMCY is not valid. RT-safe.
    pub fn emcy_cob_id(&self) -> Option<u16> {
        let v = self
            .od
            .get_u32(COB_ID_EMCY, 0)
            .unwrap_or(u32::from(crate::cob::emcy(self.id)));
        (v & EMCY_INVALID == 0).then_some((v & 0x7FF) as u16)
    }

    /// Sends `e` where CiA 301 allows it (Pre-operational, Operational). In Stopped it waits
    /// for the node to leave Stopped: an error reset drops the errors raised in Stopped (they
    /// were never announced) and is itself kept only if nothing was dropped (the errors it
    /// resets were announced before).
    fn send_emcy(&mut self, e: Emcy, out: &mut Outbox) {
        let state = self.nmt.state();
        if state.emcy_allowed() {
            self.push_emcy(e, out);
        } else if state == NmtState::Stopped {
            if e.code == emcy::NO_ERROR && self.deferred_len > 0 {
                self.deferred_len = 0;
                return;
            }
            if self.deferred_len == DEFERRED_EMCY {
                // Full: the oldest falls off (0x1003 keeps the whole story).
                self.deferred.copy_within(1.., 0);
                self.deferred_len -= 1;
            }
            if let Some(slot) = self.deferred.get_mut(self.deferred_len) {
                *slot = e;
                self.deferred_len += 1;
            }
        }
    }

    fn push_emcy(&mut self, e: Emcy, out: &mut Outbox) {
        let Some(cob) = self.emcy_cob_id() else {
            return;
        };
        if let Ok(f) = CanFrame::new(cob, &e.to_bytes()) {
            out.push(f);
            self.stats.emcys += 1;
        }
    }

    /// Left Stopped: the EMCYs raised there go out now (errors still recorded in 0x1001).
    fn flush_deferred_emcys(&mut self, out: &mut Outbox) {
        let n = self.deferred_len.min(DEFERRED_EMCY);
        self.deferred_len = 0;
        for k in 0..n {
            if let Some(e) = self.deferred.get(k).copied() {
                self.push_emcy(e, out);
            }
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
        let nmt = self.error_reaction(out);
        self.stats.comm_losses += 1;
        if !self.events.push(NodeEvent::CommunicationLost { loss, nmt }) {
            self.stats.events_dropped += 1;
        }
    }

    /// 0x1029 sub 1: 0 = Pre-operational if Operational, 1 = no change, 2 = Stopped (other
    /// values: no change).
    fn error_reaction(&mut self, out: &mut Outbox) -> Option<NmtState> {
        let cmd = match self.od.get_u8(ERROR_BEHAVIOUR, 1).unwrap_or(0) {
            0 if self.nmt.state() == NmtState::Operational => NmtCommand::EnterPreOperational,
            2 => NmtCommand::Stop,
            _ => return None,
        };
        match self.nmt.on_command(cmd) {
            NmtAction::StateChanged(s) => {
                self.on_state_changed(s, out);
                Some(s)
            }
            _ => None,
        }
    }

    /// Side effects of entering `s`.
    fn on_state_changed(&mut self, s: NmtState, out: &mut Outbox) {
        if matches!(s, NmtState::PreOperational | NmtState::Operational) {
            self.flush_deferred_emcys(out);
        }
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
        if !f.is_classic_data() || self.is_sync(f) {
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
                            self.on_state_changed(s, out);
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
            Some(_) if self.comm_errors & COND_HEARTBEAT != 0 && self.all_producers_alive() => {
                self.clear_conditions(COND_HEARTBEAT, out);
            }
            Some(_) | None => {}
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
        self.send_sync_tpdos(out);
    }

    fn send_sync_tpdos(&mut self, out: &mut Outbox) {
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
        let timeout = match u64::from(self.od.get_u32(SYNC_TIMEOUT, 0).unwrap_or(0)) {
            0 => period + period / 2,
            t => t,
        };
        if let (Some(last), false, true) = (self.last_sync_us, self.sync_timed_out, timeout > 0) {
            let since = now_us.saturating_sub(last);
            if since > timeout {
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

    /// Only the supervision of [`NodeCore::poll`] (heartbeat consumer, SYNC timeout, RPDO
    /// deadlines) at `now_us`, for the plant's servo ticks: they run it in plant time, also
    /// when replayed after the plant's own stall, while heartbeats and event-driven TPDOs stay
    /// on the loop's clock (their timing is the bus's). Returns at most one event, as `poll`.
    /// RT-safe.
    pub fn supervise_at(&mut self, now_us: u64, out: &mut Outbox) -> NodeEvent {
        self.supervise(now_us, out);
        self.events.pop().unwrap_or(NodeEvent::None)
    }

    /// Time-driven services at `now_us`: heartbeat producer, SDO server timeout, event-driven
    /// TPDOs, heartbeat consumer / SYNC / RPDO deadline supervision. Returns at most one
    /// event (a [`NodeEvent::CommunicationLost`]); further ones stay latched for the next
    /// calls: call it until it returns [`NodeEvent::None`]. RT-safe.
    pub fn poll(&mut self, now_us: u64, out: &mut Outbox) -> NodeEvent {
        let now_us = now_us.max(self.last_poll_us);
        self.last_poll_us = now_us;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::{Access, DataType, Entry, Value};
    use crate::pdo::{insert_pdo_objects, PdoDefault};

    const ID: u8 = 5;
    const MS: u64 = 1000;

    fn test_od() -> ObjectDictionary {
        let node = NodeId::new(ID).unwrap();
        let mut od = ObjectDictionary::new();
        crate::objects::insert_communication_objects(&mut od, 0x192, 1, 2, 3, 4, "test", 100)
            .unwrap();
        let var = |i, dt, acc, v| Entry::new(i, 0, dt, acc, v).pdo_mappable(true);
        od.insert(var(0x6040, DataType::U16, Access::Rw, Value::U16(0)))
            .unwrap();
        od.insert(var(0x6041, DataType::U16, Access::Ro, Value::U16(0x40)))
            .unwrap();
        od.insert(var(0x6064, DataType::I32, Access::Ro, Value::I32(7)))
            .unwrap();
        od.insert(var(0x6060, DataType::I8, Access::Rw, Value::I8(10)))
            .unwrap();
        od.insert(Entry::new(
            0x2000,
            0,
            DataType::U32,
            Access::Rw,
            Value::U32(0),
        ))
        .unwrap();
        let r1 = PdoDefault::standard(PdoKind::Rpdo, 1, node, 1, &[(0x6040, 0, 16)]).unwrap();
        let t1 = PdoDefault::standard(
            PdoKind::Tpdo,
            1,
            node,
            1,
            &[(0x6041, 0, 16), (0x6064, 0, 32)],
        )
        .unwrap();
        insert_pdo_objects(&mut od, node, &[r1], &[t1]).unwrap();
        od
    }

    fn node() -> (NodeCore, Outbox) {
        let mut n = NodeCore::new(NodeId::new(ID).unwrap(), test_od()).unwrap();
        let mut out = Outbox::default();
        n.boot(0, &mut out);
        out.clear();
        (n, out)
    }

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    fn accept(_: u16, _: u8, _: &[u8]) -> Result<(), SdoAbort> {
        Ok(())
    }

    fn nmt(n: &mut NodeCore, cmd: u8, now: u64, out: &mut Outbox) -> NodeEvent {
        n.on_frame(&frame(0x000, &[cmd, 0]), now, out, &mut accept)
    }

    /// Expedited download of `len` bytes of `v`; the abort code on refusal.
    fn write(n: &mut NodeCore, index: u16, sub: u8, v: u32, len: usize) -> Result<(), u32> {
        let mut out = Outbox::default();
        let cmd = 0x23 | (((4 - len) as u8) << 2);
        let i = index.to_le_bytes();
        let b = v.to_le_bytes();
        let req = [cmd, i[0], i[1], sub, b[0], b[1], b[2], b[3]];
        n.on_frame(
            &frame(0x600 + u16::from(ID), &req),
            0,
            &mut out,
            &mut accept,
        );
        let reply = out
            .iter()
            .find(|f| f.id() == 0x580 + u32::from(ID))
            .expect("SDO reply")
            .data()
            .to_vec();
        match reply[0] {
            0x60 => Ok(()),
            0x80 => Err(u32::from_le_bytes(reply[4..8].try_into().unwrap())),
            c => panic!("unexpected SDO reply {c:#x}"),
        }
    }
    fn w32(n: &mut NodeCore, index: u16, sub: u8, v: u32) -> Result<(), u32> {
        write(n, index, sub, v, 4)
    }

    /// EMCYs in `out`: (code, register, manufacturer bytes).
    fn emcys(out: &Outbox) -> Vec<(u16, u8, [u8; 5])> {
        out.iter()
            .filter(|f| f.id() == 0x80 + u32::from(ID))
            .map(|f| {
                let d = f.data();
                (
                    u16::from_le_bytes([d[0], d[1]]),
                    d[2],
                    d[3..8].try_into().unwrap(),
                )
            })
            .collect()
    }

    fn start(n: &mut NodeCore, out: &mut Outbox) {
        assert_eq!(
            nmt(n, 0x01, 0, out),
            NodeEvent::NmtChanged(NmtState::Operational)
        );
    }

    /// Polls every ms from `from` to `to` (inclusive); the first non-None event and its time.
    fn poll_until(
        n: &mut NodeCore,
        from: u64,
        to: u64,
        out: &mut Outbox,
    ) -> Option<(u64, NodeEvent)> {
        let mut t = from;
        while t <= to {
            let ev = n.poll(t, out);
            if ev != NodeEvent::None {
                return Some((t, ev));
            }
            t += MS;
        }
        None
    }

    fn heartbeat(n: &mut NodeCore, producer: u8, now: u64, out: &mut Outbox) {
        let ev = n.on_frame(
            &frame(0x700 + u16::from(producer), &[0x05]),
            now,
            out,
            &mut accept,
        );
        assert_eq!(ev, NodeEvent::None);
    }

    #[test]
    fn heartbeat_consumer_timeout_and_0x1029_reactions() {
        for (behaviour, expect) in [
            (0u8, Some(NmtState::PreOperational)),
            (1, None),
            (2, Some(NmtState::Stopped)),
        ] {
            let (mut n, mut out) = node();
            w32(&mut n, 0x1016, 1, 0x007F_0064).unwrap(); // node 0x7F, 100 ms
            write(&mut n, 0x1029, 1, u32::from(behaviour), 1).unwrap();
            start(&mut n, &mut out);
            // Not supervised before the first heartbeat.
            assert_eq!(poll_until(&mut n, 0, 1000 * MS, &mut out), None);
            assert!(emcys(&out).is_empty());
            heartbeat(&mut n, 0x7F, 1000 * MS, &mut out);
            out.clear();
            let (t, ev) = poll_until(&mut n, 1000 * MS, 1200 * MS, &mut out).expect("loss");
            assert!(t > 1100 * MS - MS && t <= 1100 * MS + MS, "{t}");
            assert_eq!(
                ev,
                NodeEvent::CommunicationLost {
                    loss: CommLoss::Heartbeat { producer: 0x7F },
                    nmt: expect
                }
            );
            assert_eq!(emcys(&out), vec![(0x8130, 0x11, [0x1B, 0x7F, 0, 0, 0])]);
            assert_eq!(n.error_register(), 0x11);
            assert_eq!(n.last_emcy(), 0x8130);
            assert_eq!(n.od.get_u8(0x1003, 0).unwrap(), 1);
            assert_eq!(n.od.get_u32(0x1003, 1).unwrap() & 0xFFFF, 0x8130);
            let state = expect.unwrap_or(NmtState::Operational);
            assert_eq!(n.nmt_state(), state);
            // Reported once.
            assert_eq!(poll_until(&mut n, 1200 * MS, 1500 * MS, &mut out), None);
            if state != NmtState::Stopped {
                // Heard again: error reset.
                out.clear();
                heartbeat(&mut n, 0x7F, 1500 * MS, &mut out);
                assert_eq!(emcys(&out), vec![(0x0000, 0x00, [0; 5])]);
                assert_eq!(n.error_register(), 0);
                assert_eq!(n.last_emcy(), 0);
                assert!(!n.has_communication_error());
            }
        }
    }

    #[test]
    fn boot_up_of_producer_restarts_supervision() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1016, 2, 0x0003_0032).unwrap(); // node 3, 50 ms
        heartbeat(&mut n, 3, 0, &mut out);
        n.on_frame(&frame(0x703, &[0x00]), 10 * MS, &mut out, &mut accept);
        assert_eq!(poll_until(&mut n, 10 * MS, 500 * MS, &mut out), None);
    }

    #[test]
    fn duplicate_consumer_entry_is_refused() {
        let (mut n, _) = node();
        w32(&mut n, 0x1016, 1, 0x0001_0064).unwrap();
        assert_eq!(w32(&mut n, 0x1016, 2, 0x0001_00C8), Err(0x0604_0043));
        w32(&mut n, 0x1016, 2, 0x0002_00C8).unwrap();
        assert_eq!(w32(&mut n, 0x1016, 3, 0x0100_0001), Err(0x0609_0030));
    }

    /// 0x2120 replaces the 1.5 x 0x1006 default, so a master on a jittery host can ask for
    /// more tolerance without misstating its period.
    #[test]
    fn sync_timeout_from_0x2120() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        w32(&mut n, 0x2120, 0, 10_000).unwrap();
        n.on_sync(100 * MS, &mut out);
        assert_eq!(n.poll(100 * MS + 1501, &mut out), NodeEvent::None);
        assert_eq!(n.poll(110 * MS, &mut out), NodeEvent::None);
        assert_eq!(
            n.poll(110 * MS + 1, &mut out),
            NodeEvent::CommunicationLost {
                loss: CommLoss::Sync,
                nmt: None
            }
        );
    }

    #[test]
    fn sync_timeout_after_first_sync() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        // No SYNC ever: not supervised.
        assert_eq!(poll_until(&mut n, 0, 100 * MS, &mut out), None);
        for k in 0..10 {
            n.on_sync(100 * MS + k * MS, &mut out);
            assert_eq!(n.poll(100 * MS + k * MS, &mut out), NodeEvent::None);
        }
        // Last SYNC at 109 ms: 1.5 ms later is still fine, 1.5 ms + 1 us is not.
        assert_eq!(n.poll(109 * MS + 1500, &mut out), NodeEvent::None);
        out.clear();
        assert_eq!(
            n.poll(109 * MS + 1501, &mut out),
            NodeEvent::CommunicationLost {
                loss: CommLoss::Sync,
                nmt: None // pre-operational: 0x1029 = 0 changes nothing
            }
        );
        let e = emcys(&out);
        assert_eq!(e.len(), 1);
        assert_eq!((e[0].0, e[0].1, e[0].2[0]), (0x8100, 0x11, 0x18));
        assert_eq!(u32::from_le_bytes(e[0].2[1..5].try_into().unwrap()), 1501);
        assert_eq!(n.od.get_u32(0x1003, 1).unwrap() & 0xFFFF, 0x8100);
        // The next SYNC clears it.
        out.clear();
        n.on_sync(120 * MS, &mut out);
        assert_eq!(emcys(&out), vec![(0, 0, [0; 5])]);
        assert_eq!(n.error_register(), 0);
    }

    #[test]
    fn sync_not_supervised_when_stopped() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        n.on_sync(0, &mut out);
        nmt(&mut n, 0x02, 0, &mut out);
        assert_eq!(poll_until(&mut n, 0, 50 * MS, &mut out), None);
    }

    #[test]
    fn rpdo_deadline() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1400, 5, 10, 2).unwrap(); // 10 ms
        let rpdo = frame(0x200 + u16::from(ID), &[0x0F, 0x00]);
        // Pre-operational: an RPDO is not even received.
        n.on_frame(&rpdo, 0, &mut out, &mut accept);
        assert_eq!(poll_until(&mut n, 0, 50 * MS, &mut out), None);
        start(&mut n, &mut out);
        // Operational, none received yet: not supervised.
        assert_eq!(poll_until(&mut n, 50 * MS, 100 * MS, &mut out), None);
        n.on_frame(&rpdo, 100 * MS, &mut out, &mut accept);
        assert_eq!(n.poll(110 * MS, &mut out), NodeEvent::None);
        out.clear();
        assert_eq!(
            n.poll(110 * MS + 1, &mut out),
            NodeEvent::CommunicationLost {
                loss: CommLoss::RpdoTimeout { rpdo: 1 },
                nmt: Some(NmtState::PreOperational)
            }
        );
        assert_eq!(emcys(&out), vec![(0x8250, 0x11, [0x17, 1, 0, 0, 0])]);
        assert_eq!(n.od.get_u32(0x1003, 1).unwrap() & 0xFFFF, 0x8250);
        assert_eq!(n.nmt_state(), NmtState::PreOperational);
        // Back in operational, the next RPDO clears the error.
        start(&mut n, &mut out);
        out.clear();
        n.on_frame(&rpdo, 200 * MS, &mut out, &mut accept);
        assert_eq!(emcys(&out), vec![(0, 0, [0; 5])]);
    }

    #[test]
    fn events_are_latched_one_per_poll() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1029, 1, 1, 1).unwrap();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        w32(&mut n, 0x1016, 1, 0x0001_000A).unwrap();
        w32(&mut n, 0x1016, 2, 0x0002_000A).unwrap();
        heartbeat(&mut n, 1, 0, &mut out);
        heartbeat(&mut n, 2, 0, &mut out);
        n.on_sync(0, &mut out);
        let mut got = vec![];
        loop {
            let ev = n.poll(100 * MS, &mut out);
            if ev == NodeEvent::None {
                break;
            }
            got.push(ev);
        }
        let losses: Vec<_> = got
            .iter()
            .map(|e| match e {
                NodeEvent::CommunicationLost { loss, nmt: None } => *loss,
                e => panic!("{e:?}"),
            })
            .collect();
        assert_eq!(
            losses,
            vec![
                CommLoss::Heartbeat { producer: 1 },
                CommLoss::Heartbeat { producer: 2 },
                CommLoss::Sync
            ]
        );
        assert_eq!(n.od.get_u8(0x1003, 0).unwrap(), 3);
        // Only when both producers are heard again is the heartbeat error reset.
        out.clear();
        heartbeat(&mut n, 1, 101 * MS, &mut out);
        assert!(emcys(&out).is_empty());
        n.on_sync(101 * MS, &mut out);
        heartbeat(&mut n, 2, 101 * MS, &mut out);
        assert_eq!(emcys(&out), vec![(0, 0, [0; 5])]);
    }

    #[test]
    fn sync_cob_id_from_0x1005() {
        let (mut n, mut out) = node();
        assert!(n.is_sync(&frame(0x080, &[])));
        w32(&mut n, 0x1005, 0, 0x0000_0090).unwrap();
        assert!(n.is_sync(&frame(0x090, &[1])));
        assert!(!n.is_sync(&frame(0x080, &[])));
        assert_eq!(n.sync_cob_id(), 0x90);
        assert_eq!(w32(&mut n, 0x1005, 0, 0x4000_0090), Err(0x0609_0030));
        nmt(&mut n, 0x82, 0, &mut out);
        assert!(n.is_sync(&frame(0x080, &[])));
    }

    fn tpdos(out: &Outbox, id: u32) -> Vec<Vec<u8>> {
        out.iter()
            .filter(|f| f.id() == id)
            .map(|f| f.data().to_vec())
            .collect()
    }

    /// Maps TPDO3 (0x385) to the statusword with `ttype`, inhibit (100 us) and event timer
    /// (ms), by the CiA 301 sequence.
    fn map_tpdo3(n: &mut NodeCore, ttype: u8, inhibit: u16, timer: u16) {
        let cob = 0x380 + u32::from(ID);
        w32(n, 0x1802, 1, 0x8000_0000 | cob).unwrap();
        write(n, 0x1802, 2, u32::from(ttype), 1).unwrap();
        write(n, 0x1802, 3, u32::from(inhibit), 2).unwrap();
        write(n, 0x1802, 5, u32::from(timer), 2).unwrap();
        write(n, 0x1A02, 0, 0, 1).unwrap();
        w32(n, 0x1A02, 1, 0x6041_0010).unwrap();
        write(n, 0x1A02, 0, 1, 1).unwrap();
        w32(n, 0x1802, 1, cob).unwrap();
    }

    #[test]
    fn event_driven_tpdo_change_inhibit_and_event_timer() {
        let (mut n, mut out) = node();
        map_tpdo3(&mut n, 255, 50, 20); // 5 ms inhibit, 20 ms event timer
        let id = 0x380 + u32::from(ID);
        // Pre-operational: nothing.
        n.poll(0, &mut out);
        assert!(tpdos(&out, id).is_empty());
        start(&mut n, &mut out);
        n.poll(0, &mut out);
        assert_eq!(tpdos(&out, id), vec![vec![0x40, 0x00]]);
        out.clear();
        // Unchanged: nothing. Changed at 1 ms: held back until 5 ms (inhibit).
        n.poll(MS, &mut out);
        n.od.set_u16(0x6041, 0, 0x0237).unwrap();
        for t in 1..5 {
            n.poll(t * MS, &mut out);
        }
        assert!(tpdos(&out, id).is_empty());
        n.poll(5 * MS, &mut out);
        assert_eq!(tpdos(&out, id), vec![vec![0x37, 0x02]]);
        out.clear();
        // Unchanged: the event timer sends it again 20 ms after the last one.
        for t in 6..25 {
            n.poll(t * MS, &mut out);
        }
        assert!(tpdos(&out, id).is_empty());
        n.poll(25 * MS, &mut out);
        assert_eq!(tpdos(&out, id), vec![vec![0x37, 0x02]]);
        // Synchronous TPDO1 is not sent from poll, nor TPDO3 at SYNC.
        assert!(tpdos(&out, 0x180 + u32::from(ID)).is_empty());
        out.clear();
        n.on_sync(26 * MS, &mut out);
        assert!(tpdos(&out, id).is_empty());
        assert_eq!(tpdos(&out, 0x180 + u32::from(ID)).len(), 1);
    }

    #[test]
    fn type_0_tpdo_only_on_change() {
        let (mut n, mut out) = node();
        map_tpdo3(&mut n, 0, 0, 0);
        let id = 0x380 + u32::from(ID);
        start(&mut n, &mut out);
        n.on_sync(0, &mut out);
        assert_eq!(tpdos(&out, id).len(), 1, "first SYNC in operational");
        out.clear();
        n.on_sync(MS, &mut out);
        n.on_sync(2 * MS, &mut out);
        n.poll(2 * MS, &mut out);
        assert!(tpdos(&out, id).is_empty());
        n.od.set_u16(0x6041, 0, 0x0027).unwrap();
        n.poll(3 * MS, &mut out);
        assert!(tpdos(&out, id).is_empty(), "type 0 waits for the SYNC");
        n.on_sync(4 * MS, &mut out);
        n.on_sync(5 * MS, &mut out);
        assert_eq!(tpdos(&out, id), vec![vec![0x27, 0x00]]);
    }

    #[test]
    fn every_nth_sync_tpdo() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1800, 2, 2, 1).unwrap();
        start(&mut n, &mut out);
        for k in 0..6 {
            n.on_sync(k * MS, &mut out);
        }
        assert_eq!(tpdos(&out, 0x180 + u32::from(ID)).len(), 3);
    }

    #[test]
    fn pdo_configuration_refusals() {
        let (mut n, mut out) = node();
        let t1 = 0x4000_0180 | u32::from(ID);
        // COB-ID of a valid PDO: only bit 31 may change.
        assert_eq!(w32(&mut n, 0x1800, 1, t1 + 1), Err(0x0609_0030));
        assert_eq!(w32(&mut n, 0x1800, 1, t1 | 0x2000_0000), Err(0x0609_0030));
        // Transmission types.
        assert_eq!(write(&mut n, 0x1800, 2, 245, 1), Err(0x0609_0030));
        assert_eq!(write(&mut n, 0x1400, 2, 252, 1), Err(0x0609_0030));
        assert_eq!(write(&mut n, 0x1400, 2, 253, 1), Err(0x0609_0030));
        write(&mut n, 0x1400, 2, 254, 1).unwrap();
        // Inhibit time and mapping of a valid TPDO.
        assert_eq!(write(&mut n, 0x1800, 3, 10, 2), Err(0x0609_0030));
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x6041_0010), Err(0x0601_0000));
        assert_eq!(write(&mut n, 0x1A00, 0, 0, 1), Err(0x0601_0000));
        // Invalid now, but sub 0 is still 2: entries locked.
        w32(&mut n, 0x1800, 1, t1 | 0x8000_0000).unwrap();
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x6041_0010), Err(0x0601_0000));
        write(&mut n, 0x1A00, 0, 0, 1).unwrap();
        // Entry checks.
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x6FFF_0010), Err(0x0602_0000));
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x6041_0110), Err(0x0609_0011));
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x2000_0020), Err(0x0604_0041));
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x6041_0020), Err(0x0604_0041));
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x6064_0010), Err(0x0604_0043));
        assert_eq!(w32(&mut n, 0x1A00, 1, 0x0006_0010), Err(0x0604_0041)); // dummy in TPDO
        w32(&mut n, 0x1800, 1, t1 & !0x4000_0000 | 0x8000_0000).unwrap();
        // RPDO direction: a read-only object cannot be received.
        w32(&mut n, 0x1400, 1, 0x8000_0200 | u32::from(ID)).unwrap();
        write(&mut n, 0x1600, 0, 0, 1).unwrap();
        assert_eq!(w32(&mut n, 0x1600, 1, 0x6041_0010), Err(0x0604_0041));
        // Too long in total.
        for sub in 1..=3 {
            w32(&mut n, 0x1A00, sub, 0x6064_0020).unwrap();
        }
        assert_eq!(write(&mut n, 0x1A00, 0, 3, 1), Err(0x0604_0042));
        assert_eq!(write(&mut n, 0x1A00, 0, 9, 1), Err(0x0609_0031));
        // Enabling with an empty mapping.
        assert_eq!(w32(&mut n, 0x1800, 1, t1), Err(0x0609_0030));
        // Nothing of that reached the PDO: it is invalid and silent, not half-applied.
        start(&mut n, &mut out);
        n.on_sync(0, &mut out);
        assert!(tpdos(&out, 0x180 + u32::from(ID)).is_empty());
        assert_eq!(n.od.get_u8(0x1A00, 0).unwrap(), 0);
        assert!(out.iter().all(|f| f.id() != 0x80 + u32::from(ID)));
    }

    #[test]
    fn full_remap_sequence_works() {
        let (mut n, mut out) = node();
        let cob = 0x180 + u32::from(ID);
        w32(&mut n, 0x1800, 1, 0x8000_0000 | cob).unwrap();
        write(&mut n, 0x1800, 2, 1, 1).unwrap();
        write(&mut n, 0x1A00, 0, 0, 1).unwrap();
        w32(&mut n, 0x1A00, 1, 0x6064_0020).unwrap();
        w32(&mut n, 0x1A00, 2, 0x6060_0008).unwrap();
        w32(&mut n, 0x1A00, 3, 0x6041_0010).unwrap();
        write(&mut n, 0x1A00, 0, 3, 1).unwrap();
        // A new CAN id is fine while invalid, enabled in the same write.
        w32(&mut n, 0x1800, 1, 0x1A0 + u32::from(ID)).unwrap();
        start(&mut n, &mut out);
        n.on_sync(0, &mut out);
        assert_eq!(
            tpdos(&out, 0x1A0 + u32::from(ID)),
            vec![vec![7, 0, 0, 0, 10, 0x40, 0x00]]
        );
        // RPDO remap: the new layout is received at its new COB-ID.
        nmt(&mut n, 0x80, 0, &mut out);
        let r = 0x200 + u32::from(ID);
        w32(&mut n, 0x1400, 1, 0x8000_0000 | r).unwrap();
        write(&mut n, 0x1400, 2, 255, 1).unwrap();
        write(&mut n, 0x1600, 0, 0, 1).unwrap();
        w32(&mut n, 0x1600, 1, 0x6060_0008).unwrap();
        w32(&mut n, 0x1600, 2, 0x0005_0008).unwrap(); // dummy byte
        w32(&mut n, 0x1600, 3, 0x6040_0010).unwrap();
        write(&mut n, 0x1600, 0, 3, 1).unwrap();
        w32(&mut n, 0x1400, 1, 0x220 + u32::from(ID)).unwrap();
        start(&mut n, &mut out);
        let ev = n.on_frame(
            &frame(0x220 + u16::from(ID), &[9, 0xEE, 0x06, 0x00]),
            0,
            &mut out,
            &mut accept,
        );
        assert_eq!(ev, NodeEvent::RpdoApplied(0));
        assert_eq!(n.od.get_i8(0x6060, 0).unwrap(), 9);
        assert_eq!(n.od.get_u16(0x6040, 0).unwrap(), 6);
    }

    #[test]
    fn sdo_write_event_and_change_flags() {
        let (mut n, mut out) = node();
        let i = 0x6040u16.to_le_bytes();
        let ev = n.on_frame(
            &frame(0x600 + u16::from(ID), &[0x2B, i[0], i[1], 0, 6, 0, 0, 0]),
            0,
            &mut out,
            &mut accept,
        );
        assert_eq!(
            ev,
            NodeEvent::SdoWrite {
                index: 0x6040,
                sub: 0
            }
        );
        // The application object's change flag stays for the application.
        assert!(n.od.take_changed(0x6040, 0));
        w32(&mut n, 0x1006, 0, 500).unwrap();
        assert!(!n.od.is_changed(0x1006, 0));
        // A refused write is no event.
        let ev = n.on_frame(
            &frame(0x600 + u16::from(ID), &[0x2F, 0x03, 0x10, 0, 1, 0, 0, 0]),
            0,
            &mut out,
            &mut accept,
        );
        assert_eq!(ev, NodeEvent::None);
    }

    #[test]
    fn error_field_history_and_clear() {
        let (mut n, mut out) = node();
        for k in 0..10u16 {
            n.emcy(0x1000 + k, 0, &mut out);
        }
        assert_eq!(n.od.get_u8(0x1003, 0).unwrap(), 8);
        assert_eq!(n.od.get_u32(0x1003, 1).unwrap(), 0x1009);
        assert_eq!(n.od.get_u32(0x1003, 8).unwrap(), 0x1002);
        assert_eq!(write(&mut n, 0x1003, 0, 1, 1), Err(0x0609_0030));
        write(&mut n, 0x1003, 0, 0, 1).unwrap();
        assert_eq!(n.od.get_u8(0x1003, 0).unwrap(), 0);
        assert!((1..=8).all(|s| n.od.get_u32(0x1003, s).unwrap() == 0));
        n.emcy(0x2310, 0x02, &mut out);
        assert_eq!(n.od.get_u8(0x1003, 0).unwrap(), 1);
        assert_eq!(n.od.get_u32(0x1003, 1).unwrap(), 0x2310);
    }

    #[test]
    fn emcy_register_bookkeeping() {
        let (mut n, mut out) = node();
        n.emcy(0x8612, 0x20, &mut out);
        assert_eq!((n.error_register(), n.last_emcy()), (0x21, 0x8612));
        n.emcy(0x2310, 0x02, &mut out);
        assert_eq!((n.error_register(), n.last_emcy()), (0x23, 0x2310));
        n.emcy(0x0000, 0x00, &mut out);
        assert_eq!((n.error_register(), n.last_emcy()), (0, 0));
        assert_eq!(
            emcys(&out),
            vec![
                (0x8612, 0x21, [0; 5]),
                (0x2310, 0x23, [0; 5]),
                (0x0000, 0x00, [0; 5])
            ]
        );
        // Stopped: bookkeeping, no frame.
        out.clear();
        nmt(&mut n, 0x02, 0, &mut out);
        n.emcy(0x5000, 0, &mut out);
        assert!(emcys(&out).is_empty());
        assert_eq!(n.error_register(), 0x01);
    }

    #[test]
    fn error_reset_keeps_active_communication_error() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        n.on_sync(0, &mut out);
        n.emcy(0x8612, 0x20, &mut out);
        assert!(matches!(
            n.poll(10 * MS, &mut out),
            NodeEvent::CommunicationLost { .. }
        ));
        assert_eq!(n.error_register(), 0x31);
        n.emcy(0, 0, &mut out);
        assert_eq!(n.error_register(), 0x11);
        n.clear_communication_error(&mut out);
        assert_eq!((n.error_register(), n.last_emcy()), (0, 0));
    }

    #[test]
    fn reset_communication_restores_supervision_objects() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1016, 1, 0x0001_000A).unwrap();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        write(&mut n, 0x1029, 1, 2, 1).unwrap();
        write(&mut n, 0x1017, 0, 0, 2).unwrap();
        heartbeat(&mut n, 1, 0, &mut out);
        n.on_sync(0, &mut out);
        n.emcy(0x5000, 0, &mut out);
        assert_eq!(
            nmt(&mut n, 0x82, MS, &mut out),
            NodeEvent::NmtChanged(NmtState::PreOperational)
        );
        assert_eq!(n.od.get_u32(0x1016, 1).unwrap(), 0);
        assert_eq!(n.od.get_u32(0x1006, 0).unwrap(), 0);
        assert_eq!(n.od.get_u8(0x1029, 1).unwrap(), 0);
        assert_eq!(n.od.get_u16(0x1017, 0).unwrap(), 100);
        assert_eq!(
            (n.error_register(), n.od.get_u8(0x1003, 0).unwrap()),
            (0, 0)
        );
        assert_eq!(n.od.get_str(0x1008, 0).unwrap(), "test");
        assert_eq!(poll_until(&mut n, MS, 200 * MS, &mut out), None);
    }

    #[test]
    fn garbage_frames_never_panic() {
        let (mut n, mut out) = node();
        start(&mut n, &mut out);
        let before = n.stats;
        let (mut sdo, mut rpdo) = (0u64, 0u64);
        let mut x = 0x1234_5678_9ABC_DEF0u64;
        for k in 0..20_000u64 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let id = (x % 0x800) as u16;
            let id = if k % 3 == 0 {
                0x600 + u16::from(ID)
            } else if id == 0 {
                // No NMT command: the state must stay Operational to be checked below.
                0x001
            } else {
                id
            };
            let len = (x >> 16) as usize % 9;
            let data = (x >> 8).to_le_bytes();
            if let Ok(f) = CanFrame::new(id, &data[..len]) {
                sdo += u64::from(id == 0x600 + u16::from(ID));
                rpdo += u64::from(id == 0x200 + u16::from(ID));
                n.on_frame(&f, k * 100, &mut out, &mut accept);
            }
            n.poll(k * 100, &mut out);
            out.clear();
        }
        // Every SDO request and RPDO was seen and counted; no NMT command, no reboot.
        assert_eq!(n.stats.sdo_requests - before.sdo_requests, sdo);
        assert_eq!(n.stats.rpdos - before.rpdos, rpdo);
        assert!(sdo > 6000 && rpdo > 0, "{sdo} SDO, {rpdo} RPDO frames");
        assert_eq!(n.stats.nmt_commands, before.nmt_commands);
        assert_eq!(n.stats.boots, before.boots);
        assert_eq!(n.nmt_state(), NmtState::Operational);
        // The node still answers: an expedited upload of 0x1000 after the garbage.
        let t = 20_000 * 100 + 2_000_000; // past any SDO timeout of a transfer left open
        n.poll(t, &mut out);
        out.clear();
        n.on_frame(
            &frame(0x600 + u16::from(ID), &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]),
            t,
            &mut out,
            &mut accept,
        );
        let reply = out
            .iter()
            .find(|f| f.id() == 0x580 + u32::from(ID))
            .expect("SDO reply after garbage");
        let device_type = n.od.get_u32(0x1000, 0).unwrap();
        let mut want = [0x43, 0x00, 0x10, 0, 0, 0, 0, 0];
        want[4..].copy_from_slice(&device_type.to_le_bytes());
        assert_eq!(reply.data(), &want[..]);
        // And NMT still acts.
        assert_eq!(
            nmt(&mut n, 0x02, t, &mut out),
            NodeEvent::NmtChanged(NmtState::Stopped)
        );
    }

    /// Rewriting one 0x1016 entry moves supervision from the old producer to the new one and
    /// leaves the other entries alone (mutation testing, issue 33: a consumer removal that
    /// dropped every other entry and kept the old one went unseen).
    #[test]
    fn rewriting_one_consumer_entry_keeps_the_others() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1016, 1, 0x0001_000A).unwrap(); // node 1, 10 ms
        w32(&mut n, 0x1016, 2, 0x0002_000A).unwrap(); // node 2, 10 ms
        start(&mut n, &mut out);
        heartbeat(&mut n, 1, 0, &mut out);
        heartbeat(&mut n, 2, 0, &mut out);
        // Sub 1 now supervises node 3; node 1 falls silent.
        w32(&mut n, 0x1016, 1, 0x0003_000A).unwrap();
        heartbeat(&mut n, 3, 0, &mut out);
        for t in (5..=50).step_by(5) {
            heartbeat(&mut n, 2, t * MS, &mut out);
            heartbeat(&mut n, 3, t * MS, &mut out);
            assert_eq!(n.poll(t * MS, &mut out), NodeEvent::None, "at {t} ms");
        }
        // Node 2 falls silent: its entry survived the rewrite, so its loss is reported.
        let mut lost = None;
        for t in (55..=100).step_by(5) {
            heartbeat(&mut n, 3, t * MS, &mut out);
            match n.poll(t * MS, &mut out) {
                NodeEvent::None => {}
                ev => {
                    lost = Some((t, ev));
                    break;
                }
            }
        }
        let (t, ev) = lost.expect("node 2's loss reported");
        assert!(t <= 65, "reported at {t} ms");
        assert!(
            matches!(
                ev,
                NodeEvent::CommunicationLost {
                    loss: CommLoss::Heartbeat { producer: 2 },
                    ..
                }
            ),
            "{ev:?}"
        );
    }

    // Mutation testing of the node core (issue 33): behaviour no test above pinned.

    /// Maps RPDO `num` (2..=4) to 0x6040 at COB-ID `cob` with an event timer of `timer_ms`
    /// and type 255, by the CiA 301 sequence (invalid, configure, map, valid).
    fn map_rpdo(n: &mut NodeCore, num: u16, cob: u32, timer_ms: u16) {
        let (comm, map) = (0x1400 + num - 1, 0x1600 + num - 1);
        w32(n, comm, 1, 0x8000_0000 | cob).unwrap();
        write(n, comm, 2, 255, 1).unwrap();
        write(n, comm, 5, u32::from(timer_ms), 2).unwrap();
        write(n, map, 0, 0, 1).unwrap();
        w32(n, map, 1, 0x6040_0010).unwrap();
        write(n, map, 0, 1, 1).unwrap();
        w32(n, comm, 1, cob).unwrap();
    }

    /// Each RPDO's deadline is its own condition: hearing one RPDO again does not reset the
    /// error while another is still lost, and each loss is reported once.
    #[test]
    fn rpdo_deadline_losses_are_per_rpdo() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1029, 1, 1, 1).unwrap(); // no NMT reaction: stay Operational
        let (c2, c4) = (0x300 + u32::from(ID), 0x500 + u32::from(ID));
        map_rpdo(&mut n, 2, c2, 10);
        map_rpdo(&mut n, 4, c4, 10);
        start(&mut n, &mut out);
        let r2 = frame(c2 as u16, &[1, 0]);
        let r4 = frame(c4 as u16, &[2, 0]);
        assert_eq!(
            n.on_frame(&r2, 0, &mut out, &mut accept),
            NodeEvent::RpdoApplied(1)
        );
        assert_eq!(
            n.on_frame(&r4, 0, &mut out, &mut accept),
            NodeEvent::RpdoApplied(3)
        );
        out.clear();
        let mut got = vec![];
        for t in 1..=19 {
            for _ in 0..4 {
                match n.poll(t * MS, &mut out) {
                    NodeEvent::None => break,
                    ev => got.push((t, ev)),
                }
            }
        }
        let lost = |rpdo| NodeEvent::CommunicationLost {
            loss: CommLoss::RpdoTimeout { rpdo },
            nmt: None,
        };
        // Reported once each, at the first poll past 10 ms.
        assert_eq!(got, vec![(11, lost(2)), (11, lost(4))]);
        assert_eq!(
            emcys(&out),
            vec![
                (0x8250, 0x11, [0x17, 2, 0, 0, 0]),
                (0x8250, 0x11, [0x17, 4, 0, 0, 0])
            ]
        );
        assert!(n.has_communication_error());
        assert_eq!(n.stats.comm_losses, 2);
        out.clear();
        // RPDO2 heard again: RPDO4 is still lost, no error reset yet.
        n.on_frame(&r2, 20 * MS, &mut out, &mut accept);
        assert!(emcys(&out).is_empty());
        assert!(n.has_communication_error());
        assert_eq!(n.error_register(), 0x11);
        n.on_frame(&r4, 20 * MS, &mut out, &mut accept);
        assert_eq!(emcys(&out), vec![(0, 0, [0; 5])]);
        assert!(!n.has_communication_error());
    }

    /// No deadline without a period: an RPDO without event timer, and SYNC with 0x1006 = 0
    /// (and 0x2120 = 0), are not supervised however long they stay silent.
    #[test]
    fn no_supervision_without_a_period() {
        let (mut n, mut out) = node();
        assert_eq!(n.od.get_u16(0x1400, 5).unwrap(), 0);
        assert_eq!(n.od.get_u32(0x1006, 0).unwrap(), 0);
        start(&mut n, &mut out);
        let rpdo = frame(0x200 + u16::from(ID), &[0x0F, 0x00]);
        n.on_frame(&rpdo, 0, &mut out, &mut accept);
        n.on_sync(0, &mut out);
        assert_eq!(poll_until(&mut n, MS, 2000 * MS, &mut out), None);
        assert!(emcys(&out).is_empty());
        assert!(!n.has_communication_error());
    }

    /// An RPDO of the wrong length is counted, answered with EMCY 0x8210 (too short) or
    /// 0x8220 (too long) and not written; the right length is applied.
    #[test]
    fn rpdo_length_errors() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1400, 2, 255, 1).unwrap(); // event-driven: applied on receipt
        start(&mut n, &mut out);
        let id = 0x200 + u16::from(ID);
        for data in [&[0x0F][..], &[0x0F, 0, 0][..]] {
            let ev = n.on_frame(&frame(id, data), 0, &mut out, &mut accept);
            assert_eq!(ev, NodeEvent::None);
        }
        assert_eq!(n.od.get_u16(0x6040, 0).unwrap(), 0);
        assert_eq!(
            emcys(&out),
            vec![(0x8210, 0x11, [0; 5]), (0x8220, 0x11, [0; 5])]
        );
        assert_eq!((n.stats.rpdos, n.stats.rpdo_length_errors), (2, 2));
        let ev = n.on_frame(&frame(id, &[0x0F, 0]), 0, &mut out, &mut accept);
        assert_eq!(ev, NodeEvent::RpdoApplied(0));
        assert_eq!(n.od.get_u16(0x6040, 0).unwrap(), 0x0F);
        assert_eq!((n.stats.rpdos, n.stats.rpdo_length_errors), (3, 2));
    }

    /// A synchronous RPDO (type 1) is latched on receipt and written into the OD at the next
    /// SYNC (apply_latched_rpdos), once.
    #[test]
    fn synchronous_rpdo_is_applied_at_sync() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1400, 2, 1, 1).unwrap();
        start(&mut n, &mut out);
        assert!(!n.apply_latched_rpdos(), "nothing latched yet");
        let ev = n.on_frame(
            &frame(0x200 + u16::from(ID), &[0x06, 0]),
            0,
            &mut out,
            &mut accept,
        );
        assert_eq!(ev, NodeEvent::None);
        assert_eq!(n.od.get_u16(0x6040, 0).unwrap(), 0, "not before the SYNC");
        assert!(n.apply_latched_rpdos());
        assert_eq!(n.od.get_u16(0x6040, 0).unwrap(), 6);
        assert!(!n.apply_latched_rpdos(), "applied once");
    }

    /// CiA 301: no EMCY in Stopped. The node keeps the newest four and sends them on leaving
    /// Stopped; an error reset there drops the unannounced errors (and itself), and is kept
    /// when there were none (the errors it resets were announced before).
    #[test]
    fn emcys_raised_in_stopped_are_sent_on_leaving_it() {
        let (mut n, mut out) = node();
        nmt(&mut n, 0x02, 0, &mut out);
        for k in 1..=5u16 {
            n.emcy(0x5000 + k, 0, &mut out);
        }
        assert!(emcys(&out).is_empty());
        assert_eq!(n.od.get_u8(0x1003, 0).unwrap(), 5);
        nmt(&mut n, 0x80, 0, &mut out);
        let codes: Vec<u16> = emcys(&out).iter().map(|e| e.0).collect();
        assert_eq!(codes, vec![0x5002, 0x5003, 0x5004, 0x5005]);
        assert_eq!(n.stats.emcys, 4);
        // Raised and reset in Stopped: nothing to announce.
        out.clear();
        nmt(&mut n, 0x02, 0, &mut out);
        n.emcy(0x5010, 0, &mut out);
        n.emcy(0, 0, &mut out);
        nmt(&mut n, 0x80, 0, &mut out);
        assert!(emcys(&out).is_empty(), "{:?}", emcys(&out));
        // An error announced before, reset in Stopped: the reset goes out on leaving.
        n.emcy(0x5020, 0, &mut out);
        nmt(&mut n, 0x02, 0, &mut out);
        out.clear();
        n.emcy(0, 0, &mut out);
        assert!(emcys(&out).is_empty());
        nmt(&mut n, 0x01, 0, &mut out);
        assert_eq!(emcys(&out), vec![(0, 0, [0; 5])]);
        assert_eq!((n.error_register(), n.last_emcy()), (0, 0));
    }

    /// The same error register bit raised twice stays set (0x1001 is ORed, not toggled).
    #[test]
    fn same_register_bit_twice_stays_set() {
        let (mut n, mut out) = node();
        n.emcy(0x2310, register::CURRENT, &mut out);
        n.emcy(0x2310, register::CURRENT, &mut out);
        assert_eq!(n.error_register(), register::CURRENT | register::GENERIC);
        assert_eq!(
            emcys(&out),
            vec![(0x2310, 0x03, [0; 5]), (0x2310, 0x03, [0; 5])]
        );
    }

    /// 0x1003 entries carry the manufacturer byte in bits 24..31 (as CANopenNode).
    #[test]
    fn error_history_entry_carries_the_manufacturer_byte() {
        let (mut n, mut out) = node();
        n.emcy_with(0x2310, 0, [0xA5, 1, 2, 3, 4], &mut out);
        assert_eq!(n.od.get_u32(0x1003, 1).unwrap(), 0xA500_2310);
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        n.on_sync(0, &mut out);
        assert!(matches!(
            n.poll(2 * MS, &mut out),
            NodeEvent::CommunicationLost {
                loss: CommLoss::Sync,
                ..
            }
        ));
        assert_eq!(n.od.get_u32(0x1003, 1).unwrap(), 0x1800_8100);
        assert_eq!(n.od.get_u32(0x1003, 2).unwrap(), 0xA500_2310);
    }

    /// A communication loss cleared while a device error remains: 0x1001 keeps the device
    /// bit and the generic bit, the reset EMCY says so, and last_emcy stays.
    #[test]
    fn clearing_a_loss_keeps_a_device_error() {
        let (mut n, mut out) = node();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        n.emcy(0x4310, register::TEMPERATURE, &mut out);
        n.on_sync(0, &mut out);
        assert!(matches!(
            n.poll(2 * MS, &mut out),
            NodeEvent::CommunicationLost { .. }
        ));
        let dev = register::TEMPERATURE | register::GENERIC;
        assert_eq!(n.error_register(), dev | register::COMMUNICATION);
        out.clear();
        n.on_sync(3 * MS, &mut out);
        assert_eq!(emcys(&out), vec![(0, dev, [0; 5])]);
        assert_eq!(n.error_register(), dev);
        assert_ne!(n.last_emcy(), 0);
    }

    /// The counters of NodeStats count each event once.
    #[test]
    fn stats_count_each_event_once() {
        let (mut n, mut out) = node();
        assert_eq!((n.stats.boots, n.stats.nmt_commands), (1, 0));
        start(&mut n, &mut out);
        assert_eq!(n.stats.nmt_commands, 1);
        // A refused write is one abort; an accepted one none.
        assert_eq!(write(&mut n, 0x1003, 0, 1, 1), Err(0x0609_0030));
        w32(&mut n, 0x2000, 0, 7).unwrap();
        assert_eq!((n.stats.sdo_requests, n.stats.sdo_aborts_sent), (2, 1));
        // A segmented download left open times out: the abort is sent by poll and counted.
        let i = 0x2000u16.to_le_bytes();
        n.on_frame(
            &frame(0x600 + u16::from(ID), &[0x21, i[0], i[1], 0, 4, 0, 0, 0]),
            0,
            &mut out,
            &mut accept,
        );
        out.clear();
        let t = 2_000 * MS; // past the 1 s SDO timeout
        n.poll(t, &mut out);
        let abort: Vec<_> = out
            .iter()
            .filter(|f| f.id() == 0x580 + u32::from(ID))
            .map(|f| f.data().to_vec())
            .collect();
        assert_eq!(
            abort,
            vec![vec![0x80, i[0], i[1], 0, 0x00, 0x00, 0x04, 0x05]]
        );
        assert_eq!(n.stats.sdo_aborts_sent, 2);
        // One loss, no dropped event.
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        n.on_sync(t, &mut out);
        write(&mut n, 0x1029, 1, 1, 1).unwrap();
        assert!(matches!(
            n.poll(t + 2 * MS, &mut out),
            NodeEvent::CommunicationLost { .. }
        ));
        assert_eq!((n.stats.comm_losses, n.stats.events_dropped), (1, 0));
        // Reset communication: a second boot and a second NMT command.
        nmt(&mut n, 0x82, t, &mut out);
        assert_eq!((n.stats.boots, n.stats.nmt_commands), (2, 2));
    }

    /// The event queue holds 16 events; losses beyond that are counted as dropped, and the
    /// queue gives the rest in order.
    #[test]
    fn event_queue_holds_sixteen_and_counts_the_rest() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1029, 1, 1, 1).unwrap();
        for p in 1..=4u32 {
            w32(&mut n, 0x1016, p as u8, p << 16 | 10).unwrap(); // nodes 1..=4, 10 ms
        }
        let mut popped = 0;
        // Seven rounds: all four heard at t, all four lost at t + 11 ms; one poll a round.
        for round in 0..7u64 {
            let t = round * 100 * MS;
            for p in 1..=4 {
                heartbeat(&mut n, p, t, &mut out);
            }
            if n.poll(t + 11 * MS, &mut out) != NodeEvent::None {
                popped += 1;
            }
        }
        assert_eq!(popped, 7);
        assert_eq!(n.stats.comm_losses, 28);
        // 3 more a round stay latched until the queue is full (16): rounds 6 and 7 drop 3.
        assert_eq!(n.stats.events_dropped, 6);
        let mut drained = vec![];
        for _ in 0..20 {
            match n.supervise_at(700 * MS, &mut out) {
                NodeEvent::None => break,
                NodeEvent::CommunicationLost {
                    loss: CommLoss::Heartbeat { producer },
                    nmt: None,
                } => drained.push(producer),
                ev => panic!("{ev:?}"),
            }
        }
        assert_eq!(drained.len(), 15);
        // FIFO: the seven polls took round 1's four losses and round 2's first three, so the
        // rest starts with round 2's producer 4; rounds 6 and 7 found one place each.
        assert_eq!(drained[..3], [4, 1, 2]);
        assert_eq!(drained[13..], [1, 1]);
    }

    /// A reset drops latched events and re-reads 0x1016 (restored to its default, 0): the
    /// old producer is no longer supervised.
    #[test]
    fn reset_communication_drops_latched_events_and_old_consumers() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1029, 1, 1, 1).unwrap();
        w32(&mut n, 0x1016, 1, 0x0001_000A).unwrap();
        w32(&mut n, 0x1016, 2, 0x0002_000A).unwrap();
        heartbeat(&mut n, 1, 0, &mut out);
        heartbeat(&mut n, 2, 0, &mut out);
        assert!(matches!(
            n.poll(11 * MS, &mut out),
            NodeEvent::CommunicationLost { .. }
        ));
        // The second loss is latched; the reset forgets it.
        nmt(&mut n, 0x82, 12 * MS, &mut out);
        assert_eq!(n.poll(12 * MS, &mut out), NodeEvent::None);
        out.clear();
        heartbeat(&mut n, 1, 20 * MS, &mut out);
        assert_eq!(poll_until(&mut n, 20 * MS, 200 * MS, &mut out), None);
        assert!(emcys(&out).is_empty());
    }

    /// Leaving Stopped, supervision waits for each message again (heartbeat, SYNC, RPDO):
    /// what was seen before Stopped does not time out at once.
    #[test]
    fn leaving_stopped_supervision_restarts_with_the_next_messages() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1029, 1, 1, 1).unwrap();
        w32(&mut n, 0x1016, 1, 0x0001_000A).unwrap();
        w32(&mut n, 0x1006, 0, 1000).unwrap();
        write(&mut n, 0x1400, 5, 10, 2).unwrap();
        start(&mut n, &mut out);
        heartbeat(&mut n, 1, 0, &mut out);
        n.on_sync(0, &mut out);
        n.on_frame(
            &frame(0x200 + u16::from(ID), &[0, 0]),
            0,
            &mut out,
            &mut accept,
        );
        nmt(&mut n, 0x02, 0, &mut out);
        assert_eq!(poll_until(&mut n, 0, 50 * MS, &mut out), None);
        nmt(&mut n, 0x01, 50 * MS, &mut out);
        assert_eq!(poll_until(&mut n, 50 * MS, 100 * MS, &mut out), None);
        // Heard again: supervised again.
        heartbeat(&mut n, 1, 100 * MS, &mut out);
        let (t, ev) = poll_until(&mut n, 100 * MS, 200 * MS, &mut out).expect("loss");
        assert_eq!(t, 111 * MS);
        assert_eq!(
            ev,
            NodeEvent::CommunicationLost {
                loss: CommLoss::Heartbeat { producer: 1 },
                nmt: None
            }
        );
    }

    /// Entering Operational restarts the TPDOs: a type-0 TPDO is sent at the first SYNC even
    /// if unchanged, and a type-2 TPDO counts its SYNCs from the start again.
    #[test]
    fn entering_operational_restarts_the_tpdos() {
        let (mut n, mut out) = node();
        map_tpdo3(&mut n, 0, 0, 0);
        write(&mut n, 0x1800, 2, 2, 1).unwrap();
        let (t1, t3) = (0x180 + u32::from(ID), 0x380 + u32::from(ID));
        start(&mut n, &mut out);
        n.on_sync(0, &mut out);
        assert_eq!((tpdos(&out, t1).len(), tpdos(&out, t3).len()), (0, 1));
        nmt(&mut n, 0x80, MS, &mut out);
        start(&mut n, &mut out);
        out.clear();
        n.on_sync(2 * MS, &mut out);
        assert_eq!((tpdos(&out, t1).len(), tpdos(&out, t3).len()), (0, 1));
        n.on_sync(3 * MS, &mut out);
        assert_eq!((tpdos(&out, t1).len(), tpdos(&out, t3).len()), (1, 1));
    }

    /// Type 254 is event-driven like 255: sent from poll on change, not at SYNC.
    #[test]
    fn type_254_tpdo_is_event_driven() {
        let (mut n, mut out) = node();
        map_tpdo3(&mut n, 254, 0, 0);
        let id = 0x380 + u32::from(ID);
        start(&mut n, &mut out);
        n.poll(0, &mut out);
        assert_eq!(tpdos(&out, id), vec![vec![0x40, 0x00]]);
        out.clear();
        n.od.set_u16(0x6041, 0, 0x0237).unwrap();
        n.on_sync(MS, &mut out);
        assert!(tpdos(&out, id).is_empty());
        n.poll(MS, &mut out);
        assert_eq!(tpdos(&out, id), vec![vec![0x37, 0x02]]);
    }

    /// Only classic data frames with an 11-bit id are CANopen: remote, extended, FD and
    /// error frames on the SDO, NMT or SYNC ids do nothing.
    #[test]
    fn frames_of_other_kinds_are_ignored() {
        let (mut n, mut out) = node();
        let sdo = 0x600 + u32::from(ID);
        let upload = [0x40, 0x00, 0x10, 0, 0, 0, 0, 0];
        let stop = [0x02, 0];
        let odd = [
            CanFrame::new_remote(sdo as u16, 8).unwrap(),
            CanFrame::new_extended(sdo, &upload).unwrap(),
            CanFrame::new_fd(sdo, false, &upload).unwrap(),
            CanFrame::new_error(sdo, &upload).unwrap(),
            CanFrame::new_remote(0, 2).unwrap(),
            CanFrame::new_extended(0, &stop).unwrap(),
            CanFrame::new_fd(0, false, &stop).unwrap(),
            CanFrame::new_error(0, &stop).unwrap(),
        ];
        for f in &odd {
            assert_eq!(n.on_frame(f, 0, &mut out, &mut accept), NodeEvent::None);
        }
        assert!(out.is_empty(), "{} frames answered", out.len());
        assert_eq!((n.stats.sdo_requests, n.stats.nmt_commands), (0, 0));
        assert_eq!(n.nmt_state(), NmtState::PreOperational);
        for f in [
            CanFrame::new_remote(0x080, 0).unwrap(),
            CanFrame::new_extended(0x080, &[]).unwrap(),
            CanFrame::new_fd(0x080, false, &[]).unwrap(),
            CanFrame::new_error(0x080, &[]).unwrap(),
        ] {
            assert!(!n.is_sync(&f), "{f:?}");
        }
        assert!(n.is_sync(&frame(0x080, &[])));
    }

    /// 0x1017 written over SDO sets the producer's period at once.
    #[test]
    fn producer_heartbeat_period_follows_0x1017() {
        let (mut n, mut out) = node();
        write(&mut n, 0x1017, 0, 10, 2).unwrap();
        let hb = 0x700 + u32::from(ID);
        for t in 0..=100 {
            n.poll(t * MS, &mut out);
        }
        let count = out.iter().filter(|f| f.id() == hb).count();
        assert!((10..=11).contains(&count), "{count} heartbeats in 100 ms");
    }

    /// 0x1014 bit 31 switches the EMCY off (bookkeeping stays), clearing it switches it on.
    #[test]
    fn emcy_invalid_bit_of_0x1014() {
        let (mut n, mut out) = node();
        let cob = 0x80 + u32::from(ID);
        // The test OD has no 0x1014 (the default COB-ID applies): add it.
        n.od.insert(Entry::new(
            0x1014,
            0,
            DataType::U32,
            Access::Rw,
            Value::U32(cob),
        ))
        .unwrap();
        assert_eq!(n.emcy_cob_id(), Some(cob as u16));
        w32(&mut n, 0x1014, 0, 0x8000_0000 | cob).unwrap();
        assert_eq!(n.emcy_cob_id(), None);
        n.emcy(0x5000, 0, &mut out);
        assert!(emcys(&out).is_empty());
        assert_eq!((n.error_register(), n.stats.emcys), (0x01, 0));
        w32(&mut n, 0x1014, 0, cob).unwrap();
        assert_eq!(n.emcy_cob_id(), Some(cob as u16));
        n.emcy(0x5001, 0, &mut out);
        assert_eq!(emcys(&out), vec![(0x5001, 0x01, [0; 5])]);
    }

    /// The hand-written Debug names the node and its state (for logs and test failures).
    #[test]
    fn debug_names_id_and_state() {
        let (n, _) = node();
        let s = format!("{n:?}");
        assert!(s.starts_with("NodeCore"), "{s}");
        assert!(
            s.contains("PreOperational") && s.contains("last_emcy: 0"),
            "{s}"
        );
    }
}
