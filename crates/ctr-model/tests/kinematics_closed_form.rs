//! The closed-form checks of the model spec.
mod common;

use std::f64::consts::PI;

use common::*;
use ctr_model::*;
use nalgebra::{Rotation3, Vector3};

fn one_tube(k: f64, ls: f64, lc: f64) -> Robot {
    let cfg = RobotConfig {
        name: None,
        tubes: vec![tube(0.3, 0.5, ls, lc, k, 60.0, 23.0)],
        limits: Default::default(),
    };
    Robot::new(cfg).unwrap()
}

#[test]
fn one_tube_arc() {
    // fully curved tube extended by l: a circular arc with R(0) = I
    let k = 12.5;
    let robot = one_tube(k, 0.0, 200.0);
    let s = ModelSettings::default();
    for l in [0.01, 0.07, 0.15, 0.2] {
        let q = [l - 0.2, 0.0];
        let eq = solve(&robot, &s, &q, None).unwrap();
        let expect = Vector3::new(0.0, -(1.0 - (k * l).cos()) / k, (k * l).sin() / k);
        assert!(
            (eq.tip.position - expect).norm() < 1e-12,
            "l={l}: {} vs {}",
            eq.tip.position,
            expect
        );
        // the tip frame is a rotation about x by k l
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), k * l);
        assert!((eq.tip.rotation - r.matrix()).norm() < 1e-12);
        assert!(eq.psi[0].abs() < 1e-12);
        // also through the generic integrator (the reference RK4 has no closed forms)
        let rk = ivp::ivp_reference_rk4(&robot, &q, &[0.0], 1e-4).unwrap();
        assert!((rk.position - expect).norm() < 1e-9);
    }
}

#[test]
fn straight_insertion_is_a_line() {
    // tubes without precurvature: the backbone is the z axis, whatever the rotations
    let cfg = RobotConfig {
        name: None,
        tubes: vec![
            tube(0.3, 0.5, 300.0, 100.0, 0.0, 60.0, 23.0),
            tube(0.6, 0.8, 250.0, 50.0, 0.0, 60.0, 23.0),
        ],
        limits: Default::default(),
    };
    let robot = Robot::new(cfg).unwrap();
    let s = ModelSettings::default();
    let q = [-0.2, -0.1, 0.7, -2.0];
    let eq = solve(&robot, &s, &q, None).unwrap();
    assert!((eq.tip.position - Vector3::new(0.0, 0.0, 0.2)).norm() < 1e-14);
    let mut pts = Vec::new();
    backbone(&robot, &s, &q, eq.psi(), 0.01, &mut pts).unwrap();
    assert!(pts.len() > 20);
    for p in &pts {
        assert!(p.position.xy().norm() < 1e-14 && (p.position.z - p.s).abs() < 1e-14);
    }
}

#[test]
fn torsionally_rigid_limit_is_weighted_mean_arc() {
    // G -> infinity: no twist, each tube keeps its base angle; on a fully overlapping curved
    // part the curvature is the stiffness-weighted mean of the rotated precurvatures. Moduli
    // above 1e12 Pa are refused as implausible, so the limit is reached by extrapolation in 1/G
    // from two torsionally stiff robots (the tip is smooth in 1/G; the remainder is O(1/G^2)).
    let (t1, t2) = (0.4, 1.9);
    let l = 0.08;
    let q = [l - 0.25, l - 0.25, t1, t2];
    let s = ModelSettings::default();
    let tip_at = |g_gpa: f64| {
        let cfg = RobotConfig {
            name: None,
            tubes: vec![
                tube(0.3, 0.5, 150.0, 100.0, 10.0, 60.0, g_gpa),
                tube(0.6, 0.8, 150.0, 100.0, 6.0, 60.0, g_gpa),
            ],
            limits: Default::default(),
        };
        let robot = Robot::new(cfg).unwrap();
        let eq = solve(&robot, &s, &q, None).unwrap();
        assert_eq!(eq.status, SolveStatus::Converged);
        (robot, eq.tip.position)
    };
    // Quadratic in x = 1/G through three stiff robots, evaluated at x = 0 (Lagrange).
    let gs = [100.0, 300.0, 900.0]; // GPa
    let (_, p1) = tip_at(gs[0]);
    let (_, p2) = tip_at(gs[1]);
    let (robot, p3) = tip_at(gs[2]);
    let x = gs.map(|g| 1.0 / g);
    let w = |i: usize, j: usize, k: usize| x[j] * x[k] / ((x[i] - x[j]) * (x[i] - x[k]));
    let tip = p1 * w(0, 1, 2) + p2 * w(1, 0, 2) + p3 * w(2, 0, 1);
    let kb: Vec<f64> = robot.tubes().iter().map(|t| t.bending_stiffness).collect();
    // mean curvature in tube-1 coordinates (alpha_2 = t2 - t1)
    let a = t2 - t1;
    let ux = (kb[0] * 10.0 + kb[1] * 6.0 * a.cos()) / (kb[0] + kb[1]);
    let uy = kb[1] * 6.0 * a.sin() / (kb[0] + kb[1]);
    let k = ux.hypot(uy);
    // constant curvature k about the unit axis a = (ux, uy, 0)/k of tube 1's frame:
    // p(l) = R0 [ sin(kl)/k e3 + (1 - cos kl)/k (a x e3) ]
    let r0 = Rotation3::from_axis_angle(&Vector3::z_axis(), t1);
    let bend_axis = Vector3::new(ux / k, uy / k, 0.0);
    // arc: p(l) = R0 * [ (1 - cos kl)/k * (e3 x bend_axis) ... ] ; e3 x a points away from the bend
    let expect = r0
        * ((1.0 - (k * l).cos()) / k * bend_axis.cross(&Vector3::z())
            + (k * l).sin() / k * Vector3::z());
    assert!(
        // 1.5 um left of the O(1/G^3) remainder (before, one robot at G = 1e18 Pa met 1 um)
        (tip - expect).norm() < 5e-6,
        "{:?} vs {:?} (G = {gs:?} GPa: {:?}, {:?}, {:?})",
        tip,
        expect,
        p1,
        p2,
        p3
    );
}

#[test]
fn rotating_all_tubes_rotates_the_backbone() {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut r = rng(3);
    for _ in 0..5 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        for phi in [0.3, -1.2, PI] {
            let mut q2 = q.clone();
            for t in &mut q2[3..6] {
                *t += phi;
            }
            let eq2 = solve_from(&robot, &s, &q2, eq.psi(), None).unwrap();
            let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), phi);
            assert!((eq2.tip.position - rot * eq.tip.position).norm() < 1e-10);
            assert!((eq2.tip.rotation - rot.matrix() * eq.tip.rotation).norm() < 1e-9);
            for i in 0..3 {
                assert!((eq2.psi[i] - eq.psi[i]).abs() < 1e-8);
            }
        }
    }
}

#[test]
fn zero_total_torsion_moment_at_solutions() {
    // with no external load the motor torques balance: sum G_i J_i psi_i = 0
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut r = rng(5);
    for _ in 0..20 {
        let q = random_q(&robot, &mut r);
        let eq = solve(&robot, &s, &q, None).unwrap();
        let total: f64 = robot
            .tubes()
            .iter()
            .zip(eq.psi())
            .map(|(t, p)| t.torsional_stiffness * p)
            .sum();
        let scale: f64 = robot
            .tubes()
            .iter()
            .zip(eq.psi())
            .map(|(t, p)| (t.torsional_stiffness * p).abs())
            .sum();
        assert!(
            total.abs() <= 1e-8 * (1.0 + scale) + 1e-12,
            "sum kt psi = {total}"
        );
    }
}
