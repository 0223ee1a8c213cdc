//! Runs the bench workload of `benches/mpc.rs` (a 5 mm circle at 2 mm/s on the Table I robot)
//! for a fixed number of samples and prints, per sample, the SQP iterations, the status and the
//! controller's time: a driver for `valgrind --tool=callgrind` and for iteration-count studies.
//!
//! `cargo run --release -p ctr-mpc --example profile_mpc -- [rti|converged] [K] [SAMPLES] [QP_TOLERANCE]`

use ctr_model::{ModelSettings, Robot, follow, solve};
use ctr_mpc::{Controller, Mpc, MpcSettings, SolveMode};
use nalgebra::Vector3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let mode = match args.get(1).map(String::as_str) {
        Some("rti") => SolveMode::Rti,
        _ => SolveMode::Converged,
    };
    let k: usize = args.get(2).map_or(Ok(5), |s| s.parse())?;
    let samples: usize = args.get(3).map_or(Ok(40), |s| s.parse())?;
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    let mut settings = MpcSettings {
        horizon: k,
        mode,
        deadline_s: 10.0,
        ..MpcSettings::default()
    };
    // A QP tolerance to study (4th argument), e.g. 1e-7.
    if let Some(t) = args.get(4) {
        settings.qp_tolerance = t.parse()?;
    }
    let mut c = Mpc::new(robot.clone(), model, settings)?;
    let mut q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
    let mut eq = solve(&robot, &model, &q, None)?;
    let x0 = eq.tip.position;
    let mut reference = vec![Vector3::zeros(); k + 1];
    let (mut total_it, mut total_t) = (0, 0.0);
    for j in 0..samples {
        for (i, r) in reference.iter_mut().enumerate() {
            let t = (j + i) as f64 * 0.15;
            let w = 0.4;
            *r = x0 + Vector3::new(5e-3 * ((w * t).cos() - 1.0), 5e-3 * (w * t).sin(), 0.0);
        }
        let step = c.step(&q, &eq.tip.position, &reference)?;
        c.prepare()?;
        let err = (eq.tip.position - reference[0]).norm();
        println!(
            "{j:4} it {:3} qp {:4} {:?} {:.3} ms err {:.2e} bc {:.1e}",
            step.iterations,
            step.qp_iterations,
            step.status,
            step.compute_time_s * 1e3,
            err,
            step.bc_residual
        );
        total_it += step.iterations;
        total_t += step.compute_time_s;
        eq = follow(&robot, &model, &eq, step.command(), None)?;
        q.copy_from_slice(step.command());
    }
    println!(
        "mean iterations {:.2}, mean time {:.3} ms",
        total_it as f64 / samples as f64,
        total_t / samples as f64 * 1e3
    );
    Ok(())
}
