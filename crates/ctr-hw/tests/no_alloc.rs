//! The steady-state control cycle (PDO packing, SYNC, receive, heartbeats, new targets, CSP interpolation) does
//! not allocate: checked with a counting global allocator over warm cycles on the simulated network.

use ctr_alloc_count::allocations;
use ctr_hw::driver::CycleStatus;
use ctr_hw::epos4::od::OperationMode;
use ctr_hw::udp::{FLAG_TRACKING_VALID, TipDatagram, TipFilter, TipKey, TipReceiverConfig, Wire};
use ctr_hw::{CanTransport, Drives, HardwareConfig, InterfaceConfig, SimNetwork};
use std::time::Duration;

#[global_allocator]
static A: ctr_alloc_count::CountingAllocator = ctr_alloc_count::CountingAllocator;

fn robot(mode: OperationMode) -> Drives<SimNetwork> {
    let mut cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    cfg.mode = mode;
    let sim = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, sim).unwrap();
    r.bring_up().unwrap();
    r
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = allocations(|| vec![1u8; 100]);
    assert!(n >= 1 && v.len() == 100);
}

#[test]
fn ppm_cycles_do_not_allocate() {
    let mut r = robot(OperationMode::Ppm);
    // Warm up: the first targets, queues reach their working size.
    for k in 0..100 {
        if k % 15 == 0 {
            r.command_position(0, 0.001 * f64::from(k)).unwrap();
        }
        r.cycle().unwrap();
    }
    let (status, n) = allocations(|| {
        let mut s = CycleStatus::Running;
        for k in 0..300 {
            if k % 15 == 0 {
                r.command_positions(&[
                    0.002 * f64::from(k),
                    0.0001,
                    -0.001 * f64::from(k),
                    0.0002,
                    0.1,
                    0.003,
                ])
                .unwrap();
            }
            s = r.cycle().unwrap();
            let _ = r.feedback()[0].position;
        }
        s
    });
    assert_eq!(status, CycleStatus::Running);
    assert_eq!(n, 0, "{n} allocations in 300 warm PPM cycles");
}

#[test]
fn csp_cycles_do_not_allocate() {
    let mut r = robot(OperationMode::Csp);
    for _ in 0..100 {
        r.cycle().unwrap();
    }
    let (status, n) = allocations(|| {
        let mut s = CycleStatus::Running;
        for k in 0..300u32 {
            if k % 15 == 0 {
                let t0 = r.bus().now();
                for j in 0..10u32 {
                    let t = t0 + Duration::from_millis(u64::from(150 * j));
                    r.push_waypoint(0, t, 0.01 * f64::from(k + j) / 30.0)
                        .unwrap();
                }
            }
            s = r.cycle().unwrap();
        }
        s
    });
    assert_eq!(status, CycleStatus::Running);
    assert_eq!(n, 0, "{n} allocations in 300 warm CSP cycles");
}

/// A valid tracking datagram of session 1 at (0, 0, 0.1) m, sequence and capture time 0.
fn valid_datagram() -> TipDatagram {
    TipDatagram {
        flags: FLAG_TRACKING_VALID,
        marker_id: 1,
        session_id: 1,
        sequence: 0,
        capture_time_ns: 0,
        position_m: [0.0, 0.0, 0.1],
        quality_m: 0.0,
        covariance_m2: [0.0; 6],
    }
}

#[test]
fn tip_filter_does_not_allocate() {
    let mut f = TipFilter::new(TipReceiverConfig::default()).unwrap();
    let mut d = valid_datagram();
    let ((), n) = allocations(|| {
        for k in 0..1000u32 {
            d.sequence = k;
            d.capture_time_ns = u64::from(k) * 10_000_000;
            let b = d.encode();
            let _ = f.accept(&b, None, Duration::from_millis(u64::from(k) * 10));
            let _ = f.slot().latest();
        }
    });
    assert_eq!(f.counters().accepted, 1000);
    assert_eq!(n, 0, "{n} allocations in the tip filter");
}

#[test]
fn authenticated_tip_path_does_not_allocate() {
    let key = TipKey::new(1, &[0x11; 32]).unwrap();
    let mut f = TipFilter::with_key(TipReceiverConfig::default(), Some(key.clone()));
    let mut d = valid_datagram();
    let ((), n) = allocations(|| {
        for k in 0..1000u32 {
            d.sequence = k;
            d.capture_time_ns = u64::from(k) * 10_000_000;
            let w = Wire::encode(&d, Some(&key));
            let _ = f.accept(w.as_bytes(), None, Duration::from_millis(u64::from(k) * 10));
            // and the rejections: unauthenticated, bad tag
            let _ = f.accept(&d.encode(), None, Duration::from_millis(u64::from(k) * 10));
            let mut bad = w;
            bad.as_mut_bytes()[100] ^= 1;
            let _ = f.accept(
                bad.as_bytes(),
                None,
                Duration::from_millis(u64::from(k) * 10),
            );
        }
    });
    assert_eq!(f.counters().accepted, 1000);
    assert_eq!(n, 0, "{n} allocations in the authenticated tip path");
}
