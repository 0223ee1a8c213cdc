//! Peer test (a): our driver as master against python-canopen LocalNode stand-ins with our EPOS4-subset object
//! dictionary, over socketcand on 127.0.0.1: boot-up, SDO expedited and segmented both ways, aborts, heartbeats,
//! and the full six-axis bring-up and a PPM move.
//! Requires the pinned Python packages; fails (never skips) without them.

mod common;

use ctr_hw::canopen::nmt::NmtCommand;
use ctr_hw::canopen::sdo;
use ctr_hw::driver::{CycleStatus, Master};
use ctr_hw::socketcand::{SocketcandBus, SocketcandHub};
use ctr_hw::{CanTransport, HardwareConfig, HwError, InterfaceConfig, Robot};
use std::time::Duration;

fn start(nodes: &str) -> (SocketcandHub, common::Peer) {
    common::require_python_packages();
    let hub = SocketcandHub::bind("127.0.0.1:0", "can0").unwrap();
    let args = vec![
        "--port".to_owned(),
        hub.addr().port().to_string(),
        "--nodes".to_owned(),
        nodes.to_owned(),
    ];
    let mut peer = common::Peer::start("epos4_standin.py", &args);
    peer.wait_line("READY", Duration::from_secs(30));
    (hub, peer)
}

fn abort_code(r: Result<impl std::fmt::Debug, HwError>) -> u32 {
    match r {
        Err(HwError::SdoAbort { code, .. }) => code,
        other => panic!("expected an abort, got {other:?}"),
    }
}

#[test]
fn sdo_nmt_and_heartbeat_against_python_canopen() {
    let (hub, peer) = start("1,2");
    let bus = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(5)).unwrap();
    let ms = Duration::from_millis;
    let mut m = Master::new(bus, &[1, 2], 127, Duration::ZERO, ms(500), ms(1000));
    // Boot-up after reset communication.
    m.nmt(NmtCommand::ResetCommunication, 0).unwrap();
    m.wait_boot_up(&[1, 2], Duration::from_secs(3)).unwrap();
    // Expedited upload / download.
    assert_eq!(m.read_int(1, 0x1018, 1, 4, false).unwrap(), 0xFB);
    m.write_verify(2, 0x607D, 1, 4, true, -123_456).unwrap();
    m.write_verify(2, 0x6060, 0, 1, true, 8).unwrap();
    // Segmented upload (string), segmented download and upload (domain), 8-byte object.
    let name = m.sdo_read(1, 0x1008, 0).unwrap();
    assert_eq!(name, b"EPOS4 stand-in (python-canopen LocalNode)");
    let blob: Vec<u8> = (0..=200u8).rev().collect();
    m.sdo_write(2, 0x1F50, 1, &blob).unwrap();
    assert_eq!(m.sdo_read(2, 0x1F50, 1).unwrap(), blob);
    // An empty segmented download is accepted; python-canopen then answers "no data available" on upload.
    m.sdo_write(1, 0x1F50, 1, &[]).unwrap();
    match m.sdo_read(1, 0x1F50, 1) {
        Ok(d) => assert!(d.is_empty()),
        Err(HwError::SdoAbort {
            code: 0x0800_0024,
            name,
            ..
        }) => assert_eq!(name, "no data available"),
        Err(e) => panic!("{e}"),
    }
    for len in [1usize, 4, 5, 7, 8, 13, 14, 15] {
        let data: Vec<u8> = (0..len as u8).collect();
        m.sdo_write(1, 0x1F50, 1, &data).unwrap();
        assert_eq!(m.sdo_read(1, 0x1F50, 1).unwrap(), data, "len {len}");
    }
    assert_eq!(
        m.sdo_read(1, 0x2100, 1).unwrap(),
        0x0123_4567_89AB_CDEFu64.to_le_bytes()
    );
    // Aborts from an implementation we did not write, decoded to names.
    assert_eq!(abort_code(m.sdo_read(1, 0x2222, 0)), sdo::ABORT_NO_OBJECT);
    assert_eq!(
        abort_code(m.sdo_write(1, 0x6041, 0, &[1, 0])),
        sdo::ABORT_READ_ONLY
    );
    assert_eq!(
        abort_code(m.sdo_write(1, 0x1017, 0, &[100, 0, 0, 0])),
        sdo::ABORT_TYPE_LENGTH
    );
    match m.sdo_read(1, 0x2222, 0) {
        Err(e) => assert!(e.to_string().contains("object does not exist"), "{e}"),
        Ok(_) => panic!(),
    }
    // Heartbeat: 0x1017 = 100 ms gives beats ~100 ms apart, state pre-operational, then operational after start.
    m.write_int(2, 0x1017, 0, 2, 100).unwrap();
    let mut beats = Vec::new();
    let end = m.now() + ms(650);
    while m.now() < end {
        if let Some(f) = m.bus_mut().recv(ms(50)).unwrap()
            && f.id() == 0x702
        {
            beats.push((m.now(), f.data()[0]));
        }
    }
    assert!(beats.len() >= 5, "{beats:?}");
    assert!(beats.iter().all(|b| b.1 == 0x7F));
    for w in beats.windows(2).skip(1) {
        let dt = w[1].0 - w[0].0;
        assert!(dt > ms(60) && dt < ms(160), "interval {dt:?}");
    }
    m.nmt(NmtCommand::Start, 2).unwrap();
    let end = m.now() + ms(400);
    let mut operational = false;
    while m.now() < end && !operational {
        if let Some(f) = m.bus_mut().recv(ms(50)).unwrap() {
            operational = f.id() == 0x702 && f.data() == [0x05];
        }
    }
    assert!(operational, "heartbeat reports operational");
    drop(m);
    peer.finish(Duration::from_secs(5));
}

#[test]
fn six_axis_bring_up_against_python_canopen_standins() {
    let (hub, peer) = start("1,2,3,4,5,6");
    let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Socketcand {
        address: hub.addr().to_string(),
        channel: "can0".into(),
    });
    // Python over TCP is slower than a drive: give the feedback more room.
    cfg.sync_period_ms = 20;
    cfg.feedback_wait_ms = 15;
    cfg.max_missed_feedback = 10;
    cfg.sdo_timeout_ms = 1000;
    cfg.bringup_timeout_ms = 10_000;
    let bus = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(5)).unwrap();
    let mut r = Robot::new(cfg, bus).unwrap();
    r.bring_up().unwrap();
    assert!(
        r.feedback()
            .iter()
            .all(|f| f.state == ctr_hw::canopen::cia402::State402::OperationEnabled)
    );
    let targets = [0.5, 0.004, -0.3, 0.002, 1.0, 0.006];
    r.command_positions(&targets).unwrap();
    assert_eq!(
        r.run_for(Duration::from_millis(600)).unwrap(),
        CycleStatus::Running
    );
    for (i, (&t, f)) in targets.iter().zip(r.feedback()).enumerate() {
        let tol = 1.0 / r.scale(i).unwrap().inc_per_unit();
        assert!(
            (f.position - t).abs() <= tol,
            "axis {i}: {} vs {t}",
            f.position
        );
    }
    // Read-back by SDO through the LocalNode's own SDO server.
    assert!((r.read_position(0).unwrap() - 0.5).abs() < 1e-3);
    drop(r);
    peer.finish(Duration::from_secs(5));
}
