//! The units a drive reports (CiA 402 factor group, rated current and torque) and the
//! conversions of its feedback and commands; the formulas are rig-profile's, shared with the
//! plant.

use rig_profile::units;

/// Units a drive reported during configuration (or the profile file's fallbacks).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DriveUnits {
    /// 0x6075, mA.
    pub rated_current_ma: u32,
    /// 0x6076, mN·m.
    pub rated_torque_mnm: u32,
    /// 0x608F:1, encoder increments per motor revolution.
    pub encoder_increments: u32,
    /// 0x608F:2, motor revolutions for those increments.
    pub motor_revolutions: u32,
    /// 0x6091:1 / :2 (motor revolutions : shaft revolutions), when the drive has it.
    pub gear_ratio: Option<(u32, u32)>,
    /// 0x6092:1 / :2 (feed : shaft revolutions), when the drive has it.
    pub feed_constant: Option<(u32, u32)>,
    /// Motor angle (rad) of one unit of the position fed back (0x6064 or 0x6063).
    pub motor_rad_per_unit: f64,
}

impl Default for DriveUnits {
    fn default() -> Self {
        Self {
            rated_current_ma: rig_profile::RATED_CURRENT_MA,
            rated_torque_mnm: rig_profile::RATED_TORQUE_MNM,
            encoder_increments: 10_000,
            motor_revolutions: 1,
            gear_ratio: None,
            feed_constant: None,
            motor_rad_per_unit: units::TAU / 10_000.0,
        }
    }
}

/// Motor angle (rad) per position unit, CiA 402's factor group: position (increments) =
/// position (units) x encoder resolution x gear ratio / feed constant, so one unit is
/// `gear / feed` motor revolutions; without gear ratio and feed constant (or for 0x6063)
/// positions are increments, `motor_revolutions / encoder_increments` revolutions each.
/// `None` when a factor is zero.
pub fn motor_rad_per_unit(
    encoder: Option<(u32, u32)>,
    gear: Option<(u32, u32)>,
    feed: Option<(u32, u32)>,
) -> Option<f64> {
    let ratio = |(a, b): (u32, u32)| (a > 0 && b > 0).then(|| f64::from(a) / f64::from(b));
    match (gear, feed) {
        (Some(g), Some(f)) => Some(units::TAU * ratio(g)? / ratio(f)?),
        _ => encoder.and_then(|(inc, rev)| units::motor_rad_per_increment(inc, rev)),
    }
}

impl DriveUnits {
    /// Motor angle (rad) of a position in position units. RT-safe.
    pub fn counts_to_motor_rad(&self, counts: i32) -> f64 {
        f64::from(counts) * self.motor_rad_per_unit
    }
    /// Motor current (A) of a 0x6078 value. RT-safe.
    pub fn current_a(&self, raw: i16) -> f64 {
        units::per_mille_to_si(f64::from(raw), self.rated_current_ma)
    }
    /// 0x6071 value for a motor torque (N·m), saturated to i16. RT-safe.
    pub fn torque_raw(&self, motor_torque_nm: f64) -> i16 {
        units::si_to_per_mille(motor_torque_nm, self.rated_torque_mnm)
    }
    /// Motor torque (N·m) of a 0x6071 value. RT-safe.
    pub fn torque_nm(&self, raw: i16) -> f64 {
        units::per_mille_to_si(f64::from(raw), self.rated_torque_mnm)
    }
    /// Position units of a motor angle (rad), rounded and saturated. RT-safe.
    pub fn motor_rad_to_units(&self, rad: f64) -> i32 {
        let u = (rad / self.motor_rad_per_unit).round();
        u.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_convert_both_ways() {
        let u = DriveUnits::default();
        assert!((u.counts_to_motor_rad(10_000) - 2.0 * std::f64::consts::PI).abs() < 1e-12);
        assert!((u.current_a(1500) - 1.5).abs() < 1e-12);
        assert_eq!(u.torque_raw(0.1), 1000);
        assert_eq!(u.torque_raw(100.0), i16::MAX);
        assert!((u.torque_nm(1000) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn factor_group() {
        let tau = 2.0 * std::f64::consts::PI;
        let inc = motor_rad_per_unit(Some((10_000, 1)), None, None).unwrap();
        assert!((inc - tau / 10_000.0).abs() < 1e-15);
        let user = motor_rad_per_unit(Some((10_000, 1)), Some((60, 1)), Some((3600, 1))).unwrap();
        assert!((user - tau * 60.0 / 3600.0).abs() < 1e-15);
        assert!(motor_rad_per_unit(None, None, None).is_none());
        assert!(motor_rad_per_unit(Some((1, 1)), Some((0, 1)), Some((1, 1))).is_none());
    }
}
