//! NMT behaviour that mutation testing found unpinned (issue 33): the services each state
//! allows (CiA 301 table 84), every command specifier on the wire, the node-id range of an
//! NMT frame and the slave's own id.

use rig_canopen::nmt::{decode_nmt, encode_nmt, NmtAction, NmtCommand, NmtSlave, NmtState};
use rig_canopen::{CanFrame, CanOpenError, NodeId};

const STATES: [NmtState; 4] = [
    NmtState::Initialising,
    NmtState::PreOperational,
    NmtState::Operational,
    NmtState::Stopped,
];

#[test]
fn services_allowed_per_state_follow_cia301_table_84() {
    // (state, PDO, SDO, EMCY, SYNC)
    let table = [
        (NmtState::Initialising, false, false, false, false),
        (NmtState::PreOperational, false, true, true, true),
        (NmtState::Operational, true, true, true, true),
        (NmtState::Stopped, false, false, false, false),
    ];
    for (s, pdo, sdo, emcy, sync) in table {
        assert_eq!(s.pdo_allowed(), pdo, "{s:?} PDO");
        assert_eq!(s.sdo_allowed(), sdo, "{s:?} SDO");
        assert_eq!(s.emcy_allowed(), emcy, "{s:?} EMCY");
        assert_eq!(s.sync_allowed(), sync, "{s:?} SYNC");
    }
}

#[test]
fn every_command_specifier_decodes_and_others_are_refused() {
    let cmds = [
        (0x01, NmtCommand::Start),
        (0x02, NmtCommand::Stop),
        (0x80, NmtCommand::EnterPreOperational),
        (0x81, NmtCommand::ResetNode),
        (0x82, NmtCommand::ResetCommunication),
    ];
    for (byte, cmd) in cmds {
        assert_eq!(NmtCommand::from_byte(byte), Ok(cmd));
        let f = CanFrame::new(0, &[byte, 9]).expect("valid frame");
        assert_eq!(decode_nmt(&f), Ok((cmd, 9)));
        assert_eq!(encode_nmt(cmd, 9).data(), &[byte, 9]);
    }
    for byte in 0..=255u8 {
        if !cmds.iter().any(|&(b, _)| b == byte) {
            assert_eq!(
                NmtCommand::from_byte(byte),
                Err(CanOpenError::UnknownNmtCommand(byte))
            );
        }
    }
}

#[test]
fn nmt_frames_address_nodes_0_to_127_only() {
    for node in [0u8, 1, 126, 127] {
        let f = encode_nmt(NmtCommand::Start, node);
        assert_eq!(decode_nmt(&f), Ok((NmtCommand::Start, node)));
    }
    for node in [128u8, 200, 255] {
        let f = encode_nmt(NmtCommand::Start, node);
        assert_eq!(decode_nmt(&f), Err(CanOpenError::InvalidNodeId(node)));
    }
}

#[test]
fn slave_reports_its_own_node_id_and_answers_only_to_it() {
    for id in [1u8, 42, 127] {
        let node = NodeId::new(id).expect("valid node id");
        let mut s = NmtSlave::new(node);
        assert_eq!(s.node(), node);
        s.boot();
        let other = if id == 127 { 1 } else { id + 1 };
        assert_eq!(s.on_frame(&encode_nmt(NmtCommand::Start, other)), None);
        assert_eq!(s.state(), NmtState::PreOperational);
        assert_eq!(
            s.on_frame(&encode_nmt(NmtCommand::Start, id)),
            Some(NmtAction::StateChanged(NmtState::Operational))
        );
    }
}

#[test]
fn in_initialising_only_resets_are_honoured() {
    let node = NodeId::new(5).expect("valid node id");
    for cmd in [
        NmtCommand::Start,
        NmtCommand::Stop,
        NmtCommand::EnterPreOperational,
    ] {
        let mut s = NmtSlave::new(node);
        assert_eq!(s.on_command(cmd), NmtAction::None, "{cmd:?}");
        assert_eq!(s.state(), NmtState::Initialising);
    }
    let mut s = NmtSlave::new(node);
    assert_eq!(
        s.on_command(NmtCommand::ResetNode),
        NmtAction::ResetApplication
    );
    assert_eq!(s.state(), NmtState::Initialising);
}

#[test]
fn heartbeat_bytes_of_every_state() {
    let bytes = [0x00u8, 0x7F, 0x05, 0x04];
    for (s, b) in STATES.into_iter().zip(bytes) {
        assert_eq!(s.heartbeat_byte(), b, "{s:?}");
        // The node-guarding toggle bit (bit 7) is ignored.
        assert_eq!(NmtState::from_heartbeat_byte(b | 0x80), Ok(s));
    }
    assert_eq!(
        NmtState::from_heartbeat_byte(0x01),
        Err(CanOpenError::UnknownNmtState(0x01))
    );
}
