//! The datagrams the tracker sends over UDP decode with ctr-ctrp (`TipDatagram::decode`, the
//! `TipFilter` validation core and the `TipReceiver` socket): one per frame, consecutive sequence numbers, one
//! session, tracking-lost frames flagged (never dropped), positions in the robot base frame and the residual as
//! quality.

mod common;

use common::{dist, true_calibration};
use ctr_ctrp::{
    FLAG_COVARIANCE, FLAG_TRACKING_VALID, TipDatagram, TipEvent, TipFilter, TipReceiver,
    TipReceiverConfig, TipSender,
};
use ctr_track::capture::FrameSource;
use ctr_track::config::TrackConfig;
use ctr_track::synth::{
    self, ImageShape, Imaging, MARKER_BGR, Scene, SynthRig, occluder_over_marker, paper_rig,
};
use ctr_track::{FrameResult, Registration, StereoSource, TrackLoop, Tracker};
use opencv::core::Mat;
use opencv::prelude::*;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

const HIDDEN: [usize; 2] = [3, 7];
const WRONG_BLOB: usize = 9;

type Frames = (Vec<Mat>, Vec<Mat>, Vec<[f64; 3]>);

/// The frames of [`render`], rendered once for both tests.
fn frames(rig: &SynthRig) -> Frames {
    static FRAMES: OnceLock<Mutex<Frames>> = OnceLock::new();
    let g = FRAMES
        .get_or_init(|| Mutex::new(render(rig)))
        .lock()
        .unwrap();
    (clone_all(&g.0), clone_all(&g.1), g.2.clone())
}

/// Twelve consecutive 30 Hz stereo frames of a tip moving at 30 mm/s; the marker is hidden from the right camera in
/// frames 3 and 7, and replaced by a wrong blob in frame 9.
fn render(rig: &SynthRig) -> Frames {
    let path = synth::tip_path_timed(12, 8, 30.0, 0.03);
    let (mut l, mut r) = (Vec::new(), Vec::new());
    for (i, p) in path.iter().enumerate() {
        let mut s = Scene::marker_at(
            *p,
            Imaging {
                seed: 40 + i as u64,
                ..Imaging::default()
            },
        );
        if HIDDEN.contains(&i) || i == WRONG_BLOB {
            s.overlays[1].push(occluder_over_marker(rig, 1, &s, 1.3, 0.0).unwrap());
        }
        if i == WRONG_BLOB {
            let c = synth::marker_centre_px(rig, 1, &s).unwrap();
            let rad = synth::marker_radius_px(rig, 1, &s);
            s.overlays[1].push(ImageShape::Ellipse {
                centre_px: [c[0], c[1] + 40.0],
                axes_px: [rad, rad],
                angle_deg: 0.0,
                bgr: MARKER_BGR,
            });
        }
        l.push(synth::render_scene(rig, 0, &s).unwrap());
        r.push(synth::render_scene(rig, 1, &s).unwrap());
    }
    (l, r, path)
}

fn tracker(rig: &SynthRig) -> Tracker {
    let reg = Registration {
        rms_residual_m: 0.0,
        max_residual_m: 0.0,
        pairs: 0,
        base_from_camera: rig.base_from_camera(),
    };
    Tracker::new(&TrackConfig::default(), &true_calibration(rig), Some(&reg)).unwrap()
}

fn clone_all(v: &[Mat]) -> Vec<Mat> {
    v.iter().map(|m| m.try_clone().unwrap()).collect()
}

/// Runs the loop at 60 Hz into `target`; returns the per-frame results.
fn run(
    rig: &SynthRig,
    l: Vec<Mat>,
    r: Vec<Mat>,
    target: std::net::SocketAddr,
    marker_id: u16,
) -> Vec<FrameResult> {
    let n = l.len() as u64;
    let cfg = TrackConfig::default();
    let mut src = StereoSource::from_sources(
        FrameSource::from_frames("left", l),
        FrameSource::from_frames("right", r),
        &cfg.capture,
    );
    src.pace(Some(60.0));
    let sender = TipSender::new(target, marker_id).unwrap();
    let mut lp = TrackLoop::new(src, tracker(rig), sender);
    let mut results = Vec::new();
    let report = lp.run(None, |res| results.push(res.clone())).unwrap();
    assert_eq!(report.frames, n);
    assert_eq!(report.sent, n, "one datagram per frame");
    assert_eq!(report.send_errors, 0);
    assert_eq!(report.valid + report.lost_total(), report.frames);
    results
}

#[test]
fn every_frame_is_one_datagram_that_the_hardware_crate_decodes() {
    let rig = paper_rig(0.08);
    let (l, r, truth) = frames(&rig);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let results = run(&rig, l, r, sock.local_addr().unwrap(), 5);
    let mut buf = [0u8; 2048];
    let mut got = Vec::new();
    while got.len() < results.len() {
        let (n, _) = sock.recv_from(&mut buf).expect("a datagram per frame");
        assert_eq!(n, 80, "CTRP v1 datagrams are 80 bytes");
        got.push(buf[..n].to_vec());
    }
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    assert!(sock.recv_from(&mut buf).is_err(), "no extra datagrams");

    // The receiver's validation core, with a latency limit that tolerates a loaded test machine.
    let mut filter = TipFilter::new(TipReceiverConfig {
        max_latency_ms: 2000.0,
        ..TipReceiverConfig::default()
    })
    .unwrap();
    let mut session = None;
    let mut last_time = 0;
    for (i, (bytes, res)) in got.iter().zip(&results).enumerate() {
        let d = TipDatagram::decode(bytes).unwrap_or_else(|e| panic!("datagram {i}: {e}"));
        assert_eq!(d.sequence, i as u32);
        assert_eq!(d.marker_id, 5);
        assert_eq!(*session.get_or_insert(d.session_id), d.session_id);
        assert!(
            d.capture_time_ns >= last_time,
            "capture times never go back"
        );
        last_time = d.capture_time_ns;
        assert_eq!(d.capture_time_ns, res.capture_time_ns);
        d.check_values().unwrap();
        let lost = HIDDEN.contains(&i) || i == WRONG_BLOB;
        assert_eq!(d.tracking_valid(), !lost, "frame {i}: {:?}", res.lost);
        assert_eq!(d.flags & FLAG_TRACKING_VALID != 0, res.position_m.is_some());
        assert_eq!(
            d.flags & FLAG_COVARIANCE != 0,
            !lost,
            "valid frames carry a covariance"
        );
        let ev = filter
            .accept(
                bytes,
                Some("127.0.0.1".parse().unwrap()),
                Duration::from_millis(10 + 20 * i as u64),
            )
            .unwrap_or_else(|e| panic!("frame {i} rejected: {e}"));
        match ev {
            TipEvent::Sample(s) => {
                assert!(!lost);
                let e = dist(s.position_m, truth[i]);
                assert!(e < 0.5e-3, "frame {i}: base-frame error {:.3} mm", e * 1e3);
                let c = s.covariance_m2.expect("covariance");
                let sd = f64::from(c[0] + c[3] + c[5]).sqrt();
                assert!(sd > 1e-6 && sd < 1e-3, "frame {i}: predicted sd {sd} m");
                assert!(
                    e < 6.0 * sd,
                    "frame {i}: error {e} m vs predicted sd {sd} m"
                );
                assert_eq!(s.quality_m, res.quality_m());
                assert!(
                    s.quality_m > 0.0 && s.quality_m < 1e-4,
                    "residual in metres: {}",
                    s.quality_m
                );
            }
            TipEvent::NoMeasurement => assert!(lost, "frame {i} unexpectedly lost: {:?}", res.lost),
            TipEvent::SessionSwitch { .. } => panic!("frame {i}: one sender, no session switch"),
        }
    }
    assert_eq!(
        results[WRONG_BLOB].lost.map(|l| l.label()),
        Some("residual")
    );
    assert!(
        !d_quality_nan(&got[WRONG_BLOB]),
        "a residual-gated frame still reports its residual"
    );
    assert!(
        d_quality_nan(&got[HIDDEN[0]]),
        "a frame without triangulation has unknown quality"
    );
    let c = filter.counters();
    assert_eq!(c.accepted, 9);
    assert_eq!(c.no_measurement, 3);
    assert_eq!(c.lost, 0, "no sequence gaps");
    assert_eq!(c.rejected.iter().sum::<u64>(), 0);
}

fn d_quality_nan(bytes: &[u8]) -> bool {
    TipDatagram::decode(bytes).unwrap().quality_m.is_nan()
}

#[test]
fn the_tip_receiver_socket_accepts_the_stream() {
    let rig = paper_rig(0.08);
    let (l, r, truth) = frames(&rig);
    let rx = TipReceiver::bind(TipReceiverConfig {
        bind: "127.0.0.1:0".into(),
        max_latency_ms: 2000.0,
        ..TipReceiverConfig::default()
    })
    .unwrap();
    let addr = rx.local_addr().unwrap();
    let slot = rx.slot();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = rx.spawn(Arc::clone(&stop));
    let results = run(&rig, l, r, addr, 0);
    // The last frame is valid: wait (bounded) until the receiver thread has taken it, then stop it.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while slot.latest().map(|s| s.sequence) != Some(results.len() as u32 - 1)
        && std::time::Instant::now() < deadline
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    stop.store(true, Ordering::Relaxed);
    let c = handle.join().unwrap();
    let valid = results.iter().filter(|r| r.position_m.is_some()).count() as u64;
    assert_eq!(c.accepted, valid);
    assert_eq!(c.no_measurement, results.len() as u64 - valid);
    assert_eq!(c.lost, 0);
    assert_eq!(c.sessions, 1);
    assert_eq!(c.rejected.iter().sum::<u64>(), 0, "{c:?}");
    let last = slot.latest().expect("a sample");
    let i = results
        .iter()
        .rposition(|r| r.position_m.is_some())
        .unwrap();
    assert_eq!(last.sequence, i as u32);
    assert!(dist(last.position_m, truth[i]) < 0.5e-3);
}
