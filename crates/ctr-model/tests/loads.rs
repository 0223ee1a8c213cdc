//! The loaded model (Rucker et al. 2010) against the load-free one and against physics.
mod common;

use common::*;
use ctr_model::*;
use nalgebra::Vector3;

#[test]
fn zero_wrench_equals_load_free() {
    let robot = Robot::khadem2020();
    // the loaded formulation has no closed-form segments: compare at a step where both
    // integrations are converged far below the tolerance used here
    let s = ModelSettings {
        max_step_m: 0.002,
        max_step_angle_rad: 0.1,
        ..ModelSettings::default()
    };
    let mut r = rng(21);
    for _ in 0..10 {
        let q = random_q(&robot, &mut r);
        let free = solve(&robot, &s, &q, None).unwrap();
        // a zero wrench takes the load-free path; force the loaded formulation with a tiny
        // load and compare, then with an exactly zero load through `follow`
        let tiny = Wrench::force(Vector3::new(1e-12, 0.0, 0.0));
        let loaded = solve(&robot, &s, &q, Some(&tiny)).unwrap();
        assert!(loaded.status.is_solution());
        let d = (loaded.tip.position - free.tip.position).norm();
        assert!(
            d < 1e-9,
            "loaded {:?} {:?} {:?} vs free {:?}: {d}",
            loaded.status,
            loaded.psi(),
            loaded.moment0,
            free.psi()
        );
        for i in 0..3 {
            assert!((loaded.psi[i] - free.psi[i]).abs() < 1e-7);
        }
        assert!(loaded.moment0[0].abs() < 1e-9 && loaded.moment0[1].abs() < 1e-9);
        assert!((loaded.tip.energy - free.tip.energy).abs() < 1e-9 * (1.0 + free.tip.energy));
    }
}

#[test]
fn force_along_tangent_of_straight_robot_changes_nothing_and_lateral_force_deflects() {
    // one straight tube: a lateral tip force gives the cantilever deflection F L^3 / (3 E I)
    let cfg = RobotConfig {
        name: None,
        tubes: vec![tube(0.3, 0.5, 400.0, 0.0, 0.0, 60.0, 23.0)],
        limits: Default::default(),
    };
    let robot = Robot::new(cfg).unwrap();
    let s = ModelSettings::default();
    let l = 0.1;
    let q = [l - 0.4, 0.0];
    let ei = robot.tubes()[0].bending_stiffness;
    let f = 1e-4;
    let eq = solve(
        &robot,
        &s,
        &q,
        Some(&Wrench::force(Vector3::new(f, 0.0, 0.0))),
    )
    .unwrap();
    assert!(eq.status.is_solution());
    let expect = f * l.powi(3) / (3.0 * ei);
    assert!(
        (eq.tip.position.x - expect).abs() < 1e-3 * expect,
        "{} vs {expect}",
        eq.tip.position.x
    );
    let c = compliance(&robot, &s, &solve(&robot, &s, &q, None).unwrap()).unwrap();
    let lin = l.powi(3) / (3.0 * ei);
    assert!((c[(0, 0)] - lin).abs() < 1e-9 * lin && (c[(1, 1)] - lin).abs() < 1e-9 * lin);
    assert!(
        c[(2, 2)].abs() < 1e-12,
        "inextensible rod: no axial compliance"
    );
    // a pure tip moment about y bends it into an arc of curvature M / EI
    let m = 2e-3;
    let eq = solve(
        &robot,
        &s,
        &q,
        Some(&Wrench {
            force: Vector3::zeros(),
            moment: Vector3::new(0.0, m, 0.0),
        }),
    )
    .unwrap();
    let k = m / ei;
    let expect = Vector3::new((1.0 - (k * l).cos()) / k, 0.0, (k * l).sin() / k);
    assert!(
        (eq.tip.position - expect).norm() < 1e-9,
        "{} vs {expect}",
        eq.tip.position
    );
}

#[test]
fn pose_compliance_of_a_straight_tube_is_the_cantilever_one() {
    // one straight tube, exposed length l, twisted over its whole length behind the entry too
    let cfg = RobotConfig {
        name: None,
        tubes: vec![tube(0.3, 0.5, 400.0, 0.0, 0.0, 60.0, 23.0)],
        limits: Default::default(),
    };
    let robot = Robot::new(cfg).unwrap();
    let s = ModelSettings::default();
    let l: f64 = 0.1;
    let q = [l - 0.4, 0.0];
    let (ei, gj) = (
        robot.tubes()[0].bending_stiffness,
        robot.tubes()[0].torsional_stiffness,
    );
    let length = robot.tubes()[0].length;
    // rows (dp, dphi), columns (dF, dM): Euler-Bernoulli cantilever, the twist of the whole tube
    let mut expect = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    for (row, col, v) in [
        (0, 0, l.powi(3) / (3.0 * ei)),
        (1, 1, l.powi(3) / (3.0 * ei)),
        (4, 0, l * l / (2.0 * ei)),
        (3, 1, -l * l / (2.0 * ei)),
        (0, 4, l * l / (2.0 * ei)),
        (1, 3, -l * l / (2.0 * ei)),
        (3, 3, l / ei),
        (4, 4, l / ei),
        (5, 5, length / gj),
    ] {
        expect[(row, col)] = v;
    }
    let eq = solve(&robot, &s, &q, None).unwrap();
    assert!(eq.tip.rotation == nalgebra::Matrix3::identity());
    for frame in [Frame::Spatial, Frame::Body] {
        let c = pose_compliance(&robot, &s, &eq, frame).unwrap();
        assert!(
            (c - expect).amax() < 1e-9 * expect.amax(),
            "{frame:?}: {c} vs {expect}"
        );
    }
}
