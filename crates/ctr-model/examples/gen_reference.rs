//! Writes `tests/data/khadem2020_reference.csv`: BVP solutions of the Table I robot computed by
//! an independent method (classical RK4 with a fixed 20 um step and no closed-form segments,
//! Newton with a central finite-difference Jacobian), for seeded valid configurations.
//!
//! Run: `cargo run --release -p ctr-model --example gen_reference > crates/ctr-model/tests/data/khadem2020_reference.csv`
use ctr_model::{Robot, ivp::ivp_reference_rk4, sample::random_valid_q};
use rand::{Rng, SeedableRng};

fn main() {
    let robot = Robot::khadem2020();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2020);
    let step = 2e-5;
    println!("beta1,beta2,beta3,theta1,theta2,theta3,psi1,psi2,psi3,x,y,z,e_max");
    let mut rows = 0;
    while rows < 20 {
        let q = random_valid_q(&robot, || rng.random::<f64>()).unwrap();
        let q = &q[..6];
        // start from the aligned-continuation solution of the fast model only as an initial
        // guess; the reference solution is then found by the independent integrator alone
        let guess = ctr_model::solve(&robot, &Default::default(), q, None).unwrap();
        let mut psi = guess.psi().to_vec();
        let mut ok = false;
        for _ in 0..10 {
            let e0 = ivp_reference_rk4(&robot, q, &psi, step).unwrap();
            let r: Vec<f64> = e0.residual().to_vec();
            if r.iter().all(|e| e.abs() < 1e-11) {
                ok = true;
                break;
            }
            let mut jac = nalgebra::Matrix3::zeros();
            for j in 0..3 {
                let h = 1e-6;
                let mut p = psi.clone();
                p[j] += h;
                let a = ivp_reference_rk4(&robot, q, &p, step).unwrap();
                p[j] -= 2.0 * h;
                let b = ivp_reference_rk4(&robot, q, &p, step).unwrap();
                for i in 0..3 {
                    jac[(i, j)] = (a.residual[i] - b.residual[i]) / (2.0 * h);
                }
            }
            let dz = jac
                .lu()
                .solve(&nalgebra::Vector3::new(-r[0], -r[1], -r[2]))
                .unwrap();
            for i in 0..3 {
                psi[i] += dz[i];
            }
        }
        if !ok {
            continue;
        }
        let sol = ivp_reference_rk4(&robot, q, &psi, step).unwrap();
        let emax = sol.residual().iter().fold(0.0f64, |a, e| a.max(e.abs()));
        let f: Vec<String> = q
            .iter()
            .chain(psi.iter())
            .map(|v| format!("{v:.15e}"))
            .collect();
        println!(
            "{},{:.15e},{:.15e},{:.15e},{emax:.3e}",
            f.join(","),
            sol.position.x,
            sol.position.y,
            sol.position.z
        );
        rows += 1;
    }
}
