//! Every derivative against central finite differences.
mod common;

use common::*;
use ctr_model::*;
use nalgebra::{Matrix3, Vector3, Vector6};
use rand::Rng;

fn fd_settings() -> ModelSettings {
    // the derivatives are exact for the discrete integrator; a fine step keeps the finite
    // differences smooth (and the loaded integration close enough to the continuous model for
    // the compliance's symmetry, a property of the exact model, to show to 1e-6)
    ModelSettings {
        max_step_m: 0.01,
        max_step_angle_rad: 0.25,
        bvp_tolerance: 1e-12,
        ..ModelSettings::default()
    }
}

#[test]
fn ivp_derivatives_match_finite_differences() {
    let robot = Robot::khadem2020();
    let s = fd_settings();
    let mut r = rng(11);
    for _ in 0..6 {
        let q = random_q(&robot, &mut r);
        let psi = [1.3, -2.0, 0.7];
        let mut d = IvpDerivatives::default();
        ivp_derivatives(&robot, &s, &q, &psi, &mut d).unwrap();
        let base = ivp(&robot, &s, &q, &psi).unwrap();
        assert!((base.position - d.value.position).norm() < 1e-14);
        let mut x: Vec<f64> = q.iter().chain(psi.iter()).copied().collect();
        for k in 0..9 {
            let h = 1e-6;
            let x0 = x[k];
            x[k] = x0 + h;
            let p = ivp(&robot, &s, &x[..6], &x[6..]).unwrap();
            x[k] = x0 - h;
            let m = ivp(&robot, &s, &x[..6], &x[6..]).unwrap();
            x[k] = x0;
            let dtip = (p.position - m.position) / (2.0 * h);
            for row in 0..3 {
                let err = (dtip[row] - d.dtip[(row, k)]).abs();
                assert!(
                    err < 1e-6 * (1.0 + dtip[row].abs()),
                    "dtip[{row},{k}]: fd {} ad {}",
                    dtip[row],
                    d.dtip[(row, k)]
                );
            }
            for i in 0..3 {
                let de = (p.residual[i] - m.residual[i]) / (2.0 * h);
                let err = (de - d.dresidual[(i, k)]).abs();
                assert!(
                    err < 1e-5 * (1.0 + de.abs()),
                    "de[{i},{k}]: fd {de} ad {}",
                    d.dresidual[(i, k)]
                );
            }
        }
    }
}

/// `residual_psi_jacobian` is the psi block of `ivp_derivatives` and `residual_jacobian` its whole
/// `dresidual` (the same discrete integration of the torsions: equal to round-off), with its residual, for 1 to 4 tubes, with
/// default and fine steps; and bad input is refused with the argument named.
#[test]
fn residual_psi_jacobian_is_the_psi_block_of_ivp_derivatives() {
    let mut r = rng(13);
    let robots = [
        Robot::khadem2020(),
        random_robot(1, &mut r),
        random_robot(2, &mut r),
        random_robot(4, &mut r),
    ];
    let mut checked = 0;
    for robot in &robots {
        let n = robot.n_tubes();
        for s in [ModelSettings::default(), fd_settings()] {
            for _ in 0..8 {
                let q = random_q(robot, &mut r);
                let psi: Vec<f64> = (0..n).map(|_| r.random_range(-4.0..4.0)).collect();
                let mut d = IvpDerivatives::default();
                ivp_derivatives(robot, &s, &q, &psi, &mut d).unwrap();
                let mut e = vec![0.0; n];
                let mut m = nalgebra::SMatrix::<f64, MAX_TUBES, MAX_TUBES>::from_element(7.0);
                residual_psi_jacobian(robot, &s, &q, &psi, &mut e, &mut m).unwrap();
                for i in 0..n {
                    let v = d.value.residual[i];
                    assert!(
                        (e[i] - v).abs() <= 1e-12 * (1.0 + v.abs()),
                        "e[{i}]: {} vs {v}",
                        e[i]
                    );
                    for j in 0..n {
                        let a = d.dresidual[(i, 2 * n + j)];
                        assert!(
                            (m[(i, j)] - a).abs() <= 1e-10 * (1.0 + a.abs()),
                            "de/dpsi[{i},{j}]: {} vs {a}",
                            m[(i, j)]
                        );
                    }
                }
                // the rest of the matrix is left as it was
                assert_eq!(m[(n, 0)], 7.0);
                // and the whole residual Jacobian is ivp_derivatives' dresidual
                let mut full = nalgebra::SMatrix::<f64, MAX_TUBES, MAX_IVP_INPUTS>::zeros();
                residual_jacobian(robot, &s, &q, &psi, &mut e, &mut full).unwrap();
                for i in 0..n {
                    for j in 0..3 * n {
                        let a = d.dresidual[(i, j)];
                        assert!(
                            (full[(i, j)] - a).abs() <= 1e-10 * (1.0 + a.abs()),
                            "de/dz[{i},{j}]: {} vs {a}",
                            full[(i, j)]
                        );
                    }
                }
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 64);
    let robot = &robots[0];
    let q = random_q(robot, &mut r);
    let mut m = nalgebra::SMatrix::<f64, MAX_TUBES, MAX_TUBES>::zeros();
    let s = ModelSettings::default();
    let err = residual_psi_jacobian(robot, &s, &q, &[0.0; 3], &mut [0.0; 2], &mut m).unwrap_err();
    assert!(err.to_string().contains("residual"), "{err}");
    let err = residual_psi_jacobian(robot, &s, &q, &[0.0; 2], &mut [0.0; 3], &mut m).unwrap_err();
    assert!(err.to_string().contains("psi"), "{err}");
    let err = residual_psi_jacobian(robot, &s, &q, &[f64::NAN, 0.0, 0.0], &mut [0.0; 3], &mut m)
        .unwrap_err();
    assert!(err.to_string().contains("psi"), "{err}");
}

#[test]
fn tip_jacobian_matches_finite_differences_of_bvp() {
    let robot = Robot::khadem2020();
    let s = fd_settings();
    let mut r = rng(12);
    for _ in 0..6 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        let j = tip_jacobian(&robot, &s, &eq).unwrap();
        assert_tip_jacobian_fd(&robot, &s, &eq, &j, "load-free");
    }
}

#[test]
fn compliance_matches_finite_differences_and_is_symmetric() {
    let robot = Robot::khadem2020();
    let s = fd_settings();
    let mut r = rng(13);
    for _ in 0..4 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        let c = compliance(&robot, &s, &eq).unwrap();
        for k in 0..3 {
            let h = 1e-4; // N
            let mut f = Vector3::zeros();
            f[k] = h;
            let p = solve(&robot, &s, &q, Some(&Wrench::force(f))).unwrap();
            let m = solve(&robot, &s, &q, Some(&Wrench::force(-f))).unwrap();
            assert!(p.status.is_solution() && m.status.is_solution());
            let fd = (p.tip.position - m.tip.position) / (2.0 * h);
            for row in 0..3 {
                assert!(
                    (fd[row] - c[(row, k)]).abs() < 1e-5 * (1.0 + fd[row].abs()) + 1e-7,
                    "C[{row},{k}] fd {} ad {}",
                    fd[row],
                    c[(row, k)]
                );
            }
        }
        // conservative loading: the compliance of a stable equilibrium is symmetric positive
        // semi-definite
        assert!(
            (c - c.transpose()).norm() < 1e-6 * c.norm(),
            "asymmetric compliance {c}"
        );
        let ev = c.symmetric_eigenvalues();
        assert!(ev.min() > -1e-9 * c.norm(), "compliance eigenvalues {ev}");
        // and the tip Jacobian at a loaded equilibrium against finite differences
        let w = Wrench::force(Vector3::new(0.02, -0.01, 0.03));
        let eql = solve(&robot, &s, &q, Some(&w)).unwrap();
        let j = tip_jacobian(&robot, &s, &eql).unwrap();
        assert_tip_jacobian_fd(&robot, &s, &eql, &j, "loaded");
    }
}

/// `w` with `[w]x = (a - a^T) / 2`: for `a` the rotation `exp([phi]x)` by a small `phi`, `phi`
/// to third order.
fn vee(a: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        a[(2, 1)] - a[(1, 2)],
        a[(0, 2)] - a[(2, 0)],
        a[(1, 0)] - a[(0, 1)],
    ) * 0.5
}

/// The central difference `(x(+h) - x(-h)) / 2h` of the tip pose between the equilibria `p`
/// and `m` as a twist in `frame`, `r` the tip rotation in the middle: `(dp, log(R+ R-^T))`
/// (spatial) or `(R^T dp, log(R-^T R+))` (body), over `2h`.
fn fd_twist(
    p: &Equilibrium,
    m: &Equilibrium,
    r: &Matrix3<f64>,
    h: f64,
    frame: Frame,
) -> Vector6<f64> {
    let dp = p.tip.position - m.tip.position;
    let (rp, rm) = (p.tip.rotation, m.tip.rotation);
    let (v, w) = match frame {
        Frame::Spatial => (dp, vee(&(rp * rm.transpose()))),
        Frame::Body => (r.tr_mul(&dp), vee(&rm.tr_mul(&rp))),
    };
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z) / (2.0 * h)
}

/// The largest error of `ad` against `fd`, relative to the largest entry of `fd` in the same
/// block (linear rows 0..3, angular rows 3..6).
fn rel_err(fd: &Vector6<f64>, ad: &Vector6<f64>) -> f64 {
    let mut worst: f64 = 0.0;
    for b in [0, 3] {
        let (f, a) = (fd.fixed_rows::<3>(b), ad.fixed_rows::<3>(b));
        // a block that is zero (to the other block's 1e-6) is compared with the other's scale
        let scale = f.amax().max(1e-6 * fd.amax());
        worst = worst.max((f - a).amax() / scale);
    }
    worst
}

/// Seeded converged equilibria away from folds for the pose derivatives: `k` random
/// configurations of `robot`, each load-free and under a random tip force of 0.1..0.3 N plus a
/// moment of about `moment` N m.
fn pose_cases(
    robot: &Robot,
    s: &ModelSettings,
    seed: u64,
    k: usize,
    moment: f64,
) -> Vec<Equilibrium> {
    let mut r = rng(seed);
    let mut out = Vec::new();
    for _ in 0..20 {
        if out.len() == 2 * k {
            return out;
        }
        let q = random_q(robot, &mut r);
        let free = solve(robot, s, &q, None).unwrap();
        let dir = Vector3::new(normal(&mut r), normal(&mut r), normal(&mut r)).normalize();
        let w = Wrench {
            force: dir * (0.1 + 0.2 * r.random::<f64>()),
            moment: Vector3::new(normal(&mut r), normal(&mut r), normal(&mut r)) * moment,
        };
        let loaded = solve(robot, s, &q, Some(&w)).unwrap();
        // away from folds, where finite differences of the BVP are meaningful (the magnitude:
        // the measure of a loaded equilibrium of an even number of tubes has the other sign)
        let regular = |e: &Equilibrium| {
            e.status == SolveStatus::Converged && e.stability.measure().abs() > 0.05
        };
        if regular(&free) && regular(&loaded) {
            out.push(free);
            out.push(loaded);
        }
    }
    panic!("{} of {} equilibria away from folds", out.len(), 2 * k);
}

/// A warm solve at `q` under `w` (none when zero) from `eq`'s unknowns.
fn warm(robot: &Robot, s: &ModelSettings, eq: &Equilibrium, q: &[f64], w: &Wrench) -> Equilibrium {
    let mut guess = eq.psi().to_vec();
    if !w.is_zero() {
        guess.extend_from_slice(&eq.moment0);
    }
    let e = solve_from(robot, s, q, &guess, (!w.is_zero()).then_some(w)).unwrap();
    assert!(
        e.status == SolveStatus::Converged && e.start == ColdStart::Warm,
        "{:?}",
        e.status
    );
    e
}

/// Every column of the pose Jacobian in both frames against central differences of warm BVP
/// solves (step 1e-6 in each joint); returns the largest relative error.
fn check_pose_jacobian(robot: &Robot, s: &ModelSettings, eq: &Equilibrium, tol: f64) -> f64 {
    let n = robot.n_tubes();
    let js = pose_jacobian(robot, s, eq, Frame::Spatial).unwrap();
    let jb = pose_jacobian(robot, s, eq, Frame::Body).unwrap();
    let mut worst: f64 = 0.0;
    let h = 1e-6;
    for k in 0..2 * n {
        let (mut qp, mut qm) = (eq.q().to_vec(), eq.q().to_vec());
        qp[k] += h;
        qm[k] -= h;
        let p = warm(robot, s, eq, &qp, &eq.wrench);
        let m = warm(robot, s, eq, &qm, &eq.wrench);
        for (frame, j) in [(Frame::Spatial, &js), (Frame::Body, &jb)] {
            let fd = fd_twist(&p, &m, &eq.tip.rotation, h, frame);
            let ad = j.fixed_view::<6, 1>(0, k).into_owned();
            let err = rel_err(&fd, &ad);
            assert!(err < tol, "{frame:?} column {k}: fd {fd} ad {ad}");
            worst = worst.max(err);
        }
    }
    worst
}

/// Every column of the 6 x 6 compliance in both frames against central differences of warm
/// BVP solves (steps 2e-5 N and 2e-6 N m, along the tip frame's axes for the body frame);
/// returns the largest relative error.
fn check_pose_compliance(robot: &Robot, s: &ModelSettings, eq: &Equilibrium, tol: f64) -> f64 {
    let r = eq.tip.rotation;
    let mut worst: f64 = 0.0;
    for frame in [Frame::Spatial, Frame::Body] {
        let c = pose_compliance(robot, s, eq, frame).unwrap();
        for k in 0..6 {
            let h = if k < 3 { 2e-5 } else { 2e-6 };
            let mut e = Vector3::zeros();
            e[k % 3] = h;
            if frame == Frame::Body {
                e = r * e;
            }
            let mut wp = eq.wrench;
            let mut wm = eq.wrench;
            if k < 3 {
                wp.force += e;
                wm.force -= e;
            } else {
                wp.moment += e;
                wm.moment -= e;
            }
            let p = warm(robot, s, eq, eq.q(), &wp);
            let m = warm(robot, s, eq, eq.q(), &wm);
            let fd = fd_twist(&p, &m, &r, h, frame);
            let ad = c.fixed_view::<6, 1>(0, k).into_owned();
            let err = rel_err(&fd, &ad);
            assert!(err < tol, "{frame:?} C column {k}: fd {fd} ad {ad}");
            worst = worst.max(err);
        }
    }
    worst
}

#[test]
fn pose_jacobian_matches_finite_differences_in_both_frames() {
    let s = fd_settings();
    let robot = Robot::khadem2020();
    let mut worst = [0.0f64; 2];
    for (i, eq) in pose_cases(&robot, &s, 31, 3, 3e-3).iter().enumerate() {
        worst[i % 2] = worst[i % 2].max(check_pose_jacobian(&robot, &s, eq, 1e-6));
    }
    let two = random_robot(2, &mut rng(32));
    let mut worst2 = [0.0f64; 2];
    for (i, eq) in pose_cases(&two, &s, 33, 2, 1e-3).iter().enumerate() {
        worst2[i % 2] = worst2[i % 2].max(check_pose_jacobian(&two, &s, eq, 1e-6));
    }
    eprintln!(
        "FIG pose_jacobian: 3 tubes free {:.2e} loaded {:.2e}; 2 tubes free {:.2e} loaded {:.2e}",
        worst[0], worst[1], worst2[0], worst2[1]
    );
}

#[test]
fn pose_compliance_matches_finite_differences_in_both_frames() {
    let s = fd_settings();
    let robot = Robot::khadem2020();
    let mut worst = [0.0f64; 2];
    for (i, eq) in pose_cases(&robot, &s, 41, 3, 3e-3).iter().enumerate() {
        worst[i % 2] = worst[i % 2].max(check_pose_compliance(&robot, &s, eq, 1e-6));
    }
    let two = random_robot(2, &mut rng(42));
    let mut worst2 = [0.0f64; 2];
    for (i, eq) in pose_cases(&two, &s, 43, 2, 1e-3).iter().enumerate() {
        worst2[i % 2] = worst2[i % 2].max(check_pose_compliance(&two, &s, eq, 1e-6));
    }
    eprintln!(
        "FIG pose_compliance: 3 tubes free {:.2e} loaded {:.2e}; 2 tubes free {:.2e} loaded {:.2e}",
        worst[0], worst[1], worst2[0], worst2[1]
    );
}
