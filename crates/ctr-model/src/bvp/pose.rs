//! Derivatives of the whole tip pose, position and orientation: the 6 x 2N pose Jacobian
//! ([`pose_jacobian`]) and the 6 x 6 compliance ([`pose_compliance`]), in world or tip
//! coordinates ([`Frame`]). Both are made from one forward-mode pass of the implicit function
//! theorem (module `jacobian`), which differentiates the tip rotation matrix `R` with the
//! position; here its derivative becomes an angular velocity.

use nalgebra::{Matrix3, SMatrix, Vector3, Vector6};

use super::jacobian::{FORCE_COL, POSE_ROWS, PoseTangent, Wrt, pose_tangent};
use super::status::Equilibrium;
use crate::error::Result;
use crate::ivp::MAX_JOINTS;
use crate::robot::Robot;
use crate::settings::ModelSettings;

/// The coordinates of a tip twist (linear and angular velocity, or small displacement and
/// rotation) and of a tip wrench, for [`pose_jacobian`] and [`pose_compliance`].
///
/// Both frames describe the motion of the same point, the tip of tube 1 (the origin of the tip
/// frame), and the rotation of the tip frame `R` (columns: material x, y and tangent of tube 1
/// at its tip, [`IvpSolution::rotation`](crate::IvpSolution::rotation)); `p` is the tip
/// position ([`IvpSolution::position`](crate::IvpSolution::position)). `[w]x` is the
/// skew-symmetric matrix with `[w]x a = w x a`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Frame {
    /// World coordinates, the "hybrid" (or "mixed") convention of most CTR papers: the linear
    /// velocity `v = dp/dt` of the tip point and the angular velocity `omega` of the tip frame,
    /// `dR/dt R^T = [omega]x`, both in world coordinates. It is not the spatial twist of screw
    /// theory, whose linear part is the velocity of the body point at the world origin,
    /// `v - omega x p`. Wrenches: the world components of the [`Wrench`](crate::Wrench)
    /// (force, and moment about the tip point).
    Spatial,
    /// Tip-frame coordinates, the body twist of screw theory: `v_b = R^T dp/dt` and
    /// `[omega_b]x = R^T dR/dt`, so `(v_b, omega_b) = blockdiag(R^T, R^T) (v, omega)` (to the
    /// integrator's loss of orthogonality of `R`, `|R^T R - I|`, of order 1e-8 at the default
    /// settings: the angular velocities are computed from `dR`, each in its own frame).
    /// Wrenches: components in the tip frame, `(F_b, M_b) = blockdiag(R^T, R^T) (F, M)`.
    Body,
}

/// The `w` with `[w]x = (a - a^T) / 2`: the angular velocity that a derivative of a rotation
/// (multiplied by the rotation) stands for, its symmetric part (the derivative of the
/// integrator's tiny loss of orthogonality) dropped.
fn vee_skew(a: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        a[(2, 1)] - a[(1, 2)],
        a[(0, 2)] - a[(2, 0)],
        a[(1, 0)] - a[(0, 1)],
    ) * 0.5
}

/// Column `col` of a pose tangent, `(dp, dR)`, as a twist `(v, omega)` in `frame`.
fn twist(t: &PoseTangent, col: usize, frame: Frame) -> Vector6<f64> {
    let c = t.d.fixed_view::<POSE_ROWS, 1>(0, col);
    let dp = Vector3::new(c[0], c[1], c[2]);
    let dr = Matrix3::from_fn(|i, j| c[3 + 3 * j + i]);
    let r = &t.rotation;
    let (v, w) = match frame {
        Frame::Spatial => (dp, vee_skew(&(dr * r.transpose()))),
        Frame::Body => (r.tr_mul(&dp), vee_skew(&r.tr_mul(&dr))),
    };
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// The pose Jacobian at an equilibrium: the tip twist per unit joint rate, 6 x 2N used,
/// columns `[beta (N), theta (N)]` (the remaining columns zero, as in
/// [`tip_jacobian`](crate::tip_jacobian)); rows 0..3 the linear velocity `v` of the tip point
/// (m/m for an insertion, m/rad for a rotation), rows 3..6 the angular velocity `omega` of the
/// tip frame (rad/m, rad/rad), in the coordinates of `frame`:
/// - [`Frame::Spatial`]: `v = dp/dq`, `[omega]x = skew(dR/dq R^T)`, world coordinates (the
///   hybrid convention); rows 0..3 are [`tip_jacobian`](crate::tip_jacobian), bit for bit;
/// - [`Frame::Body`]: `v_b = R^T dp/dq`, `[omega_b]x = skew(R^T dR/dq)`, tip coordinates:
///   `blockdiag(R^T, R^T)` times the spatial one (see [`Frame::Body`]).
///
/// `skew(a) = (a - a^T) / 2`. Exact (for the discrete integrator), by the implicit function
/// theorem on the boundary conditions of the equilibrium's model (load-free, or loaded when it
/// carries a wrench; the wrench is held), from one forward-mode pass through the integrator.
/// NaN entries when the equilibrium is exactly at a fold. Does not allocate.
///
/// # Errors
/// An equilibrium for another robot, or with invalid joints, base torsions or wrench.
pub fn pose_jacobian(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
    frame: Frame,
) -> Result<SMatrix<f64, 6, MAX_JOINTS>> {
    let t = pose_tangent(robot, settings, eq, Wrt::Joints)?;
    let mut j = SMatrix::<f64, 6, MAX_JOINTS>::zeros();
    for col in 0..MAX_JOINTS {
        j.set_column(col, &twist(&t, col, frame));
    }
    Ok(j)
}

/// The 6 x 6 compliance at an equilibrium (loaded or not): the small displacement and rotation
/// of the tip, `(dx, dphi)` (rows: m, rad), per small change of the tip wrench `(dF, dM)`
/// (columns: N, N m), in the coordinates of `frame`; blocks in m/N, 1/N, rad/N, rad/(N m).
/// - [`Frame::Spatial`]: `dF`, `dM` are the changes of the world components of the
///   [`Wrench`](crate::Wrench) (a dead load, its moment about the tip point); `dx = dp` and the
///   world rotation vector `dphi` with `R' = exp([dphi]x) R` to first order. Its top-left
///   block is [`compliance`](crate::compliance).
/// - [`Frame::Body`]: displacement, rotation and wrench change all in the tip frame of the
///   equilibrium: `dx_b = R^T dp`, `R' = R exp([dphi_b]x)`, and the wrench changes by
///   `(R dF_b, R dM_b)` in the world; the change is still a dead load (fixed in the world as the
///   tip turns under it), not a follower load. So `C_b = B C B^T` with
///   `B = blockdiag(R^T, R^T)`, a congruence: symmetric when the spatial one is. `R` is the
///   tip frame of the derivative pass, on the loaded model: at a load-free equilibrium it
///   differs from the equilibrium's `tip.rotation` by the two models' integration errors.
///
/// Symmetry: with `M` the equilibrium's tip moment in the coordinates of `frame` and `C_w` the
/// moment columns (3..6) of `C`,
/// `C - C^T = C_w [M]x C_w^T`.
/// So the compliance is symmetric exactly when the tip moment is zero (no load, or a pure tip
/// force; then positive semi-definite at a stable equilibrium): it is `J K^-1 J^T` with `K`
/// the symmetric Hessian of the potential energy (elastic energy minus the work of the dead
/// force) and `J` the map to `(dx, dphi)`, whose pairing with `(dF, dM)` is the virtual work.
/// A dead tip moment has no potential in three dimensions (rotations do not commute): with
/// one, `K` has the antisymmetric part that gives the formula above. This implementation
/// satisfies both to the integration error (about 1e-9 of `|C|` at a fine step).
///
/// Exact (for the discrete integrator), by the implicit function theorem on the loaded model,
/// from one forward-mode pass with `3N + 8` directions. NaN entries when the equilibrium is
/// exactly at a fold. Does not allocate.
///
/// # Errors
/// As [`pose_jacobian`].
pub fn pose_compliance(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &Equilibrium,
    frame: Frame,
) -> Result<SMatrix<f64, 6, 6>> {
    let t = pose_tangent(robot, settings, eq, Wrt::Wrench)?;
    let mut c = SMatrix::<f64, 6, 6>::zeros();
    for k in 0..6 {
        c.set_column(k, &twist(&t, FORCE_COL + k, frame));
    }
    if frame == Frame::Body {
        // rows are in the tip frame already; the wrench change in tip coordinates:
        // (dF, dM) = blockdiag(R, R) (dF_b, dM_b)
        for block in [0, 3] {
            let cols = c.fixed_columns::<3>(block) * t.rotation;
            c.fixed_columns_mut::<3>(block).copy_from(&cols);
        }
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::bvp::jacobian::tests::random_equilibrium;
    use crate::error::ModelError;
    use crate::{SolveStatus, Wrench, compliance, solve, tip_jacobian};

    /// `blockdiag(R^T, R^T)`.
    fn to_tip(r: &Matrix3<f64>) -> SMatrix<f64, 6, 6> {
        let mut b = SMatrix::<f64, 6, 6>::zeros();
        b.fixed_view_mut::<3, 3>(0, 0).copy_from(&r.transpose());
        b.fixed_view_mut::<3, 3>(3, 3).copy_from(&r.transpose());
        b
    }

    /// `[w]x`.
    fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
    }

    /// Load-free equilibria of the paper's robot and the same configurations under a tip
    /// force, with and without a tip moment.
    fn cases(s: &ModelSettings) -> Vec<Equilibrium> {
        let robot = Robot::khadem2020();
        let mut out = Vec::new();
        for seed in [3, 8] {
            let free = random_equilibrium(&robot, s, seed);
            out.push(free);
            let force = Vector3::new(0.15, -0.1, 0.05);
            for moment in [Vector3::zeros(), Vector3::new(4e-3, 2e-3, -3e-3)] {
                let w = Wrench { force, moment };
                let eq = solve(&robot, s, free.q(), Some(&w)).unwrap();
                assert_eq!(eq.status, SolveStatus::Converged);
                out.push(eq);
            }
        }
        out
    }

    #[test]
    fn spatial_rows_are_the_tip_jacobian_and_the_body_frame_is_the_rotated_spatial_one() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        for eq in cases(&s) {
            let js = pose_jacobian(&robot, &s, &eq, Frame::Spatial).unwrap();
            let jb = pose_jacobian(&robot, &s, &eq, Frame::Body).unwrap();
            assert!(js.iter().chain(jb.iter()).all(|v| v.is_finite()), "{js}");
            assert!(js.columns(6, MAX_JOINTS - 6).iter().all(|v| *v == 0.0));
            assert!(jb.columns(6, MAX_JOINTS - 6).iter().all(|v| *v == 0.0));
            assert!(js.fixed_view::<3, 6>(3, 0).amax() > 0.1, "{js}");
            // bit for bit: the same pass
            assert_eq!(
                js.fixed_rows::<3>(0),
                tip_jacobian(&robot, &s, &eq).unwrap()
            );
            // the two angular velocities agree to the integrator's loss of orthogonality of R
            let r = eq.tip.rotation;
            let tol = 6.0 * (r.tr_mul(&r) - Matrix3::identity()).amax() + 1e-14;
            let b = to_tip(&r);
            assert!((jb - b * js).amax() < tol * js.amax(), "{jb} vs {js}");
            let v = b.fixed_view::<3, 3>(0, 0) * js.fixed_rows::<3>(0);
            assert!((jb.fixed_rows::<3>(0) - v).amax() < 1e-14 * js.amax());

            let cs = pose_compliance(&robot, &s, &eq, Frame::Spatial).unwrap();
            let cb = pose_compliance(&robot, &s, &eq, Frame::Body).unwrap();
            assert!(cs.iter().chain(cb.iter()).all(|v| v.is_finite()), "{cs}");
            let c = compliance(&robot, &s, &eq).unwrap();
            assert!((cs.fixed_view::<3, 3>(0, 0) - c).amax() <= 1e-12 * c.amax());
            // at a load-free equilibrium, the tip frame of the loaded model's pass (the two
            // models' tip frames differ by their integration errors)
            let r = pose_tangent(&robot, &s, &eq, Wrt::Wrench).unwrap().rotation;
            let tol = 6.0 * (r.tr_mul(&r) - Matrix3::identity()).amax() + 1e-14;
            let b = to_tip(&r);
            let rotated = b * cs * b.transpose();
            assert!((cb - rotated).amax() < tol * cs.amax(), "{cb} vs {rotated}");
        }
    }

    #[test]
    fn the_compliance_is_symmetric_without_a_tip_moment_and_skewed_by_one() {
        let robot = Robot::khadem2020();
        // the symmetry is a property of the continuous model: a fine integration
        let s = ModelSettings {
            max_step_m: 0.01,
            max_step_angle_rad: 0.25,
            bvp_tolerance: 1e-12,
            ..ModelSettings::default()
        };
        for eq in cases(&s) {
            for frame in [Frame::Spatial, Frame::Body] {
                let c = pose_compliance(&robot, &s, &eq, frame).unwrap();
                let asym = (c - c.transpose()).norm() / c.norm();
                let m = match frame {
                    Frame::Spatial => eq.wrench.moment,
                    Frame::Body => eq.tip.rotation.tr_mul(&eq.wrench.moment),
                };
                let cw = c.fixed_columns::<3>(3);
                let skew = cw * hat(&m) * cw.transpose();
                let rest = (c - c.transpose() - skew).norm() / c.norm();
                assert!(rest < 1e-7, "{frame:?} |M| {:.1e}: {rest:.1e}", m.norm());
                if m == Vector3::zeros() {
                    assert!(asym < 1e-7, "{frame:?}: {c}");
                    // a stable equilibrium: positive semi-definite
                    let ev = (c + c.transpose()).symmetric_eigenvalues() * 0.5;
                    assert!(ev.min() > -1e-9 * c.norm(), "{frame:?}: {ev}");
                } else {
                    assert!(asym > 1e-2, "{frame:?}: {c}");
                }
            }
        }
    }

    #[test]
    fn equilibria_of_another_robot_or_with_bad_values_are_errors() {
        let robot = Robot::khadem2020();
        let s = ModelSettings::default();
        let w = Wrench {
            force: Vector3::new(0.1, 0.0, 0.0),
            moment: Vector3::new(0.0, 1e-3, 0.0),
        };
        let q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
        for eq in [
            solve(&robot, &s, &q, None).unwrap(),
            solve(&robot, &s, &q, Some(&w)).unwrap(),
        ] {
            for frame in [Frame::Spatial, Frame::Body] {
                assert!(pose_jacobian(&robot, &s, &eq, frame).is_ok());
                assert!(pose_compliance(&robot, &s, &eq, frame).is_ok());
                let mut other = eq;
                other.n = 2;
                assert!(matches!(
                    pose_jacobian(&robot, &s, &other, frame),
                    Err(ModelError::Dimension { .. })
                ));
                assert!(matches!(
                    pose_compliance(&robot, &s, &other, frame),
                    Err(ModelError::Dimension { .. })
                ));
                let mut bad = eq;
                bad.psi[1] = f64::NAN;
                assert!(pose_jacobian(&robot, &s, &bad, frame).is_err());
                assert!(pose_compliance(&robot, &s, &bad, frame).is_err());
                let mut bad = eq;
                bad.wrench.moment.y = f64::NAN;
                assert!(pose_jacobian(&robot, &s, &bad, frame).is_err());
                assert!(pose_compliance(&robot, &s, &bad, frame).is_err());
                let mut bad = eq;
                bad.q[0] = f64::INFINITY;
                assert!(pose_compliance(&robot, &s, &bad, frame).is_err());
            }
        }
    }
}
