//! Property tests of the tip filter against hostile input: arbitrary bytes, and arbitrary sequences of
//! well-formed datagrams (signed with the receiver's own key: the worst case of a faulty or compromised
//! sender) with hostile sessions, sequence numbers, capture times and positions, interleaved with a genuine
//! stream. The filter never panics, never accepts an unauthenticated datagram when keyed, a rejected
//! datagram leaves its state as it was, and whatever it accepts is finite and inside the workspace.

use ctr_ctrp::{
    FLAG_TRACKING_VALID, RejectReason, TipDatagram, TipEvent, TipFilter, TipKey, TipReceiverConfig,
};
use proptest::prelude::*;
use std::time::Duration;

fn key() -> TipKey {
    TipKey::new(1, &[0x5C; 32]).unwrap()
}

fn keyed() -> TipFilter {
    TipFilter::with_key(TipReceiverConfig::default(), Some(key()))
}

fn datagram(session: u32, seq: u32, capture_ns: u64, p: [f64; 3], valid: bool) -> TipDatagram {
    TipDatagram {
        flags: if valid { FLAG_TRACKING_VALID } else { 0 },
        marker_id: 1,
        session_id: session,
        sequence: seq,
        capture_time_ns: capture_ns,
        position_m: p,
        quality_m: f32::NAN,
        covariance_m2: [0.0; 6],
    }
}

/// One hostile datagram: how it is built and encoded.
#[derive(Debug, Clone)]
enum Hostile {
    /// Arbitrary bytes (sometimes with a CTRP header so that deeper checks run).
    Bytes(Vec<u8>, bool),
    /// Well-formed, signed with the receiver's key unless `v1` (then unauthenticated) or `wrong_key`.
    Datagram {
        other_session: bool,
        seq_delta: i64,
        capture_delta_ms: i64,
        position: [f64; 3],
        valid: bool,
        v1: bool,
        wrong_key: bool,
    },
}

fn hostile() -> impl Strategy<Value = Hostile> {
    let pos = prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        -2.0f64..2.0,
        -0.1f64..0.3,
        -0.01f64..0.01,
    ];
    prop_oneof![
        (
            proptest::collection::vec(any::<u8>(), 0..160),
            any::<bool>()
        )
            .prop_map(|(b, h)| Hostile::Bytes(b, h)),
        (
            any::<bool>(),
            prop_oneof![-5i64..5, Just(100_000i64), -200_000i64..200_000],
            prop_oneof![-200i64..200, Just(10_000i64), -20_000i64..20_000],
            [pos.clone(), pos.clone(), pos],
            any::<bool>(),
            any::<bool>(),
            any::<bool>(),
        )
            .prop_map(
                |(other_session, seq_delta, capture_delta_ms, position, valid, v1, wrong_key)| {
                    Hostile::Datagram {
                        other_session,
                        seq_delta,
                        capture_delta_ms,
                        position,
                        valid,
                        v1,
                        wrong_key,
                    }
                },
            ),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, rng_seed: proptest::test_runner::RngSeed::Fixed(14), ..ProptestConfig::default() })]

    /// Arbitrary bytes never panic, are never accepted by a keyed filter and change nothing.
    #[test]
    fn arbitrary_bytes(buf in proptest::collection::vec(any::<u8>(), 0..300), header in any::<bool>(), version in 0u8..4) {
        let mut buf = buf;
        if header && buf.len() >= 5 {
            buf[..4].copy_from_slice(b"CTRP");
            buf[4] = version;
        }
        for mut f in [keyed(), TipFilter::new(TipReceiverConfig::default()).unwrap()] {
            let before = f.state();
            let r = f.accept(&buf, None, Duration::from_millis(1));
            if f.is_keyed() {
                prop_assert!(r.is_err(), "keyed filter accepted {buf:?}");
            }
            if r.is_err() {
                prop_assert_eq!(f.state(), before);
            }
        }
    }

    /// A genuine signed stream with hostile datagrams between its frames.
    #[test]
    fn hostile_sequences(attacks in proptest::collection::vec((0usize..3, hostile()), 1..60)) {
        let k = key();
        let wrong = TipKey::new(1, &[0x5D; 32]).unwrap();
        let mut f = keyed();
        let mut seq = 0u32;
        let mut t_ms = 0u64;
        for (genuine_frames, h) in attacks {
            for _ in 0..genuine_frames {
                let d = datagram(9, seq, t_ms * 1_000_000, [0.0, 0.0, 0.1], true);
                let _ = f.accept(&d.encode_v2(&k), None, Duration::from_millis(t_ms + 5));
                seq = seq.wrapping_add(1);
                t_ms += 33;
            }
            let rx = Duration::from_millis(t_ms + 5);
            let (bytes, unauthenticated): (Vec<u8>, bool) = match h {
                Hostile::Bytes(mut b, hdr) => {
                    if hdr && b.len() >= 5 {
                        b[..4].copy_from_slice(b"CTRP");
                        b[4] = 1 + (b[4] & 1);
                    }
                    (b, true)
                }
                Hostile::Datagram { other_session, seq_delta, capture_delta_ms, position, valid, v1, wrong_key } => {
                    let s = if other_session { 0xBAD } else { 9 };
                    let q = (i64::from(seq) + seq_delta) as u32;
                    let c = (t_ms as i64 + capture_delta_ms).max(0) as u64 * 1_000_000;
                    let d = datagram(s, q, c, position, valid);
                    if v1 {
                        (d.encode().to_vec(), true)
                    } else if wrong_key {
                        (d.encode_v2(&wrong).to_vec(), true)
                    } else {
                        (d.encode_v2(&k).to_vec(), false)
                    }
                }
            };
            let before = f.state();
            let counters = f.counters();
            let r = f.accept(&bytes, None, rx);
            match r {
                Err(reason) => {
                    prop_assert_eq!(f.state(), before, "{:?} changed the state", reason);
                    prop_assert_eq!(f.counters().get(reason), counters.get(reason) + 1);
                }
                Ok(ev) => {
                    prop_assert!(!unauthenticated, "accepted an unauthenticated datagram: {:?}", ev);
                    if let TipEvent::Sample(s) | TipEvent::SessionSwitch { sample: s, .. } = ev {
                        let cfg = TipReceiverConfig::default();
                        for i in 0..3 {
                            prop_assert!(s.position_m[i].is_finite());
                            prop_assert!(s.position_m[i] >= cfg.workspace_min_m[i] && s.position_m[i] <= cfg.workspace_max_m[i]);
                        }
                    }
                }
            }
            t_ms += 1;
        }
        // Unauthenticated input only ever fails authentication-type or wire checks.
        let c = f.counters();
        prop_assert_eq!(c.get(RejectReason::Crc), 0);
    }
}
