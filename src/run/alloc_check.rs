//! The steady-state loop does not allocate: a counting global allocator (this test binary
//! only) counts the allocations of the controller thread within each warm sample and of the
//! I/O thread within each warm SYNC cycle, during a software-in-the-loop run of the shipped
//! `config/sim-pc.toml` (10 ms real-time-iteration NMPC, 1 ms SYNC, in-process simulated
//! drives and tracker), with either trigger. Clarabel 0.11 allocates exactly one profiling-timer entry per QP solve (its
//! `Timers::reset`), as ctr-mpc's own no_alloc test documents: the controller thread's count is
//! reduced by one per interior-point solve of the sample (`Controller::qp_solves`: the
//! feedback's, and the preparation's prediction of the next feedback's QP, which the feedback
//! then does not solve while its active set holds), and must then be zero. The measurement-
//! triggered run has the live view and the MCAP log on (`--viz 127.0.0.1:0 --mcap FILE`): their
//! queue is fed from the logger thread, and neither loop thread may allocate for them.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};

// counts per thread: the controller and I/O threads opt in for their warm samples and cycles
#[global_allocator]
static GLOBAL: ctr_alloc_count::CountingAllocator = ctr_alloc_count::CountingAllocator;

static CTRL_EXCESS: AtomicI64 = AtomicI64::new(0);
static CTRL_SAMPLES: AtomicU64 = AtomicU64::new(0);
static IO_ALLOCS: AtomicI64 = AtomicI64::new(0);
static IO_CYCLES: AtomicU64 = AtomicU64::new(0);

fn ctrl_probe(_k: u64, iterations: Option<usize>) {
    match iterations {
        None => ctr_alloc_count::start(),
        Some(solves) => {
            let n = ctr_alloc_count::stop() as i64;
            CTRL_EXCESS.fetch_add(n - solves as i64, Ordering::Relaxed);
            CTRL_SAMPLES.fetch_add(1, Ordering::Relaxed);
        }
    }
}

fn io_probe(_c: u64, start: bool) {
    if start {
        ctr_alloc_count::start();
    } else {
        IO_ALLOCS.fetch_add(ctr_alloc_count::stop() as i64, Ordering::Relaxed);
        IO_CYCLES.fetch_add(1, Ordering::Relaxed);
    }
}

/// One 3 s SIL run of `config/sim-pc.toml` with `trigger` (and the live view and MCAP log
/// when `viz`), its counters reset first.
fn counted_run(trigger: super::config::Trigger, viz: bool) {
    for a in [&CTRL_EXCESS, &IO_ALLOCS] {
        a.store(0, Ordering::Relaxed);
    }
    for a in [&CTRL_SAMPLES, &IO_CYCLES] {
        a.store(0, Ordering::Relaxed);
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let log = std::env::temp_dir().join(format!("ctr-alloc-{}.csv", std::process::id()));
    let ov = super::config::Overrides {
        sil: true,
        duration_s: Some(3.0),
        log_csv: Some(log),
        trigger: Some(trigger),
        ..Default::default()
    };
    let cfg = super::config::RunConfig::load(&root.join("config/sim-pc.toml"), &ov).unwrap();
    let flags = super::Flags {
        sigint: Arc::new(AtomicBool::new(false)),
        sigterm: Arc::new(AtomicBool::new(false)),
        stop_now: Arc::new(AtomicBool::new(false)),
        rt_fifo: false,
    };
    let mcap = std::env::temp_dir().join(format!("ctr-alloc-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&mcap);
    let viz_args = crate::viz::VizArgs {
        viz: viz.then(|| "127.0.0.1:0".to_owned()),
        mcap: viz.then(|| mcap.clone()),
        viz_backbone_hz: 30.0,
    };
    let mut startup_end = None;
    let code = super::run_with_probe(
        &cfg,
        true,
        false,
        None,
        &viz_args,
        &flags,
        (ctrl_probe, io_probe),
        &mut startup_end,
    )
    .unwrap();
    assert_eq!(code, super::EXIT_COMPLETED, "{trigger:?}");
    let samples = CTRL_SAMPLES.load(Ordering::Relaxed);
    let cycles = IO_CYCLES.load(Ordering::Relaxed);
    assert!(
        samples > 200 && cycles > 1500,
        "{trigger:?}: samples {samples}, cycles {cycles}"
    );
    assert_eq!(
        CTRL_EXCESS.load(Ordering::Relaxed),
        0,
        "{trigger:?}: controller thread allocations beyond one per QP solve over {samples} samples"
    );
    assert_eq!(
        IO_ALLOCS.load(Ordering::Relaxed),
        0,
        "{trigger:?}: I/O thread allocations over {cycles} cycles"
    );
    if viz {
        // the log was written (its contents: tests/cli_viz.rs)
        let len = std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0);
        assert!(len > 10_000, "MCAP log of {len} bytes");
        let _ = std::fs::remove_file(&mcap);
    }
}

#[test]
fn steady_state_loop_does_not_allocate() {
    // the measurement trigger (the default) and the fixed grid, one after the other (the
    // counters are global)
    counted_run(super::config::Trigger::Measurement, true);
    counted_run(super::config::Trigger::Period, false);
}
