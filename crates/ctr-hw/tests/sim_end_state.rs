//! What the end of a run leaves behind, read from the simulated drives themselves (their CiA 402 state, not the
//! driver's log) and from the frames on the wire: for every way a run can end (requested stop, EMCY fault,
//! heartbeat loss, reboot, lost feedback, a transport error that passes, an orderly end), every drive ends with
//! its power stage off; on the wire each node sees quick stop (0x0002) for the ramp, then disable voltage
//! (0x0000), and never an enable after the first quick stop.

use ctr_hw::canopen::cia402::{CW_DISABLE_VOLTAGE, CW_QUICK_STOP, State402};
use ctr_hw::canopen::nmt::NmtState;
use ctr_hw::driver::{CycleStatus, ShutdownReport};
use ctr_hw::epos4::od::OperationMode;
use ctr_hw::{CanTransport, Drives, HardwareConfig, InterfaceConfig, SimNetwork};
use std::time::Duration;

const MS: Duration = Duration::from_millis(1);
const RAMP: Duration = Duration::from_millis(500);

#[derive(Debug, Clone, Copy)]
enum End {
    Orderly,
    Requested,
    Emcy,
    HeartbeatLoss,
    Reboot,
    FeedbackLost,
    TransportErrorPasses,
}

fn moving_robot(mode: OperationMode) -> Drives<SimNetwork> {
    let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    cfg.mode = mode;
    let sim = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, sim).unwrap();
    r.bring_up().unwrap();
    let targets = [3.0, 0.09, -3.0, 0.09, 3.0, 0.09];
    if mode == OperationMode::Csp {
        r.command_positions_over(&targets, 100).unwrap();
    } else {
        r.command_positions(&targets).unwrap();
    }
    assert_eq!(r.run_for(300 * MS).unwrap(), CycleStatus::Running);
    r.bus_mut().set_capture(true);
    r
}

/// The controlwords sent to `node` through its RPDO1 (0x200 + node), in order.
fn controlwords(r: &Drives<SimNetwork>, node: u8) -> Vec<u16> {
    r.bus()
        .captured()
        .iter()
        .filter(|(_, f)| f.id() == 0x200 + u16::from(node))
        .map(|(_, f)| u16::from_le_bytes([f.data()[0], f.data()[1]]))
        .collect()
}

fn end_with(mode: OperationMode, how: End) -> (Drives<SimNetwork>, ShutdownReport) {
    let mut r = moving_robot(mode);
    let rep = match how {
        End::Orderly => r.shutdown(),
        End::Requested => {
            r.request_stop();
            r.quick_stop_and_shutdown(RAMP)
        }
        End::Emcy => {
            r.bus_mut().raise_emcy(3, 0x2310);
            let _ = r.run_for(100 * MS).unwrap();
            r.quick_stop_and_shutdown(RAMP)
        }
        End::HeartbeatLoss => {
            r.bus_mut().drive_mut(4).unwrap().set_object(0x1017, 0, 0);
            assert!(matches!(
                r.run_for(1000 * MS).unwrap(),
                CycleStatus::Stopped(_)
            ));
            r.quick_stop_and_shutdown(RAMP)
        }
        End::Reboot => {
            r.bus_mut().reboot(2);
            assert!(matches!(
                r.run_for(1000 * MS).unwrap(),
                CycleStatus::Stopped(_)
            ));
            r.quick_stop_and_shutdown(RAMP)
        }
        End::FeedbackLost => {
            // Node 5's TPDOs are lost for 10 cycles: the driver stops on missed feedback.
            r.bus_mut().drop_from(5, 10);
            assert!(matches!(
                r.run_for(1000 * MS).unwrap(),
                CycleStatus::Stopped(_)
            ));
            r.quick_stop_and_shutdown(RAMP)
        }
        End::TransportErrorPasses => {
            // Bus-off for a moment (a cycle fails), then the bus works again.
            r.bus_mut().set_bus_off(true);
            assert!(r.cycle().is_err());
            r.bus_mut().set_bus_off(false);
            r.quick_stop_and_shutdown(RAMP)
        }
    };
    (r, rep)
}

fn check(mode: OperationMode, how: End) {
    let (mut r, rep) = end_with(mode, how);
    let what = format!("{mode:?} {how:?}");
    assert!(rep.all_off(), "{what}: {rep}");
    assert_eq!(rep.nodes.len(), 6);
    // The drives' own state, now and after the PC went away (1 s without its heartbeat).
    for t in [Duration::ZERO, 1000 * MS] {
        let at = r.bus().now() + t;
        r.bus_mut().advance_to(at);
        for d in r.bus().drives() {
            assert!(
                d.state().is_power_off(),
                "{what}: node {} in {:?} after {t:?}",
                d.node(),
                d.state()
            );
            assert!(d.is_stopped(), "{what}: node {} still moving", d.node());
            assert_ne!(d.nmt_state(), NmtState::Operational, "{what}");
        }
    }
    for n in &rep.nodes {
        let d = r.bus().drive(n.node).unwrap();
        if how as u8 != End::Emcy as u8 || n.node != 3 {
            assert_eq!(
                d.state(),
                State402::SwitchOnDisabled,
                "{what}: node {}",
                n.node
            );
        }
    }
    // On the wire, per node: after the first quick stop no enable; the last controlword is disable voltage.
    for n in &rep.nodes {
        let cws = controlwords(&r, n.node);
        let last = cws.last().copied();
        if matches!(how, End::Reboot) && n.node == 2 {
            // The rebooted drive lost its PDO mapping: it was disabled by SDO.
            continue;
        }
        assert_eq!(
            last,
            Some(CW_DISABLE_VOLTAGE),
            "{what}: node {} {cws:04X?}",
            n.node
        );
        let first_qs = cws.iter().position(|&c| c == CW_QUICK_STOP);
        if matches!(how, End::Emcy) && n.node == 3 {
            // The faulted node: disable voltage from its fault state, never an enable again.
            let k = cws.iter().position(|&c| c == CW_DISABLE_VOLTAGE).unwrap();
            assert!(
                cws[k..].iter().all(|&c| c & 0x0F != 0x0F),
                "{what}: {cws:04X?}"
            );
            continue;
        }
        match how {
            End::Orderly => assert_eq!(first_qs, None, "{what}: an orderly end has no quick stop"),
            _ => {
                let k = first_qs.unwrap_or_else(|| {
                    panic!("{what}: node {} never got a quick stop: {cws:04X?}", n.node)
                });
                let first_off = cws.iter().position(|&c| c == CW_DISABLE_VOLTAGE).unwrap();
                assert!(k < first_off, "{what}: node {} {cws:04X?}", n.node);
                assert!(
                    cws[k..].iter().all(|&c| c & 0x0F != 0x0F),
                    "{what}: node {} enabled again after the quick stop: {cws:04X?}",
                    n.node
                );
            }
        }
    }
}

#[test]
fn every_end_leaves_every_drive_with_the_power_stage_off_ppm() {
    for how in [
        End::Orderly,
        End::Requested,
        End::Emcy,
        End::HeartbeatLoss,
        End::Reboot,
        End::FeedbackLost,
        End::TransportErrorPasses,
    ] {
        check(OperationMode::Ppm, how);
    }
}

#[test]
fn every_end_leaves_every_drive_with_the_power_stage_off_csp() {
    for how in [End::Orderly, End::Requested, End::Emcy, End::Reboot] {
        check(OperationMode::Csp, how);
    }
}

#[test]
fn the_ramp_runs_before_the_disable_and_the_disable_is_quick() {
    let (r, rep) = end_with(OperationMode::Ppm, End::Requested);
    // The axes were moving at full speed: the ramp takes real time but ends once all are still.
    assert!(rep.ramp > 20 * MS && rep.ramp <= RAMP + 20 * MS, "{rep:?}");
    // Disable confirmed through the PDOs within a few SYNC periods, not a timeout.
    assert!(rep.disable < 50 * MS, "{rep:?}");
    assert!(
        rep.nodes
            .iter()
            .all(|n| n.confirmed == ctr_hw::driver::Confirmation::Pdo && n.supervision_off)
    );
    // On the wire the ramp lasted: several quick-stop cycles before the first disable.
    let cws = controlwords(&r, 1);
    let qs = cws.iter().filter(|&&c| c == CW_QUICK_STOP).count();
    assert!(qs >= 3, "{cws:04X?}");
}

#[test]
fn a_drive_that_cannot_be_confirmed_off_is_named_and_keeps_its_supervision() {
    let mut r = moving_robot(OperationMode::Ppm);
    // Nothing the master sends reaches node 6 any more (its TPDOs still arrive, Operation Enabled): nothing can
    // confirm it off. (Its own heartbeat supervision is off here, so that it does not fault on its own.)
    r.bus_mut().drive_mut(6).unwrap().set_object(0x1016, 1, 0);
    r.bus_mut().drop_to(6, u32::MAX);
    let rep = r.quick_stop_and_shutdown(RAMP);
    assert!(!rep.all_off(), "{rep}");
    let bad: Vec<u8> = rep.not_off().map(|n| n.node).collect();
    assert_eq!(bad, vec![6], "{rep}");
    let n6 = &rep.nodes[5];
    assert_eq!(n6.state, State402::OperationEnabled, "{n6:?}");
    assert!(
        !n6.supervision_off,
        "the unconfirmed node keeps watching the master heartbeat"
    );
    // Not even attempted on the wire: no SDO download to 0x1016:01 of node 6.
    let hb_off_to_6 = r.bus().captured().iter().any(|(_, f)| {
        f.id() == 0x606 && f.data()[0] & 0xE0 == 0x20 && f.data()[1..4] == [0x16, 0x10, 0x01]
    });
    assert!(!hb_off_to_6);
    assert!(n6.error.is_some(), "{n6:?}");
    assert!(
        rep.to_string().contains("node 6") && rep.to_string().contains("NOT CONFIRMED"),
        "{rep}"
    );
    for n in &rep.nodes[..5] {
        assert!(n.is_off() && n.supervision_off, "{n:?}");
    }
}

#[test]
fn a_drive_confirmed_only_by_sdo_counts_as_off() {
    let mut r = moving_robot(OperationMode::Ppm);
    // Node 2 reboots during the stop: its PDO mapping is gone, the SDO read-back confirms it.
    r.bus_mut().reboot(2);
    let _ = r.run_for(500 * MS).unwrap();
    let rep = r.quick_stop_and_shutdown(RAMP);
    assert!(rep.all_off(), "{rep}");
    assert_eq!(
        rep.nodes[1].confirmed,
        ctr_hw::driver::Confirmation::Sdo,
        "{rep}"
    );
}

/// The simulated network behind a transport that fails a given number of sends (an I/O error that passes).
struct Flaky {
    net: SimNetwork,
    fail: u32,
}

impl CanTransport for Flaky {
    fn send(&mut self, frame: &ctr_hw::Frame) -> Result<(), ctr_hw::HwError> {
        if self.fail > 0 {
            self.fail -= 1;
            return Err(ctr_hw::HwError::Io {
                context: "test",
                source: std::io::Error::other("flaky"),
            });
        }
        self.net.send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<ctr_hw::Frame>, ctr_hw::HwError> {
        self.net.recv(timeout)
    }
    fn now(&self) -> Duration {
        self.net.now()
    }
}

/// Sends that fail during the end (in the ramp, and in an SDO transfer of the fallback) neither end the ramp nor
/// leave the SDO client busy: every drive still ends with its power stage off.
#[test]
fn transport_errors_during_the_end_do_not_leave_a_drive_powered() {
    for fail in [1, 2, 3, 7, 12] {
        let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
        let net = SimNetwork::from_config(&cfg).unwrap();
        let mut r = Drives::new(cfg, Flaky { net, fail: 0 }).unwrap();
        r.bring_up().unwrap();
        r.command_positions(&[3.0, 0.09, -3.0, 0.09, 3.0, 0.09])
            .unwrap();
        assert_eq!(r.run_for(300 * MS).unwrap(), CycleStatus::Running);
        r.bus_mut().fail = fail;
        let rep = r.quick_stop_and_shutdown(RAMP);
        assert!(rep.all_off(), "{fail} failed sends: {rep}");
        for d in r.bus().net.drives() {
            assert_eq!(
                d.state(),
                State402::SwitchOnDisabled,
                "{fail}: node {}",
                d.node()
            );
        }
    }
    // An SDO transfer whose request could not be sent frees its client: the next one works.
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let net = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, Flaky { net, fail: 0 }).unwrap();
    r.bring_up().unwrap();
    r.bus_mut().fail = 1;
    assert!(r.read_statusword(0).is_err());
    assert!(r.read_statusword(0).is_ok(), "the SDO client stayed busy");
}
