//! Path dependence: branch following, snaps, and several equilibria at one configuration.
mod common;

use std::f64::consts::PI;

use common::*;
use ctr_model::*;

/// Two fully overlapping curved tubes that are elastically unstable when anti-aligned.
fn snapping_pair() -> Robot {
    let cfg = RobotConfig {
        name: Some("snapper".into()),
        // comparable bending stiffness (5.7e-3 and 5.4e-3 N m^2), precurvature 10 1/m on a
        // fully overlapping 150 mm curved section
        tubes: vec![
            tube(0.3, 0.6, 100.0, 150.0, 10.0, 60.0, 23.0),
            tube(0.65, 0.8, 50.0, 150.0, 10.0, 30.0, 11.5),
        ],
        limits: Default::default(),
    };
    Robot::new(cfg).unwrap()
}

fn q_at(theta2: f64) -> [f64; 4] {
    [-0.1, -0.05, 0.0, theta2]
}

#[test]
fn rotating_through_a_fold_snaps_and_is_path_dependent() {
    let robot = snapping_pair();
    let s = ModelSettings::default();
    let mut eq = solve(&robot, &s, &q_at(0.0), None).unwrap();
    assert!(eq.psi().iter().all(|p| p.abs() < 1e-12));
    let steps = 120;
    let mut snap_angles = Vec::new();
    let mut forward = Vec::new();
    for k in 1..=steps {
        let th = 2.0 * PI * k as f64 / steps as f64;
        eq = follow(&robot, &s, &eq, &q_at(th), None).unwrap();
        assert!(eq.status.is_solution(), "lost the branch at {th}");
        assert!(
            eq.stability.is_stable(),
            "followed onto an unstable branch at {th}"
        );
        if eq.status == SolveStatus::Snapped {
            snap_angles.push(th);
        }
        forward.push(eq);
    }
    assert_eq!(
        snap_angles.len(),
        1,
        "one snap per turn, got {snap_angles:?}"
    );
    let th_snap = snap_angles[0];
    assert!(
        th_snap > PI && th_snap < 2.0 * PI,
        "snaps after passing anti-alignment: {th_snap}"
    );
    // after a full turn the robot is back at the aligned equilibrium
    assert!(eq.psi().iter().all(|p| p.abs() < 1e-6), "{:?}", eq.psi());
    // backwards from 2 pi the robot is on the other branch just before the forward snap
    let mut back = solve(&robot, &s, &q_at(2.0 * PI), None).unwrap();
    let k_before = (th_snap / (2.0 * PI) * steps as f64).round() as usize - 1;
    for k in (k_before..steps).rev() {
        let th = 2.0 * PI * k as f64 / steps as f64;
        back = follow(&robot, &s, &back, &q_at(th), None).unwrap();
    }
    let fwd = forward[k_before - 1];
    assert_eq!(fwd.q()[3], back.q()[3]);
    let gap = (fwd.tip.position - back.tip.position).norm();
    assert!(
        gap > 5e-3,
        "two stable branches at the same joints should be far apart, gap {gap}"
    );
    assert!(back.stability.is_stable() && fwd.stability.is_stable());
}

#[test]
fn several_equilibria_with_stability_and_energy() {
    let robot = snapping_pair();
    let s = ModelSettings::default();
    let all = equilibria(&robot, &s, &q_at(PI), None, 24, 12.0).unwrap();
    let stable = all.iter().filter(|e| e.stability.is_stable()).count();
    let unstable = all.len() - stable;
    assert!(
        stable >= 2,
        "two stable twisted solutions at anti-alignment: {all:#?}"
    );
    assert!(
        unstable >= 1,
        "the untwisted anti-aligned solution is unstable"
    );
    for w in all.windows(2) {
        assert!(w[0].tip.energy <= w[1].tip.energy, "sorted by energy");
    }
    for e in &all {
        assert!(e.residual_norm < 1e-9 && e.tip.energy > 0.0);
    }
    // the untwisted one is there and has the highest energy of the three physical candidates
    assert!(
        all.iter()
            .any(|e| e.psi().iter().all(|p| p.abs() < 1e-8) && !e.stability.is_stable())
    );
}

#[test]
fn table1_robot_follows_paths_without_losing_the_branch() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut r = rng(51);
    let mut q = random_q(&robot, &mut r);
    let mut eq = solve(&robot, &s, &q, None).unwrap();
    for _ in 0..50 {
        let q2 = random_q(&robot, &mut r);
        // a short step towards a random configuration, as a robot moves
        for i in 0..6 {
            q[i] += 0.1 * (q2[i] - q[i]);
        }
        eq = follow(&robot, &s, &eq, &q, None).unwrap();
        assert!(eq.status.is_solution());
        assert!(eq.residual_norm < 1e-9);
    }
}

#[test]
fn path_rule_solves_unrelated_rows_cold_and_follows_the_rest() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut r = rng(16);
    let mut prev: Option<Equilibrium> = None;
    let (mut cold_iterations, mut rule_iterations) = (0, 0);
    for k in 0..40 {
        // unrelated rows: independent random configurations, with a load on every other one
        let q = random_q(&robot, &mut r);
        let w = (k % 2 == 1).then(|| Wrench::force(nalgebra::Vector3::new(0.2, -0.1, 0.05)));
        let eq = follow_or_solve(&robot, &s, prev.as_ref(), &q, w.as_ref()).unwrap();
        let cold = solve(&robot, &s, &q, w.as_ref()).unwrap();
        if let Some(p) = &prev {
            assert!(
                !PATH_STEP.contains(p.q(), Some(&p.wrench), &q, w.as_ref()),
                "row {k}"
            );
        }
        // the same numbers as the cold solve, and no follow paid for first
        assert_ne!(eq.start, ColdStart::Continuation, "row {k}");
        assert_eq!(eq.tip.position, cold.tip.position, "row {k}");
        assert_eq!(eq.iterations, cold.iterations, "row {k}");
        cold_iterations += cold.iterations;
        rule_iterations += eq.iterations;
        prev = Some(eq);
    }
    assert_eq!(rule_iterations, cold_iterations);
    // a row within the step limits is followed; one beyond any of them is solved cold
    let q0 = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
    let e0 = solve(&robot, &s, &q0, None).unwrap();
    let mut near = q0;
    near[0] += 0.9 * PATH_STEP.translation_m;
    near[4] -= 0.9 * PATH_STEP.rotation_rad;
    let followed = follow_or_solve(&robot, &s, Some(&e0), &near, None).unwrap();
    assert_eq!(followed.start, ColdStart::Continuation);
    let mut far = q0;
    far[5] += 1.1 * PATH_STEP.rotation_rad;
    let jumped = follow_or_solve(&robot, &s, Some(&e0), &far, None).unwrap();
    assert_ne!(jumped.start, ColdStart::Continuation);
    let loaded = Wrench::force(nalgebra::Vector3::new(1.1 * PATH_STEP.force_n, 0.0, 0.0));
    let pushed = follow_or_solve(&robot, &s, Some(&e0), &q0, Some(&loaded)).unwrap();
    assert_ne!(pushed.start, ColdStart::Continuation);
    // a step within every limit but in another dimension of joints is not a step
    assert!(!PATH_STEP.contains(&q0, None, &q0[..4], None));
    // an explicit `follow` follows however far the step is
    assert_eq!(
        follow(&robot, &s, &e0, &far, None).unwrap().start,
        ColdStart::Continuation
    );
}
