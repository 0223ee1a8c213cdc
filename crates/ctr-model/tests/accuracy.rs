//! Default settings against a much finer integration, and cold-solve robustness.
mod common;

use common::*;
use ctr_model::*;

#[test]
fn default_settings_within_one_micrometre_of_converged_integration() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let fine = ModelSettings {
        max_step_m: 0.002,
        ..s
    };
    let mut r = rng(41);
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &fine, &q, None).unwrap();
        let a = ivp(&robot, &s, &q, eq.psi()).unwrap();
        let b = ivp(&robot, &fine, &q, eq.psi()).unwrap();
        worst = worst.max((a.position - b.position).norm());
        // and the solved tip with default settings
        let eqd = solve_from(&robot, &s, &q, eq.psi(), None).unwrap();
        worst = worst.max((eqd.tip.position - eq.tip.position).norm());
    }
    println!("worst tip difference default vs fine: {worst:.3e} m");
    assert!(worst < 1e-6, "{worst}");
}

#[test]
fn cold_solve_converges_on_1000_seeded_configurations() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut r = rng(42);
    let mut failures = Vec::new();
    let mut alt = 0;
    for k in 0..1000 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        if eq.status != SolveStatus::Converged || !eq.stability.is_stable() {
            failures.push((k, q.clone(), eq.status, eq.stability));
        }
        if eq.start == ColdStart::AlternativeWinding {
            alt += 1;
        }
    }
    println!("cold solves with the alternative winding: {alt}/1000");
    assert!(
        failures.is_empty(),
        "{} failures: {:?}",
        failures.len(),
        &failures[..failures.len().min(5)]
    );
}

/// A tip wrench for row `k`: a force of random direction and magnitude up to `max_force` (N)
/// on rows 0 and 1 mod 3, a moment up to `max_moment` (N m) on rows 1 and 2 mod 3.
fn random_wrench(
    k: usize,
    r: &mut rand_chacha::ChaCha8Rng,
    max_force: f64,
    max_moment: f64,
) -> Wrench {
    use rand::Rng;
    let mut dir = || loop {
        let v = nalgebra::Vector3::from_fn(|_, _| 2.0 * r.random::<f64>() - 1.0);
        if (0.1..=1.0).contains(&v.norm()) {
            break v.normalize();
        }
    };
    let f = dir();
    let m = dir();
    let (a, b) = (r.random::<f64>(), r.random::<f64>());
    Wrench {
        force: if k % 3 < 2 {
            f * (max_force * a)
        } else {
            f * 0.0
        },
        moment: if !k.is_multiple_of(3) {
            m * (max_moment * b)
        } else {
            m * 0.0
        },
    }
}

#[test]
fn loaded_default_settings_within_one_micrometre_of_converged_integration() {
    // tip forces to 0.5 N and moments to 0.02 N m on the Table I robot: the default settings
    // against the same model integrated with 20 times more steps (converged: the tips change
    // by less than a nanometre when the steps are halved again)
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let fine = ModelSettings {
        max_step_angle_rad: s.max_step_angle_rad / 20.0,
        ..s
    };
    let mut r = rng(43);
    let (mut worst, mut worst_row, mut solved) = (0.0f64, 0, 0);
    for k in 0..150 {
        let q = random_q(&robot, &mut r);
        let w = random_wrench(k, &mut r, 0.5, 0.02);
        let eq = solve(&robot, &s, &q, Some(&w)).unwrap();
        if !eq.status.is_solution() {
            continue;
        }
        solved += 1;
        let mut guess = eq.psi().to_vec();
        guess.extend(eq.moment0);
        let reference = solve_from(&robot, &fine, &q, &guess, Some(&w)).unwrap();
        assert_eq!(reference.start, ColdStart::Warm, "row {k}");
        let d = (eq.tip.position - reference.tip.position).norm();
        if d > worst {
            (worst, worst_row) = (d, k);
        }
    }
    println!(
        "loaded: worst tip difference default vs fine {worst:.3e} m (row {worst_row}), {solved}/150 solved"
    );
    assert!(solved >= 140, "{solved}/150 loaded cold solves converged");
    assert!(worst < 1e-6, "row {worst_row}: {worst:.3e} m");
}
