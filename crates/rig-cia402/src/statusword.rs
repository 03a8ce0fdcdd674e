//! Statusword (0x6041) bits and the power state decoding table.

/// The states of the CiA 402 power drive state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PowerState {
    /// Initialising; no power, no command accepted.
    NotReadyToSwitchOn,
    /// Initialised, high voltage may be off; waits for Shutdown.
    SwitchOnDisabled,
    /// Voltage may be applied, drive function disabled.
    ReadyToSwitchOn,
    /// Power amplifier ready, drive function disabled.
    SwitchedOn,
    /// Drive function enabled: torque may be applied.
    OperationEnabled,
    /// Quick stop function being executed (or, for option codes 5-8, holding after it).
    QuickStopActive,
    /// A fault occurred and the fault reaction is being executed.
    FaultReactionActive,
    /// Fault reaction finished; waits for a fault reset.
    Fault,
}

/// All eight states, for iteration in tests and tools.
const ALL_STATES: [PowerState; 8] = [
    PowerState::NotReadyToSwitchOn,
    PowerState::SwitchOnDisabled,
    PowerState::ReadyToSwitchOn,
    PowerState::SwitchedOn,
    PowerState::OperationEnabled,
    PowerState::QuickStopActive,
    PowerState::FaultReactionActive,
    PowerState::Fault,
];

impl PowerState {
    /// All eight states, in the order of the CiA 402 diagram.
    pub const ALL: [PowerState; 8] = ALL_STATES;

    /// The state's name as reports, APIs and bench conditions spell it (`switch_on_disabled`,
    /// `operation_enabled`, ...: the variant in snake case). RT-safe.
    pub const fn name(self) -> &'static str {
        match self {
            PowerState::NotReadyToSwitchOn => "not_ready_to_switch_on",
            PowerState::SwitchOnDisabled => "switch_on_disabled",
            PowerState::ReadyToSwitchOn => "ready_to_switch_on",
            PowerState::SwitchedOn => "switched_on",
            PowerState::OperationEnabled => "operation_enabled",
            PowerState::QuickStopActive => "quick_stop_active",
            PowerState::FaultReactionActive => "fault_reaction_active",
            PowerState::Fault => "fault",
        }
    }

    /// The state bits (0-3, 5, 6) this crate emits for the state, under mask
    /// [`Statusword::STATE_MASK`] (0x006F). RT-safe.
    pub const fn statusword_bits(self) -> u16 {
        match self {
            PowerState::NotReadyToSwitchOn => 0x0000,
            PowerState::SwitchOnDisabled => 0x0040,
            PowerState::ReadyToSwitchOn => 0x0021,
            PowerState::SwitchedOn => 0x0023,
            PowerState::OperationEnabled => 0x0027,
            PowerState::QuickStopActive => 0x0007,
            PowerState::FaultReactionActive => 0x000F,
            PowerState::Fault => 0x0008,
        }
    }

    /// Decodes a statusword by the CiA 402 table. The states whose quick stop bit (5) is
    /// don't-care (Not Ready, Switch On Disabled, Fault Reaction Active, Fault) are matched
    /// under mask 0x004F, the others under 0x006F, so statuswords of real drives that set
    /// bit 5 in those states decode too. Returns `None` for patterns that are no state.
    /// RT-safe.
    pub const fn from_statusword(sw: u16) -> Option<PowerState> {
        match sw & 0x004F {
            0x0000 => return Some(PowerState::NotReadyToSwitchOn),
            0x0040 => return Some(PowerState::SwitchOnDisabled),
            0x000F => return Some(PowerState::FaultReactionActive),
            0x0008 => return Some(PowerState::Fault),
            _ => {}
        }
        match sw & 0x006F {
            0x0021 => Some(PowerState::ReadyToSwitchOn),
            0x0023 => Some(PowerState::SwitchedOn),
            0x0027 => Some(PowerState::OperationEnabled),
            0x0007 => Some(PowerState::QuickStopActive),
            _ => None,
        }
    }
}

/// A CiA 402 statusword (object 0x6041).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Statusword(pub u16);

impl Statusword {
    /// Bit 0: ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 0x0001;
    /// Bit 1: switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Bit 2: operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Bit 3: fault.
    pub const FAULT: u16 = 1 << 3;
    /// Bit 4: voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Bit 5: quick stop (active LOW: 0 while a quick stop is active).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Bit 6: switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Bit 7: warning.
    pub const WARNING: u16 = 1 << 7;
    /// Bit 9: remote (the controlword is processed).
    pub const REMOTE: u16 = 1 << 9;
    /// Bit 10: target reached.
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// Bit 11: internal limit active.
    pub const INTERNAL_LIMIT_ACTIVE: u16 = 1 << 11;
    /// Mask of the bits that encode the power state.
    pub const STATE_MASK: u16 = 0x006F;

    /// The raw value.
    pub const fn bits(self) -> u16 {
        self.0
    }

    /// The power state, if the bits encode one. RT-safe.
    pub const fn power_state(self) -> Option<PowerState> {
        PowerState::from_statusword(self.0)
    }

    /// True if all bits of `mask` are set.
    pub const fn has(self, mask: u16) -> bool {
        self.0 & mask == mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_variants_in_snake_case() {
        for s in ALL_STATES {
            // The variant's name in snake case: the name cannot drift from the variant.
            let name = s.name();
            assert_eq!(name.replace('_', ""), format!("{s:?}").to_lowercase());
            assert!(name.split('_').all(|w| !w.is_empty()), "{name}");
        }
    }

    #[test]
    fn bits_round_trip_for_every_state() {
        for s in ALL_STATES {
            assert_eq!(PowerState::from_statusword(s.statusword_bits()), Some(s));
            // Extra non-state bits do not disturb decoding.
            let noisy = s.statusword_bits() | 0xFF90;
            assert_eq!(PowerState::from_statusword(noisy), Some(s), "{s:?}");
        }
    }

    #[test]
    fn emitted_bits_are_within_the_state_mask() {
        for s in ALL_STATES {
            assert_eq!(s.statusword_bits() & !Statusword::STATE_MASK, 0);
        }
    }

    #[test]
    fn bit5_is_dont_care_where_the_table_says_so() {
        assert_eq!(
            PowerState::from_statusword(0x0060),
            Some(PowerState::SwitchOnDisabled)
        );
        assert_eq!(PowerState::from_statusword(0x0028), Some(PowerState::Fault));
        assert_eq!(
            PowerState::from_statusword(0x002F),
            Some(PowerState::FaultReactionActive)
        );
        // Bit 5 matters for Quick Stop Active vs Operation Enabled.
        assert_eq!(
            PowerState::from_statusword(0x0007),
            Some(PowerState::QuickStopActive)
        );
        assert_eq!(
            PowerState::from_statusword(0x0027),
            Some(PowerState::OperationEnabled)
        );
    }

    #[test]
    fn invalid_patterns_decode_to_none() {
        // Ready to switch on without quick stop bit; switch on disabled with ready bit.
        assert_eq!(PowerState::from_statusword(0x0001), None);
        assert_eq!(PowerState::from_statusword(0x0041), None);
        assert_eq!(PowerState::from_statusword(0x0004), None);
        assert_eq!(Statusword(0x0041).power_state(), None);
        assert!(Statusword(0x0627).has(Statusword::REMOTE | Statusword::TARGET_REACHED));
    }
}
