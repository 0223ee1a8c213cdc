//! Warm NMPC steps (feedback and preparation) and baseline steps do not allocate, except for
//! one small allocation per QP solve inside Clarabel 0.11 (its profiling timers insert their
//! sub-timers into a hash map that `solve()` clears first: `timers.rs`, `Timers::reset`); the
//! test pins that count exactly so that any allocation of ours fails it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ctr_model::{ModelSettings, Robot, solve};
use ctr_mpc::{Controller, JacobianController, JacobianSettings, Mpc, MpcSettings, SolveMode};
use nalgebra::Vector3;

struct Counting;
thread_local! {
    // per thread: the test harness's threads and the other tests allocate meanwhile
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.with(|a| a.set(a.get() + 1));
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.with(|a| a.set(a.get() + 1));
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `steps` samples of a moving reference with the plant = the nominal model; counts the
/// allocations of samples after the first `warm` ones, minus one per QP solve (SQP iteration).
fn count(c: &mut dyn Controller, warm: usize, steps: usize) -> isize {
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
            *r = x0 + Vector3::new(1e-3 * t.sin(), 0.5e-3 * t, -0.3e-3 * t);
        }
        if j >= warm {
            ALLOCS.with(|a| a.set(0));
            COUNTING.with(|c| c.set(true));
        }
        let step = c.step(&q, &eq.tip.position, &reference).unwrap();
        let in_step = ALLOCS.with(|a| a.get());
        c.prepare().unwrap();
        COUNTING.with(|c| c.set(false));
        if j >= warm {
            assert_eq!(
                ALLOCS.with(|a| a.get()),
                in_step,
                "the preparation step allocated"
            );
            allocs += in_step as isize - step.iterations as isize;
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
        assert_eq!(count(&mut mpc, 3, 20), 0, "NMPC {mode:?}");
    }
    for s in [JacobianSettings::default(), JacobianSettings::dls()] {
        let mut c = JacobianController::new(robot.clone(), model, s).unwrap();
        assert_eq!(count(&mut c, 2, 20), 0, "baseline");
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
            ALLOCS.with(|a| a.set(0));
            COUNTING.with(|c| c.set(true));
        }
        e.predict(t, &q_at(k)).unwrap();
        e.update(&m).unwrap();
        let _ = e.estimate();
        COUNTING.with(|c| c.set(false));
        if k >= 5 {
            assert_eq!(ALLOCS.with(|a| a.get()), 0, "sample {k}");
        }
    }
}
