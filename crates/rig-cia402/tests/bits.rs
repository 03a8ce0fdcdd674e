//! The named controlword and statusword bits mean what CiA 402 says: words built from them
//! command the state machine and describe its states (mutation testing, issue 33, found the
//! bit constants unpinned).

use rig_cia402::{Command, Controlword, Drive402, DriveConfig, PowerState, Statusword};

use PowerState as S;

const EV: u16 = Controlword::ENABLE_VOLTAGE_BIT;
const QS: u16 = Controlword::QUICK_STOP_BIT;
const SO: u16 = Controlword::SWITCH_ON_BIT;
const EO: u16 = Controlword::ENABLE_OPERATION_BIT;

#[test]
fn controlwords_built_from_the_bits_drive_the_state_machine() {
    assert_eq!(Controlword(EV | QS), Controlword::SHUTDOWN);
    assert_eq!(Controlword(EV | QS | SO), Controlword::SWITCH_ON);
    assert_eq!(
        Controlword(EV | QS | SO | EO),
        Controlword::ENABLE_OPERATION
    );
    assert_eq!(Controlword(EV), Controlword::QUICK_STOP);
    assert_eq!(
        Controlword(Controlword::FAULT_RESET_BIT),
        Controlword::FAULT_RESET
    );
    let mut d = Drive402::with_config(DriveConfig::default()).unwrap();
    d.init_done();
    for (cw, to) in [
        (EV | QS, S::ReadyToSwitchOn),
        (EV | QS | SO, S::SwitchedOn),
        (EV | QS | SO | EO, S::OperationEnabled),
        (EV | SO | EO, S::QuickStopActive),
    ] {
        assert_eq!(d.on_controlword(cw).state(), to, "{cw:#06x}");
    }
    // Halt (bit 8) is not a device control command.
    let cw = Controlword(EV | QS | SO | EO | Controlword::HALT_BIT);
    assert!(cw.halt() && !cw.fault_reset());
    assert_eq!(cw.command(), Command::EnableOperation);
    assert!(Controlword(Controlword::FAULT_RESET_BIT | 0x0100).fault_reset());
    assert!(!Controlword(0x0100).fault_reset());
    assert!(!Controlword(0x0080).halt());
}

#[test]
fn statusword_bits_describe_the_drive_states() {
    type W = Statusword;
    let cases = [
        (S::SwitchOnDisabled, W::SWITCH_ON_DISABLED),
        (S::ReadyToSwitchOn, W::READY_TO_SWITCH_ON | W::QUICK_STOP),
        (
            S::SwitchedOn,
            W::READY_TO_SWITCH_ON | W::SWITCHED_ON | W::QUICK_STOP,
        ),
        (
            S::OperationEnabled,
            W::READY_TO_SWITCH_ON | W::SWITCHED_ON | W::OPERATION_ENABLED | W::QUICK_STOP,
        ),
        (
            S::QuickStopActive,
            W::READY_TO_SWITCH_ON | W::SWITCHED_ON | W::OPERATION_ENABLED,
        ),
        (
            S::FaultReactionActive,
            W::READY_TO_SWITCH_ON | W::SWITCHED_ON | W::OPERATION_ENABLED | W::FAULT,
        ),
        (S::Fault, W::FAULT),
    ];
    for (s, bits) in cases {
        assert_eq!(s.statusword_bits(), bits, "{s:?}");
        assert_eq!(Statusword(bits).power_state(), Some(s), "{s:?}");
    }
    assert_eq!(W::STATE_MASK, 0x006F);
    // The drive's statusword: voltage enabled from Ready to Switch On on, remote from the
    // config, warning / target reached / internal limit passed through from the caller.
    let mut d = Drive402::with_config(DriveConfig::default()).unwrap();
    d.init_done();
    let sod = Statusword(d.statusword(0));
    assert!(!sod.has(W::VOLTAGE_ENABLED) && sod.has(W::REMOTE));
    d.on_controlword(0x0006);
    let extra = W::WARNING | W::TARGET_REACHED | W::INTERNAL_LIMIT_ACTIVE;
    let rtso = d.statusword(extra);
    assert_eq!(
        rtso,
        W::READY_TO_SWITCH_ON | W::QUICK_STOP | W::VOLTAGE_ENABLED | W::REMOTE | extra
    );
    // CiA 402 bit positions of the pass-through bits (7, 10, 11) and remote (9).
    assert_eq!(extra | W::REMOTE, 0x0E80);
    assert_eq!(W::VOLTAGE_ENABLED, 0x0010);
    // `has` needs every bit of the mask.
    assert!(Statusword(0x0027).has(0x0007));
    assert!(!Statusword(0x0023).has(0x0007));
}

#[test]
fn raw_values_and_goals_read_back() {
    assert_eq!(Statusword(0x1234).bits(), 0x1234);
    assert_eq!(Controlword(0x4321).bits(), 0x4321);
    let mut seq = rig_cia402::EnableSequencer::new();
    assert_eq!(seq.goal(), rig_cia402::SequencerGoal::Disable);
    seq.request_enable();
    assert_eq!(seq.goal(), rig_cia402::SequencerGoal::Enable);
    seq.request_quick_stop();
    assert_eq!(seq.goal(), rig_cia402::SequencerGoal::QuickStop);
}
