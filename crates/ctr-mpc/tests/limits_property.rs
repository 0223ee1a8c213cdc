//! Whatever the reference, no controller's command breaks a joint or rate limit.

use ctr_model::{ModelSettings, Robot, follow, solve};
use ctr_mpc::{
    Controller, JacobianController, JacobianSettings, JointConstraints, Mpc, MpcSettings, SolveMode,
};
use nalgebra::Vector3;
use proptest::prelude::*;

fn run(c: &mut dyn Controller, start: [f64; 6], offsets: &[[f64; 3]]) {
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    let limits = JointConstraints::new(&robot);
    let ts = c.sample_time();
    let mut eq = solve(&robot, &model, &start, None).unwrap();
    let x0 = eq.tip.position;
    let mut q = start;
    let h = c.horizon();
    for (j, off) in offsets.iter().enumerate() {
        // a wild reference: jumps of up to 40 mm, also far outside the workspace
        let reference: Vec<Vector3<f64>> = (0..=h)
            .map(|k| x0 + Vector3::from(*off) * (1.0 + 0.1 * k as f64))
            .collect();
        let step = c.step(&q, &eq.tip.position, &reference).unwrap();
        c.prepare().unwrap();
        let cmd = step.command();
        assert!(
            limits.violation(&q, cmd, ts, 0.0).is_none(),
            "sample {j}: {:?} after {:?}",
            limits.violation(&q, cmd, ts, 0.0),
            step.status
        );
        eq = follow(&robot, &model, &eq, cmd, None).unwrap();
        q.copy_from_slice(cmd);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn commands_respect_every_limit(
        offsets in prop::collection::vec(prop::array::uniform3(-0.04f64..0.04), 8),
        b3 in -0.2f64..-0.006,
        theta in prop::array::uniform3(-3.0f64..3.0),
    ) {
        // a start at a limit-respecting configuration (outer tube up to the entry margin)
        let start = [b3 - 0.18, b3 - 0.12, b3, theta[0], theta[1], theta[2]];
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let settings = MpcSettings { mode: SolveMode::Rti, ..MpcSettings::default() };
        let mut mpc = Mpc::new(robot.clone(), model, settings).unwrap();
        run(&mut mpc, start, &offsets);
        for s in [JacobianSettings::default(), JacobianSettings::dls()] {
            let mut c = JacobianController::new(robot.clone(), model, s).unwrap();
            run(&mut c, start, &offsets);
        }
    }
}
