//! Criterion benches of the model calls the control loop makes, on seeded valid configurations
//! of the Table I robot (one core, default accuracy).
#![allow(missing_docs)] // criterion_group! generates an undocumented function
use criterion::{Criterion, criterion_group, criterion_main};
use ctr_model::{
    Equilibrium, FollowCache, IvpDerivatives, ModelSettings, Robot, Wrench, follow, follow_cached,
    ivp, ivp_derivatives, sample, solve, solve_from, tip_jacobian,
};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

struct Case {
    q: Vec<f64>,
    /// the tip wrench (none for the load-free cases)
    wrench: Option<Wrench>,
    eq: Equilibrium,
    /// `eq`'s unknowns: base torsions, then the moment unknowns when loaded
    guess: Vec<f64>,
    /// a nearby configuration (one control step away: 0.5 mm, 0.02 rad)
    q_near: Vec<f64>,
}

/// Seeded valid configurations; with `max_force` > 0 each gets a tip force of uniform random
/// direction and a magnitude uniform in [0, max_force] (N).
fn cases(robot: &Robot, s: &ModelSettings, count: usize, max_force: f64) -> Vec<Case> {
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
        let wrench = (max_force > 0.0).then(|| {
            let dir = loop {
                let v = Vector3::from_fn(|_, _| 2.0 * rng.random::<f64>() - 1.0);
                if (0.1..=1.0).contains(&v.norm()) {
                    break v.normalize();
                }
            };
            Wrench::force(dir * (max_force * rng.random::<f64>()))
        });
        let eq = solve(robot, s, &q, wrench.as_ref()).unwrap();
        if !eq.status.is_solution() {
            continue;
        }
        let mut guess = eq.psi().to_vec();
        if eq.loaded() {
            guess.extend(eq.moment0);
        }
        out.push(Case {
            q,
            wrench,
            eq,
            guess,
            q_near,
        });
    }
    out
}

fn bench(c: &mut Criterion) {
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let free = cases(&robot, &s, 64, 0.0);
    let loaded = cases(&robot, &s, 64, 0.5);
    let mut k = 0;
    let mut next = |len: usize| {
        k = (k + 1) % len;
        k
    };
    c.bench_function("ivp_tip", |b| {
        b.iter(|| {
            let cs = &free[next(free.len())];
            black_box(ivp(&robot, &s, &cs.q, cs.eq.psi()).unwrap())
        })
    });
    let mut d = IvpDerivatives::default();
    c.bench_function("ivp_derivatives_3x9", |b| {
        b.iter(|| {
            let cs = &free[next(free.len())];
            ivp_derivatives(&robot, &s, &cs.q, cs.eq.psi(), &mut d).unwrap();
            black_box(&d);
        })
    });
    // a simulated robot's next sample: following the branch one control step, without and
    // with the Jacobian kept from the previous sample (`Plant`, `ReachEnv`)
    c.bench_function("follow_next_sample", |b| {
        b.iter(|| {
            let cs = &free[next(free.len())];
            black_box(follow(&robot, &s, &cs.eq, &cs.q_near, None).unwrap())
        })
    });
    let kept: Vec<(Equilibrium, FollowCache)> = free
        .iter()
        .map(|cs| {
            let mut cache = FollowCache::default();
            let e = follow_cached(&robot, &s, &cs.eq, &cs.q, None, &mut cache).unwrap();
            (e, cache)
        })
        .collect();
    c.bench_function("follow_cached_next_sample", |b| {
        b.iter(|| {
            let i = next(free.len());
            let (e, mut cache) = kept[i];
            black_box(follow_cached(&robot, &s, &e, &free[i].q_near, None, &mut cache).unwrap())
        })
    });
    // load-free, then with tip forces to 0.5 N (`_loaded`)
    for (name, set) in [("", &free), ("_loaded", &loaded)] {
        c.bench_function(&format!("bvp_warm_nearby{name}"), |b| {
            b.iter(|| {
                let cs = &set[next(set.len())];
                black_box(
                    solve_from(&robot, &s, &cs.q_near, &cs.guess, cs.wrench.as_ref()).unwrap(),
                )
            })
        });
        c.bench_function(&format!("bvp_warm_plus_tip_jacobian{name}"), |b| {
            b.iter(|| {
                let cs = &set[next(set.len())];
                let e = solve_from(&robot, &s, &cs.q_near, &cs.guess, cs.wrench.as_ref()).unwrap();
                black_box(tip_jacobian(&robot, &s, &e).unwrap())
            })
        });
        c.bench_function(&format!("bvp_cold{name}"), |b| {
            b.iter(|| {
                let cs = &set[next(set.len())];
                black_box(solve(&robot, &s, &cs.q, cs.wrench.as_ref()).unwrap())
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(60).measurement_time(std::time::Duration::from_secs(4)).warm_up_time(std::time::Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
