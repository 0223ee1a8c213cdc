//! The simulated drive enforces the EPOS4/CiA 301 rules: PDO remap sequence, access, NMT gating, CSP
//! interpolation-period check.

use ctr_hw::canopen::nmt::NmtCommand;
use ctr_hw::canopen::sdo;
use ctr_hw::driver::Master;
use ctr_hw::sim_drives::{SimDriveConfig, SimNetwork};
use ctr_hw::{CanTransport, Frame, HwError};
use std::time::Duration;

fn master() -> Master<SimNetwork> {
    let sim = SimNetwork::new(&[SimDriveConfig::new(1, 4096)]);
    let ms = Duration::from_millis;
    let mut m = Master::new(sim, &[1], 127, Duration::ZERO, ms(250), ms(100));
    m.wait_boot_up(&[1], ms(100)).unwrap();
    m
}

fn code<T: std::fmt::Debug>(r: Result<T, HwError>) -> u32 {
    match r {
        Err(HwError::SdoAbort { code, .. }) => code,
        other => panic!("{other:?}"),
    }
}

#[test]
fn remap_rules_are_enforced() {
    let mut m = master();
    // Mapping entries and count can only change while the PDO is invalid.
    assert_eq!(
        code(m.write_int(1, 0x1A00, 1, 4, 0x6064_0020)),
        sdo::ABORT_UNSUPPORTED_ACCESS
    );
    assert_eq!(
        code(m.write_int(1, 0x1A00, 0, 1, 0)),
        sdo::ABORT_UNSUPPORTED_ACCESS
    );
    m.write_int(1, 0x1800, 1, 4, 0xC000_0181).unwrap();
    // Entries only while sub0 = 0.
    assert_eq!(
        code(m.write_int(1, 0x1A00, 1, 4, 0x6064_0020)),
        sdo::ABORT_UNSUPPORTED_ACCESS
    );
    m.write_int(1, 0x1A00, 0, 1, 0).unwrap();
    // Not mappable, wrong length, RPDO-only objects.
    assert_eq!(
        code(m.write_int(1, 0x1A00, 1, 4, 0x6065_0020)),
        sdo::ABORT_NOT_MAPPABLE
    );
    assert_eq!(
        code(m.write_int(1, 0x1A00, 1, 4, 0x6064_0010)),
        sdo::ABORT_NOT_MAPPABLE
    );
    assert_eq!(
        code(m.write_int(1, 0x1600, 1, 4, 0x6041_0010)),
        sdo::ABORT_UNSUPPORTED_ACCESS,
        "RPDO1 still valid"
    );
    for s in 1..=3 {
        m.write_int(1, 0x1A00, s, 4, 0x6064_0020).unwrap();
    }
    assert_eq!(code(m.write_int(1, 0x1A00, 0, 1, 3)), sdo::ABORT_PDO_LENGTH);
    m.write_int(1, 0x1A00, 0, 1, 2).unwrap();
    // A COB-ID of another node is refused; the own one re-validates the PDO.
    assert_eq!(
        code(m.write_int(1, 0x1800, 1, 4, 0x4000_0182)),
        sdo::ABORT_RANGE
    );
    m.write_int(1, 0x1800, 1, 4, 0x4000_0181).unwrap();
    assert_eq!(code(m.write_int(1, 0x1800, 2, 1, 241)), sdo::ABORT_RANGE);
    // Other access rules.
    assert_eq!(
        code(m.write_int(1, 0x1005, 0, 4, 0x81)),
        sdo::ABORT_READ_ONLY
    );
    assert_eq!(code(m.write_int(1, 0x6083, 0, 4, 0)), sdo::ABORT_TOO_LOW);
    assert_eq!(code(m.write_int(1, 0x60C2, 1, 1, 101)), sdo::ABORT_TOO_HIGH);
    assert_eq!(code(m.write_int(1, 0x6060, 0, 1, 2)), sdo::ABORT_RANGE);
    assert_eq!(code(m.sdo_read(1, 0x1018, 7)), sdo::ABORT_NO_SUB);
    assert_eq!(
        code(m.write_int(1, 0x1010, 1, 4, 1)),
        sdo::ABORT_CANNOT_STORE
    );
    m.write_int(1, 0x1010, 1, 4, 0x6576_6173).unwrap();
}

#[test]
fn nmt_gates_sdo_and_pdo() {
    let mut m = master();
    // PDOs are ignored in pre-operational: no TPDO on SYNC.
    m.send(&Frame::new(0x80, &[]).unwrap()).unwrap();
    assert!(m.poll_frame(Duration::from_millis(5)).unwrap().is_none());
    m.nmt(NmtCommand::Start, 1).unwrap();
    m.send(&Frame::new(0x80, &[]).unwrap()).unwrap();
    let f = m.poll_frame(Duration::from_millis(5)).unwrap().unwrap();
    assert_eq!(f.id(), 0x181);
    // Stopped: no SDO answer (timeout with abort).
    m.nmt(NmtCommand::Stop, 1).unwrap();
    assert!(matches!(
        m.sdo_read(1, 0x1000, 0),
        Err(HwError::SdoTimeout { .. })
    ));
    m.nmt(NmtCommand::EnterPreOperational, 1).unwrap();
    assert_eq!(m.read_int(1, 0x1000, 0, 4, false).unwrap(), 0x0002_0192);
    // Reset node: boot-up again and defaults restored.
    m.write_int(1, 0x1017, 0, 2, 100).unwrap();
    m.nmt(NmtCommand::ResetNode, 1).unwrap();
    m.wait_boot_up(&[1], Duration::from_millis(100)).unwrap();
    assert_eq!(m.read_int(1, 0x1017, 0, 2, false).unwrap(), 0);
}

#[test]
fn csp_interpolation_period_mismatch_sets_the_warning_bit() {
    let mut m = master();
    m.write_int(1, 0x6060, 0, 1, 8).unwrap();
    m.write_int(1, 0x60C2, 1, 1, 10).unwrap();
    m.nmt(NmtCommand::Start, 1).unwrap();
    let sync = Frame::new(0x80, &[]).unwrap();
    let mut last_sw = 0u16;
    for period in [10u64, 10, 10, 30, 30, 30] {
        m.pump_until(m.now() + Duration::from_millis(period))
            .unwrap();
        m.send(&sync).unwrap();
        while let Some(f) = m.poll_frame(Duration::from_millis(1)).unwrap() {
            if f.id() == 0x181 {
                last_sw = u16::from_le_bytes([f.data()[0], f.data()[1]]);
            }
        }
        if period == 10 && m.bus().now() > Duration::from_millis(40) {
            assert_eq!(last_sw & 0x80, 0, "matching period: no warning");
        }
    }
    assert_ne!(
        last_sw & 0x80,
        0,
        "30 ms SYNC vs 10 ms interpolation period"
    );
}
