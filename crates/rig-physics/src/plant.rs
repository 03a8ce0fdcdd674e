//! The plant seen by the emulator process: anything that advances under per-axis current
//! commands and reports truth and instrument readings per axis. Implemented by the native
//! [`Rig`] here and by an FMU-hosted plant elsewhere (`rig-fmu-host`), so the emulator can host
//! either behind one interface.

use crate::error::PhysicsError;
use crate::rig::{AxisTruth, Measurements, Rig};

/// A simulated plant with a fixed number of axes.
///
/// `Send` so that the emulator can move it into its cycle thread.
pub trait Plant: Send {
    /// Number of axes (the length `advance` expects for `commands`).
    fn axis_count(&self) -> usize;

    /// Simulated time \[s\].
    fn time(&self) -> f64;

    /// Advances by `dt_total` seconds with `commands[i]` the command of axis i (target motor
    /// current \[A\] for the native rig), held over the interval. Returns how many internal
    /// substeps ran. Implementations used from a cycle thread should be RT-safe.
    fn advance(&mut self, dt_total: f64, commands: &[f64]) -> Result<u64, PhysicsError>;

    /// Ground truth of `axis` after the last step.
    fn truth(&self, axis: usize) -> Result<AxisTruth, PhysicsError>;

    /// Samples the instruments of `axis` now (draws measurement noise, hence `&mut`).
    fn sample(&mut self, axis: usize) -> Result<Measurements, PhysicsError>;

    /// Engages (`true`) or releases the holding brake of `axis`. Should be RT-safe. The
    /// default, for plants without brakes, returns [`PhysicsError::Unsupported`]`("brake")`.
    fn set_brake(&mut self, axis: usize, engaged: bool) -> Result<(), PhysicsError> {
        let _ = (axis, engaged);
        Err(PhysicsError::Unsupported("brake"))
    }

    /// Sets the plant's own parameters (a hosted FMU's, in the order the plant lists them)
    /// to `values`; the plant applies those that changed before its next step. Should be
    /// RT-safe. The default, for plants without such parameters, ignores them.
    fn set_model_params(&mut self, values: &[f64]) -> Result<(), PhysicsError> {
        let _ = values;
        Ok(())
    }
}

impl Plant for Rig {
    /// RT-safe.
    fn axis_count(&self) -> usize {
        Rig::axis_count(self)
    }

    /// RT-safe.
    fn time(&self) -> f64 {
        Rig::time(self)
    }

    /// RT-safe: see [`Rig::advance`].
    fn advance(&mut self, dt_total: f64, commands: &[f64]) -> Result<u64, PhysicsError> {
        Rig::advance(self, dt_total, commands)
    }

    /// RT-safe.
    fn truth(&self, axis: usize) -> Result<AxisTruth, PhysicsError> {
        Rig::truth(self, axis)
    }

    /// RT-safe.
    fn sample(&mut self, axis: usize) -> Result<Measurements, PhysicsError> {
        Rig::sample(self, axis)
    }

    /// RT-safe: see [`Rig::set_brake`].
    fn set_brake(&mut self, axis: usize, engaged: bool) -> Result<(), PhysicsError> {
        Rig::set_brake(self, axis, engaged)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RigParams;

    #[test]
    fn rig_through_trait_object_matches_direct_calls() {
        let mut direct = Rig::new(RigParams::default()).unwrap();
        let mut boxed: Box<dyn Plant> = Box::new(Rig::new(RigParams::default()).unwrap());
        assert_eq!(boxed.axis_count(), 2);
        for _ in 0..50 {
            let n1 = direct.advance(1e-3, &[1.0, -0.5]).unwrap();
            let n2 = boxed.advance(1e-3, &[1.0, -0.5]).unwrap();
            assert_eq!(n1, n2);
        }
        assert_eq!(boxed.time(), direct.time());
        assert!(boxed.time() > 0.049);
        for a in 0..2 {
            assert_eq!(boxed.truth(a).unwrap(), direct.truth(a).unwrap());
            assert_eq!(boxed.sample(a).unwrap(), direct.sample(a).unwrap());
        }
        assert!(boxed.truth(0).unwrap().omega > 0.0);
        assert!(boxed.truth(2).is_err());
        assert!(boxed.advance(1e-3, &[1.0]).is_err());
    }

    /// A plant without brakes gets the default `set_brake`.
    struct NoBrakes;

    impl Plant for NoBrakes {
        fn axis_count(&self) -> usize {
            1
        }
        fn time(&self) -> f64 {
            0.0
        }
        fn advance(&mut self, _: f64, _: &[f64]) -> Result<u64, PhysicsError> {
            Ok(0)
        }
        fn truth(&self, _: usize) -> Result<AxisTruth, PhysicsError> {
            Ok(AxisTruth::default())
        }
        fn sample(&mut self, _: usize) -> Result<Measurements, PhysicsError> {
            Ok(Measurements::default())
        }
    }

    #[test]
    fn set_brake_defaults_to_unsupported() {
        let mut p: Box<dyn Plant> = Box::new(NoBrakes);
        assert_eq!(
            p.set_brake(0, true),
            Err(PhysicsError::Unsupported("brake"))
        );
        let mut rig: Box<dyn Plant> = Box::new(Rig::new(RigParams::default()).unwrap());
        rig.set_brake(0, true).unwrap();
    }
}
