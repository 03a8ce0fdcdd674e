//! The master side: which controlword to send next.

use crate::controlword::Controlword;
use crate::statusword::PowerState;

/// What the master wants the drive to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum SequencerGoal {
    /// Reach and hold Operation Enabled, resetting faults on the way.
    Enable,
    /// Disable voltage: go to Switch On Disabled (transitions 7, 9, 10, 12). Faults are
    /// not reset.
    #[default]
    Disable,
    /// Quick stop: from Operation Enabled to Quick Stop Active (11); from Ready to Switch
    /// On / Switched On to Switch On Disabled (7, 10). Faults are not reset.
    QuickStop,
}

/// Picks the next controlword from the latest statusword.
///
/// Call [`Self::next`] once per cycle with the statusword received in that cycle and send
/// the result. With [`SequencerGoal::Enable`] the drive reaches Operation Enabled from any
/// state: Fault by a fault reset edge (0x0000, then 0x0080), Switch On Disabled by 0x0006,
/// Ready to Switch On by 0x0007, Switched On and Operation Enabled by 0x000F. While a drive
/// initialises or reacts to a fault the sequencer sends 0x0000 and waits. In Quick Stop
/// Active it sends 0x000F, which re-enables a drive with option codes 5-8 (transition 16)
/// and is ignored by one with codes 1-4 until its ramp ends (it then continues from Switch
/// On Disabled): the ramp is never cut short. An undecodable statusword gets 0x0000.
///
/// Some drives drop a controlword that comes too soon after a power-state transition (a
/// least time between transitions). [`Self::set_min_step_us`] makes [`Self::next_at`] hold
/// each enable step: after a state change it resends the previous controlword until the
/// delay has passed on the injected time, then sends the next step. Disable and quick stop
/// are never delayed. The caller bounds the whole enable (target-rt: its enable timeout).
///
/// All methods are RT-safe.
#[derive(Debug, Clone, Default)]
pub struct EnableSequencer {
    goal: SequencerGoal,
    /// True when the last controlword sent in Fault was 0x0000, so 0x0080 now is an edge.
    reset_armed: bool,
    /// Fault reset edges sent since the last [`Self::request_enable`].
    resets: u32,
    /// Most fault reset edges per enable request (`None`: unbounded).
    max_resets: Option<u32>,
    /// Least time between a state change and the next enable step (us; 0: none).
    min_step_us: u64,
    /// The state last seen by [`Self::next_at`] and since when (us).
    seen_state: Option<Option<PowerState>>,
    seen_since_us: u64,
    /// The controlword [`Self::next_at`] returned last (resent while a step is held).
    last_cw: u16,
}

impl EnableSequencer {
    /// A sequencer with goal [`SequencerGoal::Disable`].
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the goal. RT-safe.
    pub fn set_goal(&mut self, goal: SequencerGoal) {
        self.goal = goal;
    }

    /// Shorthand for `set_goal(SequencerGoal::Enable)`; restarts the fault reset count.
    pub fn request_enable(&mut self) {
        self.resets = 0;
        self.set_goal(SequencerGoal::Enable);
    }

    /// Bounds the fault resets per enable request: a fault that is still there after
    /// `max` reset edges is left alone (0x0000 is sent) and [`Self::gave_up`] turns true, so
    /// the master can report it instead of resetting forever. RT-safe.
    pub fn set_max_fault_resets(&mut self, max: Option<u32>) {
        self.max_resets = max;
    }

    /// Fault reset edges sent since the last enable request. RT-safe.
    pub fn fault_resets(&self) -> u32 {
        self.resets
    }

    /// True once the reset bound is used up and the drive is still in Fault. RT-safe.
    pub fn gave_up(&self) -> bool {
        self.max_resets.is_some_and(|m| self.resets >= m)
    }

    /// The least time (us) between a power-state change seen in the statusword and the next
    /// enable step [`Self::next_at`] sends (0: none, the default). RT-safe.
    pub fn set_min_step_us(&mut self, us: u64) {
        self.min_step_us = us;
    }

    /// See [`Self::set_min_step_us`].
    pub fn min_step_us(&self) -> u64 {
        self.min_step_us
    }

    /// Shorthand for `set_goal(SequencerGoal::Disable)`.
    pub fn request_disable(&mut self) {
        self.set_goal(SequencerGoal::Disable);
    }

    /// Shorthand for `set_goal(SequencerGoal::QuickStop)`.
    pub fn request_quick_stop(&mut self) {
        self.set_goal(SequencerGoal::QuickStop);
    }

    /// The current goal.
    pub fn goal(&self) -> SequencerGoal {
        self.goal
    }

    /// True if the drive whose statusword is `sw` is where the goal wants it (Operation
    /// Enabled; Switch On Disabled; Quick Stop Active or Switch On Disabled). RT-safe.
    pub fn reached(&self, sw: u16) -> bool {
        let state = PowerState::from_statusword(sw);
        match self.goal {
            SequencerGoal::Enable => state == Some(PowerState::OperationEnabled),
            SequencerGoal::Disable => state == Some(PowerState::SwitchOnDisabled),
            SequencerGoal::QuickStop => matches!(
                state,
                Some(PowerState::QuickStopActive | PowerState::SwitchOnDisabled)
            ),
        }
    }

    /// [`Self::next`] with the time (us, monotonic, injected): with a least step time
    /// ([`Self::set_min_step_us`]) and the goal [`SequencerGoal::Enable`], a state change
    /// starts a hold during which the previous controlword is resent; the next step goes out
    /// once the state has been stable for the least step time. RT-safe.
    pub fn next_at(&mut self, statusword: u16, now_us: u64) -> u16 {
        let state = PowerState::from_statusword(statusword);
        if self.seen_state != Some(state) {
            self.seen_state = Some(state);
            self.seen_since_us = now_us;
        }
        // With no least step time (0) nothing is ever held: the elapsed time is never < 0.
        let holding = self.goal == SequencerGoal::Enable
            && now_us.saturating_sub(self.seen_since_us) < self.min_step_us;
        if !holding {
            self.next(statusword);
        }
        self.last_cw
    }

    /// The controlword to send next, given the latest statusword. RT-safe.
    pub fn next(&mut self, statusword: u16) -> u16 {
        let state = PowerState::from_statusword(statusword);
        if state != Some(PowerState::Fault) {
            self.reset_armed = false;
        }
        let cw = match self.goal {
            SequencerGoal::Disable => Controlword::DISABLE_VOLTAGE,
            SequencerGoal::QuickStop => Controlword::QUICK_STOP,
            SequencerGoal::Enable => match state {
                Some(PowerState::Fault) if self.gave_up() => Controlword::DISABLE_VOLTAGE,
                Some(PowerState::Fault) => {
                    // Alternate 0x0000 / 0x0080 so every second word is a fresh edge, also
                    // when a reset was not accepted (e.g. the fault is still present).
                    let cw = if self.reset_armed {
                        self.resets = self.resets.saturating_add(1);
                        Controlword::FAULT_RESET
                    } else {
                        Controlword::DISABLE_VOLTAGE
                    };
                    self.reset_armed = !self.reset_armed;
                    cw
                }
                Some(PowerState::SwitchOnDisabled) => Controlword::SHUTDOWN,
                Some(PowerState::ReadyToSwitchOn) => Controlword::SWITCH_ON,
                Some(
                    PowerState::SwitchedOn
                    | PowerState::OperationEnabled
                    | PowerState::QuickStopActive,
                ) => Controlword::ENABLE_OPERATION,
                Some(PowerState::NotReadyToSwitchOn | PowerState::FaultReactionActive) | None => {
                    Controlword::DISABLE_VOLTAGE
                }
            },
        };
        self.last_cw = cw.bits();
        self.last_cw
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::tests::drive_in;
    use crate::drive::{Drive402, DriveConfig, QuickStopOption};
    use PowerState as S;

    /// One cycle of a plant that finishes init after 3 cycles, a fault reaction after 5 ms
    /// and a quick stop ramp after 10 cycles.
    struct Plant {
        drive: Drive402,
        cycles: u32,
        qs_cycles: u32,
    }

    impl Plant {
        fn cycle(&mut self, seq: &mut EnableSequencer) -> u16 {
            let sw = self.drive.statusword(0);
            let cw = seq.next(sw);
            self.drive.on_controlword(cw);
            self.drive.step(0.001);
            self.cycles += 1;
            if self.cycles == 3 {
                self.drive.init_done();
            }
            if self.drive.quick_stop_ramp_active() {
                self.qs_cycles += 1;
                if self.qs_cycles >= 10 {
                    self.drive.quick_stop_done();
                }
            }
            cw
        }
    }

    fn run_to_goal(start: PowerState, option: QuickStopOption, goal: SequencerGoal) -> u32 {
        let config = DriveConfig {
            quick_stop_option: option,
            fault_reaction_time_s: Some(0.005),
            ..DriveConfig::default()
        };
        let mut plant = Plant {
            drive: drive_in(start, config),
            cycles: 0,
            qs_cycles: 0,
        };
        let mut seq = EnableSequencer::new();
        seq.set_goal(goal);
        for n in 0..40 {
            if seq.reached(plant.drive.statusword(0)) {
                return n;
            }
            plant.cycle(&mut seq);
        }
        panic!("{start:?} with {option:?} did not reach {goal:?}");
    }

    #[test]
    fn enable_reaches_operation_enabled_from_every_state() {
        for start in PowerState::ALL {
            for option in [
                QuickStopOption::QuickStopRamp,
                QuickStopOption::QuickStopRampStay,
            ] {
                let n = run_to_goal(start, option, SequencerGoal::Enable);
                // Worst case: the QSA ramp (10) then SOD -> RTSO -> SO -> OE (3).
                assert!(n <= 14, "{start:?}/{option:?} took {n} cycles");
            }
        }
    }

    #[test]
    fn enable_from_switch_on_disabled_uses_the_standard_sequence() {
        let mut d = drive_in(S::SwitchOnDisabled, DriveConfig::default());
        let mut seq = EnableSequencer::new();
        seq.request_enable();
        let mut sent = Vec::new();
        // Bounded: a regression must fail here, not hang the test run.
        for _ in 0..10 {
            if d.state() == S::OperationEnabled {
                break;
            }
            let cw = seq.next(d.statusword(0));
            sent.push(cw);
            d.on_controlword(cw);
        }
        assert_eq!(sent, [0x0006, 0x0007, 0x000F]);
        // Holding.
        assert_eq!(seq.next(d.statusword(0)), 0x000F);
        assert_eq!(
            d.on_controlword(0x000F),
            crate::Transition::Held(S::OperationEnabled)
        );
    }

    #[test]
    fn fault_reset_is_an_edge_and_retried() {
        let mut seq = EnableSequencer::new();
        seq.request_enable();
        let fault = S::Fault.statusword_bits();
        // A fault that does not clear: the words alternate, giving repeated edges.
        let words: Vec<u16> = (0..6).map(|_| seq.next(fault)).collect();
        assert_eq!(words, [0x0000, 0x0080, 0x0000, 0x0080, 0x0000, 0x0080]);
        // Leaving Fault disarms: the next fault starts with 0x0000 again.
        seq.next(S::SwitchOnDisabled.statusword_bits());
        assert_eq!(seq.next(fault), 0x0000);
    }

    #[test]
    fn enable_sequence_from_fault_against_drive() {
        let mut d = drive_in(S::Fault, DriveConfig::default());
        let mut seq = EnableSequencer::new();
        seq.request_enable();
        let mut sent = Vec::new();
        for _ in 0..10 {
            if d.state() == S::OperationEnabled {
                break;
            }
            let cw = seq.next(d.statusword(0));
            sent.push(cw);
            d.on_controlword(cw);
        }
        assert_eq!(sent, [0x0000, 0x0080, 0x0006, 0x0007, 0x000F]);
    }

    #[test]
    fn disable_and_quick_stop_goals() {
        for start in PowerState::ALL {
            if matches!(
                start,
                S::FaultReactionActive | S::Fault | S::NotReadyToSwitchOn
            ) {
                continue;
            }
            let n = run_to_goal(
                start,
                QuickStopOption::QuickStopRamp,
                SequencerGoal::Disable,
            );
            assert!(n <= 1, "{start:?} took {n}");
        }
        // Quick stop from Operation Enabled goes to QSA, not straight to SOD.
        let mut d = drive_in(S::OperationEnabled, DriveConfig::default());
        let mut seq = EnableSequencer::new();
        seq.request_quick_stop();
        let cw = seq.next(d.statusword(0));
        assert_eq!(cw, 0x0002);
        d.on_controlword(cw);
        assert_eq!(d.state(), S::QuickStopActive);
        assert!(seq.reached(d.statusword(0)));
        // The sequencer keeps 0x0002 so the ramp is not cut.
        assert_eq!(seq.next(d.statusword(0)), 0x0002);
        assert_eq!(
            d.on_controlword(0x0002),
            crate::Transition::Held(S::QuickStopActive)
        );
        seq.request_disable();
        assert_eq!(seq.goal(), SequencerGoal::Disable);
        assert!(!seq.reached(d.statusword(0)));
    }

    #[test]
    fn unknown_statusword_gets_disable_voltage() {
        let mut seq = EnableSequencer::new();
        seq.request_enable();
        assert_eq!(seq.next(0x0001), 0x0000);
        assert!(!seq.reached(0x0001));
    }

    /// A fault that stays after the bounded number of resets is left alone: no endless reset
    /// loop, and the count says how many were tried.
    #[test]
    fn fault_resets_are_bounded() {
        let mut d = drive_in(S::Fault, DriveConfig::default());
        let mut seq = EnableSequencer::new();
        seq.set_max_fault_resets(Some(3));
        seq.request_enable();
        for _ in 0..100 {
            let cw = seq.next(d.statusword(0));
            d.on_controlword(cw);
            // The fault is still present: the drive faults again at once.
            if d.state() != S::Fault {
                d.on_fault(0x2310);
                d.fault_reaction_done();
            }
        }
        assert_eq!(seq.fault_resets(), 3);
        assert!(seq.gave_up());
        assert_eq!(seq.next(d.statusword(0)), 0x0000);
        // A new enable request starts counting again.
        seq.request_enable();
        assert!(!seq.gave_up());
    }

    /// A drive that drops a changed controlword arriving less than `delay_us` after its
    /// last transition (and, like a real one, remembers it: resending it does nothing).
    struct DroppingDrive {
        drive: Drive402,
        delay_us: u64,
        last_transition_us: u64,
        last_cw: Option<u16>,
    }

    impl DroppingDrive {
        fn new(start: PowerState, delay_us: u64) -> Self {
            Self {
                drive: drive_in(start, DriveConfig::default()),
                delay_us,
                last_transition_us: 0,
                last_cw: None,
            }
        }

        fn on_controlword(&mut self, cw: u16, now_us: u64) {
            if self.last_cw == Some(cw) {
                return;
            }
            self.last_cw = Some(cw);
            if now_us.saturating_sub(self.last_transition_us) < self.delay_us {
                return;
            }
            let before = self.drive.state();
            self.drive.on_controlword(cw);
            if self.drive.state() != before {
                self.last_transition_us = now_us;
            }
        }
    }

    /// Runs `seq` against `d` at 1 ms cycles for at most `cycles`: the cycle at which
    /// OPERATION ENABLED was reached (None: not within the bound) and the words sent.
    fn enable_against(
        d: &mut DroppingDrive,
        seq: &mut EnableSequencer,
        cycles: u64,
    ) -> (Option<u64>, Vec<u16>) {
        seq.request_enable();
        let mut sent = Vec::new();
        for k in 0..cycles {
            if d.drive.state() == S::OperationEnabled {
                return (Some(k), sent);
            }
            let now = k * 1000;
            let cw = seq.next_at(d.drive.statusword(0), now);
            sent.push(cw);
            d.on_controlword(cw, now);
        }
        (None, sent)
    }

    /// Without a least step time the dropping drive stalls (the enable never ends); with
    /// 10 ms it gets through in a bounded number of cycles, each step held 10 ms with the
    /// previous word resent.
    #[test]
    fn min_step_time_gets_through_a_dropping_drive() {
        let mut d = DroppingDrive::new(S::SwitchOnDisabled, 10_000);
        // The drive's last transition is at t = 0: the first step is dropped too.
        let (reached, _) = enable_against(&mut d, &mut EnableSequencer::new(), 500);
        assert_eq!(reached, None, "a quick master must stall here");
        assert_ne!(d.drive.state(), S::OperationEnabled);

        let mut d = DroppingDrive::new(S::SwitchOnDisabled, 10_000);
        let mut seq = EnableSequencer::new();
        seq.set_min_step_us(10_000);
        assert_eq!(seq.min_step_us(), 10_000);
        let (reached, sent) = enable_against(&mut d, &mut seq, 500);
        let n = reached.expect("reached OPERATION ENABLED");
        // Three steps of 10 ms (plus one cycle each to see the state).
        assert!((30..=34).contains(&n), "took {n} cycles");
        let first = |w: u16| sent.iter().position(|&x| x == w).expect("sent");
        assert!(sent[..10].iter().all(|&w| w == 0x0000), "{sent:?}");
        assert_eq!(first(0x0006), 10);
        assert!(first(0x0007) - first(0x0006) >= 10, "{sent:?}");
        assert!(first(0x000F) - first(0x0007) >= 10, "{sent:?}");
        // While held, the previous word is resent.
        let k6 = first(0x0006);
        assert!(sent[k6..first(0x0007)].iter().all(|&w| w == 0x0006));
    }

    /// The delay never holds back a disable or a quick stop.
    #[test]
    fn min_step_time_does_not_delay_stops() {
        let mut seq = EnableSequencer::new();
        seq.set_min_step_us(50_000);
        seq.request_enable();
        let oe = S::OperationEnabled.statusword_bits();
        assert_eq!(seq.next_at(oe, 0), 0x0000, "held at first sight");
        assert_eq!(seq.next_at(oe, 50_000), 0x000F);
        seq.request_quick_stop();
        assert_eq!(seq.next_at(oe, 50_001), 0x0002);
        seq.request_disable();
        assert_eq!(
            seq.next_at(S::QuickStopActive.statusword_bits(), 50_002),
            0x0000
        );
    }

    /// Fault reset edges are spaced by the delay after the fault appears, then still
    /// alternate (the drive is not transitioning while it stays in Fault).
    #[test]
    fn min_step_time_with_a_fault() {
        let mut d = DroppingDrive::new(S::Fault, 5_000);
        let mut seq = EnableSequencer::new();
        seq.set_min_step_us(5_000);
        let (reached, sent) = enable_against(&mut d, &mut seq, 200);
        assert!(reached.is_some_and(|n| n <= 30), "{reached:?}: {sent:?}");
        assert_eq!(seq.fault_resets(), 1);
    }
}
