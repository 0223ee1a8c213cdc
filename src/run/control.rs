//! The controller thread. A sample runs the controller's feedback step on the joints of a SYNC
//! and the newest tip sample, the safety check, posts the command, and then runs the
//! preparation step for the next sample. What starts a sample ([`Trigger`]):
//!
//! - `measurement` (the default): a validated tip sample arriving (this thread sleeps on the
//!   receiver's slot), or one sample period `Ts` without one; the joints are those of the last
//!   SYNC, and the command goes out with the next SYNC.
//! - `period`: sample `k` starts at the SYNC of cycle `k * syncs_per_sample`, when the I/O
//!   thread has taken the measurement (joint feedback sampled by the drives at that SYNC, the
//!   newest tip sample); the command is due for the next SYNC (or later for converged NMPC),
//!   and the preparation waits until it is out.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ctr_model::MAX_JOINTS;
use ctr_mpc::{Controller, StepStatus};
use nalgebra::Vector3;

use ctr_hw::udp::TipSlot;

use super::config::{FaultKind, JointMap, RunConfig, Trigger};
use super::io::{Command, Exchange, IoEnd, MAX_AXES};
use super::log::{Event, LogMsg, Row, RunStatus};
use super::safety::Safety;
use super::sil::Truth;

/// Samples after which the loop counts as warm (for the allocation probe).
pub const STEADY: u64 = 20;

/// How the controller thread ended.
#[derive(Debug, Clone, PartialEq)]
pub enum LoopEnd {
    /// Every sample ran.
    Completed,
    /// SIGINT or SIGTERM.
    Interrupted(&'static str),
    /// The drives stopped (fault, EMCY, heartbeat, boot-up, feedback loss).
    DriveStop(String),
    /// No valid tip sample for longer than the tracker-lost time.
    TrackerLost {
        /// Age of the newest sample (ms).
        age_ms: f64,
    },
    /// The reference is not finite.
    BadReference {
        /// Time (s).
        t_s: f64,
    },
    /// Too many consecutive failed steps or refused commands.
    ControllerFailed(String),
    /// The I/O thread ended on its own.
    Io(IoEnd),
    /// The controller thread panicked (caught by [`run_loop_guarded`]).
    ControllerPanicked(String),
}

/// Counters of the run.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Samples run.
    pub samples: u64,
    /// Samples started by the arrival of a tip sample (measurement trigger).
    pub triggered: u64,
    /// Missed deadlines: on the grid a command posted after its SYNC deadline; with the
    /// measurement trigger a feedback step longer than one sample period.
    pub misses: u64,
    /// Samples held because the tracker was stale.
    pub tracker_holds: u64,
    /// Failed controller steps (hold status or error).
    pub failed_steps: u64,
    /// Commands refused by the safety layer.
    pub refused: u64,
    /// The tip estimator's counters.
    pub estimator: ctr_mpc::EstimatorStats,
}

/// What the controller thread needs.
pub struct LoopCtx<'a> {
    /// Configuration.
    pub cfg: &'a RunConfig,
    /// Controller.
    pub ctrl: &'a mut dyn Controller,
    /// Safety check.
    pub safety: &'a Safety,
    /// Exchange with the I/O thread.
    pub ex: &'a Exchange,
    /// The tip receiver's newest-sample slot (the measurement trigger sleeps on it).
    pub slot: &'a TipSlot,
    /// Log channel.
    pub log: &'a SyncSender<LogMsg>,
    /// Signal flags (SIGINT, SIGTERM).
    pub sigint: &'a AtomicBool,
    /// SIGTERM.
    pub sigterm: &'a AtomicBool,
    /// Receiver clock origin (tip sample times are measured from it).
    pub rx_origin: Instant,
    /// SIL truth.
    pub truth: Option<Arc<Mutex<Truth>>>,
    /// Allocation probe (tests): called with `None` at the start of every steady-state sample
    /// and with the interior-point QP solves of the sample at its end (its step's and its
    /// preparation's, [`Controller::qp_solves`]: Clarabel allocates one timer entry per solve).
    pub probe: fn(u64, Option<usize>),
}

fn to_joints(map: &JointMap, axis_pos: &[f64; MAX_AXES], q: &mut [f64; MAX_JOINTS]) {
    for j in 0..map.n_joints {
        q[j] = map.joint(j, axis_pos[map.axis[j]]);
    }
}

/// [`run_loop`], with a panic of the loop (a bug) turned into [`LoopEnd::ControllerPanicked`] so
/// that the run still quick-stops and disables the drives.
pub fn run_loop_guarded(c: LoopCtx<'_>, stats: &mut LoopStats) -> LoopEnd {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_loop(c, stats))).unwrap_or_else(
        |p| {
            let why = p
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".to_owned());
            LoopEnd::ControllerPanicked(why)
        },
    )
}

/// Runs the samples. Allocates only before the first sample (and Clarabel's one timer entry
/// per QP solve); the steady state does not.
pub fn run_loop(c: LoopCtx<'_>, stats: &mut LoopStats) -> LoopEnd {
    let cfg = c.cfg;
    let map = &cfg.map;
    let nj = map.n_joints;
    let ts = cfg.ts;
    let n = u64::from(cfg.syncs_per_sample);
    let d = u64::from(cfg.command_syncs);
    let sync = Duration::from_millis(u64::from(cfg.hardware.sync_period_ms));
    let measurement = cfg.file.trigger == Trigger::Measurement;
    let guard = super::io::guard(measurement);
    let ts_dur = Duration::from_secs_f64(ts);
    let end_t = cfg.n_samples as f64 * ts;
    let s = &cfg.file.safety;
    let nan_at = cfg
        .file
        .sil
        .faults
        .iter()
        .filter(|f| f.kind == FaultKind::NanReference)
        .map(|f| f.at_s)
        .fold(f64::INFINITY, f64::min);
    let panic_at = cfg
        .fault_at(FaultKind::ControllerPanic)
        .map_or(f64::INFINITY, |d| d.as_secs_f64());
    let h = c.ctrl.horizon();
    let mut reference = vec![Vector3::zeros(); h + 1];
    let mut q_meas = [0.0; MAX_JOINTS];
    let mut q_cmd = [0.0; MAX_JOINTS];
    // The tip-state estimator (ctr-mpc): every sample's joints, each new datagram compared with
    // the model at its capture time, filtered and gated; the controller gets the tip of now.
    // Its clock: seconds since the receiver's origin.
    let mut estimator = match ctr_mpc::Estimator::new(
        cfg.scenario.robot.clone(),
        cfg.scenario.model,
        cfg.scenario.config.estimator.clone(),
    ) {
        Ok(e) => e,
        Err(e) => return LoopEnd::ControllerFailed(format!("estimator settings: {e}")),
    };
    let clock = |at: Instant| at.saturating_duration_since(c.rx_origin).as_secs_f64();
    let mut consecutive = 0u32;
    // the controller's QP solves at the start of a steady sample (the allocation probe)
    let mut solves_at_start = 0u64;
    let mut was_stale = false;
    let mut prepare_ms = 0.0;
    let mut last_seq: Option<u32> = None;
    let wait = Duration::from_secs_f64(ts * 4.0 + 1.0);
    let start = Instant::now();
    let mut last_snaps = c
        .truth
        .as_ref()
        .map_or(0, |t| t.lock().unwrap_or_else(|p| p.into_inner()).snaps);
    // measurement trigger: the I/O thread's first snapshot, then samples on arrivals
    let mut seen = c.slot.published();
    let mut last_start: Option<Instant> = None;
    // the joints of a sample are at most this old (else it waits for the next cycle)
    let fresh_joints = sync * 3;
    let mut last_cycle: Option<u64> = None;
    if measurement {
        let (_, end) = c.ex.wait_cycle(0, wait);
        if let Some(e) = end {
            return LoopEnd::Io(e);
        }
        if !c.ex.started() {
            return LoopEnd::ControllerFailed(format!(
                "the I/O thread published no joint feedback within {:.1} s",
                wait.as_secs_f64()
            ));
        }
    }
    for k in 0.. {
        let (snap, io_end, triggered, slot_tip) = if measurement {
            let due = last_start.map_or_else(Instant::now, |t| t + ts_dur);
            c.slot.wait_newer(seen, due);
            // the count and the sample together: a datagram arriving after this read wakes
            // the next sample, one before it is this sample's
            let (count, tip) = c.slot.newest();
            let triggered = count > seen;
            seen = count;
            let (mut snap, mut end) = c.ex.latest();
            if end.is_none() && snap.sync_at.elapsed() > fresh_joints {
                // the I/O thread is behind: the joints of its next cycle, not old ones
                (snap, end) = c.ex.wait_cycle(snap.cycle + 1, wait);
            }
            (snap, end, triggered, tip)
        } else {
            if k >= cfg.n_samples as u64 {
                break;
            }
            let (snap, end) = c.ex.wait_cycle(k * n, wait);
            (snap, end, false, None)
        };
        let feedback_start = Instant::now();
        last_start = Some(feedback_start);
        // the sample's time on the reference: its start (measurement) or its grid point
        let t = if measurement {
            feedback_start
                .saturating_duration_since(start)
                .as_secs_f64()
        } else {
            k as f64 * ts
        };
        if c.sigint.load(Ordering::Relaxed) {
            return LoopEnd::Interrupted("SIGINT");
        }
        if c.sigterm.load(Ordering::Relaxed) {
            return LoopEnd::Interrupted("SIGTERM");
        }
        if let Some(e) = io_end {
            return LoopEnd::Io(e);
        }
        if let Some(e) = snap.stop {
            return LoopEnd::DriveStop(format!("axis {} (node {}): {}", e.axis, e.node, e.cause));
        }
        // (after the checks: a stop in the last sample is a stop, not the end of the run)
        if measurement && t >= end_t {
            break;
        }
        if k >= STEADY {
            solves_at_start = c.ctrl.qp_solves();
            (c.probe)(k, None);
        }
        stats.samples = k + 1;
        stats.triggered += u64::from(triggered);
        if t >= panic_at {
            panic!("SIL fault controller-panic: the controller thread panics (injected)");
        }
        to_joints(map, &snap.axis_pos, &mut q_meas);
        // (joints are finite: the I/O thread checked them; each cycle's once: two samples on
        // one cycle's joints would add the same instant to the estimator's history twice)
        if last_cycle != Some(snap.cycle) {
            last_cycle = Some(snap.cycle);
            let _ = estimator.predict(clock(snap.sync_at), &q_meas[..nj]);
        }
        // The tip: its age at the sample's SYNC (receive age plus the estimated latency).
        // The measurement trigger reads the slot itself (the datagram that woke it); the
        // sample grid the I/O thread's copy at the SYNC.
        let (tip_now, at) = if measurement {
            (slot_tip, feedback_start)
        } else {
            (snap.tip, snap.sync_at)
        };
        let (x_meas, age_ms, arrival, captured) = match tip_now {
            Some(tip) => {
                let rx_at = c.rx_origin + tip.received;
                // The latency figure counts each datagram once: at the first sample that uses it.
                let new = last_seq != Some(tip.sequence);
                last_seq = Some(tip.sequence);
                let age = at.saturating_duration_since(rx_at) + tip.latency;
                (
                    Vector3::from(tip.position_m),
                    age.as_secs_f64() * 1e3,
                    new.then_some(rx_at),
                    at.checked_sub(age),
                )
            }
            None => (Vector3::repeat(f64::NAN), f64::INFINITY, None, None),
        };
        if age_ms > s.tracker_lost_ms {
            return LoopEnd::TrackerLost { age_ms };
        }
        let stale = age_ms > s.tracker_stale_ms;
        for (i, r) in reference.iter_mut().enumerate() {
            let tt = t + i as f64 * ts;
            *r = if tt >= nan_at {
                Vector3::repeat(f64::NAN)
            } else {
                cfg.desired(tt)
            };
        }
        if reference.iter().any(|r| r.iter().any(|v| !v.is_finite())) {
            return LoopEnd::BadReference { t_s: t };
        }
        let t_step = Instant::now();
        let mut x_est = x_meas;
        let mut status: RunStatus;
        let (mut iterations, mut bc, mut kkt) = (0, f64::NAN, f64::NAN);
        let mut failed = false;
        let mut event = None;
        if stale {
            stats.tracker_holds += 1;
            if !was_stale {
                let _ = c.log.try_send(LogMsg::Event {
                    sample: k,
                    event: Event::TrackerStale { age_ms },
                });
            }
            was_stale = true;
            q_cmd[..nj].copy_from_slice(&q_meas[..nj]);
            status = RunStatus::HoldTracker;
        } else {
            if was_stale {
                // The plan is outdated after a hold: start over from the measurement.
                c.ctrl.reset();
                was_stale = false;
                let _ = c.log.try_send(LogMsg::Event {
                    sample: k,
                    event: Event::TrackerBack,
                });
            }
            // a new datagram into the estimator (each once), then the tip of now
            if let (Some(at), Some(tip)) = (captured, tip_now.as_ref())
                && arrival.is_some()
            {
                let std_m = tip.covariance_m2.map(|c| {
                    // upper triangle xx, xy, xz, yy, yz, zz
                    [c[0], c[3], c[5]].map(|v| f64::from(v).max(0.0).sqrt())
                });
                // (the receiver validated the datagram: finite values)
                let _ = estimator.update(&ctr_mpc::Measurement {
                    captured_s: clock(at),
                    position: x_meas,
                    std_m,
                });
                stats.estimator = estimator.stats();
            }
            x_est = estimator.estimate().unwrap_or(x_meas);
            if let Some(eq) = estimator.equilibrium() {
                c.ctrl.offer_equilibrium(eq);
            }
            let x_now = x_est;
            match c.ctrl.step(&q_meas[..nj], &x_now, &reference) {
                Ok(step) => {
                    status = RunStatus::Step(step.status);
                    iterations = step.iterations;
                    bc = step.bc_residual;
                    kkt = step.kkt_residual;
                    q_cmd[..nj].copy_from_slice(step.command());
                    if let StepStatus::Hold(r) = step.status {
                        failed = true;
                        event = Some(Event::StepHold(r));
                    }
                }
                Err(_) => {
                    status = RunStatus::Error;
                    failed = true;
                    event = Some(Event::StepError);
                    q_cmd[..nj].copy_from_slice(&q_meas[..nj]);
                }
            }
        }
        let solve_ms = t_step.elapsed().as_secs_f64() * 1e3;
        let mut refused = false;
        if let Err(r) = c.safety.check(&q_meas[..nj], &q_cmd[..nj]) {
            let _ = c.log.try_send(LogMsg::Event {
                sample: k,
                event: Event::Refused(r),
            });
            refused = true;
            stats.refused += 1;
            q_cmd[..nj].copy_from_slice(&q_meas[..nj]);
            status = RunStatus::Refused;
        }
        if failed {
            stats.failed_steps += 1;
        }
        if let Some(event) = event {
            let _ = c.log.try_send(LogMsg::Event { sample: k, event });
        }
        if failed || refused {
            consecutive += 1;
        } else {
            consecutive = 0;
        }
        let mut axis_target = [0.0; MAX_AXES];
        for j in 0..nj {
            axis_target[map.axis[j]] = map.axis_pos(j, q_cmd[j]);
        }
        // Deadline: posted before the SYNC it is due for (minus the I/O thread's guard). The
        // measurement trigger's command goes out with the next SYNC whenever it comes; its
        // deadline is the next sample's at the latest, one sample period after the start.
        let posted = Instant::now();
        let deadline = if measurement {
            feedback_start + ts_dur
        } else {
            snap.sync_at + sync * (d as u32) - guard
        };
        c.ex.post(Command {
            sample: k,
            axis_target,
            // (a datagram from the start-up checks, before the loop, is not a latency figure)
            tip_arrival: arrival.filter(|a| !stale && *a >= start),
            feedback_start,
            posted,
        });
        let slack_s = if posted <= deadline {
            (deadline - posted).as_secs_f64()
        } else {
            -(posted - deadline).as_secs_f64()
        };
        if slack_s < 0.0 {
            stats.misses += 1;
            let _ = c.log.try_send(LogMsg::Miss { sample: k, slack_s });
        }
        let (x_true, stability, snapped) = match &c.truth {
            Some(tr) => {
                let g = *tr.lock().unwrap_or_else(|p| p.into_inner());
                let snapped = g.snaps > last_snaps;
                last_snaps = g.snaps;
                (g.tip, g.stability, snapped)
            }
            None => ([f64::NAN; 3], f64::NAN, false),
        };
        let mut predicted = [[f64::NAN; 3]; super::log::MAX_PREDICTED];
        let n_predicted = if stale {
            0
        } else {
            c.ctrl.predicted_tips(&mut predicted)
        };
        let _ = c.log.try_send(LogMsg::Row(Row {
            k,
            t_s: t,
            wall_s: start.elapsed().as_secs_f64(),
            x_meas: if stale { [f64::NAN; 3] } else { x_meas.into() },
            x_des: reference[0].into(),
            x_true,
            tip_age_ms: age_ms,
            x_est: if stale { [f64::NAN; 3] } else { x_est.into() },
            disturbance: estimator.disturbance().into(),
            disturbance_std: estimator.disturbance_std(),
            n_joints: nj,
            q_meas,
            q_cmd,
            solve_ms,
            prepare_ms,
            status,
            iterations,
            bc_residual: bc,
            kkt_residual: kkt,
            slack_ms: slack_s * 1e3,
            refused,
            snapped,
            stability,
            predicted,
            n_predicted,
        }));
        if consecutive >= s.max_consecutive_holds {
            return LoopEnd::ControllerFailed(format!(
                "{consecutive} consecutive samples without a usable command (last status {status})"
            ));
        }
        // Commands out (on the grid), then the preparation step for the next sample.
        if !measurement {
            c.ex.wait_applied(k, wait);
        }
        let tp = Instant::now();
        if !stale && c.ctrl.prepare().is_err() {
            consecutive += 1;
        }
        prepare_ms = tp.elapsed().as_secs_f64() * 1e3;
        if k >= STEADY {
            (c.probe)(k, Some((c.ctrl.qp_solves() - solves_at_start) as usize));
        }
    }
    LoopEnd::Completed
}
