//! Capture from files: two directories of PNG images and two MJPEG video files (written with OpenCV's
//! `VideoWriter`) are opened through their source specs, timestamped at capture and tracked; the CSV record holds
//! one row per frame.

mod common;

use common::{dist, true_calibration};
use ctr_ctrp::TipSender;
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

/// Tracks the two sources with a CSV record; returns the recorded rows (header checked).
fn track(rig: &SynthRig, left: &Path, right: &Path, record: &Path) -> Vec<csv::StringRecord> {
    let cfg = TrackConfig::default();
    let l = SourceSpec::parse(left.to_str().unwrap(), "left").unwrap();
    let r = SourceSpec::parse(right.to_str().unwrap(), "right").unwrap();
    let src = StereoSource::open(&l, &r, &cfg.capture).unwrap();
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
