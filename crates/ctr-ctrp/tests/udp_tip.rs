//! UDP tip datagrams over loopback: validation cases, CSV replay, and a fuzz-style decoder test.

use ctr_ctrp::{
    FLAG_TRACKING_VALID, RejectReason, ReplayOptions, TipDatagram, TipFilter, TipReceiver,
    TipReceiverConfig, TipSender, replay_csv,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn receiver() -> TipReceiver {
    TipReceiver::bind(TipReceiverConfig {
        bind: "127.0.0.1:0".into(),
        allowed_sources: vec!["127.0.0.1".parse().unwrap()],
        ..TipReceiverConfig::default()
    })
    .unwrap()
}

#[test]
fn loopback_validation_cases_are_counted_by_reason() {
    let mut rx = receiver();
    let addr = rx.local_addr().unwrap();
    let mut tx = TipSender::new(addr, 3).unwrap();
    let now = tx.clock_ns();
    let good = |tx: &mut TipSender, dt_ms: u64, p: [f64; 3]| {
        tx.next_datagram(now + dt_ms * 1_000_000, Some(p), 1e-4, None)
            .unwrap()
            .encode()
    };
    let d0 = good(&mut tx, 0, [0.0, 0.0, 0.1]);
    let d1 = good(&mut tx, 10, [0.001, 0.0, 0.1]);
    let d2 = good(&mut tx, 20, [0.002, 0.0, 0.1]);
    tx.send_bytes(&d0).unwrap();
    tx.send_bytes(&d2).unwrap();
    tx.send_bytes(&d1).unwrap(); // reordered: dropped
    tx.send_bytes(&d2).unwrap(); // duplicate: dropped
    tx.send_bytes(&d2[..60]).unwrap(); // truncated
    let mut bad_crc = d2;
    bad_crc[40] ^= 0xFF;
    tx.send_bytes(&bad_crc).unwrap();
    let mut nan = TipDatagram::decode(&good(&mut tx, 30, [0.0; 3])).unwrap();
    nan.position_m[0] = f64::NAN;
    tx.send_bytes(&nan.encode()).unwrap();
    let far = good(&mut tx, 40, [0.0, 0.0, 5.0]);
    tx.send_bytes(&far).unwrap(); // outside the workspace
    tx.send_bytes(&[0u8; 200]).unwrap(); // bad magic
    tx.send_now(None).unwrap(); // no measurement
    let mut total = 0;
    for _ in 0..50 {
        total += rx.poll(Duration::from_millis(5)).unwrap();
        if total >= 10 {
            break;
        }
    }
    assert_eq!(total, 10);
    let c = rx.filter().counters();
    assert_eq!(c.accepted, 2);
    assert_eq!(c.get(RejectReason::Sequence), 2);
    assert_eq!(c.get(RejectReason::Size), 1);
    assert_eq!(c.get(RejectReason::Crc), 1);
    assert_eq!(c.get(RejectReason::NonFinite), 1);
    assert_eq!(c.get(RejectReason::Workspace), 1);
    assert_eq!(c.get(RejectReason::Magic), 1);
    assert_eq!(c.no_measurement, 1);
    // d1 was skipped when d2 arrived; the NaN and workspace frames are rejected, so they change nothing and
    // the "no measurement" frame after them shows a gap of two.
    assert_eq!(c.lost, 3);
    // Only the newest valid sample is kept.
    let s = rx.slot().latest().unwrap();
    assert_eq!(s.sequence, 2);
    assert!((s.position_m[0] - 0.002).abs() < 1e-12);
}

#[test]
fn staleness_is_detected_over_loopback() {
    let mut rx = receiver();
    let mut tx = TipSender::new(rx.local_addr().unwrap(), 0).unwrap();
    let t = tx.clock_ns() + 1_000_000_000;
    let first = tx
        .next_datagram(t, Some([0.0, 0.0, 0.1]), 0.0, None)
        .unwrap()
        .encode();
    tx.send_bytes(&first).unwrap();
    rx.poll(Duration::from_millis(20)).unwrap();
    // Claims a capture 200 ms before the previous one, but arrives later: 200+ ms latency.
    let d = tx
        .next_datagram(t - 200_000_000, Some([0.0, 0.0, 0.1]), 0.0, None)
        .unwrap();
    tx.send_bytes(&d.encode()).unwrap();
    rx.poll(Duration::from_millis(20)).unwrap();
    assert_eq!(rx.filter().counters().get(RejectReason::Stale), 1);
}

#[test]
fn csv_replay_reaches_the_receiver_thread() {
    // Real-time replay on a loaded machine: do not let scheduling delays count as staleness here.
    let rx = TipReceiver::bind(TipReceiverConfig {
        bind: "127.0.0.1:0".into(),
        max_latency_ms: 2000.0,
        lost_after_ms: 2000.0,
        ..TipReceiverConfig::default()
    })
    .unwrap();
    let addr = rx.local_addr().unwrap();
    let slot = rx.slot();
    let stop = Arc::new(AtomicBool::new(false));
    let h = rx.spawn(Arc::clone(&stop));
    let csv = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tip_replay.csv");
    let rep = replay_csv(
        &csv,
        addr,
        &ReplayOptions {
            marker_id: 4,
            time_scale: 1.0,
            repeat: 2,
            key: None,
        },
    )
    .unwrap();
    assert_eq!((rep.sent, rep.no_measurement), (12, 2));
    // The last of the 12 datagrams (sequence 11) is valid: wait (bounded) until the receiver
    // thread has taken it, then stop it (a fixed wait lost datagrams on a loaded machine).
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while slot.latest().map(|s| s.sequence) != Some(11) && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    stop.store(true, Ordering::Relaxed);
    let c = h.join().unwrap();
    assert_eq!(c.no_measurement, 2);
    // The second pass jumps back 5 mm in 10 ms (0.5 m/s = the gate limit): accepted or gated, never lost silently.
    assert_eq!(c.accepted + c.get(RejectReason::SpeedGate), 10);
    let s = slot.latest().unwrap();
    assert_eq!(s.marker_id, 4);
    assert!((s.position_m[0] - 0.005).abs() < 1e-12);
    // CSV errors name file and line.
    let dir = std::env::temp_dir().join(format!("ctr-ctrp-csv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "time_s,x_m,y_m,z_m\n0.0,0,0,0.1\n0.01,abc,0,0.1\n").unwrap();
    let e = replay_csv(&bad, addr, &ReplayOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.csv") && e.contains("line 3") && e.contains("x_m"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn fuzz_decoder_and_filter_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut f = TipFilter::new(TipReceiverConfig::default()).unwrap();
    let base = TipDatagram {
        flags: FLAG_TRACKING_VALID,
        marker_id: 1,
        session_id: 1,
        sequence: 1,
        capture_time_ns: 1,
        position_m: [0.0, 0.0, 0.1],
        quality_m: 0.0,
        covariance_m2: [0.0; 6],
    }
    .encode();
    let mut buf = [0u8; 200];
    for i in 0..200_000u32 {
        let len = rng.random_range(0..=200usize);
        rng.fill(&mut buf[..len]);
        if i % 2 == 0 && len >= 80 {
            // Mostly-valid datagrams with a few flipped bytes, some with a fixed CRC, to reach deeper checks.
            buf[..80].copy_from_slice(&base);
            for _ in 0..rng.random_range(1..4) {
                let k = rng.random_range(5..76);
                buf[k] = rng.random();
            }
            let crc = crc32fast::hash(&buf[..76]);
            buf[76..80].copy_from_slice(&crc.to_le_bytes());
            let _ = f.accept(&buf[..80], None, Duration::from_nanos(u64::from(i)));
        }
        let _ = TipDatagram::decode(&buf[..len]);
        let _ = f.accept(&buf[..len], None, Duration::from_nanos(u64::from(i)));
    }
    let c = f.counters();
    let rejected: u64 = c.rejected.iter().sum();
    assert!(rejected > 100_000);
    assert!(
        c.get(RejectReason::NonFinite)
            + c.get(RejectReason::Workspace)
            + c.get(RejectReason::Sequence)
            > 0
    );
}
