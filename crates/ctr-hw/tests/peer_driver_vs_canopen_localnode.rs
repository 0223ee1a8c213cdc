//! Peer test (a): our driver as master against python-canopen LocalNode stand-ins with our EPOS4-subset object
//! dictionary, over socketcand on 127.0.0.1: boot-up, SDO expedited and segmented both ways, aborts, heartbeats,
//! the full six-axis bring-up and a PPM move, and what the end of a run leaves behind in every node (read back
//! from the stand-ins, with the frames recorded by a passive client on the hub).
//! Requires the pinned Python packages; fails (never skips) without them.

mod common;

use ctr_hw::canopen::nmt::NmtCommand;
use ctr_hw::canopen::sdo;
use ctr_hw::driver::{CycleStatus, Master};
use ctr_hw::socketcand::{SocketcandBus, SocketcandHub};
use ctr_hw::{CanTransport, Drives, HardwareConfig, HwError, InterfaceConfig};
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

/// The six-axis example on the hub. Python over TCP is slower than a drive: the feedback gets more room.
fn standin_config(hub: &SocketcandHub) -> HardwareConfig {
    let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Socketcand {
        address: hub.addr().to_string(),
        channel: "can0".into(),
    });
    cfg.sync_period_ms = 20;
    cfg.feedback_wait_ms = 15;
    cfg.max_missed_feedback = 10;
    cfg.sdo_timeout_ms = 1000;
    cfg.bringup_timeout_ms = 10_000;
    cfg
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
    let end = m.now() + ms(1500);
    while m.now() < end {
        if let Some(f) = m.bus_mut().recv(ms(50)).unwrap()
            && f.id() == 0x702
        {
            beats.push((m.now(), f.data()[0]));
        }
    }
    assert!(beats.iter().all(|b| b.1 == 0x7F));
    // The period from the mean interval after the first beat (the peer's thread and the hub
    // share a loaded machine: one late beat lengthens one interval and shortens the next, so
    // single intervals are not judged). 0x1017 read back gives the value itself.
    assert!(beats.len() >= 8, "{beats:?}");
    let mean = (beats[beats.len() - 1].0 - beats[1].0) / (beats.len() - 2) as u32;
    assert!(
        mean > ms(80) && mean < ms(130),
        "mean interval {mean:?}: {beats:?}"
    );
    assert_eq!(m.read_int(2, 0x1017, 0, 2, false).unwrap(), 100);
    m.nmt(NmtCommand::Start, 2).unwrap();
    let end = m.now() + ms(2000);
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
    let cfg = standin_config(&hub);
    let bus = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(5)).unwrap();
    let mut r = Drives::new(cfg, bus).unwrap();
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

/// A passive client on the hub: records every frame (time, frame) until dropped.
struct Recorder {
    frames: std::sync::Arc<std::sync::Mutex<Vec<(std::time::Instant, ctr_hw::Frame)>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Recorder {
    fn start(hub: &SocketcandHub) -> Recorder {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::{Arc, Mutex};
        let mut bus = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(5)).unwrap();
        let frames = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f2, s2) = (Arc::clone(&frames), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            while !s2.load(Ordering::Relaxed) {
                if let Ok(Some(f)) = bus.recv(Duration::from_millis(20)) {
                    f2.lock().unwrap().push((std::time::Instant::now(), f));
                }
            }
        });
        Recorder {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    /// Stops recording and returns the controlwords sent to `node` through its RPDO1 since `from`.
    fn controlwords(&mut self, node: u8, from: usize) -> Vec<u16> {
        self.frames.lock().unwrap()[from..]
            .iter()
            .filter(|(_, f)| f.id() == 0x200 + u16::from(node))
            .map(|(_, f)| u16::from_le_bytes([f.data()[0], f.data()[1]]))
            .collect()
    }

    fn len(&self) -> usize {
        self.frames.lock().unwrap().len()
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Parses the stand-in's `STATE 1=0x0240/PRE-OPERATIONAL ...` answer into (node, statusword, NMT state).
fn states(line: &str) -> Vec<(u8, u16, String)> {
    line.split_whitespace()
        .skip(1)
        .map(|w| {
            let (n, rest) = w.split_once('=').unwrap();
            let (sw, nmt) = rest.split_once('/').unwrap();
            (
                n.parse().unwrap(),
                u16::from_str_radix(sw.trim_start_matches("0x"), 16).unwrap(),
                nmt.to_owned(),
            )
        })
        .collect()
}

/// The end of a run against python-canopen stand-ins: for a requested stop (a signal), a drive fault with EMCY,
/// a lost heartbeat, and an orderly end, every one of the six nodes ends with its power stage off, as the stand-in
/// itself reports (statusword and NMT state), and on the wire each got quick stop for the ramp, then disable
/// voltage (the faulted node: disable voltage from Fault), never an enable after the first quick stop.
#[test]
fn every_end_leaves_the_python_canopen_standins_de_energised() {
    use ctr_hw::canopen::cia402::State402;
    let (hub, mut peer) = start("1,2,3,4,5,6");
    let mut rec = Recorder::start(&hub);
    let mut cfg = standin_config(&hub);
    cfg.disable_timeout_ms = 1000;
    let bus = SocketcandBus::connect(hub.addr(), "can0", Duration::from_secs(5)).unwrap();
    let mut r = Drives::new(cfg, bus).unwrap();
    let t = Duration::from_secs(10);
    for case in ["requested", "fault", "heartbeat", "orderly"] {
        r.bring_up().unwrap_or_else(|e| panic!("{case}: {e}"));
        r.command_positions(&[0.5, 0.004, -0.3, 0.002, 1.0, 0.006])
            .unwrap();
        assert_eq!(
            r.run_for(Duration::from_millis(200)).unwrap(),
            CycleStatus::Running,
            "{case}"
        );
        let from = rec.len();
        let rep = match case {
            "requested" => {
                r.request_stop();
                r.quick_stop_and_shutdown(Duration::from_millis(300))
            }
            "fault" => {
                peer.command("FAULT 3", "OK", t);
                assert!(
                    matches!(
                        r.run_for(Duration::from_secs(2)).unwrap(),
                        CycleStatus::Stopped(_)
                    ),
                    "{case}"
                );
                r.quick_stop_and_shutdown(Duration::from_millis(300))
            }
            "heartbeat" => {
                peer.command("SILENT 2", "OK", t);
                assert!(
                    matches!(
                        r.run_for(Duration::from_secs(3)).unwrap(),
                        CycleStatus::Stopped(_)
                    ),
                    "{case}"
                );
                r.quick_stop_and_shutdown(Duration::from_millis(300))
            }
            _ => r.shutdown(),
        };
        assert!(rep.all_off(), "{case}: {rep}");
        // The stand-ins' own word.
        // (The NMT command to node 6 is the last frame of the end: ask until the stand-in processed it.)
        let deadline = std::time::Instant::now() + t;
        let st = loop {
            let st = states(&peer.command("STATE", "STATE", t));
            if st.iter().all(|s| s.2 == "PRE-OPERATIONAL") || std::time::Instant::now() > deadline {
                break st;
            }
        };
        assert_eq!(st.len(), 6, "{case}");
        for (node, sw, nmt) in &st {
            let s = State402::from_statusword(*sw);
            let want = if case == "fault" && *node == 3 {
                State402::Fault
            } else {
                State402::SwitchOnDisabled
            };
            assert_eq!(s, want, "{case}: node {node} 0x{sw:04X}");
            assert_eq!(nmt, "PRE-OPERATIONAL", "{case}: node {node}");
        }
        // The wire: once the recorder has the last frame of the end (NMT pre-operational to node 6).
        let deadline = std::time::Instant::now() + t;
        while !rec.frames.lock().unwrap()[from..]
            .iter()
            .any(|(_, f)| f.id() == 0 && f.data() == [0x80, 6])
        {
            assert!(
                std::time::Instant::now() < deadline,
                "{case}: the recorder missed the end"
            );
            std::thread::yield_now();
        }
        for node in 1..=6u8 {
            let cws = rec.controlwords(node, from);
            assert_eq!(cws.last(), Some(&0x0000), "{case}: node {node}: {cws:04X?}");
            let qs = cws.iter().position(|&c| c == 0x0002);
            if case == "orderly" || (case == "fault" && node == 3) {
                if case == "orderly" {
                    assert_eq!(qs, None, "{case}: node {node}: {cws:04X?}");
                }
                continue;
            }
            let k = qs.unwrap_or_else(|| panic!("{case}: node {node}: no quick stop: {cws:04X?}"));
            let off = k + cws[k..].iter().position(|&c| c == 0).unwrap();
            assert!(
                cws[k..off].iter().all(|&c| c == 0x0002),
                "{case}: node {node}: {cws:04X?}"
            );
            assert!(
                cws[off..].iter().all(|&c| c == 0),
                "{case}: node {node}: {cws:04X?}"
            );
        }
    }
    drop(r);
    drop(rec);
    peer.finish(Duration::from_secs(5));
}
