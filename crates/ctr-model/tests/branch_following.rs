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

/// The first snap of a turn walked in `steps` equal steps from the aligned configuration: its
/// angle and the equilibrium one step before it.
fn first_snap(robot: &Robot, s: &ModelSettings, steps: usize) -> (f64, f64, Equilibrium) {
    let mut eq = solve(robot, s, &q_at(0.0), None).unwrap();
    for k in 1..=steps {
        let th = 2.0 * PI * k as f64 / steps as f64;
        let next = follow(robot, s, &eq, &q_at(th), None).unwrap();
        if next.status == SolveStatus::Snapped {
            return (th, 2.0 * PI * (k - 1) as f64 / steps as f64, eq);
        }
        eq = next;
    }
    panic!("no snap in a turn of {steps} steps");
}

#[test]
fn short_steps_across_a_fold_snap_once_where_long_ones_do() {
    // A short step is taken in one corrector step when the branch moves little: steps of any
    // size up to the fold must neither slide over it onto the other branch nor snap early.
    let robot = snapping_pair();
    let s = ModelSettings::default();
    let (th_snap, th_before, before) = first_snap(&robot, &s, 120);
    for step_deg in [0.5, 0.05, 0.005] {
        let step = step_deg * PI / 180.0;
        let mut eq = before;
        let mut snaps = Vec::new();
        let mut th = th_before;
        while th < th_snap + 0.05 {
            th += step;
            eq = follow(&robot, &s, &eq, &q_at(th), None).unwrap();
            assert!(eq.status.is_solution() && eq.stability.is_stable(), "{th}");
            if eq.status == SolveStatus::Snapped {
                snaps.push(th);
            }
        }
        assert_eq!(
            snaps.len(),
            1,
            "steps of {step_deg} deg: snaps at {snaps:?}"
        );
        assert!(
            snaps[0] > th_before && snaps[0] <= th_snap,
            "steps of {step_deg} deg snap at {}, coarse steps between {th_before} and {th_snap}",
            snaps[0]
        );
    }
    // the finest walk stops where the branch ends: near a fold the squared stability measure
    // falls linearly with the angle, and its zero, extrapolated from the last two stable
    // points, lies within one more step
    let step = 0.005 * PI / 180.0;
    let mut eq = before;
    let mut th = th_before;
    let mut last = Vec::new();
    loop {
        let next = follow(&robot, &s, &eq, &q_at(th + step), None).unwrap();
        if next.status == SolveStatus::Snapped {
            break;
        }
        th += step;
        eq = next;
        last.push((th, eq.stability.measure().powi(2)));
    }
    let [(t1, m1), (t2, m2)] = last[last.len() - 2..] else {
        panic!("too few stable steps before the fold: {last:?}");
    };
    let fold = t2 + m2 * (t2 - t1) / (m1 - m2);
    assert!(
        m1 > m2 && fold > t2 && fold - t2 <= 1.5 * step,
        "last stable {t2}, extrapolated fold {fold}, step {step}"
    );
}

#[test]
fn following_without_a_snap_stops_at_the_fold() {
    let robot = snapping_pair();
    let s = ModelSettings::default();
    let (th_snap, _, before) = first_snap(&robot, &s, 120);
    let across = q_at(th_snap + 0.05);
    assert!(
        follow_without_snap(&robot, &s, &before, &across, None)
            .unwrap()
            .is_none()
    );
    assert_eq!(
        follow(&robot, &s, &before, &across, None).unwrap().status,
        SolveStatus::Snapped
    );
    // a path without a fold: exactly what follow returns
    let start = solve(&robot, &s, &q_at(0.0), None).unwrap();
    let short = q_at(0.5);
    let f = follow(&robot, &s, &start, &short, None).unwrap();
    let g = follow_without_snap(&robot, &s, &start, &short, None)
        .unwrap()
        .unwrap();
    assert_eq!(f.status, SolveStatus::Converged);
    assert_eq!(
        (g.status, g.psi(), g.tip.position),
        (f.status, f.psi(), f.tip.position)
    );
    // and errors as follow's
    assert!(follow_without_snap(&robot, &s, &start, &[0.0; 3], None).is_err());
}
/// Random walks of the Table I robot (`walks` of 30 steps, up to 4.5 mm and 0.6 rad per step:
/// the rate limits of a 150 ms sample, tripled) under a constant tip `wrench`, each step
/// followed at once and in 8 parts: (steps, steps with a snap, largest tip difference (m)).
/// Asserts that both snap on the same steps (the reference is the fine walk).
fn walk_at_once_and_in_parts(walks: usize, wrench: Option<&Wrench>) -> (usize, usize, f64) {
    use rand::Rng;
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut r = rng(7);
    let (mut steps, mut snap_steps, mut worst) = (0, 0, 0.0f64);
    for _ in 0..walks {
        let q0 = random_q(&robot, &mut r);
        let mut at_once = solve(&robot, &s, &q0, wrench).unwrap();
        if !at_once.status.is_solution() || !at_once.stability.is_stable() {
            continue;
        }
        let mut in_parts = at_once;
        let mut q = q0;
        for _ in 0..30 {
            let mut next = q.clone();
            for (j, v) in next.iter_mut().enumerate() {
                let m = if j < 3 { 0.0045 } else { 0.6 };
                *v += m * r.random_range(-1.0..=1.0);
            }
            if robot.check_joints(&next).is_err() {
                continue;
            }
            let a = follow(&robot, &s, &at_once, &next, wrench).unwrap();
            let mut b = in_parts;
            let mut parts_snaps = 0;
            for k in 1..=8 {
                let t = k as f64 / 8.0;
                let qk: Vec<f64> = if k == 8 {
                    next.clone()
                } else {
                    q.iter().zip(&next).map(|(x, y)| x + t * (y - x)).collect()
                };
                b = follow(&robot, &s, &b, &qk, wrench).unwrap();
                parts_snaps += b.snaps;
            }
            assert!(a.status.is_solution() && b.status.is_solution());
            assert_eq!(a.snaps > 0, parts_snaps > 0, "step {steps}: {next:?}");
            worst = worst.max((a.tip.position - b.tip.position).norm());
            steps += 1;
            snap_steps += usize::from(parts_snaps > 0);
            (at_once, in_parts, q) = (a, b, next);
        }
    }
    (steps, snap_steps, worst)
}

#[test]
fn a_step_followed_at_once_is_the_step_followed_in_fine_parts() {
    // The short-path corrector must snap on the same steps as the fine walk and end on the
    // same equilibria. Without its move and stability checks it snaps on thousands of steps
    // that the fine walk does not, and ends 27 mm away.
    let (steps, snap_steps, worst) = walk_at_once_and_in_parts(40, None);
    assert!(
        steps > 600 && snap_steps > 20,
        "{steps} steps, {snap_steps} with snaps"
    );
    assert!(worst < 1e-8, "tips {worst} m apart");
}

#[test]
fn a_loaded_step_followed_at_once_is_the_step_followed_in_fine_parts() {
    // the same under a tip load (the stability sign is then the Schur complement's)
    let w = Wrench {
        force: nalgebra::Vector3::new(0.3, -0.2, 0.1),
        moment: nalgebra::Vector3::new(0.0, 0.005, 0.0),
    };
    let (steps, snap_steps, worst) = walk_at_once_and_in_parts(12, Some(&w));
    assert!(
        steps > 300 && snap_steps > 5,
        "{steps} steps, {snap_steps} with snaps"
    );
    assert!(worst < 1e-8, "tips {worst} m apart");
}
