//! Criterion benches of the model calls the control loop makes, on seeded valid configurations
//! of the Table I robot (one core, default accuracy).
#![allow(missing_docs)] // criterion_group! generates an undocumented function
use criterion::{Criterion, criterion_group, criterion_main};
use ctr_model::{
    Equilibrium, IvpDerivatives, ModelSettings, Robot, ivp, ivp_derivatives, sample, solve,
    solve_from, tip_jacobian,
};
use rand::{Rng, SeedableRng};
use std::hint::black_box;

struct Case {
    q: Vec<f64>,
    eq: Equilibrium,
    /// a nearby configuration (one control step away: 0.5 mm, 0.02 rad)
    q_near: Vec<f64>,
}

fn cases(robot: &Robot, s: &ModelSettings, count: usize) -> Vec<Case> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut out = Vec::new();
    while out.len() < count {
        let q = sample::random_valid_q(robot, || rng.random::<f64>()).unwrap()[..6].to_vec();
        let mut q_near = q.clone();
        for (i, v) in q_near.iter_mut().enumerate() {
            let d = if i < 3 { 5e-4 } else { 0.02 };
            *v += d * (2.0 * rng.random::<f64>() - 1.0);
        }
        if robot.check_joints(&q_near).is_err() {
            continue;
        }
        let eq = solve(robot, s, &q, None).unwrap();
        out.push(Case { q, eq, q_near });
    }
    out
}

fn bench(c: &mut Criterion) {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let cs = cases(&robot, &s, 64);
    let mut k = 0;
    let mut next = || {
        k = (k + 1) % cs.len();
        &cs[k]
    };
    c.bench_function("ivp_tip", |b| {
        b.iter(|| {
            let cs = next();
            black_box(ivp(&robot, &s, &cs.q, cs.eq.psi()).unwrap())
        })
    });
    let mut d = IvpDerivatives::default();
    c.bench_function("ivp_derivatives_3x9", |b| {
        b.iter(|| {
            let cs = next();
            ivp_derivatives(&robot, &s, &cs.q, cs.eq.psi(), &mut d).unwrap();
            black_box(&d);
        })
    });
    c.bench_function("bvp_warm_nearby", |b| {
        b.iter(|| {
            let cs = next();
            black_box(solve_from(&robot, &s, &cs.q_near, cs.eq.psi(), None).unwrap())
        })
    });
    c.bench_function("bvp_warm_plus_tip_jacobian", |b| {
        b.iter(|| {
            let cs = next();
            let e = solve_from(&robot, &s, &cs.q_near, cs.eq.psi(), None).unwrap();
            black_box(tip_jacobian(&robot, &s, &e).unwrap())
        })
    });
    c.bench_function("bvp_cold", |b| {
        b.iter(|| {
            let cs = next();
            black_box(solve(&robot, &s, &cs.q, None).unwrap())
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(60).measurement_time(std::time::Duration::from_secs(4)).warm_up_time(std::time::Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
