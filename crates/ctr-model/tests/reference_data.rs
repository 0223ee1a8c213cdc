//! Agreement with reference solutions made by an independent method (see
//! `tests/data/README.md`).
use ctr_model::*;

#[test]
fn matches_independent_reference_solutions() {
    let text = include_str!("data/khadem2020_reference.csv");
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut rows = 0;
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let (q, psi, tip) = (
            &v[0..6],
            &v[6..9],
            nalgebra::Vector3::new(v[9], v[10], v[11]),
        );
        let eq = solve_from(&robot, &s, q, psi, None).unwrap();
        assert_eq!(eq.status, SolveStatus::Converged);
        for i in 0..3 {
            assert!(
                (eq.psi[i] - psi[i]).abs() < 1e-5,
                "row {rows}: psi {:?} vs {psi:?}",
                eq.psi()
            );
        }
        let err = (eq.tip.position - tip).norm();
        assert!(err < 1e-6, "row {rows}: tip error {err:.3e} m");
        rows += 1;
    }
    assert_eq!(rows, 20);
}

#[test]
fn loaded_solutions_match_independent_reference_solutions() {
    // `data/khadem2020_loaded_reference.csv`: tip forces to 0.5 N and moments to 0.02 N m,
    // solved by an integrator of its own (another formulation of the moment, RK4 with 20 um
    // steps) and finite-difference Newton (see `tests/data/README.md`)
    let text = include_str!("data/khadem2020_loaded_reference.csv");
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let (mut rows, mut worst) = (0, 0.0f64);
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let q = &v[0..6];
        let w = Wrench {
            force: nalgebra::Vector3::new(v[6], v[7], v[8]),
            moment: nalgebra::Vector3::new(v[9], v[10], v[11]),
        };
        let z = &v[12..17];
        let tip = nalgebra::Vector3::new(v[17], v[18], v[19]);
        // the cold solve finds the reference's equilibrium, to 1 um at the tip
        let eq = solve(&robot, &s, q, Some(&w)).unwrap();
        assert!(eq.status.is_solution(), "row {rows}: {:?}", eq.status);
        for i in 0..3 {
            assert!(
                (eq.psi[i] - z[i]).abs() < 1e-4,
                "row {rows}: psi {:?} vs {:?}",
                eq.psi(),
                &z[..3]
            );
        }
        for i in 0..2 {
            assert!(
                (eq.moment0[i] - z[3 + i]).abs() < 1e-4,
                "row {rows}: moment0 {:?} vs {:?}",
                eq.moment0,
                &z[3..]
            );
        }
        let err = (eq.tip.position - tip).norm();
        worst = worst.max(err);
        assert!(err < 1e-6, "row {rows}: tip error {err:.3e} m");
        rows += 1;
    }
    println!("loaded reference: worst tip error {worst:.3e} m over {rows} rows");
    assert_eq!(rows, 30);
}
