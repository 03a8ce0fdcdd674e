//! Conversions between the drives' CANopen integers and SI units. target-rt encodes torque
//! commands and decodes feedback with these; plant-emulator decodes the commands and encodes
//! its feedback with the same functions, so the two sides cannot drift apart.
//!
//! CiA 402 gives torques and currents in per mille of a rated value: 0x6071 / 0x6072 / 0x6077
//! of 0x6076 (mN·m), 0x6073 / 0x6078 of 0x6075 (mA).

/// A full turn (rad).
pub const TAU: f64 = 2.0 * std::f64::consts::PI;

/// SI value (N·m or A) of `raw` per mille of a rated value given in milli-units (0x6076 in
/// mN·m, 0x6075 in mA). RT-safe.
pub fn per_mille_to_si(raw: f64, rated_milli: u32) -> f64 {
    // The order of operations is part of the contract: captures are compared bit for bit.
    raw * f64::from(rated_milli) / 1_000.0 / 1_000.0
}

/// Per mille of a rated value in milli-units (0x6076 mN·m, 0x6075 mA; 0 taken as 1) for an SI
/// value (N·m or A), rounded and saturated to i16 (NaN gives 0). RT-safe.
pub fn si_to_per_mille(si: f64, rated_milli: u32) -> i16 {
    let per_unit = f64::from(rated_milli.max(1)) / 1_000.0 / 1_000.0;
    let raw = (si / per_unit).round();
    raw.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

/// Motor angle (rad) of one position increment of an encoder with `increments` per
/// `revolutions` motor revolutions (0x608F:1 / :2); `None` when either is 0. RT-safe.
pub fn motor_rad_per_increment(increments: u32, revolutions: u32) -> Option<f64> {
    (increments > 0 && revolutions > 0)
        .then(|| TAU / (f64::from(increments) / f64::from(revolutions)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_mille_round_trips_over_the_whole_range() {
        for rated in [crate::RATED_TORQUE_MNM, crate::RATED_CURRENT_MA, 1, 4_321] {
            for raw in [i16::MIN, -1000, -1, 0, 1, 999, 1000, i16::MAX] {
                let si = per_mille_to_si(f64::from(raw), rated);
                assert_eq!(si_to_per_mille(si, rated), raw, "{raw} of {rated}");
            }
        }
        // 0x6071 of the rig's drives: 0.1 mN·m per unit.
        assert_eq!(si_to_per_mille(0.1, crate::RATED_TORQUE_MNM), 1000);
        assert!((per_mille_to_si(1500.0, crate::RATED_CURRENT_MA) - 1.5).abs() < 1e-12);
        assert_eq!(si_to_per_mille(1e9, 100), i16::MAX);
        assert_eq!(si_to_per_mille(-1e9, 100), i16::MIN);
        assert_eq!(si_to_per_mille(f64::NAN, 100), 0);
        assert_eq!(si_to_per_mille(1.0, 0), si_to_per_mille(1.0, 1));
    }

    #[test]
    fn increments_per_turn() {
        let r = motor_rad_per_increment(10_000, 1).unwrap();
        assert!((r * 10_000.0 - TAU).abs() < 1e-12);
        assert!((motor_rad_per_increment(4096, 2).unwrap() - TAU * 2.0 / 4096.0).abs() < 1e-15);
        assert_eq!(motor_rad_per_increment(0, 1), None);
        assert_eq!(motor_rad_per_increment(1, 0), None);
    }
}
