//! Capture from files: two directories of PNG images and two MJPEG video files (written with OpenCV's
//! `VideoWriter`) are opened through their source specs, timestamped at capture and tracked; the CSV record holds
//! one row per frame. Image directories pair by frame key, refuse files without a partner before any frame is
//! processed, and lose one frame (not the run) per unreadable file.

mod common;

use common::{dist, true_calibration};
use ctr_ctrp::TipSender;
use ctr_track::capture::{CaptureEvent, MissedFrame};
use ctr_track::config::TrackConfig;
use ctr_track::synth::{self, Imaging, Scene, SynthRig, paper_rig};
use ctr_track::tracker::RECORD_HEADER;
use ctr_track::{Registration, SourceSpec, StereoSource, TrackError, TrackLoop, Tracker};
use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ctr-track-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scenes(rig: &SynthRig, n: usize) -> (Vec<[Mat; 2]>, Vec<[f64; 3]>) {
    // Consecutive 30 Hz frames of a tip moving at 30 mm/s.
    let path = synth::tip_path_timed(n, 4, 30.0, 0.03);
    let frames = path
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let s = Scene::marker_at(
                *p,
                Imaging {
                    seed: 70 + i as u64,
                    ..Imaging::default()
                },
            );
            [
                synth::render_scene(rig, 0, &s).unwrap(),
                synth::render_scene(rig, 1, &s).unwrap(),
            ]
        })
        .collect();
    (frames, path)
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

fn open(left: &Path, right: &Path) -> Result<StereoSource, TrackError> {
    let l = SourceSpec::parse(left.to_str().unwrap(), "left").unwrap();
    let r = SourceSpec::parse(right.to_str().unwrap(), "right").unwrap();
    StereoSource::open(&l, &r, &TrackConfig::default().capture)
}

/// Tracks the two sources with a CSV record; returns the recorded rows (header checked).
fn track(rig: &SynthRig, left: &Path, right: &Path, record: &Path) -> Vec<csv::StringRecord> {
    track_with(rig, open(left, right).unwrap(), record)
}

/// Tracks an opened source with a CSV record; returns the recorded rows (header checked).
fn track_with(rig: &SynthRig, src: StereoSource, record: &Path) -> Vec<csv::StringRecord> {
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let sender = TipSender::new(sink.local_addr().unwrap(), 0).unwrap();
    let mut lp = TrackLoop::new(src, tracker(rig), sender)
        .with_record(record)
        .unwrap();
    let mut last = None;
    let report = lp
        .run(None, |res| {
            if let Some(t) = last {
                assert!(res.capture_time_ns > t, "capture times increase");
            }
            last = Some(res.capture_time_ns);
        })
        .unwrap();
    assert_eq!(report.sent, report.frames);
    let mut rd = csv::Reader::from_path(record).unwrap();
    assert_eq!(
        rd.headers().unwrap().iter().collect::<Vec<_>>(),
        RECORD_HEADER
    );
    rd.records().map(|r| r.unwrap()).collect()
}

fn check_rows(rows: &[csv::StringRecord], truth: &[[f64; 3]], tol_m: f64, what: &str) {
    assert_eq!(rows.len(), truth.len(), "{what}: one row per frame");
    for (i, (row, t)) in rows.iter().zip(truth).enumerate() {
        assert_eq!(&row[0], i.to_string(), "{what}: frame index");
        assert_eq!(&row[2], "valid", "{what}: frame {i}");
        let p: Vec<f64> = (3..6).map(|k| row[k].parse().unwrap()).collect();
        let e = dist([p[0], p[1], p[2]], *t);
        assert!(e < tol_m, "{what}: frame {i} error {:.3} mm", e * 1e3);
    }
}

#[test]
fn image_directories_are_tracked_in_name_order() {
    let rig = paper_rig(0.08);
    let (frames, truth) = scenes(&rig, 5);
    let dir = scratch("imgdir");
    for side in ["left", "right"] {
        std::fs::create_dir_all(dir.join(side)).unwrap();
    }
    for (i, [l, r]) in frames.iter().enumerate() {
        assert!(imgcodecs::imwrite_def(dir.join(format!("left/{i:04}.png")), l).unwrap());
        assert!(imgcodecs::imwrite_def(dir.join(format!("right/{i:04}.png")), r).unwrap());
    }
    // A non-image file in the directory is ignored.
    std::fs::write(dir.join("left/notes.txt"), "calibration session 3").unwrap();
    let rows = track(
        &rig,
        &dir.join("left"),
        &dir.join("right"),
        &dir.join("record.csv"),
    );
    check_rows(&rows, &truth, 0.5e-3, "PNG directories");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn video_files_are_tracked() {
    let rig = paper_rig(0.08);
    let (frames, truth) = scenes(&rig, 5);
    let dir = scratch("video");
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    for (side, name) in [(0, "left.avi"), (1, "right.avi")] {
        let mut w = videoio::VideoWriter::new(
            dir.join(name).to_str().unwrap(),
            fourcc,
            30.0,
            Size::new(1920, 1080),
            true,
        )
        .unwrap();
        assert!(w.is_opened().unwrap(), "OpenCV can write MJPEG AVI files");
        let _ = w.set(videoio::VIDEOWRITER_PROP_QUALITY, 95.0);
        for f in &frames {
            w.write(&f[side]).unwrap();
        }
        w.release().unwrap();
    }
    let rows = track(
        &rig,
        &dir.join("left.avi"),
        &dir.join("right.avi"),
        &dir.join("record.csv"),
    );
    // MJPEG compression and chroma subsampling cost a little accuracy.
    check_rows(&rows, &truth, 1.0e-3, "MJPEG videos");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_file_that_is_not_a_video_is_refused_by_name() {
    let dir = scratch("notvideo");
    let p = dir.join("left.avi");
    std::fs::write(&p, "this is not a video").unwrap();
    let spec = SourceSpec::parse(p.to_str().unwrap(), "left").unwrap();
    let right = SourceSpec::parse(p.to_str().unwrap(), "right").unwrap();
    match StereoSource::open(&spec, &right, &TrackConfig::default().capture) {
        Err(e @ TrackError::SourceOpen { .. }) => {
            let s = e.to_string();
            assert!(
                s.contains("left") && s.contains("left.avi") && s.contains("cannot decode"),
                "{s}"
            );
        }
        other => panic!("expected SourceOpen, got {other:?}"),
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `left/` and `right/` under a fresh scratch directory.
fn side_dirs(name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let dir = scratch(name);
    let (l, r) = (dir.join("left"), dir.join("right"));
    for d in [&l, &r] {
        std::fs::create_dir_all(d).unwrap();
    }
    (dir, l, r)
}

/// A small valid PNG (pairing is decided before any frame is read, so the content does not matter).
fn tiny_png(path: &Path) {
    let m = Mat::new_rows_cols_with_default(
        8,
        8,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(50.0),
    )
    .unwrap();
    assert!(imgcodecs::imwrite_def(path, &m).unwrap());
}

fn open_err(left: &Path, right: &Path) -> String {
    match open(left, right) {
        Err(e @ TrackError::SourceOpen { .. }) => e.to_string(),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn one_missing_right_file_is_refused_by_name() {
    let (dir, l, r) = side_dirs("missing");
    for i in 0..6 {
        tiny_png(&l.join(format!("{i:04}.png")));
        if i != 3 {
            tiny_png(&r.join(format!("{i:04}.png")));
        }
    }
    let e = open_err(&l, &r);
    assert!(
        e.contains("0003.png")
            && e.contains("1 file(s) with no partner")
            && e.contains("6 left, 5 right")
            && e.contains("frame key")
            && e.contains("no frame was processed"),
        "{e}"
    );
    assert!(
        !e.contains("0002.png"),
        "only the unpaired file is named: {e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn ten_fewer_right_files_are_refused() {
    let (dir, l, r) = side_dirs("fewer");
    for i in 0..20 {
        tiny_png(&l.join(format!("left_{i:04}.png")));
        if i < 10 {
            tiny_png(&r.join(format!("right_{i:04}.png")));
        }
    }
    let e = open_err(&l, &r);
    assert!(
        e.contains("10 file(s) with no partner")
            && e.contains("20 left, 10 right")
            && e.contains("left_0010.png")
            && e.contains("and 5 more"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn non_images_are_ignored_and_listed_a_stray_image_is_refused() {
    let (dir, l, r) = side_dirs("thumbs");
    for i in 0..3 {
        tiny_png(&l.join(format!("{i:04}.png")));
        tiny_png(&r.join(format!("{i:04}.png")));
    }
    std::fs::write(l.join("Thumbs.db"), b"\0\0windows cache").unwrap();
    std::fs::write(r.join("._0001.png"), b"AppleDouble").unwrap();
    let src = open(&l, &r).unwrap();
    let notes = src.notes().join("\n");
    assert!(
        notes.contains("Thumbs.db") && notes.contains("not an image"),
        "{notes}"
    );
    assert!(
        notes.contains("._0001.png") && notes.contains("hidden"),
        "{notes}"
    );
    assert_eq!(src.sources().0.len_hint(), Some(3));
    // An image-named stray file has a frame key without a partner: refused, never paired.
    tiny_png(&l.join("Thumbs.JPG"));
    let e = open_err(&l, &r);
    assert!(e.contains("Thumbs.JPG") && e.contains("\"thumbs\""), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn two_files_of_one_frame_key_are_refused() {
    let (dir, l, r) = side_dirs("dupkey");
    tiny_png(&l.join("0001.png"));
    tiny_png(&l.join("0001_L.png"));
    tiny_png(&r.join("0001.png"));
    let e = open_err(&l, &r);
    assert!(
        e.contains("0001.png") && e.contains("0001_L.png") && e.contains("same frame key"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn files_pair_by_name_when_sort_orders_differ() {
    let rig = paper_rig(0.08);
    let (frames, truth) = scenes(&rig, 5);
    let (dir, l, r) = side_dirs("names");
    // left_8 .. left_12 sort as 10, 11, 12, 8, 9 by name; 0008_R .. 0012_R sort as 8 .. 12.
    for (k, [fl, fr]) in frames.iter().enumerate() {
        let n = k + 8;
        assert!(imgcodecs::imwrite_def(l.join(format!("left_{n}.png")), fl).unwrap());
        assert!(imgcodecs::imwrite_def(r.join(format!("{n:04}_R.png")), fr).unwrap());
    }
    let rows = track(&rig, &l, &r, &dir.join("record.csv"));
    check_rows(&rows, &truth, 0.5e-3, "differently named directories");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn unreadable_files_are_one_lost_frame_each_and_the_run_goes_on() {
    let rig = paper_rig(0.08);
    let (frames, truth) = scenes(&rig, 6);
    let (dir, l, r) = side_dirs("unreadable");
    for (i, [fl, fr]) in frames.iter().enumerate() {
        assert!(imgcodecs::imwrite_def(l.join(format!("{i:04}.png")), fl).unwrap());
        assert!(imgcodecs::imwrite_def(r.join(format!("{i:04}.png")), fr).unwrap());
    }
    // Frame 1: a 0-byte left file; frame 2: text named .png on the right; frame 4: a truncated JPEG on the left.
    std::fs::write(l.join("0001.png"), b"").unwrap();
    std::fs::write(r.join("0002.png"), "not an image\n").unwrap();
    std::fs::remove_file(l.join("0004.png")).unwrap();
    let mut jpg = opencv::core::Vector::<u8>::new();
    assert!(imgcodecs::imencode_def(".jpg", &frames[4][0], &mut jpg).unwrap());
    let jpg = jpg.to_vec();
    std::fs::write(l.join("0004.jpg"), &jpg[..jpg.len() * 2 / 3]).unwrap();
    let mut src = open(&l, &r).unwrap();
    let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::<MissedFrame>::new()));
    let sink = log.clone();
    src.set_miss_log(Box::new(move |m| sink.lock().unwrap().push(m.clone())));
    let rows = track_with(&rig, src, &dir.join("record.csv"));
    assert_eq!(rows.len(), 6, "one row per frame, lost ones included");
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(&row[0], i.to_string());
        if [1, 2, 4].contains(&i) {
            assert_eq!(&row[2], "capture_missed", "frame {i}");
        } else {
            assert_eq!(&row[2], "valid", "frame {i}");
            let p: Vec<f64> = (3..6).map(|k| row[k].parse().unwrap()).collect();
            assert!(dist([p[0], p[1], p[2]], truth[i]) < 0.5e-3, "frame {i}");
        }
    }
    let log = log.lock().unwrap();
    let got: Vec<(u64, &str)> = log.iter().map(|m| (m.index, m.camera)).collect();
    assert_eq!(got, [(1, "left"), (2, "right"), (4, "left")]);
    assert!(
        log[0].reason.contains("0001.png") && log[0].reason.contains("0-byte"),
        "{:?}",
        log[0]
    );
    assert!(
        log[1].reason.contains("0002.png") && log[1].reason.contains("not a readable image"),
        "{:?}",
        log[1]
    );
    assert!(
        log[2].reason.contains("0004.jpg") && log[2].reason.contains("truncated JPEG"),
        "{:?}",
        log[2]
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn parallel_capture_delivers_each_files_own_pixels() {
    let (dir, l, r) = side_dirs("pixels");
    let mut expect = Vec::new();
    for i in 0..4 {
        let mk = |v: f64| {
            Mat::new_rows_cols_with_default(
                6,
                10,
                opencv::core::CV_8UC3,
                opencv::core::Scalar::new(v, v + 1.0, v + 2.0, 0.0),
            )
            .unwrap()
        };
        let (a, b) = (mk(10.0 * f64::from(i)), mk(100.0 + 10.0 * f64::from(i)));
        assert!(imgcodecs::imwrite_def(l.join(format!("cam0_{i}.png")), &a).unwrap());
        assert!(imgcodecs::imwrite_def(r.join(format!("cam1_{i}.png")), &b).unwrap());
        expect.push((a, b));
    }
    let mut src = open(&l, &r).unwrap();
    for (i, (a, b)) in expect.iter().enumerate() {
        match src.next_event().unwrap() {
            Some(CaptureEvent::Frame(f)) => {
                assert_eq!(f.index, i as u64);
                assert_eq!(
                    f.left.data_bytes().unwrap(),
                    a.data_bytes().unwrap(),
                    "left {i}"
                );
                assert_eq!(
                    f.right.data_bytes().unwrap(),
                    b.data_bytes().unwrap(),
                    "right {i}"
                );
            }
            other => panic!("frame {i}: {other:?}"),
        }
    }
    assert!(src.next_event().unwrap().is_none());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn videos_of_different_frame_counts_are_refused() {
    let dir = scratch("videolen");
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let frame = Mat::new_rows_cols_with_default(
        48,
        64,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(90.0),
    )
    .unwrap();
    for (name, n) in [("left.avi", 5), ("right.avi", 4)] {
        let mut w = videoio::VideoWriter::new(
            dir.join(name).to_str().unwrap(),
            fourcc,
            30.0,
            Size::new(64, 48),
            true,
        )
        .unwrap();
        assert!(w.is_opened().unwrap());
        for _ in 0..n {
            w.write(&frame).unwrap();
        }
        w.release().unwrap();
    }
    let e = open_err(&dir.join("left.avi"), &dir.join("right.avi"));
    assert!(
        e.contains("different frame counts") && e.contains("has 5") && e.contains("has 4"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn self_test_reports_figures_and_fails_on_an_unmeetable_bound() {
    let rig = paper_rig(0.08);
    let (frames, _) = scenes(&rig, 3);
    let (dir, l, r) = side_dirs("selftest");
    for (i, [fl, fr]) in frames.iter().enumerate() {
        assert!(imgcodecs::imwrite_def(l.join(format!("left_{i}.png")), fl).unwrap());
        assert!(imgcodecs::imwrite_def(r.join(format!("right_{i}.png")), fr).unwrap());
    }
    let cal = dir.join("cal.toml");
    true_calibration(&rig).save(&cal).unwrap();
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    // No capture-to-send path takes less than a nanosecond: the latency bound must fail, with the figures.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ctr-track"))
        .args([
            "run",
            "--self-test",
            "--max-latency-ms",
            "0.000001",
            "--left",
        ])
        .arg(&l)
        .arg("--right")
        .arg(&r)
        .arg("--calibration")
        .arg(&cal)
        .args(["--target", &sink.local_addr().unwrap().to_string()])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(!out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("self-test: 3 frames at")
            && stdout.contains("(camera rate [capture] fps = 30)")
            && stdout.contains("p99")
            && stdout.contains("where it goes: capture"),
        "{stdout}"
    );
    assert!(
        stderr.contains("self-test failed")
            && stderr.contains("p99 latency")
            && stderr.contains("--max-latency-ms"),
        "{stderr}"
    );
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ctr-track"))
        .args(["run", "--self-test", "--max-latency-ms", "0", "--left"])
        .arg(&l)
        .arg("--right")
        .arg(&r)
        .arg("--calibration")
        .arg(&cal)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("--max-latency-ms 0 must be a positive"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
