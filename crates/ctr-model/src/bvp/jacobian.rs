//! Derivatives at a solution by the implicit function theorem on the boundary conditions: the
//! tip Jacobian ([`tip_jacobian`]) and the compliance ([`compliance`]).

use nalgebra::SMatrix;

use super::newton::{MAX_UNKNOWNS, Point, grad, loaded_residual};
use super::status::Equilibrium;
use crate::error::{ModelError, Result};
use crate::integrator::{Mode, integrate_n};
use crate::ivp::{MAX_JOINTS, Wrench, controls};
use crate::robot::{MAX_TUBES, Robot};
use crate::settings::ModelSettings;

fn jac_free<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> SMatrix<f64, 3, MAX_JOINTS> {
    // D = 3N: directions [beta, theta, psi]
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
    let mut dt_dq = SMatrix::<f64, 3, MAX_JOINTS>::zeros();
    let mut dt_dpsi = SMatrix::<f64, 3, MAX_TUBES>::zeros();
    for i in 0..n {
        let g = grad(&y.uz[i]);
        for j in 0..2 * n {
            de_dq[(i, j)] = g[j];
        }
        for j in 0..n {
            de_dpsi[(i, j)] = g[2 * n + j];
        }
    }
    for k in 0..3 {
        let g = grad(&y.p[k]);
        for j in 0..2 * n {
            dt_dq[(k, j)] = g[j];
        }
        for j in 0..n {
            dt_dpsi[(k, j)] = g[2 * n + j];
        }
    }
    match de_dpsi.lu().solve(&de_dq) {
        Some(dpsi_dq) => dt_dq - dt_dpsi * dpsi_dq,
        None => SMatrix::from_element(f64::NAN),
    }
}

/// Directions for loaded derivatives: `[q (2N), z (N+2), force (3)]`, D = 3N + 5; or without
/// the force directions (D = 3N + 2: the tip Jacobian alone, the compliance is then NaN).
fn jac_loaded<const D: usize, const N: usize>(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> (SMatrix<f64, 3, MAX_JOINTS>, SMatrix<f64, 3, 3>) {
    let n = robot.n_tubes();
    let with_force = D == 3 * n + 5;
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
            None,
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
    let mut dr_dqf = SMatrix::<f64, MAX_UNKNOWNS, { MAX_JOINTS + 3 }>::zeros();
    let mut dt_dz = SMatrix::<f64, 3, MAX_UNKNOWNS>::zeros();
    let mut dt_dqf = SMatrix::<f64, 3, { MAX_JOINTS + 3 }>::zeros();
    for i in 0..nz {
        let g = grad(&res[i]);
        for j in 0..2 * n {
            dr_dqf[(i, j)] = g[j];
        }
        for j in 0..3 * usize::from(with_force) {
            dr_dqf[(i, MAX_JOINTS + j)] = g[3 * n + 2 + j];
        }
        for j in 0..nz {
            dr_dz[(i, j)] = g[2 * n + j];
        }
    }
    for k in 0..3 {
        let g = grad(&y.p[k]);
        for j in 0..2 * n {
            dt_dqf[(k, j)] = g[j];
        }
        for j in 0..3 * usize::from(with_force) {
            dt_dqf[(k, MAX_JOINTS + j)] = g[3 * n + 2 + j];
        }
        for j in 0..nz {
            dt_dz[(k, j)] = g[2 * n + j];
        }
    }
    match dr_dz.lu().solve(&dr_dqf) {
        Some(dz) => {
            let full = dt_dqf - dt_dz * dz;
            let compliance = if with_force {
                full.fixed_columns::<3>(MAX_JOINTS).into_owned()
            } else {
                SMatrix::from_element(f64::NAN)
            };
            (full.fixed_columns::<MAX_JOINTS>(0).into_owned(), compliance)
        }
        None => (
            SMatrix::from_element(f64::NAN),
            SMatrix::from_element(f64::NAN),
        ),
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

/// The tip Jacobian `d(tip position)/dq` (3 x 2N used, columns `[beta, theta]`) at an
/// equilibrium, by the implicit function theorem on the boundary conditions:
/// `J = dtip/dq - dtip/dz (dr/dz)^-1 dr/dq`, from one forward-mode pass through the integrator.
/// NaN entries when the equilibrium is exactly at a fold. Does not allocate.
///
/// # Errors
/// An equilibrium for another robot, or with invalid joints.
pub fn tip_jacobian(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> Result<SMatrix<f64, 3, MAX_JOINTS>> {
    check_eq(robot, eq)?;
    if eq.loaded() {
        // the tip Jacobian needs no force directions
        return Ok(by_3n_plus2!(robot.n_tubes(), jac_loaded, robot, settings, eq).0);
    }
    Ok(match robot.n_tubes() {
        1 => jac_free::<3, 1>(robot, settings, eq),
        2 => jac_free::<6, 2>(robot, settings, eq),
        3 => jac_free::<9, 3>(robot, settings, eq),
        4 => jac_free::<12, 4>(robot, settings, eq),
        5 => jac_free::<15, 5>(robot, settings, eq),
        _ => jac_free::<18, 6>(robot, settings, eq),
    })
}

/// The compliance matrix `d(tip position)/d(tip force)` (m/N, world frame) at an equilibrium
/// (loaded or not), by the implicit function theorem on the loaded model. Does not allocate.
///
/// # Errors
/// As [`tip_jacobian`].
pub fn compliance(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
) -> Result<SMatrix<f64, 3, 3>> {
    check_eq(robot, eq)?;
    Ok(by_3n_plus5!(robot.n_tubes(), jac_loaded, robot, settings, eq).1)
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::sample::random_valid_q;
    use crate::{ColdStart, SolveStatus, solve, solve_from};

    /// A seeded random valid configuration with a stable, converged cold solution.
    fn random_equilibrium(robot: &Robot, s: &ModelSettings, seed: u64) -> Equilibrium {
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
        let free = jac_free::<9, 3>(&robot, &s, &eq);
        let (loaded, c) = jac_loaded::<14, 3>(&robot, &s, &eq);
        assert!(
            (free - loaded).amax() < 1e-6 * (1.0 + free.amax()),
            "{free} vs {loaded}"
        );
        assert_eq!(c, compliance(&robot, &s, &eq).unwrap());
        // without the force directions: the same Jacobian, no compliance
        let (alone, none) = jac_loaded::<11, 3>(&robot, &s, &eq);
        assert!((alone - loaded).amax() < 1e-12 * (1.0 + loaded.amax()));
        assert!(none.iter().all(|v| v.is_nan()));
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
