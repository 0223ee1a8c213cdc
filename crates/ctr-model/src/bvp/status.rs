//! The public result types of the BVP solves: [`SolveStatus`], [`ColdStart`], [`Stability`]
//! and [`Equilibrium`].

use crate::ivp::{IvpSolution, MAX_JOINTS, Wrench};
use crate::robot::MAX_TUBES;

/// Outcome of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveStatus {
    /// The residual is below the tolerance.
    Converged,
    /// The solver stopped (iteration limit, singular Jacobian, or a lost branch) without
    /// reaching the tolerance. The returned values are the last iterate.
    NotConverged,
    /// Converged, but the branch being followed ended on the way (a fold) and the solution
    /// jumped to another stable branch (see [`Equilibrium::snaps`]).
    Snapped,
}

impl SolveStatus {
    /// The lower-case name used in CSV files (`converged`, `not_converged`, `snapped`).
    pub fn as_str(&self) -> &'static str {
        match self {
            SolveStatus::Converged => "converged",
            SolveStatus::NotConverged => "not_converged",
            SolveStatus::Snapped => "snapped",
        }
    }

    /// True for `Converged` and `Snapped` (the solution satisfies the boundary conditions).
    pub fn is_solution(&self) -> bool {
        !matches!(self, SolveStatus::NotConverged)
    }
}

/// How a solution was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColdStart {
    /// Newton from a caller's initial guess.
    Warm,
    /// Continuation in the relative tube rotations from the aligned configuration (where
    /// `psi = 0` is the unique, stable solution) to the requested one.
    ContinuationFromAligned,
    /// As `ContinuationFromAligned`, but turning some tubes the other way round (the first way
    /// met a fold; this way did not, or gave a lower energy).
    AlternativeWinding,
    /// Continuation along a joint path from a previous solution ([`follow`](crate::follow)).
    Continuation,
    /// Newton from one of several initial guesses ([`equilibria`](crate::equilibria)).
    MultiStart,
}

/// Elastic stability measure of an equilibrium.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stability {
    /// Determinant of `de/dpsi` (dimensionless; for loaded solutions the Schur complement).
    pub det: f64,
    /// Smallest singular value of the same matrix.
    pub min_singular_value: f64,
}

impl Stability {
    /// Signed measure: `sign(det) * min_singular_value`. Positive: stable; near 0: close to a
    /// fold (snap); negative: unstable.
    pub fn measure(&self) -> f64 {
        if self.det.is_nan() {
            f64::NAN
        } else {
            self.det.signum() * self.min_singular_value
        }
    }

    /// True when the measure is positive.
    pub fn is_stable(&self) -> bool {
        self.det > 0.0
    }
}

/// A solution of the BVP (or the last iterate of a failed solve: see `status`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Equilibrium {
    /// Number of tubes.
    pub n: usize,
    /// Joints (2N used).
    pub q: [f64; MAX_JOINTS],
    /// Base torsions (N used, 1/m).
    pub psi: [f64; MAX_TUBES],
    /// Loaded solves: internal bending moment at the entry over `sum(E I)` (1/m); else 0.
    pub moment0: [f64; 2],
    /// The tip wrench the solution is for.
    pub wrench: Wrench,
    /// Outcome.
    pub status: SolveStatus,
    /// How the solution was found.
    pub start: ColdStart,
    /// Max-norm of the residual (1/m).
    pub residual_norm: f64,
    /// Newton iterations spent (all continuation steps together).
    pub iterations: usize,
    /// Snaps met on the way: by [`follow`](crate::follow), folds where the followed branch ended
    /// and the robot jumped (status [`SolveStatus::Snapped`]); by a cold loaded
    /// [`solve`](crate::solve), folds the ramp of the load from zero met (status `Converged`:
    /// the solution is a stable equilibrium under the load, on another branch than the one the
    /// unloaded robot's equilibrium continues to).
    /// A cold load-free solve reports 0.
    pub snaps: usize,
    /// Tip pose, distal residuals and elastic energy.
    pub tip: IvpSolution,
    /// Stability measure.
    pub stability: Stability,
}

impl Equilibrium {
    /// Joints (length 2N).
    pub fn q(&self) -> &[f64] {
        &self.q[..2 * self.n]
    }
    /// Base torsions (length N).
    pub fn psi(&self) -> &[f64] {
        &self.psi[..self.n]
    }
    /// True when the wrench is non-zero (the loaded formulation was used).
    pub fn loaded(&self) -> bool {
        !self.wrench.is_zero()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Vector3};

    use super::*;

    #[test]
    fn every_status_has_its_csv_name_and_solution_flag() {
        let all = [
            (SolveStatus::Converged, "converged", true),
            (SolveStatus::NotConverged, "not_converged", false),
            (SolveStatus::Snapped, "snapped", true),
        ];
        for (status, name, solution) in all {
            assert_eq!(status.as_str(), name);
            assert_eq!(status.is_solution(), solution, "{name}");
        }
    }

    #[test]
    fn stability_measure_carries_the_sign_of_the_determinant() {
        let stable = Stability {
            det: 2.5,
            min_singular_value: 0.3,
        };
        assert_eq!(stable.measure(), 0.3);
        assert!(stable.is_stable());
        let unstable = Stability {
            det: -1e-3,
            min_singular_value: 0.3,
        };
        assert_eq!(unstable.measure(), -0.3);
        assert!(!unstable.is_stable());
        let unknown = Stability {
            det: f64::NAN,
            min_singular_value: 0.3,
        };
        assert!(unknown.measure().is_nan());
        assert!(!unknown.is_stable());
    }

    #[test]
    fn equilibrium_views_use_only_the_tubes_it_has() {
        let mut q = [9.0; MAX_JOINTS];
        q[..4].copy_from_slice(&[-0.2, -0.1, 0.5, -0.5]);
        let mut psi = [7.0; MAX_TUBES];
        psi[..2].copy_from_slice(&[1.0, -2.0]);
        let mut eq = Equilibrium {
            n: 2,
            q,
            psi,
            moment0: [0.0; 2],
            wrench: Wrench::default(),
            status: SolveStatus::Converged,
            start: ColdStart::Warm,
            residual_norm: 0.0,
            iterations: 0,
            snaps: 0,
            tip: IvpSolution {
                n: 2,
                position: Vector3::zeros(),
                rotation: Matrix3::identity(),
                residual: [0.0; MAX_TUBES],
                energy: 0.0,
            },
            stability: Stability {
                det: 1.0,
                min_singular_value: 1.0,
            },
        };
        assert_eq!(eq.q(), &[-0.2, -0.1, 0.5, -0.5]);
        assert_eq!(eq.psi(), &[1.0, -2.0]);
        assert!(!eq.loaded());
        eq.wrench.moment.z = 1e-12;
        assert!(eq.loaded());
    }
}
