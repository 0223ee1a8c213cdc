//! The validated, immutable robot description.

use std::f64::consts::PI;

use crate::config::{LimitsConfig, RobotConfig, TubeConfig};
use crate::error::{ModelError, Result};
use crate::kinematics::Consts;

/// The largest number of tubes the model supports.
pub const MAX_TUBES: usize = 6;

/// One tube with its derived stiffnesses. Tube 1 is the innermost.
#[derive(Debug, Clone, PartialEq)]
pub struct Tube {
    /// Name for messages.
    pub name: String,
    /// Total length `L_i` (m).
    pub length: f64,
    /// Curved distal length `Lc_i` (m).
    pub curved_length: f64,
    /// Precurvature `[U_x, U_y]` on the curved part (1/m).
    pub curvature: [f64; 2],
    /// Bending stiffness `E_i I_i` (N m^2).
    pub bending_stiffness: f64,
    /// Torsional stiffness `G_i J_i` (N m^2).
    pub torsional_stiffness: f64,
    /// The description it was made from.
    pub config: TubeConfig,
}

/// Joint limits of the actuation unit, validated against the tubes (see [`LimitsConfig`]).
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    /// Most retracted base position per tube (m).
    pub min_base: Vec<f64>,
    /// `beta_N <= -entry_margin` (m).
    pub entry_margin: f64,
    /// `beta_i + collar_gap <= beta_{i+1}` (m).
    pub collar_gap: f64,
    /// `beta_i + L_i >= beta_{i+1} + L_{i+1} + tip_gap` (m).
    pub tip_gap: f64,
    /// Translation speed limit (m/s).
    pub max_translation_rate: f64,
    /// Rotation speed limit (rad/s).
    pub max_rotation_rate: f64,
    /// Optional rotation range per tube (rad).
    pub rotation_range: Option<Vec<[f64; 2]>>,
}

/// A validated robot description: immutable, `Send + Sync`, cheap to share.
///
/// Conventions (see the crate docs): tube 1 innermost; joints
/// `q = [beta_1..beta_N, theta_1..theta_N]` in metres and radians.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    name: String,
    tubes: Vec<Tube>,
    limits: JointLimits,
    config: RobotConfig,
    pub(crate) consts: Consts,
}

fn tube_err(i: usize, t: &TubeConfig, field: &'static str, value: f64, c: &str) -> ModelError {
    ModelError::InvalidTube {
        tube: i + 1,
        name: t.name.clone().unwrap_or_else(|| format!("tube{}", i + 1)),
        field,
        value,
        constraint: c.to_string(),
    }
}

impl Robot {
    /// Validates a description and derives the stiffnesses.
    ///
    /// # Errors
    /// [`ModelError::TubeCount`], [`ModelError::InvalidTube`] (naming tube, field and the allowed
    /// range: positive finite radii with `ri < ro`, tubes that nest (`ro_i <= ri_{i+1}`),
    /// non-negative lengths with a positive total, positive moduli, finite curvatures) and
    /// [`ModelError::InvalidLimit`].
    pub fn new(config: RobotConfig) -> Result<Robot> {
        let n = config.tubes.len();
        if n == 0 || n > MAX_TUBES {
            return Err(ModelError::TubeCount {
                count: n,
                max: MAX_TUBES,
            });
        }
        let mut tubes = Vec::with_capacity(n);
        for (i, t) in config.tubes.iter().enumerate() {
            let fin = |field: &'static str, v: f64| -> Result<()> {
                if v.is_finite() {
                    Ok(())
                } else {
                    Err(tube_err(i, t, field, v, "must be finite"))
                }
            };
            fin("inner_radius_m", t.inner_radius_m)?;
            fin("outer_radius_m", t.outer_radius_m)?;
            fin("straight_length_m", t.straight_length_m)?;
            fin("curved_length_m", t.curved_length_m)?;
            fin("curvature_x_1_m", t.curvature_x_1_m)?;
            fin("curvature_y_1_m", t.curvature_y_1_m)?;
            fin("youngs_modulus_pa", t.youngs_modulus_pa)?;
            fin("shear_modulus_pa", t.shear_modulus_pa)?;
            if t.inner_radius_m < 0.0 {
                return Err(tube_err(
                    i,
                    t,
                    "inner_radius_m",
                    t.inner_radius_m,
                    "must be >= 0",
                ));
            }
            if t.outer_radius_m <= t.inner_radius_m {
                return Err(tube_err(
                    i,
                    t,
                    "outer_radius_m",
                    t.outer_radius_m,
                    &format!("must be > inner_radius_m = {}", t.inner_radius_m),
                ));
            }
            if i > 0 {
                let prev = &config.tubes[i - 1];
                if t.inner_radius_m < prev.outer_radius_m {
                    return Err(tube_err(
                        i,
                        t,
                        "inner_radius_m",
                        t.inner_radius_m,
                        &format!(
                            "tubes must nest: must be >= outer_radius_m of tube {} = {}",
                            i, prev.outer_radius_m
                        ),
                    ));
                }
            }
            if t.straight_length_m < 0.0 {
                return Err(tube_err(
                    i,
                    t,
                    "straight_length_m",
                    t.straight_length_m,
                    "must be >= 0",
                ));
            }
            if t.curved_length_m < 0.0 {
                return Err(tube_err(
                    i,
                    t,
                    "curved_length_m",
                    t.curved_length_m,
                    "must be >= 0",
                ));
            }
            let length = t.straight_length_m + t.curved_length_m;
            if length <= 0.0 {
                return Err(tube_err(
                    i,
                    t,
                    "curved_length_m",
                    t.curved_length_m,
                    "straight_length_m + curved_length_m must be > 0",
                ));
            }
            if t.youngs_modulus_pa <= 0.0 {
                return Err(tube_err(
                    i,
                    t,
                    "youngs_modulus_pa",
                    t.youngs_modulus_pa,
                    "must be > 0",
                ));
            }
            if t.shear_modulus_pa <= 0.0 {
                return Err(tube_err(
                    i,
                    t,
                    "shear_modulus_pa",
                    t.shear_modulus_pa,
                    "must be > 0",
                ));
            }
            let second_moment = PI * (t.outer_radius_m.powi(4) - t.inner_radius_m.powi(4)) / 4.0;
            tubes.push(Tube {
                name: t.name.clone().unwrap_or_else(|| format!("tube{}", i + 1)),
                length,
                curved_length: t.curved_length_m,
                curvature: [t.curvature_x_1_m, t.curvature_y_1_m],
                bending_stiffness: t.youngs_modulus_pa * second_moment,
                torsional_stiffness: t.shear_modulus_pa * 2.0 * second_moment,
                config: t.clone(),
            });
        }
        let limits = validate_limits(&config.limits, &tubes)?;
        let consts = Consts::new(&tubes);
        Ok(Robot {
            name: config.name.clone().unwrap_or_else(|| "robot".to_string()),
            tubes,
            limits,
            config,
            consts,
        })
    }

    /// Parses, then validates, a TOML description (see [`RobotConfig::from_toml_str`]).
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Robot> {
        Robot::new(RobotConfig::from_toml_str(text, source_name)?)
    }

    /// Reads, parses and validates a TOML description file.
    pub fn from_toml_file(path: impl AsRef<std::path::Path>) -> Result<Robot> {
        Robot::new(RobotConfig::from_toml_file(path)?)
    }

    /// The paper's Table I robot (Khadem et al., T-RO 2020).
    pub fn khadem2020() -> Robot {
        // The built-in description is valid by construction (checked by a test).
        Robot::new(RobotConfig::khadem2020()).expect("built-in Table I robot is valid")
    }

    /// The robot's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of tubes N.
    pub fn n_tubes(&self) -> usize {
        self.tubes.len()
    }

    /// Number of joints 2N.
    pub fn n_joints(&self) -> usize {
        2 * self.tubes.len()
    }

    /// The tubes, innermost first.
    pub fn tubes(&self) -> &[Tube] {
        &self.tubes
    }

    /// The joint limits.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The description this robot was built from.
    pub fn config(&self) -> &RobotConfig {
        &self.config
    }

    /// A copy of this robot with Young's and shear moduli of each tube scaled by the given
    /// factors (used for perturbed simulation plants and calibration).
    ///
    /// # Errors
    /// As [`Robot::new`], if a factor makes a modulus non-positive or non-finite.
    pub fn with_scaled_moduli(&self, e_scale: &[f64], g_scale: &[f64]) -> Result<Robot> {
        let n = self.n_tubes();
        if e_scale.len() != n {
            return Err(ModelError::Dimension {
                argument: "e_scale",
                expected: n,
                actual: e_scale.len(),
            });
        }
        if g_scale.len() != n {
            return Err(ModelError::Dimension {
                argument: "g_scale",
                expected: n,
                actual: g_scale.len(),
            });
        }
        let mut cfg = self.config.clone();
        for (i, t) in cfg.tubes.iter_mut().enumerate() {
            t.youngs_modulus_pa *= e_scale[i];
            t.shear_modulus_pa *= g_scale[i];
        }
        Robot::new(cfg)
    }

    /// Checks that `q = [beta_1..beta_N, theta_1..theta_N]` has length 2N, is finite, and
    /// respects the kinematic ordering of the tubes:
    /// `beta_1 <= ... <= beta_N <= 0` and `beta_1 + L_1 >= ... >= beta_N + L_N > 0`
    /// (the non-strict inequalities up to 1e-12 m of rounding).
    ///
    /// # Errors
    /// [`ModelError::Dimension`], [`ModelError::NotFinite`], or [`ModelError::InvalidJoint`]
    /// naming the violated inequality (1-based tube indices). Never clamps. Allocates only
    /// to build an error.
    pub fn check_joints(&self, q: &[f64]) -> Result<()> {
        // rounding of sums like beta + L must not turn an exact tie into an error
        const TOL: f64 = 1e-12;
        let n = self.n_tubes();
        if q.len() != 2 * n {
            return Err(ModelError::Dimension {
                argument: "q",
                expected: 2 * n,
                actual: q.len(),
            });
        }
        check_finite("q", q)?;
        for i in 0..n {
            if i + 1 < n && q[i] > q[i + 1] + TOL {
                return Err(ModelError::InvalidJoint {
                    constraint: format!("beta_{} <= beta_{}", i + 1, i + 2),
                    violation: q[i] - q[i + 1],
                });
            }
            let end = q[i] + self.tubes[i].length;
            if i + 1 < n {
                let next = q[i + 1] + self.tubes[i + 1].length;
                if end < next - TOL {
                    return Err(ModelError::InvalidJoint {
                        constraint: format!(
                            "beta_{a} + L_{a} >= beta_{b} + L_{b} (tube {a} must not end inside tube {b})",
                            a = i + 1,
                            b = i + 2
                        ),
                        violation: next - end,
                    });
                }
            }
        }
        if q[n - 1] > TOL {
            return Err(ModelError::InvalidJoint {
                constraint: format!(
                    "beta_{n} <= 0 (the outermost base must stay behind the entry)"
                ),
                violation: q[n - 1],
            });
        }
        let last_end = q[n - 1] + self.tubes[n - 1].length;
        if last_end <= 0.0 {
            return Err(ModelError::InvalidJoint {
                constraint: format!(
                    "beta_{n} + L_{n} > 0 (the outermost tube must pass the entry)"
                ),
                violation: -last_end,
            });
        }
        Ok(())
    }

    /// Arc length of the robot's tip, `beta_1 + L_1` (m), for valid `q`.
    pub fn tip_arclength(&self, q: &[f64]) -> f64 {
        q[0] + self.tubes[0].length
    }
}

/// Returns an error naming the first non-finite entry of `v`.
pub(crate) fn check_finite(argument: &'static str, v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(ModelError::NotFinite {
            argument,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

fn lim_err(field: String, value: f64, c: &str) -> ModelError {
    ModelError::InvalidLimit {
        field,
        value,
        constraint: c.to_string(),
    }
}

fn validate_limits(l: &LimitsConfig, tubes: &[Tube]) -> Result<JointLimits> {
    let n = tubes.len();
    let nonneg = |field: &str, v: f64| -> Result<()> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(lim_err(field.to_string(), v, "must be finite and >= 0"))
        }
    };
    let pos = |field: &str, v: f64| -> Result<()> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(lim_err(field.to_string(), v, "must be finite and > 0"))
        }
    };
    nonneg("entry_margin_m", l.entry_margin_m)?;
    nonneg("collar_gap_m", l.collar_gap_m)?;
    nonneg("tip_gap_m", l.tip_gap_m)?;
    pos("max_translation_rate_m_s", l.max_translation_rate_m_s)?;
    pos("max_rotation_rate_rad_s", l.max_rotation_rate_rad_s)?;
    let min_base = match &l.min_base_m {
        Some(v) => {
            if v.len() != n {
                return Err(lim_err(
                    "min_base_m".to_string(),
                    v.len() as f64,
                    &format!("needs one entry per tube ({n})"),
                ));
            }
            for (i, &b) in v.iter().enumerate() {
                if !(b.is_finite() && b <= 0.0) {
                    return Err(lim_err(
                        format!("min_base_m[{}]", i + 1),
                        b,
                        "must be finite and <= 0",
                    ));
                }
            }
            v.clone()
        }
        None => tubes.iter().map(|t| -t.length).collect(),
    };
    if let Some(r) = &l.rotation_range_rad {
        if r.len() != n {
            return Err(lim_err(
                "rotation_range_rad".to_string(),
                r.len() as f64,
                &format!("needs one [min, max] per tube ({n})"),
            ));
        }
        for (i, &[lo, hi]) in r.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(lim_err(
                    format!("rotation_range_rad[{}]", i + 1),
                    hi - lo,
                    "needs finite min < max",
                ));
            }
        }
    }
    // The limits must leave room for at least one configuration: the carriages with their gaps
    // must fit between the most retracted positions and the entry margin.
    let mut b = f64::INFINITY;
    for i in (0..n).rev() {
        let upper = if i + 1 == n {
            -l.entry_margin_m
        } else {
            b - l.collar_gap_m
        };
        if upper < min_base[i] {
            return Err(lim_err(
                format!("min_base_m[{}]", i + 1),
                min_base[i],
                &format!(
                    "leaves no room: with entry_margin_m and collar_gap_m, beta_{} must be <= {:.4}",
                    i + 1,
                    upper
                ),
            ));
        }
        b = upper;
    }
    Ok(JointLimits {
        min_base,
        entry_margin: l.entry_margin_m,
        collar_gap: l.collar_gap_m,
        tip_gap: l.tip_gap_m,
        max_translation_rate: l.max_translation_rate_m_s,
        max_rotation_rate: l.max_rotation_rate_rad_s,
        rotation_range: l.rotation_range_rad.clone(),
    })
}
