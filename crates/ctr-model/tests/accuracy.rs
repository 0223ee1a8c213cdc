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
