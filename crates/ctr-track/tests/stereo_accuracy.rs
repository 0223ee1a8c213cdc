//! Recovered 3D error of the tracker on synthetic stereo scenes rendered from the known paper-like cameras
//! (1080p, 0.2 mm/px, 80 mm baseline): clean, noisy and blurred, partially occluded, with distracting blobs, and
//! the frames that must be flagged lost. Errors are in the robot base frame (true registration), printed with
//! `--nocapture`.

mod common;

use common::{dist, stats, true_calibration};
use ctr_track::capture::StereoFrame;
use ctr_track::config::{CentroidMethod, TrackConfig};
use ctr_track::synth::{
    self, ImageShape, Imaging, MARKER_BGR, Scene, Sphere, SynthRig, marker_centre_px,
    occluder_over_marker, paper_rig, render_scene,
};
use ctr_track::{FrameResult, LostReason, Registration, Tracker};

fn tracker(rig: &SynthRig) -> Tracker {
    let reg = Registration {
        rms_residual_m: 0.0,
        max_residual_m: 0.0,
        pairs: 0,
        base_from_camera: rig.base_from_camera(),
    };
    Tracker::new(&TrackConfig::default(), &true_calibration(rig), Some(&reg)).unwrap()
}

fn track(rig: &SynthRig, t: &mut Tracker, scene: &Scene, index: u64) -> FrameResult {
    let frame = StereoFrame {
        index,
        capture_time_ns: index * 33_333_333,
        skew_ns: 0,
        left: render_scene(rig, 0, scene).unwrap(),
        right: render_scene(rig, 1, scene).unwrap(),
    };
    // The scenes are centimetres apart, not consecutive camera frames: each is acquired afresh (the motion gate
    // is tested in tests/robust_tracking.rs).
    t.reset();
    t.process(&frame, false).unwrap()
}

/// Tracks every scene; returns the 3D errors (m) of the valid frames and asserts all were valid.
fn errors(rig: &SynthRig, scenes: &[Scene], what: &str) -> Vec<f64> {
    let mut t = tracker(rig);
    let mut e = Vec::new();
    let mut res_px = Vec::new();
    for (i, s) in scenes.iter().enumerate() {
        let r = track(rig, &mut t, s, i as u64);
        let p = r
            .position_m
            .unwrap_or_else(|| panic!("{what}: scene {i} lost: {:?}", r.lost));
        e.push(dist(p, s.marker.centre_m));
        res_px.push(r.triangulation.unwrap().residual_px);
        assert!(
            (r.quality_m() as f64) < 1e-3,
            "quality is the residual in metres"
        );
    }
    let (mean, rms, max) = stats(&e);
    let (rmean, _, rmax) = stats(&res_px);
    eprintln!(
        "{what}: {} frames, 3D error mean {:.3} mm, RMS {:.3} mm, max {:.3} mm; residual mean {:.3} px, max {:.3} px",
        e.len(),
        mean * 1e3,
        rms * 1e3,
        max * 1e3,
        rmean,
        rmax
    );
    e
}

fn path_scenes(n: usize, imaging: Imaging) -> Vec<Scene> {
    synth::tip_path(n, 11)
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            Scene::marker_at(
                p,
                Imaging {
                    seed: imaging.seed + i as u64,
                    ..imaging
                },
            )
        })
        .collect()
}

#[test]
fn clean_scenes_along_the_tip_path_are_well_below_a_millimetre() {
    let rig = paper_rig(0.08);
    let e = errors(
        &rig,
        &path_scenes(12, Imaging::default()),
        "blur 1 px, noise 3",
    );
    let (mean, _, max) = stats(&e);
    assert!(max < 0.3e-3, "max 3D error {:.3} mm", max * 1e3);
    assert!(mean < 0.12e-3, "mean 3D error {:.3} mm", mean * 1e3);
}

#[test]
fn heavy_noise_and_blur_stay_sub_millimetre() {
    let rig = paper_rig(0.08);
    let imaging = Imaging {
        blur_sigma_px: 2.5,
        noise_sigma: 10.0,
        seed: 100,
        ..Imaging::default()
    };
    let e = errors(&rig, &path_scenes(8, imaging), "blur 2.5 px, noise 10");
    let (_, _, max) = stats(&e);
    assert!(max < 0.6e-3, "max 3D error {:.3} mm", max * 1e3);
}

#[test]
fn shorter_and_longer_baselines_are_sub_millimetre() {
    for b in [0.04, 0.1] {
        let rig = paper_rig(b);
        let e = errors(
            &rig,
            &path_scenes(6, Imaging::default()),
            &format!("baseline {:.0} mm", b * 1e3),
        );
        let (_, _, max) = stats(&e);
        assert!(
            max < 0.5e-3,
            "baseline {b}: max 3D error {:.3} mm",
            max * 1e3
        );
    }
}

#[test]
fn partial_occlusion_uses_the_circle_fit_and_stays_sub_millimetre() {
    let rig = paper_rig(0.08);
    let mut t = tracker(&rig);
    let mut e = Vec::new();
    for (i, p) in synth::tip_path(6, 5).into_iter().enumerate() {
        let mut s = Scene::marker_at(
            p,
            Imaging {
                seed: 300 + i as u64,
                ..Imaging::default()
            },
        );
        let side = i % 2;
        let fraction = [0.2, 0.3, 0.4][i % 3];
        s.overlays[side]
            .push(occluder_over_marker(&rig, side, &s, fraction, 0.8 * i as f64).unwrap());
        let r = track(&rig, &mut t, &s, i as u64);
        let det = if side == 0 { &r.left } else { &r.right };
        assert_eq!(
            det.as_ref().unwrap().marker.as_ref().unwrap().method,
            CentroidMethod::CircleFit,
            "scene {i}: the occluded view must use the circle fit"
        );
        let p = r
            .position_m
            .unwrap_or_else(|| panic!("scene {i} lost: {:?}", r.lost));
        e.push(dist(p, s.marker.centre_m));
    }
    let (mean, _, max) = stats(&e);
    eprintln!(
        "occluded 20-40 %: 3D error mean {:.3} mm, max {:.3} mm",
        mean * 1e3,
        max * 1e3
    );
    assert!(max < 0.6e-3, "max 3D error {:.3} mm", max * 1e3);
}

#[test]
fn distracting_blobs_are_rejected_or_outranked() {
    let rig = paper_rig(0.08);
    let mut scenes = Vec::new();
    for (i, p) in synth::tip_path(6, 21).into_iter().enumerate() {
        let mut s = Scene::marker_at(
            p,
            Imaging {
                seed: 500 + i as u64,
                ..Imaging::default()
            },
        );
        // A second, smaller bead of the same colour 30 mm away (seen by both cameras).
        s.extra_spheres.push(Sphere {
            centre_m: [p[0] + 0.02, p[1] - 0.01, p[2] - 0.02],
            radius_m: 0.0011,
            bgr: MARKER_BGR,
        });
        for side in 0..2 {
            let c = marker_centre_px(&rig, side, &s).unwrap();
            // A long red cable (larger than the marker, not round), a red speck and a big blue blob.
            s.overlays[side].push(ImageShape::Ellipse {
                centre_px: [c[0] + 120.0, c[1] - 80.0],
                axes_px: [70.0, 5.0],
                angle_deg: 20.0 + 30.0 * i as f64,
                bgr: MARKER_BGR,
            });
            s.overlays[side].push(ImageShape::Ellipse {
                centre_px: [c[0] - 60.0, c[1] + 45.0],
                axes_px: [1.5, 1.5],
                angle_deg: 0.0,
                bgr: MARKER_BGR,
            });
            s.overlays[side].push(ImageShape::Ellipse {
                centre_px: [c[0] - 150.0, c[1] - 60.0],
                axes_px: [25.0, 25.0],
                angle_deg: 0.0,
                bgr: [200.0, 60.0, 30.0],
            });
        }
        scenes.push(s);
    }
    let e = errors(&rig, &scenes, "with distractors");
    let (_, _, max) = stats(&e);
    assert!(max < 0.3e-3, "max 3D error {:.3} mm", max * 1e3);
    // The detections did see and reject the distractors.
    let mut t = tracker(&rig);
    let r = track(&rig, &mut t, &scenes[0], 0);
    let d = r.left.unwrap();
    assert!(
        d.blobs.len() >= 3,
        "marker, bead and cable are blobs: {}",
        d.blobs.len()
    );
    assert!(d.blobs.iter().any(|b| b.rejection.is_some()));
}

#[test]
fn a_hidden_marker_is_flagged_lost_not_dropped() {
    let rig = paper_rig(0.08);
    let mut t = tracker(&rig);
    let mut s = Scene::marker_at([0.003, 0.004, 0.2], Imaging::default());
    s.overlays[1].push(occluder_over_marker(&rig, 1, &s, 1.3, 0.0).unwrap());
    let r = track(&rig, &mut t, &s, 0);
    assert_eq!(
        r.lost,
        Some(LostReason::NotDetected {
            left: false,
            right: true
        })
    );
    assert!(r.position_m.is_none() && r.quality_m().is_nan());
    let left = r.left.unwrap();
    assert!(
        left.marker.is_none() && !left.candidates.is_empty(),
        "a lost frame chooses no marker, but keeps the candidates seen"
    );
    assert_eq!(
        r.right.unwrap().miss_reason(),
        Some("no marker-coloured pixels"),
        "the occluder covers the whole marker"
    );
}

#[test]
fn a_wrong_blob_in_one_camera_fails_the_residual_gate() {
    let rig = paper_rig(0.08);
    let mut t = tracker(&rig);
    let mut s = Scene::marker_at([-0.004, 0.002, 0.15], Imaging::default());
    // Hide the marker from the right camera and show a marker-like disc 30 px off its epipolar line.
    s.overlays[1].push(occluder_over_marker(&rig, 1, &s, 1.3, 0.0).unwrap());
    let c = marker_centre_px(&rig, 1, &s).unwrap();
    let r_px = synth::marker_radius_px(&rig, 1, &s);
    s.overlays[1].push(ImageShape::Ellipse {
        centre_px: [c[0] + 5.0, c[1] - 30.0],
        axes_px: [r_px, r_px],
        angle_deg: 0.0,
        bgr: MARKER_BGR,
    });
    let r = track(&rig, &mut t, &s, 0);
    match r.lost {
        Some(LostReason::Residual { residual_px, .. }) => {
            assert!(residual_px > 5.0, "{residual_px}");
            eprintln!("wrong blob: residual {residual_px:.1} px, flagged lost");
        }
        other => panic!("expected the residual gate, got {other:?}"),
    }
    assert!(r.position_m.is_none());
    assert!(
        r.quality_m() > 0.0,
        "the residual is still reported as quality"
    );
}
