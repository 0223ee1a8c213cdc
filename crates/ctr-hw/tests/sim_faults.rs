//! Every injected fault ends with all axes stopped, and the driver reports which axis and why.

use ctr_hw::canopen::cia402::State402;
use ctr_hw::driver::{CycleStatus, StopEvent};
use ctr_hw::epos4::od::OperationMode;
use ctr_hw::{
    CanTransport, Drives, HardwareConfig, HwError, InterfaceConfig, SimNetwork, StopCause,
};
use std::time::Duration;

const MS: Duration = Duration::from_millis(1);

fn moving_robot() -> Drives<SimNetwork> {
    let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    cfg.mode = OperationMode::Ppm;
    let sim = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, sim).unwrap();
    r.bring_up().unwrap();
    r.command_positions(&[3.0, 0.09, -3.0, 0.09, 3.0, 0.09])
        .unwrap();
    assert_eq!(r.run_for(300 * MS).unwrap(), CycleStatus::Running);
    assert!(
        r.bus()
            .drives()
            .iter()
            .all(|d| d.velocity_inc_s().abs() > 0.0),
        "all axes moving"
    );
    r
}

fn run_until_stopped(r: &mut Drives<SimNetwork>, limit: Duration) -> StopEvent {
    match r.run_for(limit).unwrap() {
        CycleStatus::Stopped(e) => e,
        CycleStatus::Running => panic!("no stop within {limit:?}"),
    }
}

fn assert_all_stopped(r: &mut Drives<SimNetwork>) {
    // Keep cycling (quick-stop ramp) and check that every motor came to rest and none is enabled.
    let _ = r.hold_for(2000 * MS);
    for d in r.bus().drives() {
        assert!(
            d.is_stopped(),
            "node {} not stopped: {:?} v={}",
            d.node(),
            d.state(),
            d.velocity_inc_s()
        );
    }
}

#[test]
fn emcy_on_one_axis_stops_all() {
    let mut r = moving_robot();
    r.bus_mut().raise_emcy(3, 0x2310);
    let e = run_until_stopped(&mut r, 100 * MS);
    assert_eq!((e.axis, e.node), (2, 3));
    match e.cause {
        StopCause::Emcy(em) => assert_eq!(em.name(), Some("over-current")),
        c => panic!("{c}"),
    }
    assert_all_stopped(&mut r);
    let others = r.bus().drives().iter().filter(|d| d.node() != 3);
    assert!(
        others
            .into_iter()
            .all(|d| d.state() == State402::QuickStopActive)
    );
}

#[test]
fn following_error_stops_all() {
    let mut r = moving_robot();
    r.bus_mut().set_stalled(2, true);
    let e = run_until_stopped(&mut r, 2000 * MS);
    assert_eq!(e.node, 2);
    assert!(
        matches!(e.cause, StopCause::Emcy(em) if em.code == 0x8611)
            || matches!(e.cause, StopCause::Fault { .. }),
        "{}",
        e.cause
    );
    assert_all_stopped(&mut r);
    assert_eq!(r.bus().drive(2).unwrap().error_code(), 0x8611);
}

#[test]
fn reboot_mid_motion_stops_all() {
    let mut r = moving_robot();
    r.bus_mut().reboot(4);
    let e = run_until_stopped(&mut r, 200 * MS);
    assert_eq!((e.node, e.cause), (4, StopCause::UnexpectedBootUp));
    assert_all_stopped(&mut r);
}

#[test]
fn heartbeat_loss_stops_all() {
    let mut r = moving_robot();
    r.bus_mut().drive_mut(5).unwrap().set_object(0x1017, 0, 0);
    let e = run_until_stopped(&mut r, 1000 * MS);
    assert_eq!(e.node, 5);
    assert!(
        matches!(e.cause, StopCause::HeartbeatLost { silent_for } if silent_for > 250 * MS),
        "{}",
        e.cause
    );
    assert_all_stopped(&mut r);
}

#[test]
fn power_loss_stops_all() {
    let mut r = moving_robot();
    r.bus_mut().set_powered(6, false);
    let e = run_until_stopped(&mut r, 1000 * MS);
    assert_eq!(e.node, 6);
    assert!(matches!(
        e.cause,
        StopCause::FeedbackLost { .. } | StopCause::HeartbeatLost { .. }
    ));
    assert_all_stopped(&mut r);
}

#[test]
fn dropped_frames_stop_all_but_rare_drops_do_not() {
    let mut r = moving_robot();
    r.bus_mut().drop_every_from(1, 25);
    assert_eq!(
        r.run_for(500 * MS).unwrap(),
        CycleStatus::Running,
        "isolated losses are tolerated"
    );
    assert!(r.bus().dropped() > 0);
    r.bus_mut().drop_every_from(1, 0);
    r.bus_mut().drop_from(1, 8);
    let e = run_until_stopped(&mut r, 200 * MS);
    assert_eq!(
        (e.node, e.cause),
        (1, StopCause::FeedbackLost { missed_cycles: 3 })
    );
    assert_all_stopped(&mut r);
}

#[test]
fn delayed_frames_stop_all() {
    let mut r = moving_robot();
    r.bus_mut().set_delay(2, 30 * MS);
    let e = run_until_stopped(&mut r, 500 * MS);
    assert_eq!(e.node, 2);
    assert!(
        matches!(e.cause, StopCause::FeedbackLost { .. }),
        "{}",
        e.cause
    );
    r.bus_mut().set_delay(2, Duration::ZERO);
    assert_all_stopped(&mut r);
}

#[test]
fn silent_sdo_server_times_out_with_abort() {
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let mut sim = SimNetwork::from_config(&cfg).unwrap();
    sim.set_sdo_silent(3, true);
    sim.set_capture(true);
    let mut r = Drives::new(cfg, sim).unwrap();
    match r.bring_up() {
        Err(HwError::SdoTimeout { node: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
    let aborts = r
        .bus()
        .captured()
        .iter()
        .filter(|(_, f)| f.id() == 0x603 && f.data()[0] == 0x80)
        .count();
    assert_eq!(aborts, 1, "abort 0x05040000 sent");
    let (_, abort) = r
        .bus()
        .captured()
        .iter()
        .rev()
        .find(|(_, f)| f.id() == 0x603)
        .unwrap();
    assert_eq!(&abort.data()[4..], &[0x00, 0x00, 0x04, 0x05]);
    assert!(
        r.bus()
            .drives()
            .iter()
            .all(|d| d.state() != State402::OperationEnabled)
    );
    // At runtime: an SDO read of a silent drive fails with a timeout, nothing else breaks.
    r.bus_mut().set_sdo_silent(3, false);
    r.bring_up().unwrap();
    r.bus_mut().set_sdo_silent(3, true);
    assert!(matches!(
        r.read_position(2),
        Err(HwError::SdoTimeout { node: 3, .. })
    ));
}

#[test]
fn bus_off_stops_and_drives_fault_on_master_heartbeat_loss() {
    let mut r = moving_robot();
    r.bus_mut().set_bus_off(true);
    assert!(matches!(r.cycle(), Err(HwError::BusOff)));
    assert_eq!(r.stop_event().unwrap().cause, StopCause::BusOff);
    // The host can no longer talk: every drive detects the missing master heartbeat and runs its fault reaction.
    let t = r.bus().now() + 2000 * MS;
    r.bus_mut().advance_to(t);
    for d in r.bus().drives() {
        assert_eq!(d.state(), State402::Fault, "node {}", d.node());
        assert_eq!(d.error_code(), 0x8130);
        assert!(d.is_stopped());
    }
}

#[test]
fn fault_reset_and_re_bring_up_after_a_stop() {
    let mut r = moving_robot();
    r.bus_mut().raise_emcy(1, 0x4210);
    run_until_stopped(&mut r, 100 * MS);
    assert_all_stopped(&mut r);
    // Bring-up again: the fault is cleared with an edge on the controlword and all axes are enabled.
    r.bring_up().unwrap();
    assert!(
        r.bus()
            .drives()
            .iter()
            .all(|d| d.state() == State402::OperationEnabled)
    );
    assert_eq!(r.run_for(200 * MS).unwrap(), CycleStatus::Running);
}
