//! Helpers shared by the integration tests.
#![allow(dead_code)]

use ctr_model::{Equilibrium, ModelSettings, Robot, RobotConfig, TubeConfig, solve_from};
use nalgebra::SMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn random_q(robot: &Robot, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let q = ctr_model::sample::random_valid_q(robot, || rng.random::<f64>())
        .expect("room for a configuration");
    q[..robot.n_joints()].to_vec()
}

pub fn tube(
    ri_mm: f64,
    ro_mm: f64,
    ls_mm: f64,
    lc_mm: f64,
    k: f64,
    e_gpa: f64,
    g_gpa: f64,
) -> TubeConfig {
    TubeConfig {
        name: None,
        inner_radius_m: ri_mm * 1e-3,
        outer_radius_m: ro_mm * 1e-3,
        straight_length_m: ls_mm * 1e-3,
        curved_length_m: lc_mm * 1e-3,
        curvature_x_1_m: k,
        curvature_y_1_m: 0.0,
        youngs_modulus_pa: e_gpa * 1e9,
        shear_modulus_pa: g_gpa * 1e9,
    }
}

/// A random robot with `n` nested tubes (each longer-inside), seeded.
pub fn random_robot(n: usize, rng: &mut ChaCha8Rng) -> Robot {
    let mut tubes = Vec::new();
    let mut r = 0.3;
    let mut total = 0.2 + 0.05 * n as f64;
    for _ in 0..n {
        let ri = r;
        let ro = ri + 0.15 + 0.1 * rng.random::<f64>();
        r = ro + 0.05;
        let lc = 0.04 + 0.08 * rng.random::<f64>();
        let ls = total - lc;
        total -= 0.04 + 0.03 * rng.random::<f64>();
        let k = 3.0 + 15.0 * rng.random::<f64>();
        tubes.push(tube(
            ri,
            ro,
            ls * 1e3,
            lc * 1e3,
            k,
            50.0 + 20.0 * rng.random::<f64>(),
            20.0 + 5.0 * rng.random::<f64>(),
        ));
    }
    let mut cfg = RobotConfig {
        name: Some(format!("random{n}")),
        tubes,
        limits: Default::default(),
    };
    cfg.limits.collar_gap_m = 0.005;
    cfg.limits.entry_margin_m = 0.002;
    Robot::new(cfg).expect("random robot is valid")
}

/// Checks a tip Jacobian `j` (3 x 2N used, columns `[beta, theta]`) at `eq` against central
/// differences (step 1e-6) of warm BVP solves started from `eq`, with `eq`'s wrench; relative
/// tolerance 1e-6.
pub fn assert_tip_jacobian_fd(
    robot: &Robot,
    s: &ModelSettings,
    eq: &Equilibrium,
    j: &SMatrix<f64, 3, { ctr_model::MAX_JOINTS }>,
    label: &str,
) {
    let n = robot.n_tubes();
    let q = eq.q();
    let mut guess = eq.psi().to_vec();
    if eq.loaded() {
        guess.extend_from_slice(&eq.moment0);
    }
    let w = eq.loaded().then_some(eq.wrench);
    for k in 0..2 * n {
        let h = 1e-6;
        let mut qp = q.to_vec();
        qp[k] += h;
        let mut qm = q.to_vec();
        qm[k] -= h;
        let p = solve_from(robot, s, &qp, &guess, w.as_ref()).unwrap();
        let m = solve_from(robot, s, &qm, &guess, w.as_ref()).unwrap();
        let fd = (p.tip.position - m.tip.position) / (2.0 * h);
        for row in 0..3 {
            assert!(
                (fd[row] - j[(row, k)]).abs() < 1e-6 * (1.0 + fd[row].abs()),
                "{label} J[{row},{k}] fd {} ad {}",
                fd[row],
                j[(row, k)]
            );
        }
    }
}

/// A standard normal sample (Box-Muller) from a seeded generator.
pub fn normal(r: &mut ChaCha8Rng) -> f64 {
    let (u, v): (f64, f64) = (r.random::<f64>().max(1e-300), r.random());
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// The Table I robot with its moduli and curvatures scaled per tube by `(E, G, kappa)` factors:
/// the "true" robot of the calibration tests.
pub fn scaled_robot(factors: &[(f64, f64, f64)]) -> Robot {
    let mut cfg = RobotConfig::khadem2020();
    for (t, (e, g, k)) in cfg.tubes.iter_mut().zip(factors) {
        t.youngs_modulus_pa *= e;
        t.shear_modulus_pa *= g;
        t.curvature_x_1_m *= k;
    }
    Robot::new(cfg).expect("valid scaled robot")
}
