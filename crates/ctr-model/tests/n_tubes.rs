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
        }
    }
}
