//! The CiA 402 (IEC 61800-7-201) power drive state machine, without I/O and without CANopen.
//!
//! - [`Controlword`] / [`Command`]: object 0x6040 and its decoding table.
//! - [`Statusword`] / [`PowerState`]: object 0x6041 and its decoding table.
//! - [`Drive402`]: the drive-side state machine the plant emulator runs per axis.
//! - [`EnableSequencer`]: the master-side helper that picks the next controlword.
//! - [`ModeOfOperation`]: object 0x6060 / 0x6061.
//! - [`QuickStopOption`]: object 0x605A.
//!
//! Everything here is plain deterministic code; every method is RT-safe (no allocation,
//! no locks, no panics) unless its doc comment says otherwise.

mod controlword;
mod drive;
mod mode;
mod sequencer;
mod statusword;

pub use controlword::{Command, Controlword};
pub use drive::{
    AbortConnectionOption, DisableOption, Drive402, DriveConfig, FaultReactionOption, Motion,
    QuickStopOption, StopRamp, Transition,
};
pub use mode::ModeOfOperation;
pub use sequencer::{EnableSequencer, SequencerGoal};
pub use statusword::{PowerState, Statusword};

/// Errors of this crate (only from converting raw object values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Cia402Error {
    /// A value of 0x6060/0x6061 that is not one of the supported modes.
    #[error("unsupported mode of operation {0}")]
    UnsupportedMode(i8),
    /// A value of 0x605A outside 0..=8 (negative and larger codes are manufacturer-specific).
    #[error("unsupported quick stop option code {0}")]
    UnsupportedQuickStopOption(i16),
    /// A value of 0x6007, 0x605B, 0x605C or 0x605E outside its supported range.
    #[error("unsupported option code {0}")]
    UnsupportedOptionCode(i16),
    /// A configuration value that is not finite or is negative.
    #[error("invalid configuration: {0}")]
    InvalidConfig(&'static str),
}
