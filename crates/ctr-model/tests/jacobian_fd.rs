//! Every derivative against central finite differences.
mod common;

use common::*;
use ctr_model::*;
use nalgebra::Vector3;

fn fd_settings() -> ModelSettings {
    // the derivatives are exact for the discrete integrator; a fine step keeps the finite
    // differences smooth (and the loaded integration close enough to the continuous model for
    // the compliance's symmetry, a property of the exact model, to show to 1e-6)
    ModelSettings {
        max_step_m: 0.01,
        max_step_angle_rad: 0.25,
        bvp_tolerance: 1e-12,
        ..ModelSettings::default()
    }
}

#[test]
fn ivp_derivatives_match_finite_differences() {
    let robot = Robot::khadem2020();
    let s = fd_settings();
    let mut r = rng(11);
    for _ in 0..6 {
        let q = random_q(&robot, &mut r);
        let psi = [1.3, -2.0, 0.7];
        let mut d = IvpDerivatives::default();
        ivp_derivatives(&robot, &s, &q, &psi, &mut d).unwrap();
        let base = ivp(&robot, &s, &q, &psi).unwrap();
        assert!((base.position - d.value.position).norm() < 1e-14);
        let mut x: Vec<f64> = q.iter().chain(psi.iter()).copied().collect();
        for k in 0..9 {
            let h = 1e-6;
            let x0 = x[k];
            x[k] = x0 + h;
            let p = ivp(&robot, &s, &x[..6], &x[6..]).unwrap();
            x[k] = x0 - h;
            let m = ivp(&robot, &s, &x[..6], &x[6..]).unwrap();
            x[k] = x0;
            let dtip = (p.position - m.position) / (2.0 * h);
            for row in 0..3 {
                let err = (dtip[row] - d.dtip[(row, k)]).abs();
                assert!(
                    err < 1e-6 * (1.0 + dtip[row].abs()),
                    "dtip[{row},{k}]: fd {} ad {}",
                    dtip[row],
                    d.dtip[(row, k)]
                );
            }
            for i in 0..3 {
                let de = (p.residual[i] - m.residual[i]) / (2.0 * h);
                let err = (de - d.dresidual[(i, k)]).abs();
                assert!(
                    err < 1e-5 * (1.0 + de.abs()),
                    "de[{i},{k}]: fd {de} ad {}",
                    d.dresidual[(i, k)]
                );
            }
        }
    }
}

#[test]
fn tip_jacobian_matches_finite_differences_of_bvp() {
    let robot = Robot::khadem2020();
    let s = fd_settings();
    let mut r = rng(12);
    for _ in 0..6 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        let j = tip_jacobian(&robot, &s, &eq).unwrap();
        assert_tip_jacobian_fd(&robot, &s, &eq, &j, "load-free");
    }
}

#[test]
fn compliance_matches_finite_differences_and_is_symmetric() {
    let robot = Robot::khadem2020();
    let s = fd_settings();
    let mut r = rng(13);
    for _ in 0..4 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        let c = compliance(&robot, &s, &eq).unwrap();
        for k in 0..3 {
            let h = 1e-4; // N
            let mut f = Vector3::zeros();
            f[k] = h;
            let p = solve(&robot, &s, &q, Some(&Wrench::force(f))).unwrap();
            let m = solve(&robot, &s, &q, Some(&Wrench::force(-f))).unwrap();
            assert!(p.status.is_solution() && m.status.is_solution());
            let fd = (p.tip.position - m.tip.position) / (2.0 * h);
            for row in 0..3 {
                assert!(
                    (fd[row] - c[(row, k)]).abs() < 1e-5 * (1.0 + fd[row].abs()) + 1e-7,
                    "C[{row},{k}] fd {} ad {}",
                    fd[row],
                    c[(row, k)]
                );
            }
        }
        // conservative loading: the compliance of a stable equilibrium is symmetric positive
        // semi-definite
        assert!(
            (c - c.transpose()).norm() < 1e-6 * c.norm(),
            "asymmetric compliance {c}"
        );
        let ev = c.symmetric_eigenvalues();
        assert!(ev.min() > -1e-9 * c.norm(), "compliance eigenvalues {ev}");
        // and the tip Jacobian at a loaded equilibrium against finite differences
        let w = Wrench::force(Vector3::new(0.02, -0.01, 0.03));
        let eql = solve(&robot, &s, &q, Some(&w)).unwrap();
        let j = tip_jacobian(&robot, &s, &eql).unwrap();
        assert_tip_jacobian_fd(&robot, &s, &eql, &j, "loaded");
    }
}
