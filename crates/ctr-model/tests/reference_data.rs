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
