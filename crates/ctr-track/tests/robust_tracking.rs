//! The cases a lab hits that clean synthetic data never shows: a same-coloured disc on the epipolar line, in both
//! views or static in one; a partly hidden marker whose covariance must cover its error; a calibration of another
//! rig; a vertically misaligned pair; a warm colour cast; motion blur; clutter. The one failure a controller cannot
//! survive is a wrong position marked valid: every test asserts that no valid frame is more than 1 mm wrong, and
//! that the frames that can be tracked are. Consecutive frames at 30 Hz along a timed tip path (20 mm/s). Figures
//! are printed with `--nocapture`.

mod common;

use common::{dist, true_calibration};
use ctr_track::capture::StereoFrame;
use ctr_track::config::TrackConfig;
use ctr_track::synth::{
    self, ImageShape, Imaging, MARKER_BGR, Scene, Sphere, SynthRig, marker_centre_px,
    marker_radius_px, occluder_over_marker, paper_rig, render_scene,
};
use ctr_track::{FrameResult, Registration, StereoCalibration, Tracker};

const FPS: f64 = 30.0;

fn registration(rig: &SynthRig) -> Registration {
    Registration {
        rms_residual_m: 0.0,
        max_residual_m: 0.0,
        pairs: 0,
        base_from_camera: rig.base_from_camera(),
    }
}

fn tracker_with(rig: &SynthRig, cal: &StereoCalibration) -> Tracker {
    Tracker::new(&TrackConfig::default(), cal, Some(&registration(rig))).unwrap()
}

/// The scenes of a 30 Hz sequence along the timed path, each with fresh noise.
fn sequence(n: usize, seed: u64) -> Vec<Scene> {
    synth::tip_path_timed(n, seed, FPS, 0.02)
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            Scene::marker_at(
                p,
                Imaging {
                    seed: seed * 1000 + i as u64,
                    ..Imaging::default()
                },
            )
        })
        .collect()
}

/// Result of a run: every frame's result and its 3D error when valid (m, base frame).
struct Run {
    results: Vec<FrameResult>,
    errors: Vec<Option<f64>>,
}

impl Run {
    fn valid(&self) -> usize {
        self.errors.iter().flatten().count()
    }

    fn max_valid_error(&self) -> f64 {
        self.errors.iter().flatten().copied().fold(0.0, f64::max)
    }

    fn mean_valid_error(&self) -> f64 {
        let v: Vec<f64> = self.errors.iter().flatten().copied().collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }

    /// Asserts no valid frame is more than 1 mm wrong; prints the figures.
    fn check(&self, what: &str) {
        let labels: std::collections::BTreeMap<&str, usize> = self
            .results
            .iter()
            .filter_map(|r| r.lost.map(|l| l.label()))
            .fold(Default::default(), |mut m, l| {
                *m.entry(l).or_insert(0) += 1;
                m
            });
        eprintln!(
            "{what}: {} of {} valid, error mean {:.3} mm, max {:.3} mm; lost {labels:?}",
            self.valid(),
            self.results.len(),
            self.mean_valid_error() * 1e3,
            self.max_valid_error() * 1e3
        );
        for (i, e) in self.errors.iter().enumerate() {
            if let Some(e) = e {
                assert!(
                    *e <= 1e-3,
                    "{what}: frame {i} marked valid {:.2} mm from the truth",
                    e * 1e3
                );
            }
        }
    }
}

/// The 3D error of `p` from `truth` in units of the reported sigma along the error's direction (`c` the
/// datagram's upper-triangle covariance).
fn error_in_sigmas(p: [f64; 3], truth: [f64; 3], c: [f32; 6]) -> f64 {
    let norm = dist(p, truth);
    let u = [0, 1, 2].map(|k| (p[k] - truth[k]) / norm.max(1e-12));
    let c =
        [[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]].map(|row| row.map(f64::from));
    let var: f64 = (0..3)
        .map(|a| (0..3).map(|b| u[a] * c[a][b] * u[b]).sum::<f64>())
        .sum();
    norm / var.sqrt()
}

fn run(rig: &SynthRig, t: &mut Tracker, scenes: &[Scene]) -> Run {
    let mut results = Vec::new();
    let mut errors = Vec::new();
    for (i, s) in scenes.iter().enumerate() {
        let frame = StereoFrame {
            index: i as u64,
            capture_time_ns: (i as f64 * 1e9 / FPS) as u64,
            skew_ns: 0,
            left: render_scene(rig, 0, s).unwrap(),
            right: render_scene(rig, 1, s).unwrap(),
        };
        let r = t.process(&frame, false).unwrap();
        errors.push(r.position_m.map(|p| dist(p, s.marker.centre_m)));
        results.push(r);
    }
    Run { results, errors }
}

/// A marker-sized red disc in camera `side`'s image where a point on the left camera's ray through the marker,
/// `offset_m` farther along it, is seen: on the epipolar line of the marker in the right image.
fn disc_on_the_epipolar_line(rig: &SynthRig, s: &Scene, offset_m: f64) -> ImageShape {
    let eye = rig.base_from_camera().apply([0.0, 0.0, 0.0]);
    let c = s.marker.centre_m;
    let d = dist(c, eye);
    let along = [0, 1, 2].map(|k| c[k] + (c[k] - eye[k]) / d * offset_m);
    let px = rig.right.project(&[along]).unwrap()[0];
    let r = marker_radius_px(rig, 1, s);
    ImageShape::Ellipse {
        centre_px: px,
        axes_px: [r, r],
        angle_deg: 0.0,
        bgr: MARKER_BGR,
    }
}

#[test]
fn a_red_disc_on_the_right_epipolar_line_is_never_taken_for_the_marker() {
    let rig = paper_rig(0.08);
    let cal = true_calibration(&rig);
    // The reported case: the disc's pair lies about 170 mm behind the marker.
    let mut scenes = sequence(40, 1);
    for s in &mut scenes {
        let shape = disc_on_the_epipolar_line(&rig, s, 0.17);
        s.overlays[1].push(shape);
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &scenes);
    r.check("disc on the right epipolar line, 170 mm behind");
    assert!(
        r.valid() >= 38,
        "the marker is still tracked: {}",
        r.valid()
    );
    // A disc whose pair is only 30 mm away (inside the size tolerance) appearing once the track is held: the
    // motion gate keeps the marker.
    let mut scenes = sequence(40, 2);
    for s in scenes.iter_mut().skip(5) {
        let shape = disc_on_the_epipolar_line(&rig, s, -0.03);
        s.overlays[1].push(shape);
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &scenes);
    r.check("disc on the right epipolar line, 30 mm in front, after acquisition");
    assert!(r.valid() >= 38, "{}", r.valid());
    // The same disc present from the first frame: the two positions cannot be told apart before a track
    // exists, so frames are lost (ambiguous), never guessed.
    let mut scenes = sequence(20, 3);
    for s in &mut scenes {
        let shape = disc_on_the_epipolar_line(&rig, s, -0.03);
        s.overlays[1].push(shape);
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &scenes);
    r.check("disc on the right epipolar line, 30 mm in front, from the start");
    assert!(
        r.results
            .iter()
            .any(|x| x.lost.is_some_and(|l| l.label() == "ambiguous")),
        "an ambiguous frame is reported as such"
    );
}

#[test]
fn a_red_disc_in_both_views_is_never_taken_for_the_marker() {
    let rig = paper_rig(0.08);
    let cal = true_calibration(&rig);
    // A flat red disc at the same pixels of both images (a sticker on the lens cover, a screen reflection).
    let mut scenes = sequence(40, 4);
    for s in &mut scenes {
        let c = marker_centre_px(&rig, 0, s).unwrap();
        let r = marker_radius_px(&rig, 0, s);
        for side in 0..2 {
            s.overlays[side].push(ImageShape::Ellipse {
                centre_px: [c[0] + 60.0, c[1] + 40.0],
                axes_px: [r, r],
                angle_deg: 0.0,
                bgr: MARKER_BGR,
            });
        }
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &scenes);
    r.check("flat disc at the same pixels of both images");
    assert!(r.valid() >= 38, "{}", r.valid());
    // A second red bead of the marker's size 11.5 mm from the tip (seen consistently by both cameras),
    // arriving after acquisition: outside the motion gate.
    let r = run(
        &rig,
        &mut tracker_with(&rig, &cal),
        &with_bead(sequence(40, 5), 3),
    );
    r.check("a second bead 11 mm away, after acquisition");
    assert!(r.valid() >= 38, "{}", r.valid());
    // The same bead from the first frame: ambiguous until one of them is alone; never a wrong position.
    let r = run(
        &rig,
        &mut tracker_with(&rig, &cal),
        &with_bead(sequence(20, 6), 0),
    );
    assert!(
        r.results
            .iter()
            .all(|x| x.lost.is_some_and(|l| l.label() == "ambiguous")),
        "two identical beads from the start are ambiguous"
    );
    r.check("a second bead 11 mm away, from the start");
}

/// Adds a second red bead of the marker's size 11.3 mm from the tip, seen consistently by both cameras, from
/// frame `from` on.
fn with_bead(mut scenes: Vec<Scene>, from: usize) -> Vec<Scene> {
    for s in scenes.iter_mut().skip(from) {
        let p = s.marker.centre_m;
        s.extra_spheres.push(Sphere {
            centre_m: [p[0] + 0.0065, p[1] - 0.0065, p[2] + 0.0065],
            radius_m: s.marker.radius_m,
            bgr: MARKER_BGR,
        });
    }
    scenes
}

#[test]
fn a_static_red_disc_in_the_left_image_only_does_not_stop_tracking() {
    let rig = paper_rig(0.08);
    let cal = true_calibration(&rig);
    let mut scenes = sequence(40, 7);
    let c0 = marker_centre_px(&rig, 0, &scenes[0]).unwrap();
    let r0 = marker_radius_px(&rig, 0, &scenes[0]);
    for s in &mut scenes {
        s.overlays[0].push(ImageShape::Ellipse {
            centre_px: [c0[0] - 150.0, c0[1] + 120.0],
            axes_px: [r0 * 1.1, r0 * 1.1],
            angle_deg: 0.0,
            bgr: MARKER_BGR,
        });
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &scenes);
    r.check("static disc in the left image only");
    assert_eq!(r.valid(), 40, "every frame is tracked");
}

#[test]
fn clutter_motion_blur_and_a_warm_cast_are_lost_or_right() {
    let rig = paper_rig(0.08);
    let cal = true_calibration(&rig);
    let mut scenes = sequence(30, 8);
    for (i, s) in scenes.iter_mut().enumerate() {
        for side in 0..2 {
            let c = marker_centre_px(&rig, side, s).unwrap();
            s.overlays[side].extend(synth::clutter(
                900 + i as u64 * 2 + side as u64,
                25,
                1920,
                1080,
                c,
                40.0,
            ));
        }
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &scenes);
    r.check("25 clutter shapes per image");
    assert!(r.valid() >= 28, "{}", r.valid());
    let mut warm = sequence(30, 9);
    for s in &mut warm {
        s.imaging.colour_gain_bgr = [0.8, 1.0, 1.25];
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &warm);
    r.check("warm colour cast");
    assert!(r.valid() >= 28, "{}", r.valid());
    let mut blurred = sequence(30, 10);
    for s in &mut blurred {
        s.imaging.motion_blur_px = 25.0;
        s.imaging.motion_blur_angle_deg = 30.0;
    }
    let r = run(&rig, &mut tracker_with(&rig, &cal), &blurred);
    r.check("motion blur 25 px");
    // A smeared marker reports a larger covariance than a sharp one.
    let trace = |x: &Run| {
        let t: Vec<f64> = x
            .results
            .iter()
            .filter_map(|r| r.covariance_m2)
            .map(|c| f64::from(c[0] + c[3] + c[5]))
            .collect();
        t.iter().sum::<f64>() / t.len().max(1) as f64
    };
    let sharp = run(&rig, &mut tracker_with(&rig, &cal), &sequence(10, 10));
    assert!(
        trace(&r) > 4.0 * trace(&sharp),
        "blurred {:.3e} vs sharp {:.3e} m^2",
        trace(&r),
        trace(&sharp)
    );
}

#[test]
fn clean_frames_are_within_a_tenth_of_a_millimetre_on_average() {
    let rig = paper_rig(0.08);
    let r = run(
        &rig,
        &mut tracker_with(&rig, &true_calibration(&rig)),
        &sequence(30, 11),
    );
    r.check("clean");
    assert_eq!(r.valid(), 30);
    assert!(
        r.mean_valid_error() <= 0.1e-3,
        "mean {:.3} mm",
        r.mean_valid_error() * 1e3
    );
}

#[test]
fn a_half_hidden_marker_reports_a_sigma_that_covers_its_error() {
    let rig = paper_rig(0.08);
    let mut t = tracker_with(&rig, &true_calibration(&rig));
    let mut scenes = sequence(60, 12);
    for (i, s) in scenes.iter_mut().enumerate() {
        let side = i % 2;
        let angle = 0.7 * i as f64;
        let o = occluder_over_marker(&rig, side, s, 0.5, angle).unwrap();
        s.overlays[side].push(o);
    }
    let r = run(&rig, &mut t, &scenes);
    r.check("50 % occlusion");
    let (mut covered, mut n) = (0, 0);
    let mut worst: f64 = 0.0;
    for (res, s) in r.results.iter().zip(&scenes) {
        let (Some(p), Some(c)) = (res.position_m, res.covariance_m2) else {
            continue;
        };
        let ratio = error_in_sigmas(p, s.marker.centre_m, c);
        worst = worst.max(ratio);
        n += 1;
        if ratio <= 2.0 {
            covered += 1;
        }
    }
    eprintln!("50 % occlusion: {covered} of {n} frames within 2 sigma (worst {worst:.2} sigma)");
    assert!(n >= 50, "most half-hidden frames are tracked: {n}");
    assert!(
        covered as f64 >= 0.9 * n as f64,
        "{covered} of {n} within 2 sigma"
    );
    // And a clean marker's sigma stays small: the covariance is not inflated everywhere.
    let mut t = tracker_with(&rig, &true_calibration(&rig));
    let clean = run(&rig, &mut t, &sequence(5, 13));
    let c = clean.results[4].covariance_m2.unwrap();
    let depth_sigma = f64::from(c[0].max(c[3]).max(c[5])).sqrt();
    assert!(
        depth_sigma < 0.2e-3,
        "clean sigma {:.3} mm",
        depth_sigma * 1e3
    );
}

#[test]
fn a_calibration_of_another_rig_or_a_misaligned_pair_gives_no_valid_frame() {
    let rig = paper_rig(0.08);
    // The extrinsics of a 120 mm rig: the same epipolar geometry, 1.5x the scale.
    let mut wide = true_calibration(&rig);
    for v in &mut wide.right_from_left.translation_m {
        *v *= 1.5;
    }
    let r = run(&rig, &mut tracker_with(&rig, &wide), &sequence(20, 14));
    r.check("calibration of a 120 mm rig");
    assert!(
        r.results
            .iter()
            .all(|x| x.lost.is_some_and(|l| l.label() == "size_mismatch")),
        "the marker's known size exposes the scale"
    );
    // The right camera 5 px lower than calibrated (a knocked mount).
    let mut low = true_calibration(&rig);
    low.right.camera_matrix[1][2] -= 5.0;
    let r = run(&rig, &mut tracker_with(&rig, &low), &sequence(20, 15));
    r.check("right camera 5 px off vertically");
    assert_eq!(
        r.valid(),
        0,
        "5 px across the epipolar lines is more than the 2 px gate"
    );
    assert!(
        r.results
            .iter()
            .all(|x| x.lost.is_some_and(|l| l.label() == "residual")),
    );
}

#[test]
fn a_lightly_hidden_marker_on_the_moments_path_reports_a_sigma_that_covers_its_error() {
    let rig = paper_rig(0.08);
    for fraction in [0.08, 0.12, 0.16] {
        let mut t = tracker_with(&rig, &true_calibration(&rig));
        let mut scenes = sequence(24, 16);
        for (i, s) in scenes.iter_mut().enumerate() {
            let side = i % 2;
            let o = occluder_over_marker(&rig, side, s, fraction, 0.9 * i as f64).unwrap();
            s.overlays[side].push(o);
        }
        let r = run(&rig, &mut t, &scenes);
        r.check(&format!("{:.0} % of the diameter hidden", fraction * 100.0));
        assert!(r.valid() >= 22, "{}", r.valid());
        let mut covered = 0;
        for (res, s) in r.results.iter().zip(&scenes) {
            let (Some(p), Some(c)) = (res.position_m, res.covariance_m2) else {
                continue;
            };
            if error_in_sigmas(p, s.marker.centre_m, c) <= 2.0 {
                covered += 1;
            }
        }
        assert!(
            covered as f64 >= 0.9 * r.valid() as f64,
            "{fraction}: {covered} of {} within 2 sigma",
            r.valid()
        );
    }
}

#[test]
fn a_marker_near_the_image_corners_passes_the_size_gate() {
    // Off-axis, a sphere images as an ellipse up to 1 / cos(theta) longer than f r / Z: still the marker.
    let rig = paper_rig(0.08);
    let mut t = tracker_with(&rig, &true_calibration(&rig));
    let mut n = 0;
    for (i, p) in [
        [0.085, 0.0, 0.30],
        [-0.085, 0.0, 0.30],
        [0.085, 0.0, 0.09],
        [-0.085, 0.0, 0.09],
        [0.0, 0.0, 0.33],
    ]
    .into_iter()
    .enumerate()
    {
        let s = Scene::marker_at(
            p,
            Imaging {
                seed: 1700 + i as u64,
                ..Imaging::default()
            },
        );
        let in_view = (0..2).all(|side| {
            let q = rig.camera(side).project(&[p]).unwrap()[0];
            q[0] > 30.0 && q[0] < 1890.0 && q[1] > 30.0 && q[1] < 1050.0
        });
        assert!(in_view, "{p:?} must be in both images");
        t.reset();
        let r = run(&rig, &mut t, std::slice::from_ref(&s));
        r.check(&format!("marker at {p:?}"));
        assert!(r.valid() == 1, "{p:?}: {:?}", r.results[0].lost);
        n += 1;
    }
    assert_eq!(n, 5);
}

#[test]
fn more_marker_like_blobs_than_are_paired_make_an_unheld_frame_cluttered() {
    let rig = paper_rig(0.08);
    let mut s = sequence(1, 17).remove(0);
    let c = marker_centre_px(&rig, 0, &s).unwrap();
    let r = marker_radius_px(&rig, 0, &s);
    for k in 0..10 {
        for side in 0..2 {
            s.overlays[side].push(ImageShape::Ellipse {
                centre_px: [c[0] - 400.0 + 80.0 * f64::from(k), c[1] + 300.0],
                axes_px: [r * 1.2, r * 1.2],
                angle_deg: 0.0,
                bgr: MARKER_BGR,
            });
        }
    }
    let res = run(&rig, &mut tracker_with(&rig, &true_calibration(&rig)), &[s]);
    res.check("ten red discs, no track");
    assert_eq!(
        res.results[0].lost.map(|l| l.label()),
        Some("cluttered"),
        "{:?}",
        res.results[0].lost
    );
}
