//! Tip reference trajectories: linear, circle (in any plane, so also the "3D circle"), helix,
//! steps to points, and timed samples (piecewise linear: an array or a sampled function). Positions are relative to an origin (the robot's start tip unless a
//! scenario says otherwise); before `t = 0` and after the end they hold their end points.

use std::f64::consts::PI;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};

/// A tip trajectory (TOML: a table with `type = "linear" | "circle" | "helix" | "steps"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Trajectory {
    /// Constant speed from `from_m` to `to_m`.
    Linear {
        /// Start (m), relative to the origin. Default `[0, 0, 0]`.
        #[serde(default)]
        from_m: [f64; 3],
        /// End (m), relative to the origin.
        to_m: [f64; 3],
        /// Travel time (s), > 0.
        duration_s: f64,
    },
    /// A circle `centre + radius (cos(phi) u + sin(phi) v)` in the plane normal to `normal`,
    /// `phi = phase + 2 pi t / period`; `u` is the plane direction closest to the world x-axis
    /// (or y when the normal is along x).
    Circle {
        /// Centre (m), relative to the origin.
        centre_m: [f64; 3],
        /// Radius (m), > 0.
        radius_m: f64,
        /// Plane normal (any length > 0). Default `[0, 0, 1]` (a circle in the x-y plane).
        #[serde(default = "default_normal")]
        normal: [f64; 3],
        /// Angle at t = 0 (rad). Default 0.
        #[serde(default)]
        phase_rad: f64,
        /// Time of one turn (s), > 0.
        period_s: f64,
        /// Number of turns, > 0. Default 1.
        #[serde(default = "default_turns")]
        turns: f64,
    },
    /// A circle whose centre moves along the normal by `pitch_m` per turn.
    Helix {
        /// Centre at t = 0 (m), relative to the origin.
        centre_m: [f64; 3],
        /// Radius (m), > 0.
        radius_m: f64,
        /// Axis (any length > 0). Default `[0, 0, 1]`.
        #[serde(default = "default_normal")]
        normal: [f64; 3],
        /// Angle at t = 0 (rad). Default 0.
        #[serde(default)]
        phase_rad: f64,
        /// Time of one turn (s), > 0.
        period_s: f64,
        /// Number of turns, > 0. Default 1.
        #[serde(default = "default_turns")]
        turns: f64,
        /// Advance along the axis per turn (m).
        pitch_m: f64,
    },
    /// Step to each point in turn and hold it for `hold_s`.
    Steps {
        /// Targets (m), relative to the origin; at least one.
        points_m: Vec<[f64; 3]>,
        /// Hold time of each target (s), > 0.
        hold_s: f64,
    },
    /// Piecewise linear through timed points (an array of `(t, x, y, z)` rows, or a function
    /// sampled finely enough): before the first time and after the last it holds the end
    /// points.
    Samples {
        /// Times (s): finite, >= 0, strictly increasing; 2 to [`MAX_TRAJECTORY_SAMPLES`].
        t_s: Vec<f64>,
        /// Positions at those times (m), relative to the origin.
        points_m: Vec<[f64; 3]>,
    },
}

/// The most points of a [`Trajectory::Samples`].
pub const MAX_TRAJECTORY_SAMPLES: usize = 10_000_000;

fn default_normal() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}
fn default_turns() -> f64 {
    1.0
}

fn plane(normal: &[f64; 3]) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let w = Vector3::from(*normal).normalize();
    let seed = if w.x.abs() > 0.9 {
        Vector3::y()
    } else {
        Vector3::x()
    };
    let u = (seed - w * w.dot(&seed)).normalize();
    let v = w.cross(&u);
    (u, v, w)
}

impl Trajectory {
    /// Checks every field.
    ///
    /// # Errors
    /// [`crate::MpcError::InvalidSetting`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid("trajectory", field, v, "must be finite and > 0"))
            }
        };
        let finite = |field: &str, v: &[f64]| match v.iter().position(|x| !x.is_finite()) {
            Some(i) => Err(invalid(
                "trajectory",
                format!("{field}[{i}]"),
                v[i],
                "must be finite",
            )),
            None => Ok(()),
        };
        let normal_ok = |n: &[f64; 3]| {
            finite("normal", n)?;
            if Vector3::from(*n).norm() > 1e-12 {
                Ok(())
            } else {
                Err(invalid(
                    "trajectory",
                    "normal",
                    format!("{n:?}"),
                    "must have a length > 0",
                ))
            }
        };
        match self {
            Trajectory::Linear {
                from_m,
                to_m,
                duration_s,
            } => {
                finite("from_m", from_m)?;
                finite("to_m", to_m)?;
                pos("duration_s", *duration_s)
            }
            Trajectory::Circle {
                centre_m,
                radius_m,
                normal,
                phase_rad,
                period_s,
                turns,
            }
            | Trajectory::Helix {
                centre_m,
                radius_m,
                normal,
                phase_rad,
                period_s,
                turns,
                ..
            } => {
                finite("centre_m", centre_m)?;
                pos("radius_m", *radius_m)?;
                normal_ok(normal)?;
                finite("phase_rad", &[*phase_rad])?;
                pos("period_s", *period_s)?;
                pos("turns", *turns)?;
                if let Trajectory::Helix { pitch_m, .. } = self {
                    finite("pitch_m", &[*pitch_m])?;
                }
                Ok(())
            }
            Trajectory::Steps { points_m, hold_s } => {
                if points_m.is_empty() {
                    return Err(invalid(
                        "trajectory",
                        "points_m",
                        "[]",
                        "needs at least one point",
                    ));
                }
                for (i, p) in points_m.iter().enumerate() {
                    finite(&format!("points_m[{i}]"), p)?;
                }
                pos("hold_s", *hold_s)
            }
            Trajectory::Samples { t_s, points_m } => {
                if t_s.len() != points_m.len() {
                    return Err(invalid(
                        "trajectory",
                        "points_m",
                        format!("{} points", points_m.len()),
                        format!("needs one point per time ({} times)", t_s.len()),
                    ));
                }
                if !(2..=MAX_TRAJECTORY_SAMPLES).contains(&t_s.len()) {
                    return Err(invalid(
                        "trajectory",
                        "t_s",
                        format!("{} times", t_s.len()),
                        format!("needs 2 to {MAX_TRAJECTORY_SAMPLES} samples"),
                    ));
                }
                for (i, t) in t_s.iter().enumerate() {
                    if !(t.is_finite() && *t >= 0.0) {
                        return Err(invalid(
                            "trajectory",
                            format!("t_s[{i}]"),
                            t,
                            "must be finite and >= 0 s",
                        ));
                    }
                    if i > 0 && *t <= t_s[i - 1] {
                        return Err(invalid(
                            "trajectory",
                            format!("t_s[{i}]"),
                            t,
                            format!(
                                "times must increase strictly (t_s[{}] = {})",
                                i - 1,
                                t_s[i - 1]
                            ),
                        ));
                    }
                }
                for (i, p) in points_m.iter().enumerate() {
                    finite(&format!("points_m[{i}]"), p)?;
                }
                Ok(())
            }
        }
    }

    /// The field that sets most of the duration, with its value (for messages): `duration_s`,
    /// `turns` or `period_s` (the larger), or `hold_s`.
    pub fn duration_field(&self) -> (&'static str, f64) {
        match self {
            Trajectory::Linear { duration_s, .. } => ("duration_s", *duration_s),
            Trajectory::Circle {
                period_s, turns, ..
            }
            | Trajectory::Helix {
                period_s, turns, ..
            } => {
                if turns > period_s {
                    ("turns", *turns)
                } else {
                    ("period_s", *period_s)
                }
            }
            Trajectory::Steps { hold_s, .. } => ("hold_s", *hold_s),
            Trajectory::Samples { t_s, .. } => ("t_s", t_s.last().copied().unwrap_or(0.0)),
        }
    }

    /// Duration (s).
    pub fn duration(&self) -> f64 {
        match self {
            Trajectory::Linear { duration_s, .. } => *duration_s,
            Trajectory::Circle {
                period_s, turns, ..
            }
            | Trajectory::Helix {
                period_s, turns, ..
            } => period_s * turns,
            Trajectory::Steps { points_m, hold_s } => hold_s * points_m.len() as f64,
            Trajectory::Samples { t_s, .. } => t_s.last().copied().unwrap_or(0.0),
        }
    }

    /// Position at time `t` (s) relative to the origin (clamped to `[0, duration]`).
    pub fn position(&self, t: f64) -> Vector3<f64> {
        let t = t.clamp(0.0, self.duration());
        match self {
            Trajectory::Linear {
                from_m,
                to_m,
                duration_s,
            } => {
                let a = Vector3::from(*from_m);
                a + (Vector3::from(*to_m) - a) * (t / duration_s)
            }
            Trajectory::Circle {
                centre_m,
                radius_m,
                normal,
                phase_rad,
                period_s,
                ..
            } => {
                let (u, v, _) = plane(normal);
                let phi = phase_rad + 2.0 * PI * t / period_s;
                Vector3::from(*centre_m) + *radius_m * (phi.cos() * u + phi.sin() * v)
            }
            Trajectory::Helix {
                centre_m,
                radius_m,
                normal,
                phase_rad,
                period_s,
                pitch_m,
                ..
            } => {
                let (u, v, w) = plane(normal);
                let phi = phase_rad + 2.0 * PI * t / period_s;
                Vector3::from(*centre_m)
                    + *radius_m * (phi.cos() * u + phi.sin() * v)
                    + w * (pitch_m * t / period_s)
            }
            Trajectory::Steps { points_m, hold_s } => {
                let i = ((t / hold_s) as usize).min(points_m.len() - 1);
                Vector3::from(points_m[i])
            }
            Trajectory::Samples { t_s, points_m } => {
                // the segment [t_s[k - 1], t_s[k]] that holds t (binary search, no allocation)
                let k = t_s.partition_point(|&ti| ti < t);
                if k == 0 {
                    return Vector3::from(points_m[0]);
                }
                if k >= t_s.len() {
                    return Vector3::from(points_m[t_s.len() - 1]);
                }
                let (t0, t1) = (t_s[k - 1], t_s[k]);
                let (a, b) = (Vector3::from(points_m[k - 1]), Vector3::from(points_m[k]));
                a + (b - a) * ((t - t0) / (t1 - t0))
            }
        }
    }

    /// Step targets and their start times (only for [`Trajectory::Steps`]).
    pub fn step_targets(&self) -> Vec<(f64, Vector3<f64>)> {
        match self {
            Trajectory::Steps { points_m, hold_s } => points_m
                .iter()
                .enumerate()
                .map(|(i, p)| (i as f64 * hold_s, Vector3::from(*p)))
                .collect(),
            _ => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_helix_and_line_geometry() {
        let c = Trajectory::Circle {
            centre_m: [0.0, 0.01, 0.0],
            radius_m: 0.01,
            normal: [0.0, 0.0, 2.0],
            phase_rad: -PI / 2.0,
            period_s: 10.0,
            turns: 1.0,
        };
        c.validate().unwrap();
        assert!(c.position(0.0).norm() < 1e-15); // passes through the origin
        for i in 0..20 {
            let p = c.position(i as f64 * 0.5);
            assert!(((p - Vector3::new(0.0, 0.01, 0.0)).norm() - 0.01).abs() < 1e-15);
            assert!(p.z.abs() < 1e-15);
        }
        assert!((c.position(10.0) - c.position(0.0)).norm() < 1e-15);
        let h = Trajectory::Helix {
            centre_m: [0.0; 3],
            radius_m: 0.005,
            normal: [1.0, 0.0, 1.0],
            phase_rad: 0.0,
            period_s: 4.0,
            turns: 2.0,
            pitch_m: 0.002,
        };
        let axis = Vector3::new(1.0, 0.0, 1.0).normalize();
        assert!(((h.position(8.0) - h.position(0.0)).dot(&axis) - 0.004).abs() < 1e-15);
        let l = Trajectory::Linear {
            from_m: [0.0; 3],
            to_m: [0.0, 0.0, 0.02],
            duration_s: 20.0,
        };
        assert!((l.position(5.0).z - 0.005).abs() < 1e-15);
        assert_eq!(l.position(30.0), l.position(20.0));
        let s = Trajectory::Steps {
            points_m: vec![[0.001, 0.0, 0.0], [0.0, 0.002, 0.0]],
            hold_s: 3.0,
        };
        assert_eq!(s.position(2.9).x, 0.001);
        assert_eq!(s.position(3.1).y, 0.002);
        assert_eq!(s.duration(), 6.0);
    }

    #[test]
    fn samples_interpolate_linearly_and_hold_their_ends() {
        let s = Trajectory::Samples {
            t_s: vec![0.5, 1.0, 3.0],
            points_m: vec![[0.0; 3], [0.001, 0.0, 0.0], [0.001, 0.004, 0.0]],
        };
        s.validate().unwrap();
        assert_eq!(s.duration(), 3.0);
        assert_eq!(s.position(0.0), Vector3::zeros());
        assert_eq!(s.position(0.5), Vector3::zeros());
        assert!((s.position(0.75).x - 0.0005).abs() < 1e-18);
        assert_eq!(s.position(1.0), Vector3::new(0.001, 0.0, 0.0));
        assert!((s.position(2.5).y - 0.003).abs() < 1e-18);
        assert_eq!(s.position(9.0), Vector3::new(0.001, 0.004, 0.0));
        // agrees with the line it samples, between and at the samples
        let l = Trajectory::Linear {
            from_m: [0.0; 3],
            to_m: [0.0, 0.0, 0.01],
            duration_s: 2.0,
        };
        let ts: Vec<f64> = (0..=8).map(|i| 0.25 * i as f64).collect();
        let s = Trajectory::Samples {
            points_m: ts.iter().map(|&t| l.position(t).into()).collect(),
            t_s: ts,
        };
        for i in 0..=40 {
            let t = 0.05 * i as f64;
            assert!((s.position(t) - l.position(t)).norm() < 1e-17, "{t}");
        }
        let bad = |t_s: Vec<f64>, n: usize| {
            Trajectory::Samples {
                t_s,
                points_m: vec![[0.0; 3]; n],
            }
            .validate()
            .unwrap_err()
            .to_string()
        };
        assert!(bad(vec![0.0, 1.0, 1.0], 3).contains("t_s[2]"));
        assert!(bad(vec![0.0, 1.0, 1.0], 3).contains("increase strictly"));
        assert!(bad(vec![-1.0, 1.0], 2).contains(">= 0"));
        assert!(bad(vec![0.0, f64::NAN], 2).contains("t_s[1]"));
        assert!(bad(vec![0.0, 1.0], 3).contains("one point per time"));
        assert!(bad(vec![0.0], 1).contains("2 to"));
        let e = Trajectory::Samples {
            t_s: vec![0.0, 1.0],
            points_m: vec![[0.0; 3], [0.0, f64::INFINITY, 0.0]],
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("points_m[1][1]"), "{e}");
    }

    #[test]
    fn bad_fields_are_named() {
        let e = Trajectory::Circle {
            centre_m: [0.0; 3],
            radius_m: -1.0,
            normal: [0.0, 0.0, 1.0],
            phase_rad: 0.0,
            period_s: 1.0,
            turns: 1.0,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("radius_m"), "{e}");
        let e = Trajectory::Steps {
            points_m: vec![[0.0, f64::NAN, 0.0]],
            hold_s: 1.0,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("points_m[0][1]"), "{e}");
    }
}
