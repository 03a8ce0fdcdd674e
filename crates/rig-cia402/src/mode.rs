//! Modes of operation (0x6060 / 0x6061).

use crate::Cia402Error;

/// The modes of operation this rig supports (object 0x6060 values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(i8)]
pub enum ModeOfOperation {
    /// Profile position mode.
    ProfilePosition = 1,
    /// Profile velocity mode.
    ProfileVelocity = 3,
    /// Homing mode.
    Homing = 6,
    /// Cyclic synchronous position mode.
    CyclicSyncPosition = 8,
    /// Cyclic synchronous velocity mode.
    CyclicSyncVelocity = 9,
    /// Cyclic synchronous torque mode.
    CyclicSyncTorque = 10,
}

impl ModeOfOperation {
    /// The object value.
    pub const fn as_i8(self) -> i8 {
        self as i8
    }
}

impl TryFrom<i8> for ModeOfOperation {
    type Error = Cia402Error;

    /// RT-safe.
    fn try_from(v: i8) -> Result<Self, Self::Error> {
        match v {
            1 => Ok(Self::ProfilePosition),
            3 => Ok(Self::ProfileVelocity),
            6 => Ok(Self::Homing),
            8 => Ok(Self::CyclicSyncPosition),
            9 => Ok(Self::CyclicSyncVelocity),
            10 => Ok(Self::CyclicSyncTorque),
            other => Err(Cia402Error::UnsupportedMode(other)),
        }
    }
}

impl From<ModeOfOperation> for i8 {
    fn from(m: ModeOfOperation) -> Self {
        m as i8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_rejects() {
        let mut ok = 0;
        for v in i8::MIN..=i8::MAX {
            match ModeOfOperation::try_from(v) {
                Ok(m) => {
                    assert_eq!(i8::from(m), v);
                    ok += 1;
                }
                Err(e) => assert_eq!(e, Cia402Error::UnsupportedMode(v)),
            }
        }
        assert_eq!(ok, 6);
        assert_eq!(ModeOfOperation::CyclicSyncTorque.as_i8(), 10);
        assert_eq!(
            ModeOfOperation::try_from(8),
            Ok(ModeOfOperation::CyclicSyncPosition)
        );
    }
}
