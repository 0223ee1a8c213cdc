//! Peer test (b): python-canopen's master (RemoteNode / BaseNode402, SYNC, PDO read and save) configures our
//! simulated EPOS4 drives over socketcand on 127.0.0.1 and walks them to operation enabled.
//! Requires the pinned Python packages; fails (never skips) without them.

mod common;

use ctr_hw::canopen::cia402::State402;
use ctr_hw::socketcand::SocketcandHub;
use ctr_hw::{HardwareConfig, InterfaceConfig, SimNetwork};
use std::time::Duration;

#[test]
fn python_canopen_master_enables_our_simulated_drives() {
    common::require_python_packages();
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let mut hub = SocketcandHub::bind("127.0.0.1:0", "can0").unwrap();
    hub.attach_sim(SimNetwork::from_config(&cfg).unwrap());
    let args = vec![
        "--port".to_owned(),
        hub.addr().port().to_string(),
        "--nodes".to_owned(),
        "1,2,3,4,5,6".to_owned(),
    ];
    let mut peer = common::Peer::start("master402.py", &args);
    let line = peer.wait_line("{", Duration::from_secs(60));
    peer.finish(Duration::from_secs(5));
    let report: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(report["vendor"], 0xFB);
    assert_eq!(report["device_name"], "EPOS4 Module 24/1.5 (simulated)");
    assert_eq!(report["serial64"].as_u64(), Some(0x0123_4567_89AB_CDEF + 1));
    assert_eq!(report["domain_roundtrip"], true);
    assert_eq!(report["abort_read_only"], 0x0601_0002);
    assert_eq!(report["abort_type_length"], 0x0607_0010);
    assert_eq!(report["abort_no_object"], 0x0602_0000);
    assert_eq!(report["abort_map_while_valid"], 0x0601_0000);
    assert_eq!(report["abort_range"], 0x0609_0030);
    let hb = report["heartbeat_interval_s"].as_f64().unwrap();
    assert!((0.03..0.09).contains(&hb), "heartbeat interval {hb}");
    for n in 1..=6 {
        let r = &report["nodes"][n.to_string()];
        assert_eq!(r["state"], "OPERATION ENABLED", "node {n}: {r}");
    }
    assert_eq!(report["nodes"]["1"]["position"], 4000);
    hub.with_sim(|sim| {
        for d in sim.drives() {
            assert_eq!(d.state(), State402::OperationEnabled, "node {}", d.node());
            assert_eq!(d.od().value(0x1A00, 0), 2);
            assert_eq!(d.od().value(0x1A00, 2), 0x6064_0020);
            assert_eq!(d.od().value(0x1800, 2), 1);
            assert_eq!(d.od().value(0x1400, 2), 255);
            assert_eq!(d.od().value(0x1600, 2), 0x607A_0020);
        }
        assert_eq!(sim.drive(1).unwrap().position_inc(), 4000);
    })
    .unwrap();
}
