//! The drive side of the CiA 402 power state machine.

use crate::controlword::{Command, Controlword};
use crate::statusword::{PowerState, Statusword};
use crate::Cia402Error;

/// Quick stop option code (object 0x605A), values 0..=8 of CiA 402.
///
/// The emulator does the ramp itself; this crate only needs to know whether the drive
/// stays in Quick Stop Active after the stop (5-8) or leaves to Switch On Disabled (1-4),
/// and whether it drops power at once (0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(i16)]
pub enum QuickStopOption {
    /// 0: disable the drive function at once (coast); goes to Switch On Disabled.
    DisableDrive = 0,
    /// 1: slow down on the slow down ramp, then Switch On Disabled.
    SlowDownRamp = 1,
    /// 2: slow down on the quick stop ramp, then Switch On Disabled (CiA 402 default).
    #[default]
    QuickStopRamp = 2,
    /// 3: slow down on the current limit, then Switch On Disabled.
    CurrentLimit = 3,
    /// 4: slow down on the voltage limit, then Switch On Disabled.
    VoltageLimit = 4,
    /// 5: slow down on the slow down ramp and stay in Quick Stop Active.
    SlowDownRampStay = 5,
    /// 6: slow down on the quick stop ramp and stay in Quick Stop Active.
    QuickStopRampStay = 6,
    /// 7: slow down on the current limit and stay in Quick Stop Active.
    CurrentLimitStay = 7,
    /// 8: slow down on the voltage limit and stay in Quick Stop Active.
    VoltageLimitStay = 8,
}

impl QuickStopOption {
    /// True for codes 5-8: after the stop the drive holds in Quick Stop Active, and
    /// Enable Operation (transition 16) returns it to Operation Enabled.
    pub const fn stays_in_quick_stop(self) -> bool {
        (self as i16) >= 5
    }

    /// The object value.
    pub const fn as_i16(self) -> i16 {
        self as i16
    }
}

impl TryFrom<i16> for QuickStopOption {
    type Error = Cia402Error;

    /// RT-safe.
    fn try_from(v: i16) -> Result<Self, Self::Error> {
        Ok(match v {
            0 => Self::DisableDrive,
            1 => Self::SlowDownRamp,
            2 => Self::QuickStopRamp,
            3 => Self::CurrentLimit,
            4 => Self::VoltageLimit,
            5 => Self::SlowDownRampStay,
            6 => Self::QuickStopRampStay,
            7 => Self::CurrentLimitStay,
            8 => Self::VoltageLimitStay,
            other => return Err(Cia402Error::UnsupportedQuickStopOption(other)),
        })
    }
}

impl QuickStopOption {
    /// The deceleration of the stop, `None` for code 0 (disable at once). Voltage limit
    /// (4, 8) is treated as current limit (the emulated power stage has no DC-link model).
    pub const fn ramp(self) -> Option<StopRamp> {
        match self {
            Self::DisableDrive => None,
            Self::SlowDownRamp | Self::SlowDownRampStay => Some(StopRamp::SlowDown),
            Self::QuickStopRamp | Self::QuickStopRampStay => Some(StopRamp::QuickStop),
            Self::CurrentLimit
            | Self::CurrentLimitStay
            | Self::VoltageLimit
            | Self::VoltageLimitStay => Some(StopRamp::CurrentLimit),
        }
    }
}

/// How a stop decelerates the motor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StopRamp {
    /// The slow down ramp: profile deceleration 0x6084.
    SlowDown,
    /// The quick stop ramp: quick stop deceleration 0x6085.
    QuickStop,
    /// As fast as the current (torque) limit allows (also used for "voltage limit").
    CurrentLimit,
}

/// Fault reaction option code (object 0x605E), values 0..=4 of CiA 402.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(i16)]
pub enum FaultReactionOption {
    /// 0: disable the drive function, the motor is free to rotate (coast).
    Coast = 0,
    /// 1: slow down on the slow down ramp.
    SlowDownRamp = 1,
    /// 2: slow down on the quick stop ramp (CiA 402 default).
    #[default]
    QuickStopRamp = 2,
    /// 3: slow down on the current limit.
    CurrentLimit = 3,
    /// 4: slow down on the voltage limit (treated as current limit).
    VoltageLimit = 4,
}

impl FaultReactionOption {
    /// The deceleration of the reaction, `None` for coast.
    pub const fn ramp(self) -> Option<StopRamp> {
        match self {
            Self::Coast => None,
            Self::SlowDownRamp => Some(StopRamp::SlowDown),
            Self::QuickStopRamp => Some(StopRamp::QuickStop),
            Self::CurrentLimit | Self::VoltageLimit => Some(StopRamp::CurrentLimit),
        }
    }
    /// The object value.
    pub const fn as_i16(self) -> i16 {
        self as i16
    }
}

impl TryFrom<i16> for FaultReactionOption {
    type Error = Cia402Error;

    /// RT-safe.
    fn try_from(v: i16) -> Result<Self, Self::Error> {
        Ok(match v {
            0 => Self::Coast,
            1 => Self::SlowDownRamp,
            2 => Self::QuickStopRamp,
            3 => Self::CurrentLimit,
            4 => Self::VoltageLimit,
            other => return Err(Cia402Error::UnsupportedOptionCode(other)),
        })
    }
}

/// Shutdown option code (0x605B) and disable operation option code (0x605C), values 0..=1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(i16)]
pub enum DisableOption {
    /// 0: disable the drive function at once.
    #[default]
    DisableDrive = 0,
    /// 1: slow down with the slow down ramp (0x6084), then disable the drive function.
    SlowDownRamp = 1,
}

impl DisableOption {
    /// The object value.
    pub const fn as_i16(self) -> i16 {
        self as i16
    }
}

impl TryFrom<i16> for DisableOption {
    type Error = Cia402Error;

    /// RT-safe.
    fn try_from(v: i16) -> Result<Self, Self::Error> {
        match v {
            0 => Ok(Self::DisableDrive),
            1 => Ok(Self::SlowDownRamp),
            other => Err(Cia402Error::UnsupportedOptionCode(other)),
        }
    }
}

/// Abort connection option code (object 0x6007): the reaction to a loss of the
/// communication with the master (heartbeat, SYNC, RPDO deadline).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(i16)]
pub enum AbortConnectionOption {
    /// 0: no action.
    NoAction = 0,
    /// 1: fault signal (Fault Reaction Active with the 0x605E reaction, then Fault).
    #[default]
    Fault = 1,
    /// 2: disable voltage command (transitions 7/9/10/12).
    DisableVoltage = 2,
    /// 3: quick stop command (transition 11 from Operation Enabled, with the 0x605A stop).
    QuickStop = 3,
}

impl AbortConnectionOption {
    /// The object value.
    pub const fn as_i16(self) -> i16 {
        self as i16
    }
}

impl TryFrom<i16> for AbortConnectionOption {
    type Error = Cia402Error;

    /// RT-safe.
    fn try_from(v: i16) -> Result<Self, Self::Error> {
        Ok(match v {
            0 => Self::NoAction,
            1 => Self::Fault,
            2 => Self::DisableVoltage,
            3 => Self::QuickStop,
            other => return Err(Cia402Error::UnsupportedOptionCode(other)),
        })
    }
}

/// What the power stage must do now, by state and option codes ([`Drive402::motion`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Motion {
    /// No torque (the drive function is disabled).
    Off,
    /// Follow the command value of the mode of operation (Operation Enabled).
    Follow,
    /// Decelerate to rest on the ramp, then call [`Drive402::stop_done`]: quick stop
    /// (Quick Stop Active), fault reaction (Fault Reaction Active), or a shutdown / disable
    /// operation with option code 1 (still Operation Enabled until the stop is done).
    Stop(StopRamp),
    /// Hold at rest with torque (Quick Stop Active after the stop, codes 5-8).
    Hold,
}

/// Configuration of one [`Drive402`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveConfig {
    /// Object 0x605A.
    pub quick_stop_option: QuickStopOption,
    /// Duration of the fault reaction when [`Drive402::step`] is used to complete it, in
    /// seconds. `None`: the reaction ends only on [`Drive402::fault_reaction_done`].
    pub fault_reaction_time_s: Option<f64>,
    /// Whether Enable Operation (0x000F) in Ready to Switch On does "switch on + enable
    /// operation" (transition 3 then 4), as IEC 61800-7-201 allows. If false it is ignored.
    pub combined_switch_on_enable: bool,
    /// Value of statusword bit 9 (remote).
    pub remote: bool,
    /// Object 0x605E: how Fault Reaction Active stops the motor ([`Drive402::motion`]).
    pub fault_reaction_option: FaultReactionOption,
    /// Object 0x605B: shutdown (transition 8) at once or after the slow down ramp.
    /// The default here is 0 (at once, CiA 402's default).
    pub shutdown_option: DisableOption,
    /// Object 0x605C: disable operation (transition 5) at once or after the slow down
    /// ramp. The default here is 0 (at once) so that the bare state machine keeps the
    /// transition table; CiA 402's default (1) is what the emulated drive's OD holds.
    pub disable_operation_option: DisableOption,
}

impl Default for DriveConfig {
    fn default() -> Self {
        Self {
            quick_stop_option: QuickStopOption::QuickStopRamp,
            fault_reaction_time_s: None,
            combined_switch_on_enable: true,
            remote: true,
            fault_reaction_option: FaultReactionOption::QuickStopRamp,
            shutdown_option: DisableOption::DisableDrive,
            disable_operation_option: DisableOption::DisableDrive,
        }
    }
}

impl DriveConfig {
    /// Checks the values that can be wrong.
    pub fn validate(&self) -> Result<(), Cia402Error> {
        match self.fault_reaction_time_s {
            Some(t) if !t.is_finite() || t < 0.0 => Err(Cia402Error::InvalidConfig(
                "fault_reaction_time_s must be finite and >= 0",
            )),
            _ => Ok(()),
        }
    }
}

/// What a call on [`Drive402`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// The state changed by CiA 402 transition `number`. When one call chains two
    /// transitions (3+4 for "switch on + enable operation", 11+12 for quick stop option 0)
    /// `number` is the last of them and `from` the state before the first.
    Taken {
        /// Transition number of CiA 402 (1-16).
        number: u8,
        /// State before.
        from: PowerState,
        /// State after.
        to: PowerState,
    },
    /// A valid command or event that keeps the current state (e.g. Enable Operation in
    /// Operation Enabled, or a step that did not complete anything).
    Held(PowerState),
    /// The command or event is not valid in the current state; nothing changed.
    Ignored(PowerState),
}

impl Transition {
    /// The state after the call.
    pub const fn state(self) -> PowerState {
        match self {
            Transition::Taken { to, .. } => to,
            Transition::Held(s) | Transition::Ignored(s) => s,
        }
    }
}

/// The drive-side CiA 402 power state machine of one axis.
///
/// The owner (the plant emulator) feeds it controlwords and events and asks it whether
/// torque may be applied. Every method is RT-safe: no allocation, no panics.
#[derive(Debug, Clone)]
pub struct Drive402 {
    config: DriveConfig,
    state: PowerState,
    /// Bit 7 of the previous controlword, for the rising-edge rule of fault reset.
    prev_fault_reset: bool,
    /// Error code (0x603F) of the fault being handled; 0 when none.
    fault_code: u16,
    /// Time spent in Fault Reaction Active (for [`DriveConfig::fault_reaction_time_s`]).
    reaction_elapsed_s: f64,
    /// True while a quick stop ramp runs (Quick Stop Active, motion not yet stopped).
    quick_stop_ramping: bool,
    /// A shutdown (8) or disable operation (5) waiting for the slow down ramp (option 1).
    pending_disable: Option<(u8, PowerState)>,
    /// The fault came while power was enabled: the 0x605E ramp runs. A fault of a disabled
    /// drive has nothing to stop; its reaction is Off (the brake stays engaged).
    reaction_ramps: bool,
}

impl Default for Drive402 {
    fn default() -> Self {
        Self::new()
    }
}

impl Drive402 {
    /// A drive with the default [`DriveConfig`], in Not Ready to Switch On.
    pub fn new() -> Self {
        Self {
            config: DriveConfig::default(),
            state: PowerState::NotReadyToSwitchOn,
            prev_fault_reset: false,
            fault_code: 0,
            reaction_elapsed_s: 0.0,
            quick_stop_ramping: false,
            pending_disable: None,
            reaction_ramps: false,
        }
    }

    /// A drive with `config`, in Not Ready to Switch On.
    pub fn with_config(config: DriveConfig) -> Result<Self, Cia402Error> {
        config.validate()?;
        Ok(Self {
            config,
            ..Self::new()
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DriveConfig {
        &self.config
    }

    /// Changes the quick stop option code (an SDO write to 0x605A). Takes effect at the
    /// next quick stop. RT-safe.
    pub fn set_quick_stop_option(&mut self, option: QuickStopOption) {
        self.config.quick_stop_option = option;
    }

    /// Changes the fault reaction option code (0x605E). Takes effect at the next fault.
    /// RT-safe.
    pub fn set_fault_reaction_option(&mut self, option: FaultReactionOption) {
        self.config.fault_reaction_option = option;
    }

    /// Changes the shutdown option code (0x605B). RT-safe.
    pub fn set_shutdown_option(&mut self, option: DisableOption) {
        self.config.shutdown_option = option;
    }

    /// Changes the disable operation option code (0x605C). RT-safe.
    pub fn set_disable_operation_option(&mut self, option: DisableOption) {
        self.config.disable_operation_option = option;
    }

    /// The current state.
    pub fn state(&self) -> PowerState {
        self.state
    }

    /// Error code (0x603F) of the active fault; 0 when there is none.
    pub fn fault_code(&self) -> u16 {
        self.fault_code
    }

    /// Transition 1: initialisation finished. RT-safe.
    pub fn init_done(&mut self) -> Transition {
        match self.state {
            PowerState::NotReadyToSwitchOn => self.go(1, PowerState::SwitchOnDisabled),
            s => Transition::Ignored(s),
        }
    }

    /// Applies one received controlword (0x6040). Commands that are not valid in the
    /// current state are ignored and reported as [`Transition::Ignored`]. Fault reset acts
    /// only on a rising edge of bit 7 while in Fault; the edge is tracked across every
    /// controlword received, in any state. RT-safe.
    pub fn on_controlword(&mut self, cw: u16) -> Transition {
        let cw = Controlword(cw);
        let rising = cw.fault_reset() && !self.prev_fault_reset;
        self.prev_fault_reset = cw.fault_reset();
        self.apply(cw.command(), rising)
    }

    /// Applies a device control command raised inside the drive (not a received
    /// controlword), e.g. the disable voltage or quick stop of the abort connection option
    /// code 0x6007. It does not touch the fault reset edge tracking; a
    /// [`Command::FaultReset`] given here counts as an edge. RT-safe.
    pub fn command(&mut self, cmd: Command) -> Transition {
        self.apply(cmd, true)
    }

    fn apply(&mut self, cmd: Command, rising: bool) -> Transition {
        use PowerState as S;
        let state = self.state;
        match (state, cmd) {
            (S::Fault, Command::FaultReset) if rising => {
                self.fault_code = 0;
                self.go(15, S::SwitchOnDisabled)
            }
            // Initialising, reacting to a fault or in Fault: only the reset edge above counts.
            (S::NotReadyToSwitchOn | S::FaultReactionActive | S::Fault, _) => {
                Transition::Ignored(state)
            }
            // Bit 7 held high outside Fault: the table has no command for it.
            (_, Command::FaultReset) => Transition::Ignored(state),

            (S::SwitchOnDisabled, Command::Shutdown) => self.go(2, S::ReadyToSwitchOn),
            (S::SwitchOnDisabled, Command::DisableVoltage | Command::QuickStop) => {
                Transition::Held(state)
            }
            (S::SwitchOnDisabled, Command::SwitchOn | Command::EnableOperation) => {
                Transition::Ignored(state)
            }

            (S::ReadyToSwitchOn, Command::SwitchOn) => self.go(3, S::SwitchedOn),
            (S::ReadyToSwitchOn, Command::EnableOperation) => {
                if self.config.combined_switch_on_enable {
                    self.go_from(state, 4, S::OperationEnabled)
                } else {
                    Transition::Ignored(state)
                }
            }
            (S::ReadyToSwitchOn, Command::Shutdown) => Transition::Held(state),
            (S::ReadyToSwitchOn, Command::DisableVoltage | Command::QuickStop) => {
                self.go(7, S::SwitchOnDisabled)
            }

            (S::SwitchedOn, Command::EnableOperation) => self.go(4, S::OperationEnabled),
            (S::SwitchedOn, Command::Shutdown) => self.go(6, S::ReadyToSwitchOn),
            (S::SwitchedOn, Command::DisableVoltage | Command::QuickStop) => {
                self.go(10, S::SwitchOnDisabled)
            }
            (S::SwitchedOn, Command::SwitchOn) => Transition::Held(state),

            (S::OperationEnabled, Command::SwitchOn) => {
                self.disable_with(self.config.disable_operation_option, 5, S::SwitchedOn)
            }
            (S::OperationEnabled, Command::Shutdown) => {
                self.disable_with(self.config.shutdown_option, 8, S::ReadyToSwitchOn)
            }
            (S::OperationEnabled, Command::DisableVoltage) => self.go(9, S::SwitchOnDisabled),
            (S::OperationEnabled, Command::QuickStop) => {
                if self.config.quick_stop_option == QuickStopOption::DisableDrive {
                    // Option 0: no ramp, the drive function is disabled at once (11 then 12).
                    self.go_from(state, 12, S::SwitchOnDisabled)
                } else {
                    self.quick_stop_ramping = true;
                    self.go(11, S::QuickStopActive)
                }
            }
            (S::OperationEnabled, Command::EnableOperation) => {
                // Cancels a shutdown / disable operation still on its slow down ramp.
                self.pending_disable = None;
                Transition::Held(state)
            }

            (S::QuickStopActive, Command::DisableVoltage) => self.go(12, S::SwitchOnDisabled),
            (S::QuickStopActive, Command::EnableOperation)
                if self.config.quick_stop_option.stays_in_quick_stop() =>
            {
                self.go(16, S::OperationEnabled)
            }
            (S::QuickStopActive, Command::QuickStop) => Transition::Held(state),
            (S::QuickStopActive, _) => Transition::Ignored(state),
        }
    }

    /// The quick stop ramp has brought the motion to rest. For option codes 1-4 this is
    /// transition 12 to Switch On Disabled; for 5-8 the drive stays in Quick Stop Active,
    /// holding. Ignored outside Quick Stop Active. RT-safe.
    pub fn quick_stop_done(&mut self) -> Transition {
        if self.state != PowerState::QuickStopActive {
            return Transition::Ignored(self.state);
        }
        self.quick_stop_ramping = false;
        if self.config.quick_stop_option.stays_in_quick_stop() {
            Transition::Held(self.state)
        } else {
            self.go(12, PowerState::SwitchOnDisabled)
        }
    }

    /// What the power stage must do now (see [`Motion`]). RT-safe.
    pub fn motion(&self) -> Motion {
        match self.state {
            PowerState::OperationEnabled => match self.pending_disable {
                Some(_) => Motion::Stop(StopRamp::SlowDown),
                None => Motion::Follow,
            },
            PowerState::QuickStopActive => {
                if self.quick_stop_ramping {
                    match self.config.quick_stop_option.ramp() {
                        Some(r) => Motion::Stop(r),
                        None => Motion::Off,
                    }
                } else {
                    Motion::Hold
                }
            }
            PowerState::FaultReactionActive => match self.config.fault_reaction_option.ramp() {
                Some(r) if self.reaction_ramps => Motion::Stop(r),
                _ => Motion::Off,
            },
            _ => Motion::Off,
        }
    }

    /// True while a shutdown or disable operation waits for the slow down ramp
    /// (0x605B / 0x605C = 1); the state is still Operation Enabled. RT-safe.
    pub fn disable_pending(&self) -> bool {
        self.state == PowerState::OperationEnabled && self.pending_disable.is_some()
    }

    /// The stop that [`Self::motion`] asked for ([`Motion::Stop`], or [`Motion::Off`] in
    /// Fault Reaction Active for coast) is complete: quick stop done (12, or held for
    /// 5-8), fault reaction done (14), or the pending shutdown (8) / disable operation (5).
    /// Ignored otherwise. RT-safe.
    pub fn stop_done(&mut self) -> Transition {
        match self.state {
            PowerState::QuickStopActive if self.quick_stop_ramping => self.quick_stop_done(),
            PowerState::FaultReactionActive => self.fault_reaction_done(),
            PowerState::OperationEnabled => match self.pending_disable.take() {
                Some((number, to)) => self.go(number, to),
                None => Transition::Ignored(self.state),
            },
            s => Transition::Ignored(s),
        }
    }

    fn disable_with(&mut self, option: DisableOption, number: u8, to: PowerState) -> Transition {
        match option {
            DisableOption::DisableDrive => self.go(number, to),
            DisableOption::SlowDownRamp => {
                self.pending_disable = Some((number, to));
                Transition::Held(self.state)
            }
        }
    }

    /// Transition 13: a fault occurred (from any state). `code` goes to 0x603F. A fault
    /// while already reacting or in Fault is ignored and the first code is kept. RT-safe.
    pub fn on_fault(&mut self, code: u16) -> Transition {
        match self.state {
            PowerState::FaultReactionActive | PowerState::Fault => Transition::Ignored(self.state),
            _ => {
                self.fault_code = code;
                self.reaction_elapsed_s = 0.0;
                self.reaction_ramps = self.power_enabled();
                self.go(13, PowerState::FaultReactionActive)
            }
        }
    }

    /// Transition 14: the fault reaction is complete. Ignored outside Fault Reaction
    /// Active. RT-safe.
    pub fn fault_reaction_done(&mut self) -> Transition {
        match self.state {
            PowerState::FaultReactionActive => self.go(14, PowerState::Fault),
            s => Transition::Ignored(s),
        }
    }

    /// Advances time by `dt_s`. Completes the fault reaction (transition 14) once
    /// [`DriveConfig::fault_reaction_time_s`] has elapsed in Fault Reaction Active. A
    /// non-finite or negative `dt_s` counts as zero. RT-safe.
    pub fn step(&mut self, dt_s: f64) -> Transition {
        if self.state != PowerState::FaultReactionActive {
            return Transition::Held(self.state);
        }
        let Some(limit) = self.config.fault_reaction_time_s else {
            return Transition::Held(self.state);
        };
        if dt_s.is_finite() && dt_s > 0.0 {
            self.reaction_elapsed_s += dt_s;
        }
        if self.reaction_elapsed_s >= limit {
            self.go(14, PowerState::Fault)
        } else {
            Transition::Held(self.state)
        }
    }

    /// True if torque may be applied: in Operation Enabled and in Quick Stop Active (the
    /// ramp runs, or for codes 5-8 the drive holds at rest). RT-safe.
    pub fn power_enabled(&self) -> bool {
        matches!(
            self.state,
            PowerState::OperationEnabled | PowerState::QuickStopActive
        )
    }

    /// True while the quick stop ramp runs: the owner should decelerate the axis on its
    /// quick stop ramp and call [`Self::quick_stop_done`] at rest. RT-safe.
    pub fn quick_stop_ramp_active(&self) -> bool {
        self.state == PowerState::QuickStopActive && self.quick_stop_ramping
    }

    /// The statusword (0x6041). The state machine owns the state bits (0-3, 5, 6), voltage
    /// enabled (bit 4, set in Ready to Switch On, Switched On, Operation Enabled and Quick
    /// Stop Active) and remote (bit 9, from the config). Every other bit comes from
    /// `extra_bits`: warning (7), target reached (10), internal limit active (11), and
    /// mode- or manufacturer-specific bits. RT-safe.
    pub fn statusword(&self, extra_bits: u16) -> u16 {
        let owned = Statusword::STATE_MASK | Statusword::VOLTAGE_ENABLED | Statusword::REMOTE;
        let mut sw = (extra_bits & !owned) | self.state.statusword_bits();
        if matches!(
            self.state,
            PowerState::ReadyToSwitchOn
                | PowerState::SwitchedOn
                | PowerState::OperationEnabled
                | PowerState::QuickStopActive
        ) {
            sw |= Statusword::VOLTAGE_ENABLED;
        }
        if self.config.remote {
            sw |= Statusword::REMOTE;
        }
        sw
    }

    fn go(&mut self, number: u8, to: PowerState) -> Transition {
        let from = self.state;
        self.go_from(from, number, to)
    }

    fn go_from(&mut self, from: PowerState, number: u8, to: PowerState) -> Transition {
        if to != PowerState::QuickStopActive {
            self.quick_stop_ramping = false;
        }
        self.pending_disable = None;
        self.state = to;
        Transition::Taken { number, from, to }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use PowerState as S;

    /// Builds a drive in `target` by legal steps (test helper, shared with the sequencer
    /// tests).
    pub(crate) fn drive_in(target: PowerState, config: DriveConfig) -> Drive402 {
        let mut d = Drive402::with_config(config).unwrap();
        let path: &[u16] = match target {
            S::NotReadyToSwitchOn => return d,
            S::SwitchOnDisabled => &[],
            S::ReadyToSwitchOn => &[0x0006],
            S::SwitchedOn => &[0x0006, 0x0007],
            S::OperationEnabled => &[0x0006, 0x0007, 0x000F],
            S::QuickStopActive => &[0x0006, 0x0007, 0x000F, 0x0002],
            S::FaultReactionActive | S::Fault => &[0x0006, 0x0007, 0x000F],
        };
        d.init_done();
        for &cw in path {
            d.on_controlword(cw);
        }
        if matches!(target, S::FaultReactionActive | S::Fault) {
            d.on_fault(0x2310);
            if target == S::Fault {
                d.fault_reaction_done();
            }
        }
        assert_eq!(d.state(), target);
        d
    }

    fn taken(number: u8, from: PowerState, to: PowerState) -> Transition {
        Transition::Taken { number, from, to }
    }

    fn cfg() -> DriveConfig {
        DriveConfig::default()
    }

    #[test]
    fn starts_not_ready_and_init_done_is_transition_1() {
        let mut d = Drive402::new();
        assert_eq!(d.state(), S::NotReadyToSwitchOn);
        assert!(!d.power_enabled());
        assert_eq!(
            d.init_done(),
            taken(1, S::NotReadyToSwitchOn, S::SwitchOnDisabled)
        );
        assert_eq!(d.init_done(), Transition::Ignored(S::SwitchOnDisabled));
    }

    #[test]
    fn not_ready_ignores_every_controlword() {
        let mut d = Drive402::new();
        for cw in [0x0006, 0x0007, 0x000F, 0x0000, 0x0002, 0x0080] {
            assert_eq!(
                d.on_controlword(cw),
                Transition::Ignored(S::NotReadyToSwitchOn)
            );
        }
    }

    #[test]
    fn every_numbered_transition() {
        // (start state, controlword, expected transition number, end state)
        let cases: &[(PowerState, u16, u8, PowerState)] = &[
            (S::SwitchOnDisabled, 0x0006, 2, S::ReadyToSwitchOn),
            (S::ReadyToSwitchOn, 0x0007, 3, S::SwitchedOn),
            (S::SwitchedOn, 0x000F, 4, S::OperationEnabled),
            (S::OperationEnabled, 0x0007, 5, S::SwitchedOn),
            (S::SwitchedOn, 0x0006, 6, S::ReadyToSwitchOn),
            (S::ReadyToSwitchOn, 0x0000, 7, S::SwitchOnDisabled),
            (S::ReadyToSwitchOn, 0x0002, 7, S::SwitchOnDisabled),
            (S::OperationEnabled, 0x0006, 8, S::ReadyToSwitchOn),
            (S::OperationEnabled, 0x0000, 9, S::SwitchOnDisabled),
            (S::SwitchedOn, 0x0000, 10, S::SwitchOnDisabled),
            (S::SwitchedOn, 0x0002, 10, S::SwitchOnDisabled),
            (S::OperationEnabled, 0x0002, 11, S::QuickStopActive),
            (S::QuickStopActive, 0x0000, 12, S::SwitchOnDisabled),
        ];
        for &(from, cw, n, to) in cases {
            let mut d = drive_in(from, cfg());
            assert_eq!(
                d.on_controlword(cw),
                taken(n, from, to),
                "{from:?} + {cw:#06x}"
            );
            assert_eq!(d.state(), to);
        }
    }

    #[test]
    fn transition_12_after_quick_stop_ramp_for_codes_1_to_4() {
        for code in 1..=4 {
            let opt = QuickStopOption::try_from(code).unwrap();
            let mut d = drive_in(
                S::QuickStopActive,
                DriveConfig {
                    quick_stop_option: opt,
                    ..cfg()
                },
            );
            assert!(d.quick_stop_ramp_active());
            assert!(d.power_enabled(), "torque is applied while the ramp runs");
            // Enable Operation is not valid in QSA for codes 1-4.
            assert_eq!(
                d.on_controlword(0x000F),
                Transition::Ignored(S::QuickStopActive)
            );
            assert_eq!(
                d.quick_stop_done(),
                taken(12, S::QuickStopActive, S::SwitchOnDisabled)
            );
            assert!(!d.power_enabled());
            assert!(!d.quick_stop_ramp_active());
        }
    }

    #[test]
    fn codes_5_to_8_stay_in_quick_stop_and_transition_16_reenables() {
        for code in 5..=8 {
            let opt = QuickStopOption::try_from(code).unwrap();
            let mut d = drive_in(
                S::QuickStopActive,
                DriveConfig {
                    quick_stop_option: opt,
                    ..cfg()
                },
            );
            assert_eq!(d.quick_stop_done(), Transition::Held(S::QuickStopActive));
            assert!(!d.quick_stop_ramp_active());
            assert!(d.power_enabled(), "holding at rest in QSA keeps power");
            assert_eq!(
                d.on_controlword(0x000F),
                taken(16, S::QuickStopActive, S::OperationEnabled)
            );
        }
    }

    #[test]
    fn option_0_disables_at_once() {
        let mut d = drive_in(
            S::OperationEnabled,
            DriveConfig {
                quick_stop_option: QuickStopOption::DisableDrive,
                ..cfg()
            },
        );
        assert_eq!(
            d.on_controlword(0x0002),
            taken(12, S::OperationEnabled, S::SwitchOnDisabled)
        );
        assert!(!d.power_enabled());
    }

    #[test]
    fn combined_switch_on_enable_is_configurable() {
        let mut d = drive_in(S::ReadyToSwitchOn, cfg());
        assert_eq!(
            d.on_controlword(0x000F),
            taken(4, S::ReadyToSwitchOn, S::OperationEnabled)
        );
        let mut d = drive_in(
            S::ReadyToSwitchOn,
            DriveConfig {
                combined_switch_on_enable: false,
                ..cfg()
            },
        );
        assert_eq!(
            d.on_controlword(0x000F),
            Transition::Ignored(S::ReadyToSwitchOn)
        );
    }

    #[test]
    fn fault_transitions_13_14_15() {
        for s in PowerState::ALL {
            if matches!(s, S::FaultReactionActive | S::Fault) {
                continue;
            }
            let mut d = drive_in(s, cfg());
            assert_eq!(d.on_fault(0x7500), taken(13, s, S::FaultReactionActive));
            assert!(!d.power_enabled());
            assert_eq!(d.fault_code(), 0x7500);
            // A second fault keeps the first code.
            assert_eq!(
                d.on_fault(0x1234),
                Transition::Ignored(S::FaultReactionActive)
            );
            assert_eq!(d.fault_code(), 0x7500);
            assert_eq!(
                d.fault_reaction_done(),
                taken(14, S::FaultReactionActive, S::Fault)
            );
            assert_eq!(d.on_fault(0x1234), Transition::Ignored(S::Fault));
            d.on_controlword(0x0000);
            assert_eq!(
                d.on_controlword(0x0080),
                taken(15, S::Fault, S::SwitchOnDisabled)
            );
            assert_eq!(d.fault_code(), 0);
        }
    }

    #[test]
    fn step_completes_fault_reaction_after_configured_time() {
        let mut d = drive_in(
            S::OperationEnabled,
            DriveConfig {
                fault_reaction_time_s: Some(0.0105),
                ..cfg()
            },
        );
        d.on_fault(1);
        for _ in 0..10 {
            assert_eq!(d.step(0.001), Transition::Held(S::FaultReactionActive));
        }
        // Bad dt does not advance time.
        assert_eq!(d.step(f64::NAN), Transition::Held(S::FaultReactionActive));
        assert_eq!(d.step(-1.0), Transition::Held(S::FaultReactionActive));
        assert_eq!(d.step(0.001), taken(14, S::FaultReactionActive, S::Fault));
        assert_eq!(d.step(0.001), Transition::Held(S::Fault));
    }

    #[test]
    fn step_without_reaction_time_waits_for_the_event() {
        let mut d = drive_in(S::FaultReactionActive, cfg());
        for _ in 0..1000 {
            d.step(1.0);
        }
        assert_eq!(d.state(), S::FaultReactionActive);
    }

    #[test]
    fn invalid_config_is_rejected() {
        for t in [f64::NAN, -0.1, f64::INFINITY] {
            let c = DriveConfig {
                fault_reaction_time_s: Some(t),
                ..cfg()
            };
            assert!(Drive402::with_config(c).is_err());
        }
        assert_eq!(
            QuickStopOption::try_from(9),
            Err(Cia402Error::UnsupportedQuickStopOption(9))
        );
        assert_eq!(
            QuickStopOption::try_from(-1),
            Err(Cia402Error::UnsupportedQuickStopOption(-1))
        );
    }

    #[test]
    fn fault_reset_needs_a_rising_edge_in_fault() {
        // Bit 7 held high through the fault: no edge, no reset.
        let mut d = drive_in(S::OperationEnabled, cfg());
        d.on_fault(1);
        assert_eq!(
            d.on_controlword(0x0080),
            Transition::Ignored(S::FaultReactionActive)
        );
        d.fault_reaction_done();
        assert_eq!(d.on_controlword(0x0080), Transition::Ignored(S::Fault));
        assert_eq!(d.on_controlword(0x0080), Transition::Ignored(S::Fault));
        // Drop bit 7, raise it again: the edge resets.
        assert_eq!(d.on_controlword(0x0000), Transition::Ignored(S::Fault));
        assert_eq!(
            d.on_controlword(0x0080),
            taken(15, S::Fault, S::SwitchOnDisabled)
        );
        // Any low bits with the edge also reset (they are don't-care).
        let mut d = drive_in(S::Fault, cfg());
        assert_eq!(
            d.on_controlword(0x008F),
            taken(15, S::Fault, S::SwitchOnDisabled)
        );
        // And the reset does not carry over into enabling: 0x008F held is not a command.
        assert_eq!(
            d.on_controlword(0x008F),
            Transition::Ignored(S::SwitchOnDisabled)
        );
    }

    #[test]
    fn fault_reset_outside_fault_is_ignored() {
        for s in [
            S::SwitchOnDisabled,
            S::ReadyToSwitchOn,
            S::SwitchedOn,
            S::OperationEnabled,
        ] {
            let mut d = drive_in(s, cfg());
            assert_eq!(d.on_controlword(0x0080), Transition::Ignored(s));
            assert_eq!(d.state(), s);
        }
    }

    #[test]
    fn out_of_sequence_controlwords_are_ignored() {
        let cases: &[(PowerState, u16)] = &[
            (S::SwitchOnDisabled, 0x000F),
            (S::SwitchOnDisabled, 0x0007),
            (S::Fault, 0x0006),
            (S::Fault, 0x000F),
            (S::Fault, 0x0000),
            (S::FaultReactionActive, 0x0006),
            (S::FaultReactionActive, 0x0000),
            (S::QuickStopActive, 0x0006),
            (S::QuickStopActive, 0x0007),
            (S::QuickStopActive, 0x000F),
        ];
        for &(s, cw) in cases {
            let mut d = drive_in(s, cfg());
            assert_eq!(
                d.on_controlword(cw),
                Transition::Ignored(s),
                "{s:?} + {cw:#06x}"
            );
            assert_eq!(d.state(), s);
        }
    }

    #[test]
    fn holding_commands_keep_the_state() {
        let cases: &[(PowerState, u16)] = &[
            (S::SwitchOnDisabled, 0x0000),
            (S::SwitchOnDisabled, 0x0002),
            (S::ReadyToSwitchOn, 0x0006),
            (S::SwitchedOn, 0x0007),
            (S::OperationEnabled, 0x000F),
            (S::QuickStopActive, 0x0002),
        ];
        for &(s, cw) in cases {
            let mut d = drive_in(s, cfg());
            assert_eq!(d.on_controlword(cw), Transition::Held(s));
        }
    }

    #[test]
    fn quick_stop_done_outside_qsa_is_ignored() {
        let mut d = drive_in(S::OperationEnabled, cfg());
        assert_eq!(
            d.quick_stop_done(),
            Transition::Ignored(S::OperationEnabled)
        );
        assert_eq!(
            d.fault_reaction_done(),
            Transition::Ignored(S::OperationEnabled)
        );
    }

    #[test]
    fn power_enabled_only_in_oe_and_qsa() {
        for s in PowerState::ALL {
            let d = drive_in(s, cfg());
            assert_eq!(
                d.power_enabled(),
                matches!(s, S::OperationEnabled | S::QuickStopActive),
                "{s:?}"
            );
        }
    }

    #[test]
    fn statusword_composition() {
        for s in PowerState::ALL {
            let d = drive_in(s, cfg());
            let sw = d.statusword(0);
            assert_eq!(PowerState::from_statusword(sw), Some(s));
            assert_eq!(sw & Statusword::STATE_MASK, s.statusword_bits());
            assert!(Statusword(sw).has(Statusword::REMOTE));
            let voltage = matches!(
                s,
                S::ReadyToSwitchOn | S::SwitchedOn | S::OperationEnabled | S::QuickStopActive
            );
            assert_eq!(
                Statusword(sw).has(Statusword::VOLTAGE_ENABLED),
                voltage,
                "{s:?}"
            );
        }
        let d = drive_in(S::OperationEnabled, cfg());
        let extra =
            Statusword::WARNING | Statusword::TARGET_REACHED | Statusword::INTERNAL_LIMIT_ACTIVE;
        assert_eq!(d.statusword(extra), 0x0027 | 0x0010 | 0x0200 | extra);
        // The caller cannot fake state bits.
        let d = drive_in(S::SwitchOnDisabled, cfg());
        assert_eq!(d.statusword(0x003F), 0x0040 | 0x0200);
        let d = Drive402::with_config(DriveConfig {
            remote: false,
            ..cfg()
        })
        .unwrap();
        assert_eq!(d.statusword(0xFFFF), !0x027F);
    }

    #[test]
    fn motion_per_state_and_option() {
        assert_eq!(
            drive_in(S::OperationEnabled, cfg()).motion(),
            Motion::Follow
        );
        for s in [
            S::SwitchOnDisabled,
            S::ReadyToSwitchOn,
            S::SwitchedOn,
            S::Fault,
        ] {
            assert_eq!(drive_in(s, cfg()).motion(), Motion::Off, "{s:?}");
        }
        let expect = [
            (1, StopRamp::SlowDown),
            (2, StopRamp::QuickStop),
            (3, StopRamp::CurrentLimit),
            (4, StopRamp::CurrentLimit),
            (5, StopRamp::SlowDown),
            (6, StopRamp::QuickStop),
            (7, StopRamp::CurrentLimit),
            (8, StopRamp::CurrentLimit),
        ];
        for (code, ramp) in expect {
            let mut d = drive_in(
                S::QuickStopActive,
                DriveConfig {
                    quick_stop_option: QuickStopOption::try_from(code).unwrap(),
                    ..cfg()
                },
            );
            assert_eq!(d.motion(), Motion::Stop(ramp), "code {code}");
            d.stop_done();
            let after = if code >= 5 { Motion::Hold } else { Motion::Off };
            assert_eq!(d.motion(), after, "code {code}");
        }
        let fr = [
            (0, None),
            (1, Some(StopRamp::SlowDown)),
            (2, Some(StopRamp::QuickStop)),
            (3, Some(StopRamp::CurrentLimit)),
            (4, Some(StopRamp::CurrentLimit)),
        ];
        for (code, ramp) in fr {
            let d = drive_in(
                S::FaultReactionActive,
                DriveConfig {
                    fault_reaction_option: FaultReactionOption::try_from(code).unwrap(),
                    ..cfg()
                },
            );
            assert_eq!(d.motion(), ramp.map_or(Motion::Off, Motion::Stop));
        }
    }

    /// A fault of a drive whose power is off has nothing to stop: no ramp (the owner would
    /// release the brake to run one), the reaction is Off whatever 0x605E says.
    #[test]
    fn fault_of_a_disabled_drive_does_not_ramp() {
        let c = DriveConfig {
            fault_reaction_option: FaultReactionOption::try_from(2).unwrap(),
            ..cfg()
        };
        for s in [S::SwitchOnDisabled, S::ReadyToSwitchOn, S::SwitchedOn] {
            let mut d = drive_in(s, c);
            d.on_fault(0x8100);
            assert_eq!(d.state(), S::FaultReactionActive, "{s:?}");
            assert_eq!(d.motion(), Motion::Off, "{s:?}");
        }
        for s in [S::OperationEnabled, S::QuickStopActive] {
            let mut d = drive_in(s, c);
            d.on_fault(0x8100);
            assert_eq!(d.motion(), Motion::Stop(StopRamp::QuickStop), "{s:?}");
        }
    }

    #[test]
    fn stop_done_completes_fault_reaction() {
        let mut d = drive_in(S::FaultReactionActive, cfg());
        assert_eq!(d.stop_done(), taken(14, S::FaultReactionActive, S::Fault));
        assert_eq!(d.stop_done(), Transition::Ignored(S::Fault));
    }

    #[test]
    fn shutdown_and_disable_operation_with_slow_down_wait_for_the_stop() {
        let c = DriveConfig {
            shutdown_option: DisableOption::SlowDownRamp,
            disable_operation_option: DisableOption::SlowDownRamp,
            ..cfg()
        };
        for (cw, n, to) in [(0x0006, 8, S::ReadyToSwitchOn), (0x0007, 5, S::SwitchedOn)] {
            let mut d = drive_in(S::OperationEnabled, c);
            assert_eq!(d.on_controlword(cw), Transition::Held(S::OperationEnabled));
            assert!(d.disable_pending());
            assert_eq!(d.motion(), Motion::Stop(StopRamp::SlowDown));
            assert_eq!(d.stop_done(), taken(n, S::OperationEnabled, to));
            assert!(!d.disable_pending());
            assert_eq!(d.motion(), Motion::Off);
        }
        // Enable operation during the ramp cancels it.
        let mut d = drive_in(S::OperationEnabled, c);
        d.on_controlword(0x0007);
        d.on_controlword(0x000F);
        assert!(!d.disable_pending());
        assert_eq!(d.motion(), Motion::Follow);
        assert_eq!(d.stop_done(), Transition::Ignored(S::OperationEnabled));
        // Disable voltage during the ramp acts at once.
        let mut d = drive_in(S::OperationEnabled, c);
        d.on_controlword(0x0006);
        assert_eq!(
            d.on_controlword(0x0000),
            taken(9, S::OperationEnabled, S::SwitchOnDisabled)
        );
        assert!(!d.disable_pending());
        // A fault during the ramp drops it.
        let mut d = drive_in(S::OperationEnabled, c);
        d.on_controlword(0x0006);
        d.on_fault(0x1000);
        d.fault_reaction_done();
        assert_eq!(d.state(), S::Fault);
        assert!(!d.disable_pending());
    }

    #[test]
    fn internal_commands_leave_the_fault_reset_edge_alone() {
        let mut d = drive_in(S::OperationEnabled, cfg());
        assert_eq!(
            d.command(Command::QuickStop),
            taken(11, S::OperationEnabled, S::QuickStopActive)
        );
        assert_eq!(
            d.command(Command::DisableVoltage),
            taken(12, S::QuickStopActive, S::SwitchOnDisabled)
        );
        // Bit 7 held high by the master through a fault: an internal command in between
        // does not make a new edge.
        let mut d = drive_in(S::Fault, cfg());
        d.on_controlword(0x0080);
        assert_eq!(d.state(), S::SwitchOnDisabled);
        d.on_fault(1);
        d.fault_reaction_done();
        d.command(Command::DisableVoltage);
        assert_eq!(d.on_controlword(0x0080), Transition::Ignored(S::Fault));
    }

    #[test]
    fn option_codes_convert() {
        for v in 0..=4 {
            assert_eq!(FaultReactionOption::try_from(v).unwrap().as_i16(), v);
        }
        for v in 0..=3 {
            assert_eq!(AbortConnectionOption::try_from(v).unwrap().as_i16(), v);
        }
        for v in 0..=1 {
            assert_eq!(DisableOption::try_from(v).unwrap().as_i16(), v);
        }
        for v in [-1, 5, 100] {
            assert!(FaultReactionOption::try_from(v).is_err());
        }
        for v in [-1, 4] {
            assert!(AbortConnectionOption::try_from(v).is_err());
        }
        for v in [-1, 2] {
            assert!(DisableOption::try_from(v).is_err());
        }
        assert_eq!(
            AbortConnectionOption::default(),
            AbortConnectionOption::Fault
        );
        assert_eq!(
            FaultReactionOption::default(),
            FaultReactionOption::QuickStopRamp
        );
    }
}
