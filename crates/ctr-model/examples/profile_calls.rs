//! A fixed workload of model calls for instruction-count profiling (callgrind), on the same
//! seeded configurations as `benches/model.rs`: `ivp`, `derivs`, `warm`, `warm_jac` or `cold`,
//! followed by the number of calls; `dump` prints every result of each of them on the first
//! cases (to check that a change leaves the numbers as they were).
//!
//! Run: `cargo build --release -p ctr-model --example profile_calls` then
//! `valgrind --tool=callgrind target/release/examples/profile_calls cold 64`; add
//! `--toggle-collect=profile_calls::workload` to count the measured calls only (the setup's
//! cold solves excluded): the total divided by the number of calls is the cost of one call.
use ctr_model::{
    Equilibrium, IvpDerivatives, ModelSettings, Robot, ivp, ivp_derivatives, sample, solve,
    solve_from, tip_jacobian,
};
use rand::{Rng, SeedableRng};
use std::hint::black_box;

fn main() {
    let mut args = std::env::args().skip(1);
    let what = args.next().unwrap_or_else(|| "ivp".to_string());
    let count: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(64);
    let robot = Robot::khadem2020();
    let s = ModelSettings::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut cases = Vec::new();
    while cases.len() < 64 {
        let q = sample::random_valid_q(&robot, || rng.random::<f64>()).unwrap()[..6].to_vec();
        let mut q_near = q.clone();
        for (i, v) in q_near.iter_mut().enumerate() {
            let d = if i < 3 { 5e-4 } else { 0.02 };
            *v += d * (2.0 * rng.random::<f64>() - 1.0);
        }
        if robot.check_joints(&q_near).is_err() {
            continue;
        }
        // the setup is not part of the measured workload when `count` is 0
        let eq = solve(&robot, &s, &q, None).unwrap();
        cases.push((q, q_near, eq));
    }
    workload(&robot, &s, &what, count, &cases);
}

/// The measured calls (a separate function so that callgrind can count them alone).
#[inline(never)]
fn workload(
    robot: &Robot,
    s: &ModelSettings,
    what: &str,
    count: usize,
    cases: &[(Vec<f64>, Vec<f64>, Equilibrium)],
) {
    let mut d = IvpDerivatives::default();
    for k in 0..count {
        let (q, q_near, eq) = &cases[k % cases.len()];
        match what {
            "ivp" => {
                black_box(ivp(robot, s, q, eq.psi()).unwrap());
            }
            "derivs" => {
                ivp_derivatives(robot, s, q, eq.psi(), &mut d).unwrap();
                black_box(&d);
            }
            "warm" => {
                black_box(solve_from(robot, s, q_near, eq.psi(), None).unwrap());
            }
            "warm_jac" => {
                let e = solve_from(robot, s, q_near, eq.psi(), None).unwrap();
                black_box(tip_jacobian(robot, s, &e).unwrap());
            }
            "cold" => {
                black_box(solve(robot, s, q, None).unwrap());
            }
            "dump" => {
                let sol = ivp(robot, s, q, eq.psi()).unwrap();
                ivp_derivatives(robot, s, q, eq.psi(), &mut d).unwrap();
                let w = solve_from(robot, s, q_near, eq.psi(), None).unwrap();
                let j = tip_jacobian(robot, s, &w).unwrap();
                let c = solve(robot, s, q, None).unwrap();
                println!("case {k}");
                println!(
                    "ivp {:?} {:?} {:e}",
                    sol.position.as_slice(),
                    sol.residual(),
                    sol.energy
                );
                println!("dtip {:?}", d.dtip.as_slice());
                println!("dres {:?}", d.dresidual.as_slice());
                println!(
                    "warm {:?} {:?} {:?} {}",
                    w.psi(),
                    w.tip.position.as_slice(),
                    w.stability,
                    w.iterations
                );
                println!("jac {:?}", j.as_slice());
                println!(
                    "cold {:?} {:?} {:?} {:?} {}",
                    c.psi(),
                    c.tip.position.as_slice(),
                    c.stability,
                    c.start,
                    c.iterations
                );
            }
            other => panic!("unknown workload {other}"),
        }
    }
}
