//! Property test: segmented (and expedited) SDO transfers of arbitrary payloads, both directions, between our
//! sans-IO SDO client and the simulated drive's SDO server (domain object 0x1F50:01).

use ctr_hw::canopen::sdo::{SdoClient, SdoStep};
use ctr_hw::sim_drives::{SimDriveConfig, SimNetwork};
use ctr_hw::{CanTransport, Frame};
use proptest::prelude::*;
use std::time::Duration;

fn booted() -> SimNetwork {
    let mut sim = SimNetwork::new(&[SimDriveConfig::new(1, 4096)]);
    while sim.recv(Duration::from_millis(20)).unwrap().is_some() {}
    sim
}

/// Runs one transfer to completion, counting request frames.
fn run(sim: &mut SimNetwork, c: &mut SdoClient, first: Frame) -> Result<usize, String> {
    let mut frames = 1;
    sim.send(&first).unwrap();
    loop {
        let Some(f) = sim.recv(Duration::from_millis(50)).unwrap() else {
            return Err("no response".into());
        };
        match c.on_frame(sim.now(), &f) {
            SdoStep::Idle => {}
            SdoStep::Send(f) => {
                frames += 1;
                sim.send(&f).unwrap();
            }
            SdoStep::Done => return Ok(frames),
            SdoStep::Failed { error, .. } => return Err(error.to_string()),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn arbitrary_payloads_round_trip(data in proptest::collection::vec(any::<u8>(), 1..1024)) {
        let mut sim = booted();
        let mut c = SdoClient::new(1, Duration::from_millis(100));
        let f = c.download(sim.now(), 0x1F50, 1, &data).unwrap();
        let n = run(&mut sim, &mut c, f).map_err(TestCaseError::fail)?;
        // Expedited for 1..=4 bytes, else initiate + ceil(len/7) segments.
        let expect = if data.len() <= 4 { 1 } else { 1 + data.len().div_ceil(7) };
        prop_assert_eq!(n, expect);
        let f = c.upload(sim.now(), 0x1F50, 1).unwrap();
        let n = run(&mut sim, &mut c, f).map_err(TestCaseError::fail)?;
        prop_assert_eq!(c.data(), &data[..]);
        let expect = if data.len() <= 4 { 1 } else { 1 + data.len().div_ceil(7) };
        prop_assert_eq!(n, expect);
    }
}

#[test]
fn too_long_download_is_aborted_by_the_server() {
    let mut sim = booted();
    let mut c = SdoClient::new(1, Duration::from_millis(100));
    let f = c.download(sim.now(), 0x1F50, 1, &[0u8; 2000]).unwrap();
    let e = run(&mut sim, &mut c, f).unwrap_err();
    assert!(e.contains("0x06070012"), "{e}");
    // The device name needs a segmented upload.
    let f = c.upload(sim.now(), 0x1008, 0).unwrap();
    run(&mut sim, &mut c, f).unwrap();
    assert_eq!(c.data(), b"EPOS4 Module 24/1.5 (simulated)");
}
