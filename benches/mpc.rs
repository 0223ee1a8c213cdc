//! Criterion benches of the controller step the control loop runs: the NMPC (real-time
//! iteration and converged, K = 5, 10, 20) and the baselines, on the Table I robot following a
//! moving reference. Each measured step is `step` (feedback) plus `prepare`; the plant's motion
//! between samples is not timed. The `_feedback` benches time the feedback alone (the
//! measurement-to-command path of the robot PC's loop, whose preparation runs while the
//! command waits for its SYNC), with and without the preparation's predicted active set. And the
//! tip estimator's work per sample.
#![allow(missing_docs)] // criterion_group! generates an undocumented function

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use ctr_model::{Equilibrium, ModelSettings, Robot, follow, solve};
use ctr_mpc::{
    Controller, Estimator, EstimatorSettings, JacobianController, JacobianSettings, Measurement,
    Mpc, MpcSettings, SolveMode,
};
use nalgebra::Vector3;

struct Loop {
    robot: Robot,
    model: ModelSettings,
    eq: Equilibrium,
    q: [f64; 6],
    x0: Vector3<f64>,
    j: usize,
    reference: Vec<Vector3<f64>>,
    /// Time the feedback (`step`) only, not `prepare`.
    feedback_only: bool,
}

impl Loop {
    fn new(h: usize) -> Loop {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let eq = solve(&robot, &model, &q, None).unwrap();
        Loop {
            x0: eq.tip.position,
            robot,
            model,
            eq,
            q,
            j: 0,
            reference: vec![Vector3::zeros(); h + 1],
            feedback_only: false,
        }
    }

    /// One sample (returns the time taken), the tip going through `estimator` when given (timed with the step: its
    /// prediction and update, and the equilibrium it offers the controller).
    fn sample_with(
        &mut self,
        c: &mut dyn Controller,
        estimator: Option<&mut Estimator>,
    ) -> Duration {
        for (k, r) in self.reference.iter_mut().enumerate() {
            let t = (self.j + k) as f64 * 0.15;
            // a 5 mm circle at 2 mm/s
            let w = 0.4;
            *r = self.x0 + Vector3::new(5e-3 * ((w * t).cos() - 1.0), 5e-3 * (w * t).sin(), 0.0);
        }
        let t0 = Instant::now();
        let mut x = self.eq.tip.position;
        if let Some(e) = estimator {
            let t = self.j as f64 * 0.15;
            e.predict(t, &self.q).unwrap();
            e.update(&Measurement {
                captured_s: t,
                position: x,
                std_m: Some([1e-4; 3]),
            })
            .unwrap();
            x = e.estimate().unwrap();
            if let Some(eq) = e.equilibrium() {
                c.offer_equilibrium(eq);
            }
        }
        let step = c.step(&self.q, &x, &self.reference).unwrap();
        let feedback = t0.elapsed();
        c.prepare().unwrap();
        let dt = if self.feedback_only {
            feedback
        } else {
            t0.elapsed()
        };
        self.eq = follow(&self.robot, &self.model, &self.eq, step.command(), None).unwrap();
        self.q.copy_from_slice(step.command());
        self.j += 1;
        dt
    }
}

fn bench_controller(cr: &mut Criterion, name: &str, c: Box<dyn Controller>) {
    bench_loop(cr, name, c, false, false);
}

/// The controller's step with the estimator in front of it (what the simulator and the robot
/// PC's loop run): the difference to the step alone is what the estimator adds.
fn bench_loop(
    cr: &mut Criterion,
    name: &str,
    mut c: Box<dyn Controller>,
    with_estimator: bool,
    feedback_only: bool,
) {
    let new_estimator = || {
        Estimator::new(
            Robot::khadem2020(),
            ModelSettings::default(),
            EstimatorSettings::default(),
        )
        .unwrap()
    };
    let mut est = new_estimator();
    let mut l = Loop::new(c.horizon());
    l.feedback_only = feedback_only;
    for _ in 0..5 {
        l.sample_with(c.as_mut(), with_estimator.then_some(&mut est));
    }
    cr.bench_function(name, |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                if l.j > 400 {
                    // restart the circle from the start (warm controller, new plant)
                    let fresh = Loop::new(c.horizon());
                    l = fresh;
                    l.feedback_only = feedback_only;
                    c.reset();
                    est = new_estimator();
                    l.sample_with(c.as_mut(), with_estimator.then_some(&mut est));
                }
                total += l.sample_with(c.as_mut(), with_estimator.then_some(&mut est));
            }
            total
        })
    });
}

fn mpc(k: usize, mode: SolveMode) -> Box<dyn Controller> {
    mpc_with(k, mode, true)
}

fn mpc_with(k: usize, mode: SolveMode, predicted_feedback: bool) -> Box<dyn Controller> {
    let settings = MpcSettings {
        horizon: k,
        mode,
        deadline_s: 10.0,
        predicted_feedback,
        ..MpcSettings::default()
    };
    Box::new(Mpc::new(Robot::khadem2020(), ModelSettings::default(), settings).unwrap())
}

fn benches(c: &mut Criterion) {
    bench_controller(c, "mpc_k5_rti", mpc(5, SolveMode::Rti));
    bench_loop(
        c,
        "mpc_k5_rti_with_estimator",
        mpc(5, SolveMode::Rti),
        true,
        false,
    );
    bench_loop(
        c,
        "mpc_k5_rti_feedback",
        mpc(5, SolveMode::Rti),
        false,
        true,
    );
    bench_loop(
        c,
        "mpc_k5_rti_feedback_interior_point",
        mpc_with(5, SolveMode::Rti, false),
        false,
        true,
    );
    bench_loop(
        c,
        "mpc_k5_rti_interior_point",
        mpc_with(5, SolveMode::Rti, false),
        false,
        false,
    );
    bench_controller(c, "mpc_k5_converged", mpc(5, SolveMode::Converged));
    // the stability-margin variant (sim's mpc-stable, the default margin) on the same workload
    let stable = MpcSettings {
        horizon: 5,
        mode: SolveMode::Converged,
        deadline_s: 10.0,
        stability_margin: ctr_mpc::DEFAULT_STABILITY_MARGIN,
        ..MpcSettings::default()
    };
    bench_controller(
        c,
        "mpc_k5_stable_converged",
        Box::new(Mpc::new(Robot::khadem2020(), ModelSettings::default(), stable).unwrap()),
    );
    bench_controller(c, "mpc_k10_converged", mpc(10, SolveMode::Converged));
    bench_controller(c, "mpc_k20_converged", mpc(20, SolveMode::Converged));
    let model = ModelSettings::default();
    bench_controller(
        c,
        "jacobian_step",
        Box::new(
            JacobianController::new(Robot::khadem2020(), model, JacobianSettings::default())
                .unwrap(),
        ),
    );
}

/// The estimator's work per sample: a warm equilibrium at the new joints and the filter's
/// prediction, then one delayed measurement's update, along a smooth joint path (the circle's
/// joint speeds).
fn bench_estimator(cr: &mut Criterion) {
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    let q_at = |k: usize| {
        let s = (k % 400) as f64 * 0.15;
        [
            -0.33 + 0.002 * (0.4 * s).sin(),
            -0.25,
            -0.12,
            0.3 + 0.1 * (0.4 * s).sin(),
            -0.2 + 0.1 * (0.4 * s).cos(),
            0.1,
        ]
    };
    let tips: Vec<Vector3<f64>> = (0..400)
        .map(|k| solve(&robot, &model, &q_at(k), None).unwrap().tip.position)
        .collect();
    let mut e = Estimator::new(robot, model, EstimatorSettings::default()).unwrap();
    let mut k = 0usize;
    cr.bench_function("estimator_sample", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let t = k as f64 * 0.15;
                let m = Measurement {
                    captured_s: t - 0.15,
                    position: tips[k.saturating_sub(1) % 400] + Vector3::new(1e-4, -1e-4, 0.0),
                    std_m: Some([1e-4; 3]),
                };
                let t0 = Instant::now();
                e.predict(t, &q_at(k)).unwrap();
                e.update(&m).unwrap();
                std::hint::black_box(e.estimate());
                total += t0.elapsed();
                k += 1;
            }
            total
        })
    });
}

criterion_group! {
    name = group;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(8));
    targets = benches, bench_estimator
}
criterion_main!(group);
