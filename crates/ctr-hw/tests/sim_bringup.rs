//! Full bring-up of six simulated EPOS4 drives, PPM and CSP motion, homing, read-back.

use ctr_hw::canopen::cia402::State402;
use ctr_hw::driver::CycleStatus;
use ctr_hw::epos4::od::OperationMode;
use ctr_hw::{CanTransport, Drives, HardwareConfig, InterfaceConfig, SimNetwork};
use std::time::Duration;

fn robot(mode: OperationMode) -> Drives<SimNetwork> {
    let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    cfg.mode = mode;
    let sim = SimNetwork::from_config(&cfg).unwrap();
    Drives::new(cfg, sim).unwrap()
}

#[test]
fn six_drives_bring_up_together() {
    let mut r = robot(OperationMode::Ppm);
    r.bus_mut().set_capture(true);
    r.bring_up().unwrap();
    for d in r.bus().drives() {
        assert_eq!(d.state(), State402::OperationEnabled, "node {}", d.node());
        assert_eq!(d.nmt_state(), ctr_hw::canopen::nmt::NmtState::Operational);
        assert_eq!(d.od().value(0x1017, 0), 100);
        assert_eq!(d.od().value(0x1016, 1), (127 << 16) | 250);
        assert!(d.od().value(0x607D, 1) < d.od().value(0x607D, 2));
        assert_eq!(d.od().value(0x1A00, 1), 0x6041_0010);
        assert_eq!(d.od().value(0x1600, 2), 0x607A_0020);
    }
    // The enable happened together: all axes reach operation enabled within a few SYNCs of each other.
    let frames = r.bus().captured();
    let resets = frames
        .iter()
        .filter(|(_, f)| f.id() == 0 && f.data()[0] == 0x82)
        .count();
    assert_eq!(resets, 6);
    let boot_ups = frames
        .iter()
        .filter(|(_, f)| (0x701..=0x706).contains(&f.id()) && f.data() == [0])
        .count();
    assert_eq!(boot_ups, 6);
    assert!(
        r.feedback()
            .iter()
            .all(|f| f.state == State402::OperationEnabled)
    );
    // Steady running: no stop for a second, heartbeats flowing both ways.
    assert_eq!(
        r.run_for(Duration::from_secs(1)).unwrap(),
        CycleStatus::Running
    );
}

#[test]
fn ppm_moves_every_axis_to_its_target() {
    let mut r = robot(OperationMode::Ppm);
    r.bring_up().unwrap();
    let targets = [0.5, 0.004, -0.3, 0.002, 1.0, 0.006];
    r.command_positions(&targets).unwrap();
    assert_eq!(
        r.run_for(Duration::from_secs(3)).unwrap(),
        CycleStatus::Running
    );
    for (i, (&t, f)) in targets.iter().zip(r.feedback()).enumerate() {
        let tol = 2.0 / r.scale(i).unwrap().inc_per_unit();
        assert!(
            (f.position - t).abs() <= tol,
            "axis {i}: {} vs {t}",
            f.position
        );
        assert!(f.target_reached(), "axis {i}");
    }
    // Change set immediately: a new target during a move is taken at once.
    r.command_position(0, 1.5).unwrap();
    r.run_for(Duration::from_millis(300)).unwrap();
    r.command_position(0, -0.5).unwrap();
    r.run_for(Duration::from_secs(4)).unwrap();
    assert!(
        (r.feedback()[0].position + 0.5).abs() < 1e-3,
        "{}",
        r.feedback()[0].position
    );
    // Read back by SDO agrees with the PDO feedback.
    let p = r.read_position(0).unwrap();
    assert!((p - r.feedback()[0].position).abs() < 1e-3);
    let sw = r.read_statusword(0).unwrap();
    assert_eq!(State402::from_statusword(sw), State402::OperationEnabled);
}

#[test]
fn invalid_commands_are_rejected() {
    let mut r = robot(OperationMode::Ppm);
    r.bring_up().unwrap();
    assert!(r.command_position(0, f64::NAN).is_err());
    assert!(r.command_position(1, f64::INFINITY).is_err());
    assert!(
        r.command_position(1, 1.0).is_err(),
        "outside the translation limits"
    );
    assert!(r.command_position(9, 0.0).is_err());
    assert!(
        r.command_positions(&[0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN])
            .is_err()
    );
    assert!(r.push_waypoint(0, Duration::ZERO, f64::NAN).is_err());
    r.run_for(Duration::from_millis(200)).unwrap();
    assert!(
        r.feedback().iter().all(|f| f.position.abs() < 1e-9),
        "nothing moved"
    );
}

#[test]
fn csp_follows_the_interpolated_trajectory() {
    let mut r = robot(OperationMode::Csp);
    r.bring_up().unwrap();
    for d in r.bus().drives() {
        assert_eq!(d.od().value(0x60C2, 1), 10);
        assert_eq!(d.od().value(0x6061, 0), 8);
    }
    // A 150 ms NMPC horizon: waypoints every 150 ms, streamed at 10 ms.
    let t0 = r.bus().now();
    for k in 0..=10u32 {
        let t = t0 + Duration::from_millis(150 * u64::from(k));
        r.push_waypoint(0, t, 0.05 * f64::from(k)).unwrap();
        r.push_waypoint(1, t, 0.0005 * f64::from(k)).unwrap();
    }
    let mut max_err: f64 = 0.0;
    for _ in 0..150 {
        assert_eq!(r.cycle().unwrap(), CycleStatus::Running);
        let t = (r.bus().now() - t0).as_secs_f64();
        let expect: f64 = (0.05 * t / 0.15).min(0.5);
        max_err = max_err.max((r.feedback()[0].position - expect).abs());
    }
    assert!(max_err < 0.01, "tracking error {max_err}");
    r.run_for(Duration::from_millis(100)).unwrap();
    assert!((r.feedback()[0].position - 0.5).abs() < 1e-3);
    assert!((r.feedback()[1].position - 0.005).abs() < 1e-5);
}

#[test]
fn define_home_and_current_threshold_homing() {
    let mut r = robot(OperationMode::Ppm);
    r.bring_up().unwrap();
    r.command_position(0, 0.25).unwrap();
    r.run_for(Duration::from_secs(1)).unwrap();
    r.define_home(0, 1.0).unwrap();
    r.run_for(Duration::from_millis(50)).unwrap();
    assert!(
        (r.feedback()[0].position - 1.0).abs() < 1e-3,
        "{}",
        r.feedback()[0].position
    );
    assert!((r.read_position(0).unwrap() - 1.0).abs() < 1e-3);
    // Translation axis: current-threshold homing against the negative hard stop.
    r.home(1, -4, 0.0, Duration::from_secs(20)).unwrap();
    assert!(r.feedback()[1].position.abs() < 1e-4);
    assert_eq!(
        r.bus().drive(2).unwrap().od().value(0x6061, 0),
        1,
        "back in PPM"
    );
    // Still running and movable afterwards.
    r.command_position(1, 0.001).unwrap();
    assert_eq!(
        r.run_for(Duration::from_secs(1)).unwrap(),
        CycleStatus::Running
    );
    assert!((r.feedback()[1].position - 0.001).abs() < 1e-5);
}

#[test]
fn open_from_config_with_the_sim_interface() {
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let mut r = Drives::open(cfg).unwrap();
    r.bring_up().unwrap();
    assert_eq!(
        r.run_for(Duration::from_millis(100)).unwrap(),
        CycleStatus::Running
    );
    // SocketCAN on a machine without the interface: a clear error, not a panic.
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Socketcan {
        name: "ctrnocan9".into(),
    });
    let e = Drives::open(cfg).err().unwrap().to_string();
    assert!(e.contains("missing") || e.contains("kernel"), "{e}");
}

#[test]
fn cycle_requires_bring_up_and_shutdown_disables_all() {
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let sim = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, sim).unwrap();
    assert!(matches!(r.cycle(), Err(ctr_hw::HwError::NotBroughtUp)));
    r.bring_up().unwrap();
    let rep = r.shutdown();
    assert!(rep.all_off(), "{rep}");
    assert!(rep.nodes.iter().all(|n| n.supervision_off));
    // The PC goes away: the drives no longer watch its heartbeat, so they stay fault-free.
    let t = r.bus().now() + Duration::from_millis(1000);
    r.bus_mut().advance_to(t);
    for d in r.bus().drives() {
        assert_eq!(d.state(), State402::SwitchOnDisabled, "node {}", d.node());
        assert_eq!(
            d.nmt_state(),
            ctr_hw::canopen::nmt::NmtState::PreOperational
        );
    }
    assert!(matches!(r.cycle(), Err(ctr_hw::HwError::NotBroughtUp)));
}

/// A transport that reboots simulated drive 2 whenever the master sends a frame that `trigger` picks (at most
/// `times` times): the rebooted drive has lost the configuration it was given.
struct RebootNode2On {
    sim: SimNetwork,
    trigger: fn(&ctr_hw::Frame) -> bool,
    times: u32,
}

impl CanTransport for RebootNode2On {
    fn send(&mut self, frame: &ctr_hw::Frame) -> Result<(), ctr_hw::HwError> {
        self.sim.send(frame)?;
        if self.times > 0 && (self.trigger)(frame) {
            self.times -= 1;
            self.sim.reboot(2);
        }
        Ok(())
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<ctr_hw::Frame>, ctr_hw::HwError> {
        self.sim.recv(timeout)
    }
    fn now(&self) -> Duration {
        self.sim.now()
    }
}

fn rebooting_robot(trigger: fn(&ctr_hw::Frame) -> bool, times: u32) -> Drives<RebootNode2On> {
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let sim = SimNetwork::from_config(&cfg).unwrap();
    Drives::new(
        cfg,
        RebootNode2On {
            sim,
            trigger,
            times,
        },
    )
    .unwrap()
}

fn first_sdo_to_node_4(f: &ctr_hw::Frame) -> bool {
    f.id() == 0x604
}

fn nmt_start_of_node_2(f: &ctr_hw::Frame) -> bool {
    f.id() == 0 && f.data() == [0x01, 2]
}

#[test]
fn a_drive_that_reboots_during_configuration_is_configured_again() {
    let mut r = rebooting_robot(first_sdo_to_node_4, 1);
    r.bring_up().unwrap();
    let d = r.bus().sim.drive(2).unwrap();
    // Without the second configuration these would be the drive's defaults.
    assert_eq!(d.od().value(0x1017, 0), 100);
    assert_eq!(d.od().value(0x1016, 1), (127 << 16) | 250);
    assert_eq!(d.state(), State402::OperationEnabled);
    assert_eq!(
        r.run_for(Duration::from_millis(500)).unwrap(),
        CycleStatus::Running
    );
}

#[test]
fn a_drive_that_resets_when_started_is_started_again_then_refused_by_name() {
    // Once: configured and started again.
    let mut r = rebooting_robot(nmt_start_of_node_2, 1);
    r.bring_up().unwrap();
    assert_eq!(r.bus().sim.drive(2).unwrap().od().value(0x1017, 0), 100);
    // Every time: refused after the bounded number of rounds, naming the node.
    let mut r = rebooting_robot(nmt_start_of_node_2, u32::MAX);
    match r.bring_up() {
        Err(ctr_hw::HwError::UnexpectedBootUp { node: 2, during }) => {
            assert!(during.contains("kept resetting"), "{during}")
        }
        other => panic!("expected node 2's boot-ups to be refused, got {other:?}"),
    }
}
#[test]
fn a_heartbeat_in_flight_across_the_nmt_start_is_not_a_fault() {
    // Node 5 beats every 10 ms and its frames take a few ms: a beat it sent while still pre-operational can
    // arrive after the start. Over a spread of delays, some put such a beat in flight; none may stop the robot.
    for delay_ms in 1..=9 {
        let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
        cfg.drive_heartbeat_ms = 10;
        cfg.sync_period_ms = 20;
        cfg.feedback_wait_ms = 15;
        let mut sim = SimNetwork::from_config(&cfg).unwrap();
        sim.set_delay(5, Duration::from_millis(delay_ms));
        let mut r = Drives::new(cfg, sim).unwrap();
        r.bring_up()
            .unwrap_or_else(|e| panic!("delay {delay_ms} ms: {e}"));
        assert_eq!(
            r.run_for(Duration::from_millis(300)).unwrap(),
            CycleStatus::Running,
            "delay {delay_ms} ms"
        );
    }
}

/// A control sample that spans five SYNC periods: `command_positions_over` ramps every axis
/// linearly from the position sent at the last SYNC to its target, which goes out with the fifth
/// SYNC; after an idle second the next ramp starts where the axis stands (no jump).
#[test]
fn csp_command_over_five_syncs_ramps_from_the_last_position_sent() {
    let mut r = robot(OperationMode::Csp);
    r.bring_up().unwrap();
    r.run_for(Duration::from_millis(50)).unwrap();
    let target_inc =
        |r: &Drives<SimNetwork>, axis: usize| r.bus().drives()[axis].od().value(0x607A, 0) as i32;
    let start: Vec<f64> = r.feedback().iter().map(|f| f.position).collect();
    let mut targets = start.clone();
    targets[0] += 0.05; // rad
    targets[1] += 0.0002; // m
    let i0 = [target_inc(&r, 0), target_inc(&r, 1)];
    r.command_positions_over(&targets, 5).unwrap();
    let mut sent = Vec::new();
    for _ in 0..7 {
        assert_eq!(r.cycle().unwrap(), CycleStatus::Running);
        sent.push([target_inc(&r, 0) - i0[0], target_inc(&r, 1) - i0[1]]);
    }
    for axis in 0..2 {
        let full = f64::from(sent[6][axis]);
        assert!(full.abs() > 100.0, "axis {axis} did not move: {sent:?}");
        for (k, s) in sent.iter().enumerate() {
            let want = full * ((k + 1) as f64 / 5.0).min(1.0);
            assert!(
                (f64::from(s[axis]) - want).abs() <= 1.0,
                "axis {axis}, SYNC {}: {sent:?}",
                k + 1
            );
        }
    }
    // other axes keep their position
    assert!((r.feedback()[2].position - start[2]).abs() < 1e-6);
    // idle, then a new ramp: it starts from the last target, not from a stale waypoint
    r.run_for(Duration::from_secs(1)).unwrap();
    let i1 = target_inc(&r, 0);
    targets[0] -= 0.025;
    r.command_positions_over(&targets, 5).unwrap();
    r.cycle().unwrap();
    let first = target_inc(&r, 0) - i1;
    r.run_for(Duration::from_millis(100)).unwrap();
    let full = target_inc(&r, 0) - i1;
    assert!(
        full < -100 && (f64::from(first) - f64::from(full) / 5.0).abs() <= 1.0,
        "{first} of {full}"
    );
    // all or none: one bad target leaves every axis where it was
    let mut bad = targets.clone();
    bad[1] = f64::NAN;
    assert!(r.command_positions_over(&bad, 5).is_err());
    r.run_for(Duration::from_millis(100)).unwrap();
    assert_eq!(target_inc(&r, 0) - i1, full);
}

/// The SYNC schedule is absolute (the simulator's virtual clock, so the property is exact): a
/// caller that comes up to 0.9 of a period after the SYNC is due (a loaded machine) sends every
/// SYNC for its own grid point, never before it, and leaves none out, whatever the lateness of
/// the cycles before; a cycle 2.5 periods late sends one SYNC and counts the two grid points it
/// passed; the schedule then goes on one period after that SYNC.
#[test]
fn sync_schedule_is_absolute_and_counts_the_grid_points_left_out() {
    let mut r = robot(OperationMode::Csp);
    r.bring_up().unwrap();
    r.run_for(Duration::from_millis(50)).unwrap();
    let period = Duration::from_millis(10); // six_axis_example
    let mut lcg = 0x2545_f491_4f6c_dd1d_u64;
    let mut unit = move || {
        lcg = lcg
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (lcg >> 11) as f64 / (1u64 << 53) as f64
    };
    let sent_syncs = |r: &Drives<SimNetwork>, from: usize| -> Vec<Duration> {
        r.bus().captured()[from..]
            .iter()
            .filter(|(_, f)| ctr_hw::canopen::sync::is_sync(f))
            .map(|(t, _)| *t)
            .collect()
    };
    r.bus_mut().set_capture(true);
    let from = r.bus().captured().len();
    let skipped = r.sync_skipped();
    let first_due = r.bus().now() + r.until_next_sync();
    let cycles = 500;
    for _ in 0..cycles {
        let due = r.bus().now() + r.until_next_sync();
        let late = period.mul_f64(0.9 * unit());
        r.bus_mut().advance_to(due + late);
        assert_eq!(r.cycle().unwrap(), CycleStatus::Running);
    }
    let syncs = sent_syncs(&r, from);
    assert_eq!(syncs.len(), cycles, "one SYNC per cycle");
    assert_eq!(r.sync_skipped(), skipped, "none left out");
    for (k, &t) in syncs.iter().enumerate() {
        let grid = first_due + period * k as u32;
        assert!(
            t >= grid && t < grid + period,
            "SYNC {k} at {t:?}, its grid point {grid:?}"
        );
    }
    // 2.5 periods late: one SYNC, two grid points left out, the next due a period later
    let from = r.bus().captured().len();
    let due = r.bus().now() + r.until_next_sync();
    let at = due + period.mul_f64(2.5);
    r.bus_mut().advance_to(at);
    r.cycle().unwrap();
    assert_eq!(sent_syncs(&r, from), vec![at]);
    assert_eq!(r.sync_skipped(), skipped + 2);
    assert_eq!(r.bus().now() + r.until_next_sync(), at + period);
}
