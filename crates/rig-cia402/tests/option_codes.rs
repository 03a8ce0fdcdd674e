//! Option codes changed at run time (SDO writes of 0x605A, 0x605B, 0x605C, 0x605E) must
//! change what the drive does at its next stop: found unpinned by mutation testing
//! (issue 33), e.g. an ignored 0x605B = 1 disabled at once instead of ramping first.

use rig_cia402::{
    Command, DisableOption, Drive402, DriveConfig, FaultReactionOption, Motion, PowerState,
    QuickStopOption, StopRamp, Transition,
};

use PowerState as S;

/// A drive in Operation Enabled with the default config (all option codes "at once" /
/// quick stop ramp).
fn enabled() -> Drive402 {
    let mut d = Drive402::with_config(DriveConfig::default()).expect("valid config");
    d.init_done();
    for cw in [0x0006, 0x0007, 0x000F] {
        d.on_controlword(cw);
    }
    assert_eq!(d.state(), S::OperationEnabled);
    d
}

#[test]
fn shutdown_option_1_written_at_run_time_ramps_before_transition_8() {
    let mut d = enabled();
    d.set_shutdown_option(DisableOption::SlowDownRamp);
    assert_eq!(d.config().shutdown_option, DisableOption::SlowDownRamp);
    // Shutdown: the drive keeps power and decelerates on the slow down ramp first.
    assert_eq!(
        d.on_controlword(0x0006),
        Transition::Held(S::OperationEnabled)
    );
    assert!(d.power_enabled());
    assert!(d.disable_pending());
    assert_eq!(d.motion(), Motion::Stop(StopRamp::SlowDown));
    assert_eq!(
        d.stop_done(),
        Transition::Taken {
            number: 8,
            from: S::OperationEnabled,
            to: S::ReadyToSwitchOn
        }
    );
    assert!(!d.power_enabled());
    // Written back to 0: the next shutdown disables at once.
    let mut d = enabled();
    d.set_shutdown_option(DisableOption::SlowDownRamp);
    d.set_shutdown_option(DisableOption::DisableDrive);
    assert_eq!(d.on_controlword(0x0006).state(), S::ReadyToSwitchOn);
    assert_eq!(d.motion(), Motion::Off);
}

#[test]
fn disable_operation_option_1_written_at_run_time_ramps_before_transition_5() {
    let mut d = enabled();
    d.set_disable_operation_option(DisableOption::SlowDownRamp);
    assert_eq!(
        d.config().disable_operation_option,
        DisableOption::SlowDownRamp
    );
    assert_eq!(
        d.on_controlword(0x0007),
        Transition::Held(S::OperationEnabled)
    );
    assert!(d.disable_pending());
    assert_eq!(d.motion(), Motion::Stop(StopRamp::SlowDown));
    assert_eq!(d.stop_done().state(), S::SwitchedOn);
    // The shutdown option is separate: still at once.
    let mut d = enabled();
    d.set_disable_operation_option(DisableOption::SlowDownRamp);
    assert_eq!(d.on_controlword(0x0006).state(), S::ReadyToSwitchOn);
}

#[test]
fn quick_stop_option_written_at_run_time_applies_at_the_next_quick_stop() {
    // Code 0: no ramp, straight to Switch On Disabled.
    let mut d = enabled();
    d.set_quick_stop_option(QuickStopOption::DisableDrive);
    assert_eq!(d.config().quick_stop_option, QuickStopOption::DisableDrive);
    assert_eq!(d.on_controlword(0x0002).state(), S::SwitchOnDisabled);
    assert!(!d.power_enabled());
    // Code 6: ramp, then hold in Quick Stop Active; Enable Operation re-enables (16).
    let mut d = enabled();
    d.set_quick_stop_option(QuickStopOption::QuickStopRampStay);
    assert_eq!(d.on_controlword(0x0002).state(), S::QuickStopActive);
    assert_eq!(d.motion(), Motion::Stop(StopRamp::QuickStop));
    assert_eq!(d.stop_done(), Transition::Held(S::QuickStopActive));
    assert_eq!(d.motion(), Motion::Hold);
    assert_eq!(d.on_controlword(0x000F).state(), S::OperationEnabled);
    // Code 1: slow down ramp, then Switch On Disabled.
    let mut d = enabled();
    d.set_quick_stop_option(QuickStopOption::SlowDownRamp);
    d.on_controlword(0x0002);
    assert_eq!(d.motion(), Motion::Stop(StopRamp::SlowDown));
    assert_eq!(d.stop_done().state(), S::SwitchOnDisabled);
}

#[test]
fn fault_reaction_option_written_at_run_time_applies_at_the_next_fault() {
    let mut d = enabled();
    d.set_fault_reaction_option(FaultReactionOption::Coast);
    assert_eq!(d.config().fault_reaction_option, FaultReactionOption::Coast);
    d.on_fault(0x5000);
    assert_eq!(d.motion(), Motion::Off);
    let mut d = enabled();
    d.set_fault_reaction_option(FaultReactionOption::SlowDownRamp);
    d.on_fault(0x5000);
    assert_eq!(d.motion(), Motion::Stop(StopRamp::SlowDown));
    assert_eq!(d.stop_done().state(), S::Fault);
}

#[test]
fn quick_stop_ramp_is_not_cut_by_the_master_holding_quick_stop() {
    let mut d = enabled();
    assert_eq!(d.command(Command::QuickStop).state(), S::QuickStopActive);
    assert!(d.quick_stop_ramp_active());
    for _ in 0..5 {
        assert_eq!(
            d.on_controlword(0x0002),
            Transition::Held(S::QuickStopActive)
        );
        assert!(d.quick_stop_ramp_active());
    }
    assert_eq!(d.quick_stop_done().state(), S::SwitchOnDisabled);
    assert!(!d.quick_stop_ramp_active());
}

#[test]
fn option_codes_read_back_as_their_object_values() {
    // What an SDO upload of 0x605A / 0x605E / 0x605B / 0x605C returns.
    for v in 0..=8 {
        assert_eq!(QuickStopOption::try_from(v).unwrap().as_i16(), v);
    }
    for v in 0..=4 {
        assert_eq!(FaultReactionOption::try_from(v).unwrap().as_i16(), v);
    }
    for v in 0..=1 {
        assert_eq!(DisableOption::try_from(v).unwrap().as_i16(), v);
    }
    assert_eq!(QuickStopOption::default().as_i16(), 2);
}

#[test]
fn a_zero_fault_reaction_time_is_valid_and_ends_the_reaction_at_the_first_step() {
    let c = DriveConfig {
        fault_reaction_time_s: Some(0.0),
        ..DriveConfig::default()
    };
    assert_eq!(c.validate(), Ok(()));
    let mut d = Drive402::with_config(c).expect("0 s is a valid reaction time");
    d.init_done();
    d.on_fault(0x3210);
    assert_eq!(d.step(0.0).state(), S::Fault);
}

#[test]
fn stop_done_while_holding_in_quick_stop_active_is_ignored() {
    let mut d = enabled();
    d.set_quick_stop_option(QuickStopOption::QuickStopRampStay);
    d.on_controlword(0x0002);
    assert_eq!(d.stop_done(), Transition::Held(S::QuickStopActive));
    // Holding at rest: no stop is running, so there is nothing to complete.
    assert_eq!(d.stop_done(), Transition::Ignored(S::QuickStopActive));
    assert_eq!(d.motion(), Motion::Hold);
    // Option written to 2 while holding: still no stop running; the drive keeps holding
    // instead of dropping to Switch On Disabled.
    d.set_quick_stop_option(QuickStopOption::QuickStopRamp);
    assert_eq!(d.stop_done(), Transition::Ignored(S::QuickStopActive));
    assert!(d.power_enabled());
}
