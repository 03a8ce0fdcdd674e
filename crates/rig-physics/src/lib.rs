//! Pure, deterministic physics and instruments of the EULRR rocker rig.
//!
//! Plain data in, plain data out: no I/O, no globals, no threads, so the same code runs in the
//! plant emulator and in an FMI 3.0 FMU. All state is `Clone` (snapshots). Measurement noise
//! comes from `ChaCha8Rng` streams seeded by the caller, so a seed fixes a run bit for bit.
//!
//! Modules, bottom up: [`friction`] (LuGre / static), [`axis`] (one rocker axis),
//! [`current_loop`] (drive current loop), [`load`] (rope weights, applied forces, schedules),
//! [`instruments`] (encoder, current, force sensor) and [`rig`] (all of it, advanced at a fixed
//! substep). Equations and default values follow the project's estimator brief (sections 1, 3–6);
//! where this crate departs from it, the item's docs say so.
//!
//! Departures from the brief, on purpose:
//! - Rope tension is `T = m_w (g + a_tip)` with `a_tip = L(θ̈ cos θ − θ̇² sin θ)` (the brief's
//!   `m_w (g − a_w)` with `a_w` read as the weight's downward acceleration): the rope mass then
//!   adds inertia, as it must. See [`load::RopeLoad`].
//! - The force sensor sees `F_t + τg1/L + J1 θ̈/L = F_t − m_e g sin θ + m_e L θ̈` (upright), the
//!   brief's section-1 relation `τs = τint + τg1 + J1 θ̈` that the estimators invert; the
//!   section-6 text has both tray terms with the opposite sign.
//!
//! Conventions: angles in rad, SI units, f64. Friction, gravity and interaction torques are
//! *load* torques (they oppose positive motor torque): `J θ̈ = N Kt I − τf − τg − τint`.
//! The motor holding brake τb (released at construction, [`Rig::set_brake`]) is a load torque
//! too; see [`axis::Axis::step_coupled`].

pub mod axis;
pub mod current_loop;
pub mod error;
pub mod friction;
pub mod instruments;
pub mod load;
pub mod plant;
pub mod rig;

pub use axis::{Axis, AxisParams, AxisState, AxisStepTruth, GravityConvention, STANDARD_GRAVITY};
pub use current_loop::{CurrentLoop, CurrentLoopParams};
pub use error::PhysicsError;
pub use friction::{Friction, FrictionModelKind, FrictionParams};
pub use instruments::{
    CurrentSensorParams, Encoder, EncoderParams, ForceSensor, ForceSensorParams,
};
pub use load::{
    ForceProfile, HandLoad, LoadConfig, LoadCoupling, RopeLoad, Schedule, ScheduleStep,
};
pub use plant::Plant;
pub use rig::{AxisConfig, AxisTruth, Measurements, Rig, RigParams};
