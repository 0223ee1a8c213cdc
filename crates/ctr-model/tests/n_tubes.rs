//! Robots of 1 to 6 tubes: solves, derivatives and symmetry for every N.
mod common;

use common::*;
use ctr_model::*;

#[test]
fn one_to_six_tubes_solve_with_exact_jacobians() {
    let s = ModelSettings {
        max_step_m: 0.01,
        bvp_tolerance: 1e-12,
        ..ModelSettings::default()
    };
    let mut r = rng(31);
    for n in 1..=6 {
        let robot = random_robot(n, &mut r);
        assert_eq!(robot.n_tubes(), n);
        for _ in 0..3 {
            let q = random_q(&robot, &mut r);
            let eq = solve(&robot, &s, &q, None).unwrap();
            assert_eq!(eq.status, SolveStatus::Converged, "N={n} q={q:?}");
            assert!(eq.residual_norm < 1e-12);
            assert!(
                eq.stability.is_stable(),
                "cold solves return stable equilibria (N={n})"
            );
            let j = tip_jacobian(&robot, &s, &eq).unwrap();
            assert_tip_jacobian_fd(&robot, &s, &eq, &j, &format!("N={n}"));
            // the pose derivatives for every N: the same passes, the whole pose
            let jp = pose_jacobian(&robot, &s, &eq, Frame::Body).unwrap();
            assert!(jp.columns(0, 2 * n).iter().all(|v| v.is_finite()), "N={n}");
            let js = pose_jacobian(&robot, &s, &eq, Frame::Spatial).unwrap();
            assert_eq!(js.fixed_rows::<3>(0), j, "N={n}");
            let c = compliance(&robot, &s, &eq).unwrap();
            let cp = pose_compliance(&robot, &s, &eq, Frame::Spatial).unwrap();
            assert!(cp.iter().all(|v| v.is_finite()), "N={n}: {cp}");
            assert!((cp.fixed_view::<3, 3>(0, 0) - c).amax() <= 1e-12 * c.amax());
        }
    }
}

/// A tiny tip load leaves an equilibrium where it was, so its stability must keep its sign:
/// the loaded measure (the Schur complement's) used to come out negative for every stable
/// equilibrium of a robot with an even number of tubes (its rows were a cyclic shift of the
/// load-free ones). Stable cold solves of 1 to 6 tubes stay stable under 1e-6 N.
#[test]
fn a_tiny_load_keeps_the_stability_sign_for_every_n() {
    let s = ModelSettings::default();
    let mut r = rng(37);
    for n in 1..=6 {
        let robot = random_robot(n, &mut r);
        let mut checked = 0;
        for _ in 0..20 {
            let q = random_q(&robot, &mut r);
            let free = solve(&robot, &s, &q, None).unwrap();
            if free.status != SolveStatus::Converged || free.stability.measure() < 1e-3 {
                continue;
            }
            let w = Wrench::force(nalgebra::Vector3::new(1e-6, -1e-6, 1e-6));
            let loaded = solve_from(&robot, &s, &q, free.psi(), Some(&w)).unwrap();
            assert!(loaded.loaded() && loaded.status.is_solution(), "N={n}");
            assert!(
                loaded.stability.measure() > 0.0 && loaded.stability.is_stable(),
                "N={n}: free {:?}, loaded {:?}",
                free.stability,
                loaded.stability
            );
            checked += 1;
            if checked == 2 {
                break;
            }
        }
        assert_eq!(checked, 2, "N={n}: too few stable configurations drawn");
    }
}
