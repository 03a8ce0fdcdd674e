//! Controlword (0x6040) bits, standard command values and the command decoding table.

/// A CiA 402 controlword (object 0x6040).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Controlword(pub u16);

/// A device control command, decoded from the controlword bits 0-3 and 7.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// Bits 7,2,1,0 = 0,1,1,0 (mask 0x0087, value 0x0006). Transitions 2, 6, 8.
    Shutdown,
    /// Bits 7,3,2,1,0 = 0,0,1,1,1 (mask 0x008F, value 0x0007). Transition 3 ("switch on")
    /// or 5 ("disable operation"): the same bit pattern, named by the state it is sent in.
    SwitchOn,
    /// Bits 7,3,2,1,0 = 0,1,1,1,1 (mask 0x008F, value 0x000F). Transitions 4, 16; from
    /// Ready to Switch On it is "switch on + enable operation" (3 then 4).
    EnableOperation,
    /// Bits 7,1 = 0,0 (mask 0x0082, value 0x0000). Transitions 7, 9, 10, 12.
    DisableVoltage,
    /// Bits 7,2,1 = 0,0,1 (mask 0x0086, value 0x0002). Transitions 7, 10, 11.
    QuickStop,
    /// Bit 7 set. Acts (transition 15) only on a rising edge and only in Fault.
    FaultReset,
}

impl Controlword {
    /// Bit 0: switch on.
    pub const SWITCH_ON_BIT: u16 = 0x0001;
    /// Bit 1: enable voltage.
    pub const ENABLE_VOLTAGE_BIT: u16 = 1 << 1;
    /// Bit 2: quick stop, active LOW (0 requests a quick stop).
    pub const QUICK_STOP_BIT: u16 = 1 << 2;
    /// Bit 3: enable operation.
    pub const ENABLE_OPERATION_BIT: u16 = 1 << 3;
    /// Bit 7: fault reset (rising edge).
    pub const FAULT_RESET_BIT: u16 = 1 << 7;
    /// Bit 8: halt.
    pub const HALT_BIT: u16 = 1 << 8;

    /// Shutdown (transitions 2, 6, 8).
    pub const SHUTDOWN: Controlword = Controlword(0x0006);
    /// Switch on (transition 3).
    pub const SWITCH_ON: Controlword = Controlword(0x0007);
    /// Enable operation (transitions 4, 16).
    pub const ENABLE_OPERATION: Controlword = Controlword(0x000F);
    /// Disable voltage (transitions 7, 9, 10, 12).
    pub const DISABLE_VOLTAGE: Controlword = Controlword(0x0000);
    /// Quick stop (transitions 7, 10, 11).
    pub const QUICK_STOP: Controlword = Controlword(0x0002);
    /// Disable operation (transition 5); the same value as [`Self::SWITCH_ON`].
    pub const DISABLE_OPERATION: Controlword = Controlword(0x0007);
    /// Fault reset (transition 15 on the rising edge of bit 7).
    pub const FAULT_RESET: Controlword = Controlword(0x0080);

    /// The raw value.
    pub const fn bits(self) -> u16 {
        self.0
    }

    /// True if the fault reset bit (7) is set.
    pub const fn fault_reset(self) -> bool {
        self.0 & Self::FAULT_RESET_BIT != 0
    }

    /// True if the halt bit (8) is set.
    pub const fn halt(self) -> bool {
        self.0 & Self::HALT_BIT != 0
    }

    /// Decodes the device control command (CiA 402 table; bits 4-6 and 8-15 are don't-care).
    ///
    /// Every value with bit 7 clear decodes to exactly one command. With bit 7 set the table
    /// has only "fault reset", so the low bits are not interpreted. RT-safe.
    pub const fn command(self) -> Command {
        let cw = self.0;
        if cw & Self::FAULT_RESET_BIT != 0 {
            Command::FaultReset
        } else if cw & 0x0082 == 0x0000 {
            Command::DisableVoltage
        } else if cw & 0x0086 == 0x0002 {
            Command::QuickStop
        } else if cw & 0x0087 == 0x0006 {
            Command::Shutdown
        } else if cw & 0x008F == 0x0007 {
            Command::SwitchOn
        } else {
            // Remaining pattern with bit 7 clear: bits 3..0 = 1111 (mask 0x008F, value 0x000F).
            Command::EnableOperation
        }
    }
}

impl From<u16> for Controlword {
    fn from(v: u16) -> Self {
        Controlword(v)
    }
}

impl From<Controlword> for u16 {
    fn from(c: Controlword) -> Self {
        c.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_values_decode_to_their_commands() {
        assert_eq!(Controlword::SHUTDOWN.command(), Command::Shutdown);
        assert_eq!(Controlword::SWITCH_ON.command(), Command::SwitchOn);
        assert_eq!(Controlword::DISABLE_OPERATION.command(), Command::SwitchOn);
        assert_eq!(
            Controlword::ENABLE_OPERATION.command(),
            Command::EnableOperation
        );
        assert_eq!(
            Controlword::DISABLE_VOLTAGE.command(),
            Command::DisableVoltage
        );
        assert_eq!(Controlword::QUICK_STOP.command(), Command::QuickStop);
        assert_eq!(Controlword::FAULT_RESET.command(), Command::FaultReset);
    }

    #[test]
    fn dont_care_bits_follow_the_table() {
        // Shutdown ignores bit 3; disable voltage ignores bits 0, 2, 3; quick stop ignores 0, 3.
        assert_eq!(Controlword(0x000E).command(), Command::Shutdown);
        assert_eq!(Controlword(0x000D).command(), Command::DisableVoltage);
        assert_eq!(Controlword(0x0001).command(), Command::DisableVoltage);
        assert_eq!(Controlword(0x000B).command(), Command::QuickStop);
        assert_eq!(Controlword(0x0003).command(), Command::QuickStop);
        // Bits 4-6 and 8-15 (mode specific, halt) do not change the command.
        assert_eq!(
            Controlword(0xFF7F & !0x0080).command(),
            Command::EnableOperation
        );
        assert_eq!(Controlword(0x0117).command(), Command::SwitchOn);
        // Bit 7 wins over everything else.
        assert_eq!(Controlword(0x008F).command(), Command::FaultReset);
    }

    #[test]
    fn every_value_decodes_consistently_with_the_masks() {
        for v in 0..=u16::MAX {
            let expected = if v & 0x0080 != 0 {
                Command::FaultReset
            } else if v & 0x0082 == 0 {
                Command::DisableVoltage
            } else if v & 0x0086 == 0x0002 {
                Command::QuickStop
            } else if v & 0x0087 == 0x0006 {
                Command::Shutdown
            } else if v & 0x008F == 0x0007 {
                Command::SwitchOn
            } else {
                assert_eq!(v & 0x008F, 0x000F, "value {v:#06x} fell through");
                Command::EnableOperation
            };
            assert_eq!(Controlword(v).command(), expected, "value {v:#06x}");
        }
    }

    #[test]
    fn bit_accessors() {
        assert!(Controlword(0x0180).fault_reset());
        assert!(Controlword(0x0180).halt());
        assert!(!Controlword(0x000F).fault_reset());
        assert!(!Controlword(0x000F).halt());
        assert_eq!(u16::from(Controlword::from(0x1234)), 0x1234);
    }
}
