//! Warm NMPC steps (feedback and preparation) and baseline steps do not allocate, except for
//! one small allocation per QP solve inside Clarabel 0.11 (its profiling timers insert their
//! sub-timers into a hash map that `solve()` clears first: `timers.rs`, `Timers::reset`); the
//! test pins that count exactly (by [`Mpc::qp_solves`], the preparation's predictions of the
//! real-time iteration included) so that any allocation of ours fails it. The RTI feedback
//! from the predicted active set makes no solve and no allocation at all.

use ctr_model::{ModelSettings, Robot, solve};
use ctr_mpc::{Controller, JacobianController, JacobianSettings, Mpc, MpcSettings, SolveMode};
use nalgebra::Vector3;

// counts per thread: the test harness's threads and the other tests allocate meanwhile
#[global_allocator]
static A: ctr_alloc_count::CountingAllocator = ctr_alloc_count::CountingAllocator;

/// Runs `steps` samples of a moving reference with the plant = the nominal model; counts the
/// allocations of samples after the first `warm` ones, minus one per interior-point solve
/// (`solves` of the controller, 0 for the baselines).
fn count<C: Controller>(c: &mut C, solves: impl Fn(&C) -> u64, warm: usize, steps: usize) -> isize {
    count_scaled(c, solves, warm, steps, 1.0)
}

/// [`count`] with the reference's motion scaled by `scale`.
fn count_scaled<C: Controller>(
    c: &mut C,
    solves: impl Fn(&C) -> u64,
    warm: usize,
    steps: usize,
    scale: f64,
) -> isize {
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    let mut q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
    let start = solve(&robot, &model, &q, None).unwrap();
    let x0 = start.tip.position;
    let mut eq = start;
    let h = c.horizon();
    let mut reference = vec![Vector3::zeros(); h + 1];
    let mut allocs = 0;
    for j in 0..warm + steps {
        for (k, r) in reference.iter_mut().enumerate() {
            let t = (j + k) as f64 * 0.15;
            *r = x0 + Vector3::new(1e-3 * t.sin(), 0.5e-3 * t, -0.3e-3 * t) * scale;
        }
        let s0 = solves(c);
        if j >= warm {
            ctr_alloc_count::start();
        }
        let step = c.step(&q, &eq.tip.position, &reference).unwrap();
        let in_step = ctr_alloc_count::so_far();
        let s1 = solves(c);
        c.prepare().unwrap();
        let in_both = ctr_alloc_count::stop();
        let s2 = solves(c);
        if j >= warm {
            assert_eq!(
                (in_both - in_step) as u64,
                s2 - s1,
                "the preparation step allocated (beyond its QP solves)"
            );
            allocs += in_step as isize - (s1 - s0) as isize;
        }
        eq = ctr_model::follow(&robot, &model, &eq, step.command(), None).unwrap();
        assert!(!step.status.is_hold(), "{:?}", step.status);
        q.copy_from_slice(step.command());
    }
    allocs
}

#[test]
fn warm_steps_do_not_allocate() {
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    for mode in [SolveMode::Rti, SolveMode::Converged] {
        let settings = MpcSettings {
            mode,
            max_iterations: 4,
            ..MpcSettings::default()
        };
        let mut mpc = Mpc::new(robot.clone(), model, settings).unwrap();
        assert_eq!(count(&mut mpc, Mpc::qp_solves, 3, 20), 0, "NMPC {mode:?}");
        if mode == SolveMode::Rti {
            assert!(
                mpc.predicted_feedbacks() >= 10,
                "the predicted feedback was not exercised: {}",
                mpc.predicted_feedbacks()
            );
        } else {
            // a reference 8 times as fast, where the rate limits bind and the SQP's
            // second-order correction (no allocation either) is exercised
            let before = mpc.second_order_corrections();
            assert_eq!(
                count_scaled(&mut mpc, Mpc::qp_solves, 3, 20, 8.0),
                0,
                "NMPC {mode:?}, fast"
            );
            assert!(
                mpc.second_order_corrections() > before,
                "the second-order correction was not exercised"
            );
        }
    }
    for s in [JacobianSettings::default(), JacobianSettings::dls()] {
        let mut c = JacobianController::new(robot.clone(), model, s).unwrap();
        assert_eq!(count(&mut c, |_| 0, 2, 20), 0, "baseline");
    }
    estimator_steps_do_not_allocate();
}

/// The estimator's sample (a warm equilibrium at the joints, the filter's prediction) and
/// measurement update do not allocate. (Called from the one test: the counter is global, and
/// tests run on parallel threads.)
fn estimator_steps_do_not_allocate() {
    let robot = Robot::khadem2020();
    let model = ModelSettings::default();
    let mut e =
        ctr_mpc::Estimator::new(robot.clone(), model, ctr_mpc::EstimatorSettings::default())
            .unwrap();
    let q_at = |k: usize| {
        let s = k as f64 * 0.01;
        [-0.33 + 0.1 * s, -0.25, -0.12, 0.3 + s, -0.2 - s, 0.1]
    };
    let tips: Vec<Vector3<f64>> = (0..40)
        .map(|k| solve(&robot, &model, &q_at(k), None).unwrap().tip.position)
        .collect();
    for k in 0..40usize {
        let t = k as f64 * 0.01;
        let m = ctr_mpc::Measurement {
            captured_s: (t - 0.02).max(0.0),
            position: tips[k.saturating_sub(2)] + Vector3::new(1e-4, 0.0, -2e-4),
            std_m: Some([1e-4; 3]),
        };
        if k >= 5 {
            ctr_alloc_count::start();
        }
        e.predict(t, &q_at(k)).unwrap();
        e.update(&m).unwrap();
        let _ = e.estimate();
        let n = ctr_alloc_count::stop();
        if k >= 5 {
            assert_eq!(n, 0, "sample {k}");
        }
    }
}

/// The reaching environment's steps (the Gymnasium environments' core): none allocates, with
/// noise, delay, parameter errors, drive lag and actions that the limits clip.
#[test]
fn reach_steps_do_not_allocate() {
    let cfg = ctr_mpc::ReachConfig {
        noise_std_m: 1e-4,
        delay_steps: 2,
        plant: ctr_mpc::PlantConfig {
            moduli_error: 0.1,
            drive_lag_s: 0.02,
            ..ctr_mpc::ReachConfig::default().plant
        },
        ..ctr_mpc::ReachConfig::default()
    };
    let mut env =
        ctr_mpc::ReachEnv::new(Robot::khadem2020(), ModelSettings::default(), cfg).unwrap();
    env.reset(3).unwrap();
    let mut allocs = 0;
    let mut clipped = 0;
    for k in 0..200 {
        let a = [1.5, 0.8, 1.0, (k as f64 * 0.3).sin(), -0.5, 0.2];
        ctr_alloc_count::start();
        let (_, s) = env.step(&a).unwrap();
        allocs += ctr_alloc_count::stop();
        clipped += usize::from(s.clipped);
    }
    assert_eq!(allocs, 0);
    assert!(clipped > 0);
}
