//! SI <-> increments conversion, in one typed place per axis.
//!
//! Conventions: rotation axes use radians at the output (tube) side; translation axes use metres of carriage
//! travel. `gear_ratio` is motor turns per output turn (rotation) or per lead-screw/pulley turn (translation);
//! `lead_m_per_rev` is the travel per lead-screw (or pulley) revolution. Velocities towards the EPOS4 are in rpm at
//! the motor, accelerations in rpm/s.

use crate::error::HwError;
use std::f64::consts::TAU;

/// What an axis moves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisKind {
    /// Tube rotation, SI unit rad.
    Rotation,
    /// Tube translation, SI unit m.
    Translation,
}

/// Conversion factors of one axis. Build with [`AxisScale::rotation`] or [`AxisScale::translation`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScale {
    kind: AxisKind,
    /// Motor revolutions per SI unit (rad or m).
    motor_rev_per_unit: f64,
    /// Increments per motor revolution.
    inc_per_rev: f64,
}

impl AxisScale {
    /// A rotation axis: `inc_per_rev` encoder increments per motor turn, `gear_ratio` motor turns per tube turn.
    pub fn rotation(inc_per_rev: u32, gear_ratio: f64) -> Result<Self, HwError> {
        check_pos("gear_ratio", gear_ratio)?;
        check_pos("encoder_inc_per_rev", f64::from(inc_per_rev))?;
        Ok(AxisScale {
            kind: AxisKind::Rotation,
            motor_rev_per_unit: gear_ratio / TAU,
            inc_per_rev: f64::from(inc_per_rev),
        })
    }

    /// A translation axis: `lead_m_per_rev` metres per lead-screw (or pulley) turn, `gear_ratio` motor turns per
    /// screw turn.
    pub fn translation(
        inc_per_rev: u32,
        gear_ratio: f64,
        lead_m_per_rev: f64,
    ) -> Result<Self, HwError> {
        check_pos("gear_ratio", gear_ratio)?;
        check_pos("lead_m_per_rev", lead_m_per_rev)?;
        check_pos("encoder_inc_per_rev", f64::from(inc_per_rev))?;
        Ok(AxisScale {
            kind: AxisKind::Translation,
            motor_rev_per_unit: gear_ratio / lead_m_per_rev,
            inc_per_rev: f64::from(inc_per_rev),
        })
    }

    /// The axis kind.
    pub fn kind(&self) -> AxisKind {
        self.kind
    }

    /// Increments per SI unit.
    pub fn inc_per_unit(&self) -> f64 {
        self.inc_per_rev * self.motor_rev_per_unit
    }

    /// Converts a position (rad or m) to increments, rounding to nearest. Errors for non-finite values and values
    /// outside the i32 range. Never allocates.
    pub fn to_inc(&self, axis: usize, si: f64) -> Result<i32, HwError> {
        if !si.is_finite() {
            return Err(HwError::InvalidCommand {
                axis,
                value: si,
                reason: "position is not finite",
            });
        }
        let inc = (si * self.inc_per_unit()).round();
        if inc < f64::from(i32::MIN) || inc > f64::from(i32::MAX) {
            return Err(HwError::InvalidCommand {
                axis,
                value: si,
                reason: "position outside the 32-bit increment range",
            });
        }
        Ok(inc as i32)
    }

    /// Converts increments to a position (rad or m).
    pub fn from_inc(&self, inc: i32) -> f64 {
        f64::from(inc) / self.inc_per_unit()
    }

    /// Converts a speed (rad/s or m/s, sign ignored) to motor rpm, rounded, saturating at u32. Errors for NaN.
    pub fn to_rpm(&self, axis: usize, si_per_s: f64) -> Result<u32, HwError> {
        if !si_per_s.is_finite() {
            return Err(HwError::InvalidCommand {
                axis,
                value: si_per_s,
                reason: "speed is not finite",
            });
        }
        Ok((si_per_s.abs() * self.motor_rev_per_unit * 60.0)
            .round()
            .min(f64::from(u32::MAX)) as u32)
    }

    /// Converts motor rpm to a speed (rad/s or m/s).
    pub fn from_rpm(&self, rpm: f64) -> f64 {
        rpm / 60.0 / self.motor_rev_per_unit
    }

    /// Converts an acceleration (rad/s^2 or m/s^2) to motor rpm/s (at least 1, as the EPOS4 requires).
    pub fn to_rpm_per_s(&self, axis: usize, si_per_s2: f64) -> Result<u32, HwError> {
        Ok(self.to_rpm(axis, si_per_s2)?.max(1))
    }

    /// Converts a motor rpm value to increments per second.
    pub fn rpm_to_inc_per_s(&self, rpm: f64) -> f64 {
        rpm / 60.0 * self.inc_per_rev
    }
}

fn check_pos(field: &'static str, v: f64) -> Result<(), HwError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(HwError::InvalidConfig {
            field: field.to_owned(),
            value: v.to_string(),
            constraint: "must be finite and > 0",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_and_translation_factors() {
        let r = AxisScale::rotation(4096, 10.0).unwrap();
        assert!((r.inc_per_unit() - 40960.0 / TAU).abs() < 1e-9);
        assert_eq!(r.to_inc(0, TAU).unwrap(), 40960);
        assert_eq!(r.to_rpm(0, TAU).unwrap(), 600);
        let t = AxisScale::translation(2048, 1.0, 0.002).unwrap();
        assert_eq!(t.to_inc(0, 0.002).unwrap(), 2048);
        assert_eq!(t.to_inc(0, -0.001).unwrap(), -1024);
        assert_eq!(t.to_rpm(0, 0.002).unwrap(), 60);
        assert!((t.from_rpm(60.0) - 0.002).abs() < 1e-12);
        assert_eq!(t.to_rpm_per_s(0, 0.0).unwrap(), 1);
        assert!((t.rpm_to_inc_per_s(60.0) - 2048.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_nan_and_overflow() {
        let t = AxisScale::translation(2048, 1.0, 0.002).unwrap();
        assert!(matches!(
            t.to_inc(3, f64::NAN),
            Err(HwError::InvalidCommand { axis: 3, .. })
        ));
        assert!(t.to_inc(0, f64::INFINITY).is_err());
        assert!(t.to_inc(0, 1e9).is_err());
        assert!(t.to_rpm(0, f64::NAN).is_err());
        assert!(AxisScale::rotation(0, 1.0).is_err());
        assert!(AxisScale::translation(100, 1.0, f64::NAN).is_err());
        assert!(AxisScale::rotation(100, -1.0).is_err());
    }
}
