//! Stereo calibration from synthetic pattern views (rendered from the known paper-like cameras) recovers the
//! cameras: intrinsics, extrinsics, the projection of workspace points, and sub-millimetre tracking with the
//! recovered calibration. Numbers are printed with `--nocapture`.

mod common;

use common::{dist, stats};
use ctr_track::calibration::{DEFAULT_GIVE_UP_AFTER, ViewCollector, ViewOutcome};
use ctr_track::capture::StereoFrame;
use ctr_track::config::{CalibrationConfig, PatternKind, TrackConfig};
use ctr_track::synth::{self, Imaging, Scene, SynthRig, paper_rig};
use ctr_track::{StereoCalibration, StereoRig, TrackError, Tracker};

fn calibrate(
    rig: &SynthRig,
    cfg: &CalibrationConfig,
    views: usize,
    seed: u64,
) -> Result<StereoCalibration, TrackError> {
    let poses = synth::calibration_poses(rig, cfg, views, seed).unwrap();
    assert_eq!(poses.len(), views);
    let mut col = ViewCollector::new(cfg.clone()).unwrap();
    for (i, pose) in poses.iter().enumerate() {
        let imaging = Imaging {
            seed: seed * 100 + i as u64,
            ..Imaging::default()
        };
        let l = synth::render_pattern(rig, 0, cfg, pose, &imaging).unwrap();
        let r = synth::render_pattern(rig, 1, cfg, pose, &imaging).unwrap();
        col.offer(i as u64, &l, &r).unwrap();
    }
    col.calibrate()
}

/// Compares a recovered calibration with the truth; `max_px` bounds the largest reprojection difference over a
/// grid of workspace points.
fn compare(rig: &SynthRig, cal: &StereoCalibration, what: &str, max_px: f64) {
    let t = rig.right_from_left();
    let rot_err_deg = cal.right_from_left.rotation_angle_to(&t).to_degrees();
    let t_err_mm = (cal.right_from_left.t() - t.t()).norm() * 1e3;
    // Workspace grid in the true left-camera frame.
    let cam_from_base = rig.left.camera_from_world;
    let mut grid = Vec::new();
    for x in [-0.02, 0.0, 0.02] {
        for y in [-0.02, 0.0, 0.02] {
            for z in [0.1, 0.15, 0.2, 0.25] {
                grid.push(cam_from_base.apply([x, y, z]));
            }
        }
    }
    let est = StereoRig::new(cal).unwrap();
    let truth = StereoRig::new(&common::true_calibration(rig)).unwrap();
    let mut worst: f64 = 0.0;
    for cam in 0..2 {
        let a = est.project(cam, &grid).unwrap();
        let b = truth.project(cam, &grid).unwrap();
        for (p, q) in a.iter().zip(&b) {
            worst = worst.max((p[0] - q[0]).hypot(p[1] - q[1]));
        }
    }
    eprintln!(
        "{what}: {} views, stereo RMS {:.3} px (left {:.3}, right {:.3}); left f {:+.2}/{:+.2} px c {:+.2}/{:+.2} px; \
         right f {:+.2}/{:+.2} px c {:+.2}/{:+.2} px; extrinsic rotation {:.4} deg, translation {:.3} mm; \
         workspace reprojection difference max {:.3} px",
        cal.views,
        cal.rms_reprojection_px,
        cal.left_rms_px,
        cal.right_rms_px,
        cal.left.fx() - rig.left.model.fx(),
        cal.left.fy() - rig.left.model.fy(),
        cal.left.cx() - rig.left.model.cx(),
        cal.left.cy() - rig.left.model.cy(),
        cal.right.fx() - rig.right.model.fx(),
        cal.right.fy() - rig.right.model.fy(),
        cal.right.cx() - rig.right.model.cx(),
        cal.right.cy() - rig.right.model.cy(),
        rot_err_deg,
        t_err_mm,
        worst
    );
    for (est, truth) in [(&cal.left, &rig.left.model), (&cal.right, &rig.right.model)] {
        assert!(
            (est.fx() / truth.fx() - 1.0).abs() < 2e-3,
            "{what}: fx {} vs {}",
            est.fx(),
            truth.fx()
        );
        assert!(
            (est.fy() / truth.fy() - 1.0).abs() < 2e-3,
            "{what}: fy {} vs {}",
            est.fy(),
            truth.fy()
        );
        assert!(
            (est.cx() - truth.cx()).abs() < 2.0,
            "{what}: cx {} vs {}",
            est.cx(),
            truth.cx()
        );
        assert!(
            (est.cy() - truth.cy()).abs() < 2.0,
            "{what}: cy {} vs {}",
            est.cy(),
            truth.cy()
        );
    }
    assert!(
        rot_err_deg < 0.06,
        "{what}: extrinsic rotation error {rot_err_deg} deg"
    );
    assert!(
        t_err_mm < 0.2,
        "{what}: extrinsic translation error {t_err_mm} mm"
    );
    assert!(
        cal.rms_reprojection_px < 0.15,
        "{what}: RMS {}",
        cal.rms_reprojection_px
    );
    assert!(
        worst < max_px,
        "{what}: workspace reprojection difference {worst} px"
    );
}

/// Tracks synthetic scenes with the recovered calibration; returns 3D errors in the left-camera frame (m).
fn track_with(rig: &SynthRig, cal: &StereoCalibration, n: usize) -> Vec<f64> {
    let mut t = Tracker::new(&TrackConfig::default(), cal, None).unwrap();
    let cam_from_base = rig.left.camera_from_world;
    synth::tip_path(n, 77)
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let s = Scene::marker_at(
                p,
                Imaging {
                    seed: 900 + i as u64,
                    ..Imaging::default()
                },
            );
            let f = StereoFrame {
                index: i as u64,
                capture_time_ns: 0,
                skew_ns: 0,
                left: synth::render_scene(rig, 0, &s).unwrap(),
                right: synth::render_scene(rig, 1, &s).unwrap(),
            };
            // The path's samples are centimetres apart, not camera frames: each is acquired afresh.
            t.reset();
            let r = t.process(&f, false).unwrap();
            dist(r.position_m.expect("tracked"), cam_from_base.apply(p))
        })
        .collect()
}

#[test]
fn circle_grid_calibration_recovers_the_cameras_and_tracks_sub_millimetre() {
    let rig = paper_rig(0.08);
    let cfg = CalibrationConfig::default(); // asymmetric 4 x 11, the paper's circle grid
    let cal = calibrate(&rig, &cfg, 10, 1).unwrap();
    compare(&rig, &cal, "asymmetric circle grid", 0.3);
    assert_eq!(cal.per_view_rms_px.len(), 10);
    let e = track_with(&rig, &cal, 8);
    let (mean, _, max) = stats(&e);
    eprintln!(
        "tracking with the recovered calibration: 3D error mean {:.3} mm, max {:.3} mm",
        mean * 1e3,
        max * 1e3
    );
    assert!(max < 0.3e-3, "max 3D error {:.3} mm", max * 1e3);
    // The file round-trips exactly.
    let dir = std::env::temp_dir().join(format!("ctr-track-calrec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("stereo.toml");
    cal.save(&p).unwrap();
    assert_eq!(StereoCalibration::load(&p).unwrap(), cal);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn checkerboard_calibration_recovers_the_cameras() {
    let rig = paper_rig(0.08);
    let cfg = CalibrationConfig {
        pattern: PatternKind::Checkerboard,
        columns: 9,
        rows: 6,
        spacing_m: 0.012,
        min_views: 6,
        ..CalibrationConfig::default()
    };
    let cal = calibrate(&rig, &cfg, 8, 2).unwrap();
    // Corners are located less precisely than circle centres (RMS about 0.06 px against 0.01 px here).
    compare(&rig, &cal, "checkerboard", 0.8);
}

#[test]
fn symmetric_circle_grid_calibration_recovers_the_cameras() {
    let rig = paper_rig(0.06);
    let cfg = CalibrationConfig {
        pattern: PatternKind::SymmetricCircles,
        columns: 7,
        rows: 6,
        spacing_m: 0.009,
        min_views: 6,
        ..CalibrationConfig::default()
    };
    let cal = calibrate(&rig, &cfg, 8, 3).unwrap();
    compare(&rig, &cal, "symmetric circle grid", 0.4);
}

#[test]
fn a_misconfigured_pattern_is_reported_with_counts() {
    let rig = paper_rig(0.08);
    let drawn = CalibrationConfig::default();
    let wrong = CalibrationConfig {
        columns: 5,
        min_views: 3,
        ..CalibrationConfig::default()
    };
    let poses = synth::calibration_poses(&rig, &drawn, 3, 4).unwrap();
    let mut col = ViewCollector::new(wrong).unwrap();
    for (i, pose) in poses.iter().enumerate() {
        let l = synth::render_pattern(&rig, 0, &drawn, pose, &Imaging::default()).unwrap();
        let r = synth::render_pattern(&rig, 1, &drawn, pose, &Imaging::default()).unwrap();
        assert_eq!(
            col.offer(i as u64, &l, &r).unwrap(),
            ViewOutcome::Neither,
            "a 5-column grid is not in a 4-column image"
        );
    }
    let e = col.calibrate().unwrap_err().to_string();
    assert!(
        e.contains("0 stereo views")
            && e.contains("min_views is 3")
            && e.contains("3 pairs offered"),
        "{e}"
    );
}

/// Offers `views` rendered views of `drawn` to a collector configured for `configured`; returns the outcomes of the
/// accepted offers, the first error and the number of pairs offered.
fn offer_views(
    drawn: &CalibrationConfig,
    configured: &CalibrationConfig,
    views: usize,
) -> (Vec<ViewOutcome>, Option<String>, u32) {
    let rig = paper_rig(0.08);
    let poses = synth::calibration_poses(&rig, drawn, views, 5).unwrap();
    let mut col = ViewCollector::new(configured.clone()).unwrap();
    let mut outcomes = Vec::new();
    for (i, pose) in poses.iter().enumerate() {
        let l = synth::render_pattern(&rig, 0, drawn, pose, &Imaging::default()).unwrap();
        let r = synth::render_pattern(&rig, 1, drawn, pose, &Imaging::default()).unwrap();
        match col.offer(i as u64, &l, &r) {
            Ok(o) => outcomes.push(o),
            Err(e) => return (outcomes, Some(e.to_string()), col.offered),
        }
    }
    (outcomes, None, col.offered)
}

#[test]
fn a_wrong_pattern_kind_or_size_stops_after_the_first_pairs() {
    assert_eq!(DEFAULT_GIVE_UP_AFTER, 5);
    let circles = CalibrationConfig::default();
    let board = CalibrationConfig {
        pattern: PatternKind::Checkerboard,
        columns: 9,
        rows: 6,
        spacing_m: 0.012,
        ..CalibrationConfig::default()
    };
    // Checkerboard views, circle grid configured: the blob count already rules the grid out.
    let (outcomes, e, offered) = offer_views(&board, &circles, 8);
    let e = e.expect("gives up");
    assert_eq!(offered, 5, "5 pairs tried, not all 8");
    assert_eq!(outcomes, [ViewOutcome::Neither; 4]);
    assert!(
        e.contains("asymmetric circle grid 4 x 11")
            && e.contains("first 5 image pairs (frames 0..=4)")
            && e.contains("circle candidates in one image, the grid has 44"),
        "{e}"
    );
    // Circle-grid views, checkerboard configured (the case that took minutes per view without FAST_CHECK).
    let (_, e, offered) = offer_views(&circles, &board, 8);
    let e = e.expect("gives up");
    assert_eq!(offered, 5);
    assert!(
        e.contains("checkerboard (inner corners) 9 x 6") && e.contains("one less than its squares"),
        "{e}"
    );
    // The right kind with a wrong size.
    let board8 = CalibrationConfig {
        columns: 8,
        ..board.clone()
    };
    let (_, e, offered) = offer_views(&board, &board8, 8);
    assert_eq!(offered, 5);
    assert!(e.expect("gives up").contains("calibration.columns = 8"));
    // Views of the configured pattern never give up, and disabling the check never gives up either.
    let (outcomes, e, offered) = offer_views(&board, &board, 6);
    assert_eq!((e, offered), (None, 6));
    assert!(
        outcomes.iter().all(|o| *o == ViewOutcome::Both),
        "{outcomes:?}"
    );
    let rig = paper_rig(0.08);
    let poses = synth::calibration_poses(&rig, &circles, 6, 5).unwrap();
    let mut col = ViewCollector::new(board.clone())
        .unwrap()
        .with_give_up_after(0);
    for (i, pose) in poses.iter().enumerate() {
        let l = synth::render_pattern(&rig, 0, &circles, pose, &Imaging::default()).unwrap();
        let r = synth::render_pattern(&rig, 1, &circles, pose, &Imaging::default()).unwrap();
        assert_eq!(col.offer(i as u64, &l, &r).unwrap(), ViewOutcome::Neither);
    }
}
