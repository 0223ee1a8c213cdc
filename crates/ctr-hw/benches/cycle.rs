//! What the 10 ms control loop runs: one robot cycle on the simulated network (RPDO packing, SYNC, TPDO
//! receive, checks; the simulated drives' physics is included), PDO packing alone, and tip-datagram validation.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use ctr_hw::canopen::pdo::{MapEntry, PdoMapping};
use ctr_hw::udp::{FLAG_TRACKING_VALID, TipDatagram, TipFilter, TipReceiverConfig};
use ctr_hw::{Drives, HardwareConfig, InterfaceConfig, SimNetwork};
use std::hint::black_box;
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let cfg = HardwareConfig::six_axis_example(InterfaceConfig::Sim);
    let sim = SimNetwork::from_config(&cfg).unwrap();
    let mut r = Drives::new(cfg, sim).unwrap();
    r.bring_up().unwrap();
    let mut k = 0u32;
    c.bench_function("robot_cycle_six_axes_sim", |b| {
        b.iter(|| {
            k += 1;
            if k.is_multiple_of(15) {
                let x = 0.1 * f64::from(k % 20);
                r.command_positions(&[x, 0.001, -x, 0.002, x, 0.003])
                    .unwrap();
            }
            black_box(r.cycle().unwrap())
        })
    });
    let m = PdoMapping::new(&[MapEntry::new(0x6040, 0, 16), MapEntry::new(0x607A, 0, 32)]).unwrap();
    c.bench_function("rpdo_pack_unpack", |b| {
        b.iter(|| {
            let f = m.pack(0x201, &[black_box(0x3F), black_box(12345)]).unwrap();
            black_box(m.unpack(&f))
        })
    });
    let mut f = TipFilter::new(TipReceiverConfig::default()).unwrap();
    let mut d = TipDatagram {
        flags: FLAG_TRACKING_VALID,
        marker_id: 1,
        session_id: 1,
        sequence: 0,
        capture_time_ns: 0,
        position_m: [0.0, 0.0, 0.1],
        quality_m: 0.0,
        covariance_m2: [0.0; 6],
    };
    let mut seq = 0u32;
    c.bench_function("tip_encode_validate", |b| {
        b.iter(|| {
            seq += 1;
            d.sequence = seq;
            d.capture_time_ns = u64::from(seq) * 10_000_000;
            let bytes = d.encode();
            black_box(
                f.accept(&bytes, None, Duration::from_millis(u64::from(seq) * 10))
                    .is_ok(),
            )
        })
    });
}

criterion_group!(cycle, benches);
criterion_main!(cycle);
