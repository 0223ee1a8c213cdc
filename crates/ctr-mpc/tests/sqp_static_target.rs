//! On a perfect model, the SQP reaches a reachable static target: tip error below 1e-6 m with
//! the boundary conditions of the commanded step below 1e-9 1/m.

use ctr_model::{ModelSettings, Robot, follow, solve};
use ctr_mpc::{Controller, Mpc, MpcSettings, StepStatus};

#[test]
fn converges_to_a_reachable_static_target() {
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    let start = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
    // the target: the tip of a configuration 2 mm / 0.1 rad away (reachable within a few
    // samples of the rate limits)
    let goal = [-0.332, -0.249, -0.118, 0.4, -0.25, 0.05];
    let target = solve(&robot, &model, &goal, None).unwrap().tip.position;
    let mut mpc = Mpc::new(robot.clone(), model, MpcSettings::default()).unwrap();
    let mut eq = solve(&robot, &model, &start, None).unwrap();
    let mut q = start;
    let reference = vec![target; 6];
    let mut last = None;
    for _ in 0..40 {
        let step = mpc.step(&q, &eq.tip.position, &reference).unwrap();
        mpc.prepare().unwrap();
        assert!(!step.status.is_hold(), "{:?}", step.status);
        eq = follow(&robot, &model, &eq, step.command(), None).unwrap();
        q.copy_from_slice(step.command());
        last = Some(step);
    }
    let last = last.unwrap();
    let err = (eq.tip.position - target).norm();
    assert!(err < 1e-6, "tip error {err:e} m");
    assert!(
        last.bc_residual < 1e-9,
        "boundary conditions {:e}",
        last.bc_residual
    );
    assert_eq!(last.status, StepStatus::Converged);
    // the plan's first step is the plant's equilibrium: the torsions agree
    let psi_err = mpc
        .plan_psi(0)
        .iter()
        .zip(eq.psi())
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(psi_err < 1e-6, "plan psi vs equilibrium {psi_err:e}");
}
