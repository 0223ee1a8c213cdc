//! `ctr-control run`: the robot-PC control loop (tip over UDP, joints from the drives, NMPC,
//! EPOS4 commands), with start-up checks, a safety layer, reactions to faults, logging, and a
//! software-in-the-loop mode against simulated drives, robot and tracker.
//!
//! Threads: the I/O thread ([`io`]) owns the drives and runs one SYNC cycle per SYNC period;
//! the controller thread ([`control`], the main thread) runs one sample per sample period; the
//! UDP receiver thread (ctr-hw) validates tip datagrams into a newest-sample slot; the logger
//! thread ([`log`]) writes the CSV, the status line and the loop's events. In a SIL run the
//! simulated robot and tracker run on their own threads ([`sil`]).
//!
//! Exit status: 0 the run completed; 1 refused before anything moved (configuration or a
//! start-up check); 3 aborted by a reaction (drive fault, EMCY, heartbeat loss, boot-up, lost
//! tracker, failed controller, bad reference, transport error); 4 interrupted (SIGINT /
//! SIGTERM). In every case the drives are quick-stopped or disabled before the process exits.

pub mod config;
pub mod control;
pub mod io;
pub mod log;
pub mod reference;
pub mod safety;
pub mod sil;
pub mod tipdelay;

#[cfg(test)]
mod alloc_check;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use ctr_hw::Robot;
use ctr_hw::driver::CycleStatus;
use ctr_hw::udp::TipReceiver;
use ctr_mpc::Controller;

use config::{
    ControllerChoice, DriveModeChoice, FaultConfig, FaultKind, ModeChoice, Overrides, RunConfig,
    SilTransport,
};
use control::{LoopCtx, LoopEnd, LoopStats};
use io::{Drives, Exchange, Finish, IoParams, Timed};
use safety::Safety;

/// The run completed.
pub const EXIT_COMPLETED: u8 = 0;
/// Refused before anything moved.
pub const EXIT_REFUSED: u8 = 1;
/// Aborted by a fault reaction.
pub const EXIT_ABORTED: u8 = 3;
/// Interrupted by SIGINT or SIGTERM.
pub const EXIT_INTERRUPTED: u8 = 4;

/// Arguments of `run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// Run configuration (TOML), e.g. config/robot-pc.toml or config/sim-pc.toml.
    #[arg(long)]
    pub config: PathBuf,
    /// Software in the loop: simulated drives, robot and tracker, whatever the hardware file's
    /// interface says.
    #[arg(long)]
    pub sim: bool,
    /// SIL: reach the simulated drives in-process or through a socketcand hub on 127.0.0.1.
    #[arg(long, value_enum)]
    pub sil_transport: Option<SilTransport>,
    /// Controller (overrides the file).
    #[arg(long, value_enum)]
    pub controller: Option<ControllerChoice>,
    /// NMPC mode (overrides the settings).
    #[arg(long, value_enum)]
    pub mode: Option<ModeChoice>,
    /// EPOS4 operating mode, replacing the hardware file's: `ppm` (the drive plans each
    /// sample's ramp) or `csp` (the host ramps each sample's target over its SYNC periods).
    #[arg(long, value_enum)]
    pub drive_mode: Option<DriveModeChoice>,
    /// Sample period in s (a whole multiple of the SYNC period).
    #[arg(long)]
    pub sample_time: Option<f64>,
    /// Run only this many seconds of the reference.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Per-sample CSV log (overrides the file's `log_csv`).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// CSV of timed tip waypoints `t_s,x_m,y_m,z_m` (base frame) instead of the scenario's
    /// trajectory.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// UDP address the tip receiver binds (overrides `[tracker] bind`).
    #[arg(long)]
    pub tracker_bind: Option<String>,
    /// SIL fault injection `KIND@SECONDS[+DURATION][:NODE]`, e.g. `drive-fault@2:3`,
    /// `tracker-silence@2+1.5`. Kinds: drive-fault, heartbeat-loss, drive-reboot,
    /// tracker-silence, malformed-datagrams, stale-datagrams, nan-reference. Repeatable.
    #[arg(long = "inject", value_parser = parse_fault)]
    pub inject: Vec<FaultConfig>,
    /// Write the end summary (ctr-mpc metrics, counters, latency) as JSON.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Print the latency from tip-datagram arrival to the last CAN frame of the sample's
    /// commands (p50 / p99 / max) at the end.
    #[arg(long)]
    pub latency_report: bool,
    /// Only load and check the configuration, then exit (nothing is opened or moved).
    #[arg(long)]
    pub check: bool,
    /// No status line (it is shown only when stderr is a terminal anyway).
    #[arg(long)]
    pub quiet: bool,
    /// Log level of the event log (`RUST_LOG` overrides).
    #[arg(long, default_value = "info")]
    pub log_level: String,
}

fn parse_fault(s: &str) -> std::result::Result<FaultConfig, String> {
    let (kind, rest) = s
        .split_once('@')
        .ok_or_else(|| format!("{s:?}: expected KIND@SECONDS[+DURATION][:NODE]"))?;
    let kind = <FaultKind as clap::ValueEnum>::from_str(kind, true)
        .map_err(|_| format!("{kind:?}: unknown fault kind"))?;
    let (rest, node) = match rest.split_once(':') {
        Some((r, n)) => (
            r,
            n.parse::<u8>()
                .map_err(|_| format!("{n:?}: node must be 1..=127"))?,
        ),
        None => (rest, 3),
    };
    let (at, dur) = match rest.split_once('+') {
        Some((a, d)) => (a, Some(d)),
        None => (rest, None),
    };
    let at_s: f64 = at
        .parse()
        .map_err(|_| format!("{at:?}: time must be a number of seconds"))?;
    let duration_s: f64 = match dur {
        Some(d) => d
            .parse()
            .map_err(|_| format!("{d:?}: duration must be a number of seconds"))?,
        None => 1.0,
    };
    Ok(FaultConfig {
        kind,
        at_s,
        duration_s,
        node,
    })
}

/// Shuts the drives down if start-up fails after the bring-up.
struct StartupGuard(Option<Drives>);

impl Drop for StartupGuard {
    fn drop(&mut self) {
        if let Some(mut r) = self.0.take() {
            match r.shutdown() {
                Ok(()) => tracing::info!("drives disabled (start-up aborted)"),
                Err(e) => tracing::error!(error = %e, "shutdown after an aborted start-up failed"),
            }
        }
    }
}

/// Entry point of `ctr-control run`.
pub fn main(args: &RunArgs) -> ExitCode {
    log::init_tracing(&args.log_level);
    let sigint = Arc::new(AtomicBool::new(false));
    let sigterm = Arc::new(AtomicBool::new(false));
    let stop_now = Arc::new(AtomicBool::new(false));
    for (sig, flag) in [
        (signal_hook::consts::SIGINT, &sigint),
        (signal_hook::consts::SIGTERM, &sigterm),
        (signal_hook::consts::SIGINT, &stop_now),
        (signal_hook::consts::SIGTERM, &stop_now),
    ] {
        if let Err(e) = signal_hook::flag::register(sig, Arc::clone(flag)) {
            tracing::error!(error = %e, "refused: cannot install the signal handlers");
            return ExitCode::from(EXIT_REFUSED);
        }
    }
    let ov = Overrides {
        sim: args.sim,
        sil_transport: args.sil_transport,
        controller: args.controller,
        mode: args.mode,
        drive_mode: args.drive_mode,
        sample_time_s: args.sample_time,
        duration_s: args.duration,
        log_csv: args.log.clone(),
        reference_csv: args.reference.clone(),
        tracker_bind: args.tracker_bind.clone(),
        faults: args.inject.clone(),
    };
    let cfg = match RunConfig::load(&args.config, &ov) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("refused: configuration error: {e:#}");
            eprintln!("error: {e:#}");
            return ExitCode::from(EXIT_REFUSED);
        }
    };
    tracing::info!(
        config = %cfg.path.display(),
        sil = cfg.sil,
        controller = ?cfg.controller,
        mode = ?cfg.scenario.mpc.mode,
        sample_time_s = cfg.ts,
        sync_period_ms = cfg.hardware.sync_period_ms,
        samples = cfg.n_samples,
        "configuration loaded and checked"
    );
    if args.check {
        println!(
            "configuration {} is valid: {} joints, {} axes on {:?}, sample time {} s, {} samples",
            cfg.path.display(),
            cfg.map.n_joints,
            cfg.hardware.axes.len(),
            cfg.hardware.interface,
            cfg.ts,
            cfg.n_samples
        );
        return ExitCode::from(EXIT_COMPLETED);
    }
    let flags = Flags {
        sigint,
        sigterm,
        stop_now,
    };
    match run(&cfg, args, &flags) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            tracing::error!("refused: start-up failed: {e:#}");
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_REFUSED)
        }
    }
}

struct Flags {
    sigint: Arc<AtomicBool>,
    sigterm: Arc<AtomicBool>,
    stop_now: Arc<AtomicBool>,
}

fn interrupted(f: &Flags) -> Result<()> {
    if f.sigint.load(Ordering::Relaxed) || f.sigterm.load(Ordering::Relaxed) {
        bail!("interrupted by a signal during start-up");
    }
    Ok(())
}

fn no_probe(_: u64, _: Option<usize>) {}
fn no_io_probe(_: u64, _: bool) {}

/// Start-up and the run. `Err` only before the motion starts (refusal).
fn run(cfg: &RunConfig, args: &RunArgs, flags: &Flags) -> Result<u8> {
    run_with_probe(
        cfg,
        args.quiet,
        args.latency_report,
        args.summary_json.as_ref(),
        flags,
        (no_probe, no_io_probe),
    )
}

/// The allocation probe's two hooks (see `alloc_check`).
type Probe = (fn(u64, Option<usize>), fn(u64, bool));

fn run_with_probe(
    cfg: &RunConfig,
    quiet: bool,
    latency_report: bool,
    summary_json: Option<&PathBuf>,
    flags: &Flags,
    probe: Probe,
) -> Result<u8> {
    let mut ctrl: Box<dyn Controller> = cfg
        .scenario
        .controller(cfg.controller)
        .context("building the controller")?;
    let travel = Safety::travel(&cfg.hardware, &cfg.map);
    let safety = Safety::new(
        &cfg.scenario.robot,
        &travel,
        cfg.ts,
        cfg.file.safety.limit_tolerance,
    );
    // Tracker input.
    let mut receiver = TipReceiver::bind(cfg.file.tracker.clone())
        .with_context(|| format!("binding the tip receiver on {}", cfg.file.tracker.bind))?;
    receiver.set_note_hook(Box::new(log_tip_note));
    let rx_origin = receiver.origin();
    let rx_addr = receiver.local_addr()?;
    let slot = receiver.slot();
    let rx_stop = Arc::new(AtomicBool::new(false));
    let rx_thread = receiver.spawn(Arc::clone(&rx_stop));
    struct StopRx(Arc<AtomicBool>);
    impl Drop for StopRx {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
        }
    }
    let _stop_rx = StopRx(Arc::clone(&rx_stop));
    // Drives (and the simulation).
    let (sil, bus) = if cfg.sil {
        let (s, b) = sil::Sil::start(cfg, rx_addr)
            .context("starting the software-in-the-loop simulation")?;
        tracing::info!(transport = ?cfg.file.sil.transport, tracker = %rx_addr, "SIL: simulated drives, robot and tracker running");
        (Some(s), b)
    } else {
        (
            None,
            ctr_hw::transport::open_transport(&cfg.hardware)
                .context("opening the CAN interface")?,
        )
    };
    let robot: Drives =
        Robot::new(cfg.hardware.clone(), Timed::new(bus)).context("building the drive driver")?;
    let mut guard = StartupGuard(Some(robot));
    let r = guard.0.as_mut().ok_or_else(|| anyhow!("driver missing"))?;
    interrupted(flags)?;
    // Take in whatever the drives sent before (power-on boot-ups, heartbeats), so that the
    // bring-up's wait for the boot-ups after its NMT reset is not satisfied by old ones.
    let now = r.master().now();
    r.master()
        .pump_until(now + Duration::from_millis(100))
        .context("listening to the CAN bus before the bring-up")?;
    r.bring_up()
        .context("bringing the drives up (reset, configure, enable)")?;
    tracing::info!(
        axes = cfg.hardware.axes.len(),
        "drives configured and enabled"
    );
    // Fresh feedback of every axis.
    for _ in 0..3 {
        if let CycleStatus::Stopped(e) = r.cycle()? {
            bail!(
                "drive stopped during start-up: axis {} (node {}): {}",
                e.axis,
                e.node,
                e.cause
            );
        }
    }
    let nj = cfg.map.n_joints;
    let mut q = [0.0; ctr_model::MAX_JOINTS];
    for j in 0..nj {
        q[j] = cfg.map.joint(j, r.feedback()[cfg.map.axis[j]].position);
    }
    if let Some(why) = safety.check_position(&q[..nj]) {
        bail!("measured joints {:?} break a limit: {why}", &q[..nj]);
    }
    // The tracker must be alive.
    let t0 = Instant::now();
    let startup = Duration::from_secs_f64(cfg.file.safety.tracker_startup_ms * 1e-3);
    let tip = loop {
        interrupted(flags)?;
        if let CycleStatus::Stopped(e) = r.cycle()? {
            bail!(
                "drive stopped during start-up: axis {} (node {}): {}",
                e.axis,
                e.node,
                e.cause
            );
        }
        if let Some(s) = slot.latest() {
            let age = (rx_origin + s.received).elapsed() + s.latency;
            if age.as_secs_f64() * 1e3 <= cfg.file.safety.tracker_stale_ms {
                break s;
            }
        }
        if t0.elapsed() > startup {
            bail!(
                "tracker not alive: no valid tip datagram on {} within {} ms",
                cfg.file.tracker.bind,
                cfg.file.safety.tracker_startup_ms
            );
        }
    };
    // The measured tip must agree with the model at the measured joints.
    let eq = ctr_model::solve(&cfg.scenario.robot, &cfg.scenario.model, &q[..nj], None)
        .context("model at the measured joints")?;
    let gap = (eq.tip.position - nalgebra::Vector3::from(tip.position_m)).norm();
    if !eq.status.is_solution() || gap > cfg.file.safety.start_tip_mismatch_m {
        bail!(
            "the measured tip is {:.2} mm from the model's tip at the measured joints (allowed {:.2} mm): check the registration and the joint map",
            gap * 1e3,
            cfg.file.safety.start_tip_mismatch_m * 1e3
        );
    }
    tracing::info!(
        tip_gap_mm = gap * 1e3,
        "start-up checks passed: joints inside the limits, tracker alive; moving"
    );
    // Logger, I/O thread, loop.
    let (log_tx, log_rx) = std::sync::mpsc::sync_channel(log::LOG_CAPACITY);
    let status = !quiet;
    let total = cfg.n_samples as f64 * cfg.ts;
    let logger = log::spawn_logger(cfg.log_csv.clone(), nj, cfg.sil, status, total, log_rx)?;
    let ex = Exchange::new();
    let sync = Duration::from_millis(u64::from(cfg.hardware.sync_period_ms));
    let params = IoParams {
        sync,
        syncs_per_sample: cfg.syncs_per_sample,
        command_syncs: cfg.command_syncs,
        guard: Duration::from_micros(500),
        watchdog: Duration::from_secs_f64(
            (cfg.file.safety.controller_watchdog_ms * 1e-3).max(4.0 * cfg.ts),
        ),
        quick_stop_hold: Duration::from_millis(u64::from(cfg.file.safety.quick_stop_hold_ms)),
        probe: probe.1,
    };
    let robot = guard.0.take().ok_or_else(|| anyhow!("driver missing"))?;
    if let Some(s) = &sil {
        *s.motion_start.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
    }
    let io_thread = {
        let (ex, slot, tx, stop_now) = (
            Arc::clone(&ex),
            Arc::clone(&slot),
            log_tx.clone(),
            Arc::clone(&flags.stop_now),
        );
        std::thread::Builder::new()
            .name("ctr-io".into())
            .spawn(move || io::io_main(robot, ex, slot, params, tx, stop_now))?
    };
    let mut stats = LoopStats::default();
    let end = control::run_loop(
        LoopCtx {
            cfg,
            ctrl: ctrl.as_mut(),
            safety: &safety,
            ex: &ex,
            log: &log_tx,
            sigint: &flags.sigint,
            sigterm: &flags.sigterm,
            rx_origin,
            truth: sil.as_ref().map(|s| Arc::clone(&s.truth)),
            probe: probe.0,
        },
        &mut stats,
    );
    let (finish, code) = match &end {
        LoopEnd::Completed => {
            tracing::info!(
                samples = stats.samples,
                "run completed: disabling the drives"
            );
            (Finish::Disable, EXIT_COMPLETED)
        }
        LoopEnd::Interrupted(sig) => {
            tracing::warn!(
                signal = sig,
                "interrupted: quick stop of all axes, then disable"
            );
            (Finish::QuickStop, EXIT_INTERRUPTED)
        }
        LoopEnd::DriveStop(why) => {
            tracing::error!(cause = %why, "drive stop: all axes quick-stopped, then disabled");
            (Finish::QuickStop, EXIT_ABORTED)
        }
        LoopEnd::TrackerLost { age_ms } => {
            tracing::error!(age_ms, "tracker lost: quick stop of all axes, then disable");
            (Finish::QuickStop, EXIT_ABORTED)
        }
        LoopEnd::BadReference { t_s } => {
            tracing::error!(
                t_s,
                "reference not finite: quick stop of all axes, then disable"
            );
            (Finish::QuickStop, EXIT_ABORTED)
        }
        LoopEnd::ControllerFailed(why) => {
            tracing::error!(cause = %why, "controller failed: quick stop of all axes, then disable");
            (Finish::QuickStop, EXIT_ABORTED)
        }
        LoopEnd::Io(e) => {
            tracing::error!(cause = ?e, "I/O thread ended: all axes quick-stopped, then disabled");
            (Finish::QuickStop, EXIT_ABORTED)
        }
    };
    ex.finish(finish);
    let io = io_thread
        .join()
        .map_err(|_| anyhow!("the I/O thread panicked (its guard disabled the drives)"));
    let _ = log_tx.send(log::LogMsg::Done);
    let rep = logger.join().unwrap_or_default();
    rx_stop.store(true, Ordering::Relaxed);
    let counters = rx_thread.join().ok();
    let mut code = code;
    match &io {
        Ok(r) if r.shutdown_ok => tracing::info!(
            cycles = r.cycles,
            late_commands = r.late_commands,
            io_end = ?r.end,
            first_stop = ?r.stop.map(|e| e.cause),
            "drives disabled, NMT pre-operational"
        ),
        Ok(r) => {
            tracing::error!(error = ?r.shutdown_error, "drive shutdown failed");
            code = code.max(EXIT_ABORTED);
        }
        Err(e) => {
            tracing::error!(error = %e, "drive shutdown state unknown");
            code = code.max(EXIT_ABORTED);
        }
    }
    if let Some(s) = &sil {
        let enabled = s.access.with(|n| {
            n.drives()
                .iter()
                .filter(|d| {
                    d.powered && d.state() == ctr_hw::canopen::cia402::State402::OperationEnabled
                })
                .map(|d| d.node())
                .collect::<Vec<_>>()
        });
        match enabled {
            Some(v) if v.is_empty() => {
                tracing::info!("SIL check: no simulated drive is left enabled")
            }
            other => {
                tracing::error!(nodes = ?other, "SIL check: simulated drives left enabled");
                code = code.max(EXIT_ABORTED);
            }
        }
    }
    // Summary.
    let snaps = sil.as_ref().map_or(0, |s| {
        s.truth.lock().unwrap_or_else(|p| p.into_inner()).snaps
    });
    let summary = ctr_mpc::sim::summarise(&cfg.scenario, ctrl.as_ref(), &rep.samples, snaps);
    let mut lat: Vec<f64> = rep.latencies.iter().map(|v| v * 1e3).collect();
    lat.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        if lat.is_empty() {
            f64::NAN
        } else {
            lat[((p * (lat.len() - 1) as f64).round() as usize).min(lat.len() - 1)]
        }
    };
    let (p50, p99, pmax) = (pct(0.5), pct(0.99), lat.last().copied().unwrap_or(f64::NAN));
    println!(
        "run: {} of {} samples, {:?}; {} / {} (Ts {} s, {} SYNC/sample)",
        stats.samples,
        cfg.n_samples,
        end,
        summary.controller,
        summary.scenario,
        cfg.ts,
        cfg.syncs_per_sample
    );
    println!(
        "tip error ({}): mean {:.4} mm, RMSE {:.4} mm, max {:.4} mm; measured-tip RMSE {:.4} mm",
        if cfg.sil {
            "true tip of the simulated robot"
        } else {
            "measured tip"
        },
        summary.mean_error_mm,
        summary.rmse_mm,
        summary.max_error_mm,
        rep.rmse_measured_mm
    );
    println!(
        "RMSE_u {:.3e} 1/m, e_u_max {:.3e} 1/m, holds {}, refused {}, snaps {}; step {:.2} ms mean, {:.2} ms p99, {:.2} ms max",
        summary.rmse_u,
        summary.e_u_max,
        summary.holds,
        stats.refused,
        summary.snaps,
        summary.step_ms_mean,
        summary.step_ms_p99,
        summary.step_ms_max
    );
    println!(
        "deadlines missed {}, tracker holds {}, failed steps {}, late commands {}",
        stats.misses,
        stats.tracker_holds,
        stats.failed_steps,
        io.as_ref().map_or(0, |r| r.late_commands)
    );
    if let Some(c) = &counters {
        println!(
            "tracker datagrams: accepted {}, rejected {} ({:?}), lost {}, sessions {}, session switches {}",
            c.accepted,
            c.rejected.iter().sum::<u64>(),
            ctr_hw::udp::RejectReason::ALL
                .iter()
                .filter(|r| c.get(**r) > 0)
                .map(|r| format!("{r}: {}", c.get(*r)))
                .collect::<Vec<_>>(),
            c.lost,
            c.sessions,
            c.session_switches
        );
    }
    if latency_report {
        println!(
            "latency datagram arrival -> last CAN frame of the sample's commands: p50 {p50:.3} ms, p99 {p99:.3} ms, max {pmax:.3} ms over {} samples",
            lat.len()
        );
    }
    if let Some(p) = summary_json {
        let j = serde_json::json!({
            "end": format!("{end:?}"),
            "exit_code": code,
            "samples": stats.samples,
            "deadline_misses": stats.misses,
            "tracker_holds": stats.tracker_holds,
            "failed_steps": stats.failed_steps,
            "refused": stats.refused,
            "latency_ms": {"p50": p50, "p99": p99, "max": pmax, "n": lat.len()},
            "measured_rmse_mm": rep.rmse_measured_mm,
            "summary": summary,
            "tracker": counters.as_ref().map(tracker_json),
        });
        let text = serde_json::to_string_pretty(&j).unwrap_or_default();
        if let Err(e) = std::fs::write(p, text) {
            tracing::error!(file = %p.display(), error = %e, "writing the summary JSON failed");
        }
    }
    Ok(code)
}

/// Logs a note of the tip receiver (on the receiver's thread: rate-limited rejections, session
/// switches).
fn log_tip_note(n: &ctr_hw::udp::ReceiverNote) {
    match *n {
        ctr_hw::udp::ReceiverNote::Rejected {
            reason,
            source,
            suppressed,
        } => tracing::warn!(%reason, %source, suppressed, "tip datagram rejected"),
        ctr_hw::udp::ReceiverNote::SessionSwitch { from, to, source } => tracing::warn!(
            from = format_args!("{from:#010x}"),
            to = format_args!("{to:#010x}"),
            %source,
            "tip sender session switch: the old session was silent and the new one passed the gates against the last accepted tip"
        ),
        _ => {}
    }
}

/// The receiver's counters for `--summary-json`.
fn tracker_json(c: &ctr_hw::udp::RejectCounters) -> serde_json::Value {
    let rejected: serde_json::Map<String, serde_json::Value> = ctr_hw::udp::RejectReason::ALL
        .iter()
        .map(|r| (r.to_string(), c.get(*r).into()))
        .collect();
    serde_json::json!({
        "accepted": c.accepted,
        "rejected_total": c.total_rejected(),
        "rejected": rejected,
        "no_measurement": c.no_measurement,
        "lost": c.lost,
        "sessions": c.sessions,
        "session_switches": c.session_switches,
        "reacquisitions": c.reacquisitions,
        "clock_reestimates": c.clock_reestimates,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_fault_specs() {
        let f = parse_fault("drive-fault@2:4").unwrap();
        assert_eq!((f.kind, f.at_s, f.node), (FaultKind::DriveFault, 2.0, 4));
        let f = parse_fault("tracker-silence@1.5+2").unwrap();
        assert_eq!(
            (f.kind, f.at_s, f.duration_s),
            (FaultKind::TrackerSilence, 1.5, 2.0)
        );
        assert!(parse_fault("bogus@1").is_err());
        assert!(parse_fault("drive-fault").is_err());
        assert!(parse_fault("drive-fault@x").is_err());
    }
}
