//! The validated, immutable robot description.

use std::f64::consts::PI;

use crate::config::{LimitsConfig, RobotConfig, TubeConfig};
use crate::error::{ModelError, Result};
use crate::integrator::Consts;

/// The largest number of tubes the model supports.
pub const MAX_TUBES: usize = 6;

/// Smallest outer radius of a tube that [`Robot::new`] accepts (m): 10 um.
pub const MIN_OUTER_RADIUS_M: f64 = 1e-5;
/// Largest outer radius of a tube that [`Robot::new`] accepts (m): 25 mm (a 50 mm tube).
pub const MAX_OUTER_RADIUS_M: f64 = 0.025;
/// Largest total length (straight + curved) of a tube that [`Robot::new`] accepts (m).
pub const MAX_TUBE_LENGTH_M: f64 = 5.0;
/// Range of Young's and shear moduli that [`Robot::new`] accepts (Pa): 10 MPa (soft
/// polymers) to 1 TPa (beyond tungsten carbide); superelastic nitinol is 30..83 GPa, so a
/// modulus written in GPa instead of Pa (`10.25`) is refused.
pub const MODULUS_RANGE_PA: [f64; 2] = [1e7, 1e12];
/// Largest precurvature magnitude per axis that [`Robot::new`] accepts (1/m): a 1 mm bend
/// radius.
pub const MAX_CURVATURE_1_M: f64 = 1000.0;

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
        at: None,
    }
}

/// A joint limit of [`JointLimits`] (1-based tube numbers), as named by [`LimitViolation`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Limit {
    /// `beta_tube >= min_base_m[tube]`.
    MinBase {
        /// 1-based tube.
        tube: usize,
    },
    /// `beta_N <= -entry_margin_m`.
    EntryMargin,
    /// `beta_tube + collar_gap_m <= beta_{tube+1}`.
    CollarGap {
        /// 1-based inner tube of the pair.
        tube: usize,
    },
    /// `beta_tube + L_tube >= beta_{tube+1} + L_{tube+1} + tip_gap_m`.
    TipGap {
        /// 1-based inner tube of the pair.
        tube: usize,
    },
    /// `theta_tube >= rotation_range_rad[tube][0]`.
    RotationMin {
        /// 1-based tube.
        tube: usize,
    },
    /// `theta_tube <= rotation_range_rad[tube][1]`.
    RotationMax {
        /// 1-based tube.
        tube: usize,
    },
}

impl Limit {
    /// The `[limits]` field that sets this limit (`min_base_m`, `entry_margin_m`,
    /// `collar_gap_m`, `tip_gap_m`, `rotation_range_rad`).
    pub fn field(&self) -> &'static str {
        match self {
            Limit::MinBase { .. } => "min_base_m",
            Limit::EntryMargin => "entry_margin_m",
            Limit::CollarGap { .. } => "collar_gap_m",
            Limit::TipGap { .. } => "tip_gap_m",
            Limit::RotationMin { .. } | Limit::RotationMax { .. } => "rotation_range_rad",
        }
    }
}

/// A joint configuration outside the joint limits: which limit, the constrained quantity and
/// its bound (m or rad), and by how much it is broken (positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// The broken limit.
    pub limit: Limit,
    /// The constrained quantity at the configuration (see the [`Limit`] variants).
    pub value: f64,
    /// Its bound.
    pub bound: f64,
    /// By how much the bound is broken (m or rad, > 0).
    pub amount: f64,
}

impl std::fmt::Display for LimitViolation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (v, b) = (self.value, self.bound);
        match self.limit {
            Limit::MinBase { tube } => write!(
                f,
                "min_base_m: beta_{tube} = {v:.6} m is below min_base_m[{tube}] = {b:.6} m"
            )?,
            Limit::EntryMargin => write!(
                f,
                "entry_margin_m: the outermost base beta = {v:.6} m is past -entry_margin_m = \
                 {b:.6} m"
            )?,
            Limit::CollarGap { tube } => write!(
                f,
                "collar_gap_m: beta_{} - beta_{tube} = {v:.6} m is below collar_gap_m = {b:.6} m",
                tube + 1
            )?,
            Limit::TipGap { tube } => write!(
                f,
                "tip_gap_m: (beta_{tube} + L_{tube}) - (beta_{n} + L_{n}) = {v:.6} m is below \
                 tip_gap_m = {b:.6} m",
                n = tube + 1
            )?,
            Limit::RotationMin { tube } => write!(
                f,
                "rotation_range_rad: theta_{tube} = {v:.6} rad is below the minimum {b:.6} rad"
            )?,
            Limit::RotationMax { tube } => write!(
                f,
                "rotation_range_rad: theta_{tube} = {v:.6} rad is above the maximum {b:.6} rad"
            )?,
        }
        write!(f, " (by {:.3e})", self.amount)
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
            if t.outer_radius_m < MIN_OUTER_RADIUS_M || t.outer_radius_m > MAX_OUTER_RADIUS_M {
                return Err(tube_err(
                    i,
                    t,
                    "outer_radius_m",
                    t.outer_radius_m,
                    &format!(
                        "must be in [{MIN_OUTER_RADIUS_M:e}, {MAX_OUTER_RADIUS_M}] m (physically \
                         plausible range)"
                    ),
                ));
            }
            for (field, v) in [
                ("curvature_x_1_m", t.curvature_x_1_m),
                ("curvature_y_1_m", t.curvature_y_1_m),
            ] {
                if v.abs() > MAX_CURVATURE_1_M {
                    return Err(tube_err(
                        i,
                        t,
                        field,
                        v,
                        &format!(
                            "must be in [-{MAX_CURVATURE_1_M}, {MAX_CURVATURE_1_M}] 1/m \
                             (physically plausible range)"
                        ),
                    ));
                }
            }
            for (field, v) in [
                ("youngs_modulus_pa", t.youngs_modulus_pa),
                ("shear_modulus_pa", t.shear_modulus_pa),
            ] {
                let [lo, hi] = MODULUS_RANGE_PA;
                if !(lo..=hi).contains(&v) {
                    return Err(tube_err(
                        i,
                        t,
                        field,
                        v,
                        &format!(
                            "must be in [{lo:e}, {hi:e}] Pa (physically plausible range; \
                             moduli are in pascal, not GPa)"
                        ),
                    ));
                }
            }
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
            if length > MAX_TUBE_LENGTH_M {
                let field = if t.straight_length_m >= t.curved_length_m {
                    ("straight_length_m", t.straight_length_m)
                } else {
                    ("curved_length_m", t.curved_length_m)
                };
                return Err(tube_err(
                    i,
                    t,
                    field.0,
                    field.1,
                    &format!(
                        "straight_length_m + curved_length_m must be <= {MAX_TUBE_LENGTH_M} m \
                         (physically plausible range)"
                    ),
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
    ///
    /// # Errors
    /// As [`RobotConfig::from_toml_str`] and [`Robot::new`]; the value errors
    /// ([`ModelError::InvalidTube`], [`ModelError::InvalidLimit`]) carry the file (`source_name`)
    /// and the line and column where the value is written (or, for a default, where its
    /// table starts).
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Robot> {
        Robot::new(RobotConfig::from_toml_str(text, source_name)?)
            .map_err(|e| crate::config::locate(e, text, source_name))
    }

    /// Reads, parses and validates a TOML description file (errors as
    /// [`Robot::from_toml_str`], naming the file).
    pub fn from_toml_file(path: impl AsRef<std::path::Path>) -> Result<Robot> {
        let path = path.as_ref();
        let text = crate::config::read_description(path)?;
        Robot::from_toml_str(&text, &path.display().to_string())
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

    /// Checks `q` against every limit: first the kinematic ordering of [`Robot::check_joints`],
    /// then the actuation unit's [`JointLimits`] (in this order: `min_base_m` per tube,
    /// `entry_margin_m`, `collar_gap_m` and `tip_gap_m` per pair, `rotation_range_rad` per
    /// tube), each up to 1e-12 of rounding. This is the one implementation of the limit check
    /// (used by `ctr-control fk`'s row check and the Python `Robot.check_limits`).
    ///
    /// # Errors
    /// As [`Robot::check_joints`], or [`ModelError::OutsideLimits`] with the first broken
    /// limit. Never clamps. Does not allocate except for the errors of
    /// [`Robot::check_joints`].
    pub fn check_limits(&self, q: &[f64]) -> Result<()> {
        self.check_joints(q)?;
        match self.limit_violation(q) {
            Some(v) => Err(ModelError::OutsideLimits(v)),
            None => Ok(()),
        }
    }

    /// The first joint limit that a kinematically valid `q` (length 2N) breaks, as
    /// [`Robot::check_limits`] names it. Does not allocate.
    fn limit_violation(&self, q: &[f64]) -> Option<LimitViolation> {
        const TOL: f64 = 1e-12;
        let n = self.n_tubes();
        let l = &self.limits;
        let below = |limit, value: f64, bound: f64| {
            (value < bound - TOL).then_some(LimitViolation {
                limit,
                value,
                bound,
                amount: bound - value,
            })
        };
        let above = |limit, value: f64, bound: f64| {
            (value > bound + TOL).then_some(LimitViolation {
                limit,
                value,
                bound,
                amount: value - bound,
            })
        };
        for i in 0..n {
            if let Some(v) = below(Limit::MinBase { tube: i + 1 }, q[i], l.min_base[i]) {
                return Some(v);
            }
        }
        if let Some(v) = above(Limit::EntryMargin, q[n - 1], -l.entry_margin) {
            return Some(v);
        }
        for i in 0..n.saturating_sub(1) {
            if let Some(v) = below(
                Limit::CollarGap { tube: i + 1 },
                q[i + 1] - q[i],
                l.collar_gap,
            ) {
                return Some(v);
            }
            let gap = (q[i] + self.tubes[i].length) - (q[i + 1] + self.tubes[i + 1].length);
            if let Some(v) = below(Limit::TipGap { tube: i + 1 }, gap, l.tip_gap) {
                return Some(v);
            }
        }
        if let Some(r) = &l.rotation_range {
            for (i, &[lo, hi]) in r.iter().enumerate().take(n) {
                let th = q[n + i];
                if let Some(v) = below(Limit::RotationMin { tube: i + 1 }, th, lo) {
                    return Some(v);
                }
                if let Some(v) = above(Limit::RotationMax { tube: i + 1 }, th, hi) {
                    return Some(v);
                }
            }
        }
        None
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
        at: None,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Table I's joints well inside every limit.
    const INSIDE: [f64; 6] = [-0.31, -0.26, -0.2, 0.0, 0.0, 0.0];

    fn limit_of(robot: &Robot, q: &[f64]) -> Option<Limit> {
        match robot.check_limits(q) {
            Ok(()) => None,
            Err(ModelError::OutsideLimits(v)) => {
                assert!(v.amount > 0.0, "{v}");
                assert!(v.to_string().contains(v.limit.field()), "{v}");
                Some(v.limit)
            }
            Err(e) => panic!("not a limit error: {e}"),
        }
    }

    #[test]
    fn check_limits_names_each_broken_limit() {
        let mut cfg = RobotConfig::khadem2020();
        cfg.limits.rotation_range_rad = Some(vec![[-3.0, 3.0]; 3]);
        let robot = Robot::new(cfg).unwrap();
        assert_eq!(limit_of(&robot, &INSIDE), None);
        // beta_3 below min_base_m = -0.28 (kinematically valid)
        let q = [-0.45, -0.37, -0.30, 0.0, 0.0, 0.0];
        robot.check_joints(&q).unwrap();
        assert_eq!(limit_of(&robot, &q), Some(Limit::MinBase { tube: 3 }));
        // entry margin 5 mm (the tubes extended so that their ends stay in order)
        let q = [-0.15, -0.1, -0.001, 0.0, 0.0, 0.0];
        assert_eq!(limit_of(&robot, &q), Some(Limit::EntryMargin));
        let mut q = INSIDE;
        q[2] = -0.255; // collar gap 10 mm from beta_2 = -0.26
        assert_eq!(limit_of(&robot, &q), Some(Limit::CollarGap { tube: 2 }));
        // tube 2 ends 0.5 mm before tube 3's end would need 1 mm: lengths 0.443 and 0.308
        let mut q = INSIDE;
        q[1] = -0.3345;
        q[0] = -0.40;
        assert_eq!(limit_of(&robot, &q), Some(Limit::TipGap { tube: 2 }));
        let mut q = INSIDE;
        q[4] = 3.5;
        assert_eq!(limit_of(&robot, &q), Some(Limit::RotationMax { tube: 2 }));
        q[4] = -3.5;
        assert_eq!(limit_of(&robot, &q), Some(Limit::RotationMin { tube: 2 }));
        // kinematically invalid joints are the errors of check_joints
        let q = [-0.2, -0.25, -0.1, 0.0, 0.0, 0.0];
        assert!(matches!(
            robot.check_limits(&q),
            Err(ModelError::InvalidJoint { .. })
        ));
        assert!(matches!(
            robot.check_limits(&INSIDE[..5]),
            Err(ModelError::Dimension { .. })
        ));
    }

    #[test]
    fn absurd_tubes_are_refused_with_field_and_range() {
        let err = |edit: &dyn Fn(&mut TubeConfig)| {
            let mut cfg = RobotConfig::khadem2020();
            edit(&mut cfg.tubes[1]);
            Robot::new(cfg).unwrap_err().to_string()
        };
        let e = err(&|t| t.straight_length_m = 1e300);
        assert!(
            e.contains("tube 2") && e.contains("straight_length_m") && e.contains("<= 5 m"),
            "{e}"
        );
        let e = err(&|t| t.youngs_modulus_pa = 68.6); // GPa written as Pa
        assert!(
            e.contains("youngs_modulus_pa") && e.contains("[1e7, 1e12] Pa"),
            "{e}"
        );
        let e = err(&|t| t.shear_modulus_pa = 1e300);
        assert!(e.contains("shear_modulus_pa") && e.contains("1e12"), "{e}");
        let e = err(&|t| t.curvature_y_1_m = -2e3);
        assert!(e.contains("curvature_y_1_m") && e.contains("1000"), "{e}");
        let e = err(&|t| {
            t.inner_radius_m = 0.5;
            t.outer_radius_m = 0.6;
        });
        assert!(e.contains("outer_radius_m") && e.contains("0.025"), "{e}");
        Robot::new(RobotConfig::khadem2020()).unwrap();
    }
}
