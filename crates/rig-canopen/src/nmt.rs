//! NMT: module control commands, NMT states and the slave state machine.

use crate::cob::{self, NodeId};
use crate::{frame, CanFrame, CanOpenError};

/// NMT state of a node, with the byte its heartbeat carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// Initialising; its heartbeat byte 0x00 is the boot-up message.
    Initialising,
    /// Pre-operational (0x7F): SDO, SYNC, EMCY, NMT; no PDOs.
    PreOperational,
    /// Operational (0x05): everything.
    Operational,
    /// Stopped (0x04): NMT (and heartbeat) only.
    Stopped,
}

impl NmtState {
    /// All four states, in the order of CiA 301's diagram.
    pub const ALL: [NmtState; 4] = [
        NmtState::Initialising,
        NmtState::PreOperational,
        NmtState::Operational,
        NmtState::Stopped,
    ];

    /// The state's name as reports and APIs spell it: `initialising`, `pre_operational`,
    /// `operational`, `stopped`. RT-safe.
    pub const fn name(self) -> &'static str {
        match self {
            NmtState::Initialising => "initialising",
            NmtState::PreOperational => "pre_operational",
            NmtState::Operational => "operational",
            NmtState::Stopped => "stopped",
        }
    }

    /// The heartbeat byte of this state. RT-safe.
    pub const fn heartbeat_byte(self) -> u8 {
        match self {
            NmtState::Initialising => 0x00,
            NmtState::PreOperational => 0x7F,
            NmtState::Operational => 0x05,
            NmtState::Stopped => 0x04,
        }
    }

    /// Parses a heartbeat byte. Bit 7 (the node-guarding toggle bit) is ignored so that guarding
    /// replies parse too. RT-safe.
    pub const fn from_heartbeat_byte(b: u8) -> Result<Self, CanOpenError> {
        match b & 0x7F {
            0x00 => Ok(NmtState::Initialising),
            0x7F => Ok(NmtState::PreOperational),
            0x05 => Ok(NmtState::Operational),
            0x04 => Ok(NmtState::Stopped),
            _ => Err(CanOpenError::UnknownNmtState(b)),
        }
    }

    /// PDOs may be sent and received only in Operational (CiA 301 table 84). RT-safe.
    pub const fn pdo_allowed(self) -> bool {
        matches!(self, NmtState::Operational)
    }
    /// SDO (and SYNC, EMCY, TIME) in Pre-operational and Operational. RT-safe.
    pub const fn sdo_allowed(self) -> bool {
        matches!(self, NmtState::PreOperational | NmtState::Operational)
    }
    /// EMCY may be sent in Pre-operational and Operational. RT-safe.
    pub const fn emcy_allowed(self) -> bool {
        self.sdo_allowed()
    }
    /// SYNC is processed in Pre-operational and Operational. RT-safe.
    pub const fn sync_allowed(self) -> bool {
        self.sdo_allowed()
    }
}

/// NMT module control command specifiers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtCommand {
    /// Start remote node.
    Start = 0x01,
    /// Stop remote node.
    Stop = 0x02,
    /// Enter pre-operational.
    EnterPreOperational = 0x80,
    /// Reset node (application).
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// Parses a command specifier byte. RT-safe.
    pub const fn from_byte(b: u8) -> Result<Self, CanOpenError> {
        match b {
            0x01 => Ok(NmtCommand::Start),
            0x02 => Ok(NmtCommand::Stop),
            0x80 => Ok(NmtCommand::EnterPreOperational),
            0x81 => Ok(NmtCommand::ResetNode),
            0x82 => Ok(NmtCommand::ResetCommunication),
            _ => Err(CanOpenError::UnknownNmtCommand(b)),
        }
    }
}

/// Encodes an NMT command for `node` (0 = all nodes). RT-safe.
pub fn encode_nmt(cmd: NmtCommand, node: u8) -> CanFrame {
    frame(cob::NMT, &[cmd as u8, node])
}

/// Decodes an NMT frame into (command, addressed node; 0 = all). RT-safe.
pub fn decode_nmt(f: &CanFrame) -> Result<(NmtCommand, u8), CanOpenError> {
    if !f.is_classic_data() {
        return Err(CanOpenError::UnexpectedFrameKind);
    }
    if f.id() != u32::from(cob::NMT) {
        return Err(CanOpenError::UnexpectedCobId(f.id()));
    }
    let d = f.data();
    if d.len() != 2 {
        return Err(CanOpenError::WrongLength {
            expected: 2,
            got: d.len(),
        });
    }
    let node = d[1];
    if node > 127 {
        return Err(CanOpenError::InvalidNodeId(node));
    }
    Ok((NmtCommand::from_byte(d[0])?, node))
}

/// What the application must do after an NMT command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NmtAction {
    /// Nothing changed.
    None,
    /// The node entered this state.
    StateChanged(NmtState),
    /// Reset node: re-initialise the application and communication objects, then call
    /// [`NmtSlave::boot`] and send the boot-up frame it returns.
    ResetApplication,
    /// Reset communication: re-initialise the communication objects (0x1000..0x1FFF), then
    /// call [`NmtSlave::boot`] and send the boot-up frame it returns.
    ResetCommunication,
}

/// The NMT slave state machine of one node.
#[derive(Clone, Debug)]
pub struct NmtSlave {
    node: NodeId,
    state: NmtState,
}

impl NmtSlave {
    /// A slave in Initialising; call [`NmtSlave::boot`] once the application is ready.
    pub fn new(node: NodeId) -> Self {
        NmtSlave {
            node,
            state: NmtState::Initialising,
        }
    }
    /// This node's id.
    pub fn node(&self) -> NodeId {
        self.node
    }
    /// The current state. RT-safe.
    pub fn state(&self) -> NmtState {
        self.state
    }
    /// PDOs allowed in the current state. RT-safe.
    pub fn pdo_allowed(&self) -> bool {
        self.state.pdo_allowed()
    }
    /// SDO allowed in the current state. RT-safe.
    pub fn sdo_allowed(&self) -> bool {
        self.state.sdo_allowed()
    }

    /// Initialising -> Pre-operational; returns the boot-up frame (0x700 + node, `[0x00]`) to
    /// send. Called at start and again after every reset. RT-safe.
    pub fn boot(&mut self) -> CanFrame {
        self.state = NmtState::PreOperational;
        frame(
            cob::heartbeat(self.node),
            &[NmtState::Initialising.heartbeat_byte()],
        )
    }

    /// Applies a command addressed to this node. In Initialising only resets are honoured
    /// (the node is not yet on the network). RT-safe.
    pub fn on_command(&mut self, cmd: NmtCommand) -> NmtAction {
        let target = match cmd {
            NmtCommand::ResetNode => {
                self.state = NmtState::Initialising;
                return NmtAction::ResetApplication;
            }
            NmtCommand::ResetCommunication => {
                self.state = NmtState::Initialising;
                return NmtAction::ResetCommunication;
            }
            _ if self.state == NmtState::Initialising => return NmtAction::None,
            NmtCommand::Start => NmtState::Operational,
            NmtCommand::Stop => NmtState::Stopped,
            NmtCommand::EnterPreOperational => NmtState::PreOperational,
        };
        if target == self.state {
            NmtAction::None
        } else {
            self.state = target;
            NmtAction::StateChanged(target)
        }
    }

    /// Decodes an incoming frame and applies it if it is an NMT command for this node or for
    /// all nodes. `None` for other frames, malformed NMT frames and commands for other nodes.
    /// RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame) -> Option<NmtAction> {
        if f.id() != u32::from(cob::NMT) {
            return None;
        }
        let (cmd, node) = decode_nmt(f).ok()?;
        if node == 0 || node == self.node.get() {
            Some(self.on_command(cmd))
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Rng;

    #[test]
    fn names_are_the_variants_in_snake_case() {
        for s in NmtState::ALL {
            // The variant's name in snake case: the name cannot drift from the variant.
            let name = s.name();
            assert_eq!(name.replace('_', ""), format!("{s:?}").to_lowercase());
            assert!(name.split('_').all(|w| !w.is_empty()), "{name}");
        }
    }

    fn slave() -> NmtSlave {
        NmtSlave::new(NodeId::new(3).unwrap())
    }

    #[test]
    fn state_bytes_round_trip() {
        for s in [
            NmtState::Initialising,
            NmtState::PreOperational,
            NmtState::Operational,
            NmtState::Stopped,
        ] {
            assert_eq!(
                NmtState::from_heartbeat_byte(s.heartbeat_byte()).unwrap(),
                s
            );
        }
        assert_eq!(NmtState::PreOperational.heartbeat_byte(), 0x7F);
        assert_eq!(NmtState::Operational.heartbeat_byte(), 0x05);
        assert_eq!(NmtState::Stopped.heartbeat_byte(), 0x04);
        assert_eq!(
            NmtState::from_heartbeat_byte(0x85).unwrap(),
            NmtState::Operational
        );
        assert!(NmtState::from_heartbeat_byte(0x06).is_err());
    }

    #[test]
    fn codec() {
        let f = encode_nmt(NmtCommand::Start, 0);
        assert_eq!(f.id(), 0);
        assert_eq!(f.data(), &[0x01, 0x00]);
        assert_eq!(decode_nmt(&f).unwrap(), (NmtCommand::Start, 0));
        let f = encode_nmt(NmtCommand::ResetCommunication, 7);
        assert_eq!(f.data(), &[0x82, 7]);
        assert_eq!(decode_nmt(&f).unwrap(), (NmtCommand::ResetCommunication, 7));
        assert!(decode_nmt(&CanFrame::new(0, &[0x03, 0]).unwrap()).is_err());
        assert!(decode_nmt(&CanFrame::new(0, &[0x01]).unwrap()).is_err());
        assert!(decode_nmt(&CanFrame::new(0, &[0x01, 200]).unwrap()).is_err());
        assert!(decode_nmt(&CanFrame::new(1, &[0x01, 0]).unwrap()).is_err());
    }

    #[test]
    fn boot_sends_boot_up_and_enters_preop() {
        let mut s = slave();
        assert_eq!(s.state(), NmtState::Initialising);
        assert!(!s.sdo_allowed());
        let f = s.boot();
        assert_eq!(f.id(), 0x703);
        assert_eq!(f.data(), &[0x00]);
        assert_eq!(s.state(), NmtState::PreOperational);
    }

    #[test]
    fn transitions_and_service_gating() {
        let mut s = slave();
        // Not booted yet: start is ignored.
        assert_eq!(s.on_command(NmtCommand::Start), NmtAction::None);
        s.boot();
        assert!(s.sdo_allowed() && !s.pdo_allowed());
        assert_eq!(
            s.on_command(NmtCommand::Start),
            NmtAction::StateChanged(NmtState::Operational)
        );
        assert!(s.sdo_allowed() && s.pdo_allowed());
        assert_eq!(s.on_command(NmtCommand::Start), NmtAction::None);
        assert_eq!(
            s.on_command(NmtCommand::Stop),
            NmtAction::StateChanged(NmtState::Stopped)
        );
        assert!(!s.sdo_allowed() && !s.pdo_allowed());
        assert_eq!(
            s.on_command(NmtCommand::EnterPreOperational),
            NmtAction::StateChanged(NmtState::PreOperational)
        );
        assert_eq!(
            s.on_command(NmtCommand::Stop),
            NmtAction::StateChanged(NmtState::Stopped)
        );
        assert_eq!(
            s.on_command(NmtCommand::Start),
            NmtAction::StateChanged(NmtState::Operational)
        );
    }

    #[test]
    fn resets_go_through_initialising_and_boot_again() {
        let mut s = slave();
        s.boot();
        s.on_command(NmtCommand::Start);
        assert_eq!(
            s.on_command(NmtCommand::ResetNode),
            NmtAction::ResetApplication
        );
        assert_eq!(s.state(), NmtState::Initialising);
        let f = s.boot();
        assert_eq!((f.id(), f.data()), (0x703, &[0u8][..]));
        assert_eq!(s.state(), NmtState::PreOperational);
        s.on_command(NmtCommand::Stop);
        assert_eq!(
            s.on_command(NmtCommand::ResetCommunication),
            NmtAction::ResetCommunication
        );
        assert_eq!(s.state(), NmtState::Initialising);
        assert_eq!(s.boot().data(), &[0x00]);
    }

    #[test]
    fn on_frame_addressing() {
        let mut s = slave();
        s.boot();
        assert_eq!(s.on_frame(&encode_nmt(NmtCommand::Start, 4)), None);
        assert_eq!(
            s.on_frame(&encode_nmt(NmtCommand::Start, 3)),
            Some(NmtAction::StateChanged(NmtState::Operational))
        );
        assert_eq!(
            s.on_frame(&encode_nmt(NmtCommand::Stop, 0)),
            Some(NmtAction::StateChanged(NmtState::Stopped))
        );
        assert_eq!(s.on_frame(&CanFrame::new(0x603, &[0x01, 0]).unwrap()), None);
    }

    #[test]
    fn fuzz_no_panic() {
        let mut rng = Rng(0x1234_5678_9abc_def1);
        let mut s = slave();
        s.boot();
        for _ in 0..20_000 {
            let len = rng.below(9) as usize;
            let mut d = [0u8; 8];
            for b in d.iter_mut() {
                *b = rng.next_u64() as u8;
            }
            // Bias towards id 0 so the decoder is exercised.
            let id = if rng.below(2) == 0 {
                0
            } else {
                rng.below(0x800) as u16
            };
            let f = CanFrame::new(id, &d[..len]).unwrap();
            let _ = s.on_frame(&f);
            let _ = decode_nmt(&f);
            if s.state() == NmtState::Initialising {
                s.boot();
            }
        }
    }
}
