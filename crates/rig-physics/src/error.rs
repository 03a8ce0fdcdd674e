//! The crate's error type.

/// Errors of parameter validation and of the rig's input checks.
///
/// Variants carry only `&'static str` or `Copy` data so that the checks on the 1 kHz path
/// ([`crate::rig::Rig::advance`], [`crate::rig::Rig::sample`]) never allocate.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PhysicsError {
    /// A parameter is out of its allowed range (or not finite).
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// The chosen substep would make the explicit part of the integration unstable.
    #[error("substep too long for {what}: stability number {value:.3} must stay below {limit}")]
    Unstable {
        /// Which stiff element limits the step.
        what: &'static str,
        /// The stability number (e.g. omega_n * dt) that was found.
        value: f64,
        /// Its limit.
        limit: f64,
    },
    /// An axis index that the rig does not have.
    #[error("no axis {index} (the rig has {count})")]
    NoSuchAxis {
        /// The requested index.
        index: usize,
        /// How many axes there are.
        count: usize,
    },
    /// `advance` was given a number of commands different from the number of axes.
    #[error("expected {expected} commands, got {got}")]
    CommandCount {
        /// Number of axes.
        expected: usize,
        /// Number of commands given.
        got: usize,
    },
    /// A run-time input was NaN or infinite.
    #[error("non-finite input: {0}")]
    NonFinite(&'static str),
    /// The plant does not support this operation (e.g. `"brake"` on a plant without brakes).
    #[error("not supported by this plant: {0}")]
    Unsupported(&'static str),
}

/// Returns `Ok(())` if `v` is finite, else an [`PhysicsError::InvalidParameter`].
pub(crate) fn finite(name: &'static str, v: f64) -> Result<(), PhysicsError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(PhysicsError::InvalidParameter {
            name,
            reason: "must be finite",
        })
    }
}

/// Returns `Ok(())` if `v` is finite and > 0.
pub(crate) fn positive(name: &'static str, v: f64) -> Result<(), PhysicsError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(PhysicsError::InvalidParameter {
            name,
            reason: "must be finite and > 0",
        })
    }
}

/// Returns `Ok(())` if `v` is finite and >= 0.
pub(crate) fn non_negative(name: &'static str, v: f64) -> Result<(), PhysicsError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(PhysicsError::InvalidParameter {
            name,
            reason: "must be finite and >= 0",
        })
    }
}
