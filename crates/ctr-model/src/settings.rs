//! Numerical settings of the model (integration accuracy, BVP solver).

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// Numerical settings. The defaults give tip positions within 1 micrometre of a converged
/// integration for the Table I robot, load-free and under tip forces to 0.5 N and moments to
/// 0.02 N m (checked by the tests in `tests/accuracy.rs`, and against independent reference
/// solutions in `tests/reference_data.rs`), and solve the BVP to 1e-9 1/m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSettings {
    /// Load-free solves: largest integration step on segments without a closed form (m), in
    /// (0, 1]. Default 0.07. (Loaded solves are stepped by `max_step_angle_rad`.)
    pub max_step_m: f64,
    /// Loaded solves: largest turn of the backbone frame in one integration step (rad), in
    /// (0, 2]. Default 1.25. Each segment between tube ends and curve starts gets
    /// `ceil(length * bound / max_step_angle_rad)` steps, where `bound` is how fast the frame
    /// can turn there at the solution, known from the inputs alone (so that Newton sees one
    /// discretisation): the bending, `b = (sum of E I |U| of its curved tubes + |M| + |F| (tip -
    /// s_start)) / sum(E I)`; the torsion the load can cause, `|M| / min (G J) + |F| (tip -
    /// s_start) / sum (G J)` over the segment's tubes; and the torsion that tube 1's
    /// precurvature winds up distal to the segment, the integral of `(E I / G J)_1 |U_1|
    /// min(b, |u - U_1|)` over its curved part. At most 32 steps a segment (or `length /
    /// max_step_m` if more): loads far beyond what the tubes carry are solved, but without
    /// the 1 um promise. A tube bent hard by the load gets the steps its bending needs and a
    /// stiff, barely loaded segment a single one: the error of the order-8 step depends only
    /// on the turn per step, so the error is spread evenly along the robot.
    pub max_step_angle_rad: f64,
    /// Columns of the midpoint extrapolation (integration order 2k), 1..=4. Default 4.
    pub extrapolation_columns: usize,
    /// BVP convergence: max-norm of the distal residual (1/m), in (0, 1e-3]. Default 1e-9.
    pub bvp_tolerance: f64,
    /// Newton iterations per BVP solve (or per continuation step), 1..=200. Default 30.
    pub max_newton_iterations: usize,
    /// Largest Newton step on the base torsions, max-norm (1/m), > 0. Default 20.
    pub max_newton_step: f64,
    /// Smallest continuation step (fraction of the path) before a branch is declared ended
    /// (a fold), in (0, 0.1]. Default 1e-4.
    pub min_continuation_step: f64,
    /// Largest continuation step (fraction of the path), in (0, 1]. Default 0.5. Branch
    /// following takes a whole path in one corrector step when the unknowns move at most
    /// `max_continuation_step * max_continuation_move` on it.
    pub max_continuation_step: f64,
    /// Largest change of the unknowns in one continuation step (max-norm, 1/m), > 0: smaller
    /// steps are taken where the branch moves faster, so that the corrector cannot jump to a
    /// neighbouring branch. Default 1.0.
    pub max_continuation_move: f64,
}

impl Default for ModelSettings {
    fn default() -> Self {
        ModelSettings {
            max_step_m: 0.07,
            max_step_angle_rad: 1.25,
            extrapolation_columns: 4,
            bvp_tolerance: 1e-9,
            max_newton_iterations: 30,
            max_newton_step: 20.0,
            min_continuation_step: 1e-4,
            max_continuation_step: 0.5,
            max_continuation_move: 1.0,
        }
    }
}

impl ModelSettings {
    /// Checks every field against its allowed range.
    ///
    /// # Errors
    /// [`ModelError::InvalidSetting`] naming the field and the range.
    pub fn validate(&self) -> Result<()> {
        let check = |ok: bool, field: &'static str, value: f64, constraint: &'static str| {
            if ok {
                Ok(())
            } else {
                Err(ModelError::InvalidSetting {
                    field,
                    value,
                    constraint,
                })
            }
        };
        check(
            self.max_step_m > 0.0 && self.max_step_m <= 1.0,
            "max_step_m",
            self.max_step_m,
            "in (0, 1] m",
        )?;
        check(
            self.max_step_angle_rad > 0.0 && self.max_step_angle_rad <= 2.0,
            "max_step_angle_rad",
            self.max_step_angle_rad,
            "in (0, 2] rad",
        )?;
        check(
            (1..=4).contains(&self.extrapolation_columns),
            "extrapolation_columns",
            self.extrapolation_columns as f64,
            "in 1..=4",
        )?;
        check(
            self.bvp_tolerance > 0.0 && self.bvp_tolerance <= 1e-3,
            "bvp_tolerance",
            self.bvp_tolerance,
            "in (0, 1e-3] 1/m",
        )?;
        check(
            (1..=200).contains(&self.max_newton_iterations),
            "max_newton_iterations",
            self.max_newton_iterations as f64,
            "in 1..=200",
        )?;
        check(
            self.max_newton_step > 0.0 && self.max_newton_step.is_finite(),
            "max_newton_step",
            self.max_newton_step,
            "finite and > 0 1/m",
        )?;
        check(
            self.min_continuation_step > 0.0 && self.min_continuation_step <= 0.1,
            "min_continuation_step",
            self.min_continuation_step,
            "in (0, 0.1]",
        )?;
        check(
            self.max_continuation_step >= self.min_continuation_step
                && self.max_continuation_step <= 1.0,
            "max_continuation_step",
            self.max_continuation_step,
            "in [min_continuation_step, 1]",
        )?;
        check(
            self.max_continuation_move > 0.0 && self.max_continuation_move.is_finite(),
            "max_continuation_move",
            self.max_continuation_move,
            "finite and > 0 1/m",
        )?;
        Ok(())
    }
}
