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
