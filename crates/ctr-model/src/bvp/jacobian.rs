//! Derivatives at a solution by the implicit function theorem on the boundary conditions: the
//! tip Jacobian ([`tip_jacobian`]) and the compliance ([`compliance`]), and the total
//! derivative of the whole tip pose that [`pose_jacobian`](super::pose_jacobian) and
//! [`pose_compliance`](super::pose_compliance) are made of.

use nalgebra::{Matrix3, SMatrix};

use super::newton::{MAX_UNKNOWNS, Point, grad, loaded_residual};
use super::status::Equilibrium;
use crate::error::{ModelError, Result};
use crate::integrator::{Dual, Mode, State, integrate_n};
use crate::ivp::{MAX_JOINTS, Wrench, by_3n, controls, rotation_of};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

/// Rows of a tip-pose derivative: the position (3), then the rotation matrix column by column
/// (`R(i, j)` in row `3 + 3 j + i`).
pub(super) const POSE_ROWS: usize = 12;
/// Columns of a tip-pose derivative: the joints `[beta, theta]` (2N used of `MAX_JOINTS`, the
/// rest zero), the tip force (3), the tip moment (3), world frame.
pub(super) const POSE_COLS: usize = MAX_JOINTS + 6;
/// Column of the first tip force component in a [`PoseTangent`].
pub(super) const FORCE_COL: usize = MAX_JOINTS;

/// Which inputs a derivative pass differentiates with respect to (the joints always).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Wrt {
    /// The joints only: the wrench columns are NaN.
    Joints,
    /// Joints and tip force: the moment columns are NaN.
    Force,
    /// Joints, tip force and tip moment.
    Wrench,
}

/// The total derivative of the tip pose at an equilibrium, with the unknowns of the BVP
/// eliminated (the implicit function theorem), and the tip rotation it is taken at.
#[derive(Debug, Clone, Copy)]
pub(super) struct PoseTangent {
    /// The tip rotation (the value of the derivative pass).
    pub(super) rotation: Matrix3<f64>,
    /// Rows as [`POSE_ROWS`], columns as [`POSE_COLS`]; the columns that [`Wrt`] leaves out
    /// are NaN, and all entries are when the equilibrium is exactly at a fold.
    pub(super) d: SMatrix<f64, POSE_ROWS, POSE_COLS>,
}

/// The tip pose of a dual pass, in the rows of [`POSE_ROWS`].
fn pose_outputs<const D: usize, const N: usize>(y: &State<Dual<D>, N>) -> [Dual<D>; POSE_ROWS] {
    let mut out = [y.p[0]; POSE_ROWS];
    out[..3].copy_from_slice(&y.p);
    for (j, col) in y.r.iter().enumerate() {
        out[3 + 3 * j..6 + 3 * j].copy_from_slice(col);
    }
    out
}

/// Load-free equilibria, D = 3N: directions `[beta, theta, psi]`.
fn jac_free<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> PoseTangent {
    let n = robot.n_tubes();
    let mut x = Point {
        q: eq.q,
        wrench: Wrench::default(),
    }
    .inputs(n);
    x.psi[..n].copy_from_slice(eq.psi());
    let xd = x.lift::<D>(n, [Some(0), Some(n), Some(2 * n), None, None, None]);
    let y = integrate_n::<_, _, N>(
        &robot.consts,
        &controls(settings),
        Mode::Full,
        &xd,
        None,
        |_, _| {},
    );
    let mut de_dq = SMatrix::<f64, MAX_TUBES, MAX_JOINTS>::zeros();
    let mut de_dpsi = SMatrix::<f64, MAX_TUBES, MAX_TUBES>::identity();
    let mut dt_dq = SMatrix::<f64, POSE_ROWS, MAX_JOINTS>::zeros();
    let mut dt_dpsi = SMatrix::<f64, POSE_ROWS, MAX_TUBES>::zeros();
    for i in 0..n {
        let g = grad(&y.uz[i]);
        for j in 0..2 * n {
            de_dq[(i, j)] = g[j];
        }
        for j in 0..n {
            de_dpsi[(i, j)] = g[2 * n + j];
        }
    }
    for (k, t) in pose_outputs(&y).iter().enumerate() {
        let g = grad(t);
        for j in 0..2 * n {
            dt_dq[(k, j)] = g[j];
        }
        for j in 0..n {
            dt_dpsi[(k, j)] = g[2 * n + j];
        }
    }
    let mut d = SMatrix::<f64, POSE_ROWS, POSE_COLS>::from_element(f64::NAN);
    if let Some(dpsi_dq) = de_dpsi.lu().solve(&de_dq) {
        d.fixed_columns_mut::<MAX_JOINTS>(0)
            .copy_from(&(dt_dq - dt_dpsi * dpsi_dq));
    }
    PoseTangent {
        rotation: rotation_of(&y),
        d,
    }
}

/// Loaded (or load-free) equilibria on the loaded model. Directions `[q (2N), z (N+2)]`,
/// D = 3N + 2 ([`Wrt::Joints`]); then the force (3), D = 3N + 5 ([`Wrt::Force`]); then the
/// moment (3), D = 3N + 8 ([`Wrt::Wrench`]).
fn jac_loaded<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> PoseTangent {
    let n = robot.n_tubes();
    let with_force = D >= 3 * n + 5;
    let with_moment = D == 3 * n + 8;
    // wrench columns with derivatives
    let nw = 3 * (usize::from(with_force) + usize::from(with_moment));
    let nz = n + 2;
    let mut x = Point {
        q: eq.q,
        wrench: eq.wrench,
    }
    .inputs(n);
    x.psi[..n].copy_from_slice(eq.psi());
    x.m0 = eq.moment0;
    let xd = x.lift::<D>(
        n,
        [
            Some(0),
            Some(n),
            Some(2 * n),
            Some(3 * n),
            with_force.then_some(3 * n + 2),
            with_moment.then_some(3 * n + 5),
        ],
    );
    let y = integrate_n::<_, _, N>(
        &robot.consts,
        &controls(settings),
        Mode::Loaded,
        &xd,
        None,
        |_, _| {},
    );
    let res = loaded_residual(&y, &xd, n, robot.consts.kb_total);
    let mut dr_dz = SMatrix::<f64, MAX_UNKNOWNS, MAX_UNKNOWNS>::identity();
    let mut dr_dqw = SMatrix::<f64, MAX_UNKNOWNS, POSE_COLS>::zeros();
    let mut dt_dz = SMatrix::<f64, POSE_ROWS, MAX_UNKNOWNS>::zeros();
    let mut dt_dqw = SMatrix::<f64, POSE_ROWS, POSE_COLS>::zeros();
    for i in 0..nz {
        let g = grad(&res[i]);
        for j in 0..2 * n {
            dr_dqw[(i, j)] = g[j];
        }
        for j in 0..nw {
            dr_dqw[(i, FORCE_COL + j)] = g[3 * n + 2 + j];
        }
        for j in 0..nz {
            dr_dz[(i, j)] = g[2 * n + j];
        }
    }
    for (k, t) in pose_outputs(&y).iter().enumerate() {
        let g = grad(t);
        for j in 0..2 * n {
            dt_dqw[(k, j)] = g[j];
        }
        for j in 0..nw {
            dt_dqw[(k, FORCE_COL + j)] = g[3 * n + 2 + j];
        }
        for j in 0..nz {
            dt_dz[(k, j)] = g[2 * n + j];
        }
    }
    let d = match dr_dz.lu().solve(&dr_dqw) {
        Some(dz) => {
            let mut d = dt_dqw - dt_dz * dz;
            d.columns_mut(FORCE_COL + nw, POSE_COLS - FORCE_COL - nw)
                .fill(f64::NAN);
            d
        }
        None => SMatrix::from_element(f64::NAN),
    };
    PoseTangent {
        rotation: rotation_of(&y),
        d,
    }
}

macro_rules! by_3n_plus2 {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<5, 1>($($arg),*),
            2 => $f::<8, 2>($($arg),*),
            3 => $f::<11, 3>($($arg),*),
            4 => $f::<14, 4>($($arg),*),
            5 => $f::<17, 5>($($arg),*),
            _ => $f::<20, 6>($($arg),*),
        }
    };
}

macro_rules! by_3n_plus5 {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<8, 1>($($arg),*),
            2 => $f::<11, 2>($($arg),*),
            3 => $f::<14, 3>($($arg),*),
            4 => $f::<17, 4>($($arg),*),
            5 => $f::<20, 5>($($arg),*),
            _ => $f::<23, 6>($($arg),*),
        }
    };
}

macro_rules! by_3n_plus8 {
    ($n:expr, $f:ident, $($arg:expr),*) => {
        match $n {
            1 => $f::<11, 1>($($arg),*),
            2 => $f::<14, 2>($($arg),*),
            3 => $f::<17, 3>($($arg),*),
            4 => $f::<20, 4>($($arg),*),
            5 => $f::<23, 5>($($arg),*),
            _ => $f::<26, 6>($($arg),*),
        }
    };
}

fn check_eq(robot: &Robot, eq: &Equilibrium) -> Result<()> {
    let n = robot.n_tubes();
    if eq.n != n {
        return Err(ModelError::Dimension {
            argument: "equilibrium.psi",
            expected: n,
            actual: eq.n,
        });
    }
    robot.check_joints(eq.q())?;
    crate::robot::check_finite("equilibrium.psi", eq.psi())?;
    eq.wrench.check()
}

/// The total derivative of the tip pose at a checked equilibrium with respect to the joints
/// and, per `wrt`, the tip wrench: one forward-mode pass, the unknowns eliminated by the
/// implicit function theorem (on the loaded model when `eq` is loaded or wrench columns are
/// asked for). Does not allocate.
///
/// # Errors
/// As [`tip_jacobian`].
pub(super) fn pose_tangent(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
    wrt: Wrt,
) -> Result<PoseTangent> {
    check_eq(robot, eq)?;
    let n = robot.n_tubes();
    Ok(match wrt {
        Wrt::Joints if !eq.loaded() => by_3n!(n, jac_free, robot, settings, eq),
        // the joint columns need no wrench directions
        Wrt::Joints => by_3n_plus2!(n, jac_loaded, robot, settings, eq),
        Wrt::Force => by_3n_plus5!(n, jac_loaded, robot, settings, eq),
        Wrt::Wrench => by_3n_plus8!(n, jac_loaded, robot, settings, eq),
    })
}

/// The tip Jacobian `d(tip position)/dq` (3 x 2N used, columns `[beta, theta]`) at an
/// equilibrium, by the implicit function theorem on the boundary conditions:
/// `J = dtip/dq - dtip/dz (dr/dz)^-1 dr/dq`, from one forward-mode pass through the integrator.
/// NaN entries when the equilibrium is exactly at a fold. Does not allocate. The first three
/// rows of [`pose_jacobian`](super::pose_jacobian) in [`Frame::Spatial`](super::Frame).
///
/// # Errors
/// An equilibrium for another robot, or with invalid joints.
pub fn tip_jacobian(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> Result<SMatrix<f64, 3, MAX_JOINTS>> {
    let t = pose_tangent(robot, settings, eq, Wrt::Joints)?;
    Ok(t.d.fixed_view::<3, MAX_JOINTS>(0, 0).into_owned())
}

/// The compliance matrix `d(tip position)/d(tip force)` (m/N, world frame) at an equilibrium
/// (loaded or not), by the implicit function theorem on the loaded model. Does not allocate.
/// The top-left block of [`pose_compliance`](super::pose_compliance) in
/// [`Frame::Spatial`](super::Frame).
///
/// # Errors
/// As [`tip_jacobian`].
pub fn compliance(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> Result<SMatrix<f64, 3, 3>> {
    let t = pose_tangent(robot, settings, eq, Wrt::Force)?;
    Ok(t.d.fixed_view::<3, 3>(0, FORCE_COL).into_owned())
}

#[cfg(test)]
pub(super) mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::sample::random_valid_q;
    use crate::{ColdStart, SolveStatus, solve, solve_from};

    /// A seeded random valid configuration with a stable, converged cold solution.
    pub(in crate::bvp) fn random_equilibrium(
        robot: &Robot,
        s: &ModelSettings,
        seed: u64,
    ) -> Equilibrium {
        let mut state = seed;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        loop {
            let q = random_valid_q(robot, &mut uniform).unwrap();
            let eq = solve(robot, s, &q[..2 * robot.n_tubes()], None).unwrap();
            if eq.status == SolveStatus::Converged && eq.stability.measure() > 0.05 {
                return eq;
            }
        }
    }

    #[test]
    fn tip_jacobian_is_finite_uses_2n_columns_and_matches_differences() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let eq = random_equilibrium(&robot, &s, 17);
        let j = tip_jacobian(&robot, &s, &eq).unwrap();
        assert_eq!(j.shape(), (3, MAX_JOINTS));
        assert!(j.iter().all(|v| v.is_finite()), "{j}");
        assert!(j.columns(6, MAX_JOINTS - 6).iter().all(|v| *v == 0.0));
        // insertion of tube 1 (column 0) and rotation of tube 3 (column 5)
        for (col, h) in [(0, 1e-6), (5, 1e-6)] {
            let tip = |dq: f64| {
                let mut q = eq.q;
                q[col] += dq;
                let e = solve_from(&robot, &s, &q[..6], eq.psi(), None).unwrap();
                assert_eq!(e.start, ColdStart::Warm);
                e.tip.position
            };
            let fd = (tip(h) - tip(-h)) / (2.0 * h);
            let err = (fd - j.column(col)).amax();
            assert!(
                err < 1e-4 * (1.0 + fd.amax()),
                "column {col}: {fd} vs {}",
                j.column(col)
            );
        }
        assert!(j.columns(0, 6).amax() > 0.0);
    }

    #[test]
    fn the_loaded_formulation_at_zero_load_gives_the_same_jacobian() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let eq = random_equilibrium(&robot, &s, 5);
        let free = jac_free::<9, 3>(&robot, &s, &eq).d;
        let loaded = jac_loaded::<14, 3>(&robot, &s, &eq).d;
        let (jf, jl) = (free.columns(0, MAX_JOINTS), loaded.columns(0, MAX_JOINTS));
        // the whole pose, position and rotation, to the two models' integration errors
        let (p, pl) = (jf.fixed_rows::<3>(0), jl.fixed_rows::<3>(0));
        assert!(
            (p - pl).amax() < 1e-6 * (1.0 + p.amax()),
            "{free} vs {loaded}"
        );
        assert!(
            (jf - jl).amax() < 1e-5 * (1.0 + jf.amax()),
            "{free} vs {loaded}"
        );
        assert!(free.columns(FORCE_COL, 6).iter().all(|v| v.is_nan()));
        let c = loaded.fixed_view::<3, 3>(0, FORCE_COL);
        assert_eq!(c, compliance(&robot, &s, &eq).unwrap());
        assert!(loaded.columns(FORCE_COL + 3, 3).iter().all(|v| v.is_nan()));
        // without the force directions: the same Jacobian, no compliance; with the moment
        // directions too: the same Jacobian and force columns
        let alone = jac_loaded::<11, 3>(&robot, &s, &eq).d;
        assert!((alone.columns(0, MAX_JOINTS) - jl).amax() < 1e-12 * (1.0 + jl.amax()));
        assert!(alone.columns(FORCE_COL, 6).iter().all(|v| v.is_nan()));
        let all = jac_loaded::<17, 3>(&robot, &s, &eq).d;
        let jc = loaded.columns(0, FORCE_COL + 3);
        assert!((all.columns(0, FORCE_COL + 3) - jc).amax() < 1e-12 * (1.0 + jc.amax()));
        assert!(all.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn compliance_yields_along_the_force() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
        let w = Wrench::force(Vector3::new(0.03, 0.0, 0.0));
        let eq = solve(&robot, &s, &q, Some(&w)).unwrap();
        assert!(eq.loaded() && eq.status == SolveStatus::Converged);
        let c = compliance(&robot, &s, &eq).unwrap();
        assert!(c.iter().all(|v| v.is_finite()), "{c}");
        for k in 0..3 {
            assert!(c[(k, k)] > 0.0, "{c}");
        }
        let j = tip_jacobian(&robot, &s, &eq).unwrap();
        assert!(j.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn equilibria_of_another_robot_or_with_bad_values_are_errors() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let eq = solve(&robot, &s, &[-0.25, -0.2, -0.1, 0.3, -0.5, 1.0], None).unwrap();
        let mut other = eq;
        other.n = 2;
        assert!(matches!(
            tip_jacobian(&robot, &s, &other),
            Err(ModelError::Dimension { .. })
        ));
        let mut bad = eq;
        bad.psi[1] = f64::NAN;
        assert!(compliance(&robot, &s, &bad).is_err());
        let mut bad = eq;
        bad.wrench.force.x = f64::INFINITY;
        assert!(tip_jacobian(&robot, &s, &bad).is_err());
    }
}
