//! The per-frame pipeline (detect in both images, triangulate, gate, transform) and the capture-to-UDP loop.
//!
//! Every captured (or missed) frame yields exactly one [`FrameResult`] and one CTRP v1 datagram: a valid one with
//! the position (robot base frame when a registration is loaded, else the left-camera frame) and the residual in
//! metres as quality, or a "tracking lost" one (flag bit1 = 0) with the reason kept in the result, the preview and
//! the record. Nothing is silently dropped.

use crate::calibration::StereoCalibration;
use crate::capture::{CaptureEvent, StereoFrame, StereoSource};
use crate::config::{TrackConfig, TrackingConfig};
use crate::detect::{Detection, Detector, MarkerDetection, describe_mat};
use crate::error::TrackError;
use crate::geometry::{CameraModel, Rigid};
use crate::preview::PreviewWriter;
use crate::registration::Registration;
use crate::triangulate::{StereoRig, Triangulation, TriangulationFailure};
use ctr_ctrp::TipSender;
use opencv::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Why a frame carries no position.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum LostReason {
    /// No plausible marker in one or both images.
    NotDetected {
        /// True when the left image had no marker.
        left: bool,
        /// True when the right image had no marker.
        right: bool,
    },
    /// No left-right pair of candidates is consistent: every pair fails the epipolar or the residual gate
    /// (the figures are the best pair's).
    Residual {
        /// The RMS reprojection residual, pixels.
        residual_px: f64,
        /// The epipolar distance, pixels.
        epipolar_px: f64,
    },
    /// Consistent pairs exist, but none has the image size the marker has at its distance (a same-coloured object
    /// at the wrong depth, or a calibration of the wrong scale).
    SizeMismatch {
        /// Measured over expected radius of the best pair, the camera farther from 1.
        ratio: f64,
    },
    /// Consistent pairs exist, but none lies within the motion gate around the predicted position.
    OutsideGate {
        /// Distance of the nearest one from the prediction, metres.
        distance_m: f64,
        /// The gate's radius, metres.
        gate_m: f64,
    },
    /// Consistent pairs exist, but the marker is too poorly seen (mostly hidden) for its centroid uncertainty.
    Uncertain {
        /// The larger centroid sigma of the best pair, pixels.
        sigma_px: f64,
    },
    /// More plausible blobs than [`MAX_CANDIDATES`] in an image while no track is held: the marker might be
    /// among those not paired, so the frame is not guessed.
    Cluttered {
        /// Plausible blobs in the busier image.
        candidates: u32,
    },
    /// Several distinct positions pass every gate: the frame is not guessed.
    Ambiguous {
        /// How many distinct positions.
        positions: u32,
    },
    /// The triangulated point is behind a camera.
    BehindCamera,
    /// The rays are parallel.
    AtInfinity,
    /// A camera delivered no frame.
    CaptureMissed {
        /// `left` or `right`.
        camera: &'static str,
    },
    /// The two grabs were too far apart in time.
    Unsynchronised {
        /// Time between the grabs, ms.
        skew_ms: f64,
    },
}

impl LostReason {
    /// A stable short label (`not_detected_left`, `residual`, ...) for reports and records.
    pub fn label(&self) -> &'static str {
        match self {
            LostReason::NotDetected {
                left: true,
                right: true,
            } => "not_detected_both",
            LostReason::NotDetected { left: true, .. } => "not_detected_left",
            LostReason::NotDetected { .. } => "not_detected_right",
            LostReason::Residual { .. } => "residual",
            LostReason::SizeMismatch { .. } => "size_mismatch",
            LostReason::OutsideGate { .. } => "outside_gate",
            LostReason::Ambiguous { .. } => "ambiguous",
            LostReason::Uncertain { .. } => "uncertain",
            LostReason::Cluttered { .. } => "cluttered",
            LostReason::BehindCamera => "behind_camera",
            LostReason::AtInfinity => "at_infinity",
            LostReason::CaptureMissed { .. } => "capture_missed",
            LostReason::Unsynchronised { .. } => "unsynchronised",
        }
    }
}

/// What the tracker made of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// Frame index.
    pub index: u64,
    /// Capture time, ns (source clock).
    pub capture_time_ns: u64,
    /// Left detection (None for missed frames).
    pub left: Option<Detection>,
    /// Right detection.
    pub right: Option<Detection>,
    /// The triangulation of the chosen pair; on a lost frame, of the pair that came closest to passing (none
    /// when no pair triangulated).
    pub triangulation: Option<Triangulation>,
    /// Position in the output frame (robot base if registered, else left camera), metres; None when lost.
    pub position_m: Option<[f64; 3]>,
    /// Why the frame is lost (None = valid).
    pub lost: Option<LostReason>,
    /// Position covariance in the output frame, upper triangle `xx, xy, xz, yy, yz, zz` (m^2), for valid frames
    /// when `triangulation.centroid_sigma_px > 0`.
    pub covariance_m2: Option<[f32; 6]>,
}

impl FrameResult {
    /// The datagram quality: RMS reprojection residual in metres, NaN when nothing was triangulated.
    pub fn quality_m(&self) -> f32 {
        self.triangulation.map_or(f32::NAN, |t| t.residual_m as f32)
    }

    fn lost(index: u64, capture_time_ns: u64, reason: LostReason) -> Self {
        FrameResult {
            index,
            capture_time_ns,
            left: None,
            right: None,
            triangulation: None,
            position_m: None,
            lost: Some(reason),
            covariance_m2: None,
        }
    }
}

/// Most candidates per image that are paired (the best by the detector's selection, or the nearest to the
/// prediction while tracking); more plausible blobs than this are clutter the gates must sort out.
pub const MAX_CANDIDATES: usize = 8;

/// The motion track: the last valid position (left-camera frame) and a constant-velocity estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    position: nalgebra::Vector3<f64>,
    velocity: nalgebra::Vector3<f64>,
    /// False until two consecutive valid frames measured it.
    velocity_known: bool,
    time_ns: u64,
    index: u64,
    /// Consecutive frames without a valid position since.
    lost_frames: u32,
}

/// How far one left-right pair of candidates got through the gates (higher is further).
#[derive(Debug, Clone, Copy, PartialEq)]
enum PairOutcome {
    Geometry(TriangulationFailure),
    Inconsistent { residual_px: f64, epipolar_px: f64 },
    Uncertain { sigma_px: f64 },
    Size { ratio: f64 },
    Gate { distance_m: f64 },
    Passed,
}

impl PairOutcome {
    fn stage(&self) -> u8 {
        match self {
            PairOutcome::Geometry(_) => 0,
            PairOutcome::Inconsistent { .. } => 1,
            PairOutcome::Size { .. } => 2,
            PairOutcome::Gate { .. } => 3,
            PairOutcome::Uncertain { .. } => 4,
            PairOutcome::Passed => 5,
        }
    }

    /// Within a stage, how close the pair came to passing (lower is better).
    fn badness(&self) -> f64 {
        match *self {
            PairOutcome::Geometry(_) | PairOutcome::Passed => 0.0,
            PairOutcome::Inconsistent { epipolar_px, .. } => epipolar_px,
            PairOutcome::Uncertain { sigma_px } => sigma_px,
            PairOutcome::Size { ratio } => (ratio.ln()).abs(),
            PairOutcome::Gate { distance_m } => distance_m,
        }
    }
}

/// The tracker: one detector per camera, the calibrated rig, the optional registration, the gates and the motion
/// track.
#[derive(Debug)]
pub struct Tracker {
    detectors: [Detector; 2],
    track: Option<Track>,
    search_half_width_px: u32,
    rig: StereoRig,
    base_from_camera: Option<Rigid>,
    max_residual_px: f64,
    max_epipolar_px: f64,
    max_skew_ns: u64,
    centroid_sigma_px: f64,
    tracking: TrackingConfig,
    period_ns: f64,
}

impl Tracker {
    /// Builds a tracker. Errors: invalid config, calibration or registration.
    pub fn new(
        cfg: &TrackConfig,
        calibration: &StereoCalibration,
        registration: Option<&Registration>,
    ) -> Result<Self, TrackError> {
        cfg.validate()?;
        if let Some(r) = registration {
            r.validate("<registration>")?;
        }
        Ok(Tracker {
            track: None,
            search_half_width_px: cfg.detection.search_half_width_px,
            detectors: [
                Detector::new(cfg.detection.clone())?,
                Detector::new(cfg.detection.clone())?,
            ],
            rig: StereoRig::new(calibration)?,
            base_from_camera: registration.map(|r| r.base_from_camera),
            max_residual_px: cfg.triangulation.max_reprojection_px,
            max_epipolar_px: cfg.triangulation.max_epipolar_px,
            max_skew_ns: (cfg.capture.max_pair_skew_ms * 1e6) as u64,
            centroid_sigma_px: cfg.triangulation.centroid_sigma_px,
            tracking: cfg.tracking.clone(),
            period_ns: 1e9 / cfg.capture.fps,
        })
    }

    /// The calibrated rig.
    pub fn rig(&self) -> &StereoRig {
        &self.rig
    }

    /// True when positions are reported in the robot base frame.
    pub fn reports_base_frame(&self) -> bool {
        self.base_from_camera.is_some()
    }

    /// True while a motion track is held (the next frame is gated around its prediction and searched in windows).
    pub fn is_tracking(&self) -> bool {
        self.track.is_some()
    }

    /// Drops the motion track: the next frame is acquired from whole images.
    pub fn reset(&mut self) {
        self.track = None;
    }

    /// Seconds from the track's last valid frame to `frame`: for live sources the capture times (when they
    /// increase); for recorded ones (or equal times) the frame indices at the configured camera rate, since a
    /// recording replayed faster or slower than it was taken still moved at the camera rate.
    fn elapsed_s(&self, t: &Track, frame: &StereoFrame, live: bool) -> f64 {
        if live && frame.capture_time_ns > t.time_ns {
            (frame.capture_time_ns - t.time_ns) as f64 * 1e-9
        } else {
            frame.index.saturating_sub(t.index).max(1) as f64 * self.period_ns * 1e-9
        }
    }

    /// The range of marker image radii (pixels) expected in camera `cam` at left-camera-frame point `p`: an
    /// off-axis sphere images as an ellipse with semi-axes about `f r / Z` (across) and `f r / (Z cos theta)`
    /// (along the direction from the principal point), `theta` the angle off the optical axis; `None` without a
    /// configured marker size.
    fn expected_radius_px(&self, cam: usize, p: [f64; 3]) -> Option<(f64, f64)> {
        let r = 0.5 * self.tracking.marker_diameter_m;
        if r <= 0.0 {
            return None;
        }
        let (q, model) = self.in_camera(cam, p);
        let d = nalgebra::Vector3::from(q).norm();
        let z = q[2];
        if !(z > r && d.is_finite()) {
            return None;
        }
        let f = 0.5 * (model.fx() + model.fy());
        let across = f * r / z;
        let along = across * d / z;
        Some((across, along))
    }

    /// Runs one left-right pair through the gates: geometry, epipolar and residual, size, motion gate, then the
    /// centroid uncertainty (an uncertain but otherwise consistent pair still competes for ambiguity).
    fn judge(
        &self,
        l: &MarkerDetection,
        r: &MarkerDetection,
        prediction: Option<(nalgebra::Vector3<f64>, f64)>,
    ) -> Result<(PairOutcome, Option<Triangulation>), TrackError> {
        let t = match self.rig.triangulate(l.centroid_px, r.centroid_px)? {
            Err(f) => return Ok((PairOutcome::Geometry(f), None)),
            Ok(t) => t,
        };
        // Written so that a NaN fails every gate.
        if !(t.residual_px <= self.max_residual_px && t.epipolar_px <= self.max_epipolar_px) {
            return Ok((
                PairOutcome::Inconsistent {
                    residual_px: t.residual_px,
                    epipolar_px: t.epipolar_px,
                },
                Some(t),
            ));
        }
        let mut worst: Option<f64> = None;
        for (cam, m) in [(0, l), (1, r)] {
            if let Some((lo, hi)) = self.expected_radius_px(cam, t.position_m) {
                let tol = self.tracking.size_tolerance;
                let ok = m.radius_px >= (lo * (1.0 - tol)).min(lo - 1.5)
                    && m.radius_px <= (hi * (1.0 + tol)).max(hi + 1.5);
                let ratio = m.radius_px / (0.5 * (lo + hi));
                if !ok && worst.is_none_or(|w| ratio.ln().abs() > w.ln().abs()) {
                    worst = Some(ratio);
                }
            }
        }
        if let Some(ratio) = worst {
            return Ok((PairOutcome::Size { ratio }, Some(t)));
        }
        if let Some((p, gate)) = prediction {
            let distance_m = (nalgebra::Vector3::from(t.position_m) - p).norm();
            if distance_m.is_nan() || distance_m > gate {
                return Ok((PairOutcome::Gate { distance_m }, Some(t)));
            }
        }
        let base = self.centroid_sigma_px.max(0.05);
        let sigma_px = l.centroid_sigma_px(base).max(r.centroid_sigma_px(base));
        if sigma_px.is_nan() || sigma_px > self.tracking.max_centroid_sigma_px {
            return Ok((PairOutcome::Uncertain { sigma_px }, Some(t)));
        }
        Ok((PairOutcome::Passed, Some(t)))
    }

    /// Left-camera-frame point `p` in camera `cam`'s frame (0 left, 1 right), with that camera's model.
    fn in_camera(&self, cam: usize, p: [f64; 3]) -> ([f64; 3], &CameraModel) {
        if cam == 0 {
            (p, self.rig.left())
        } else {
            (self.rig.right_from_left().apply(p), self.rig.right())
        }
    }

    /// The search window of camera `cam` around left-camera-frame point `p`, seen at pixel `c`, for a gate of
    /// `gate_m`.
    fn window(&self, cam: usize, p: [f64; 3], c: [f64; 2], gate_m: f64) -> Option<[i32; 4]> {
        let (q, model) = self.in_camera(cam, p);
        if !(c[0].is_finite() && c[1].is_finite() && q[2] > 0.0) {
            return None;
        }
        let gate_px = gate_m * model.fx().max(model.fy()) / q[2];
        let radius = self.expected_radius_px(cam, p).map_or(0.0, |(_, hi)| hi);
        let half = f64::from(self.search_half_width_px)
            .max(gate_px + 2.0 * radius + 16.0)
            .min(8192.0);
        let h = half.round() as i32;
        let (x, y) = (c[0].round(), c[1].round());
        if x.abs() > 1e6 || y.abs() > 1e6 {
            return None;
        }
        Some([x as i32 - h, y as i32 - h, 2 * h + 1, 2 * h + 1])
    }

    /// Processes one pair: checks the frames, detects candidates in both images (in parallel; in windows around
    /// the prediction while tracking), pairs them through the gates ([`TrackingConfig`]) and updates the track.
    /// `check_skew` applies the pair-skew gate (cameras only). Errors: frames of the wrong size or type (camera,
    /// frame and expected size named), OpenCV failures.
    pub fn process(
        &mut self,
        frame: &StereoFrame,
        check_skew: bool,
    ) -> Result<FrameResult, TrackError> {
        let (w, h) = self.rig.image_size();
        for (camera, img) in [("left", &frame.left), ("right", &frame.right)] {
            if img.empty()
                || img.typ() != opencv::core::CV_8UC3
                || img.cols() as u32 != w
                || img.rows() as u32 != h
            {
                return Err(TrackError::BadFrame {
                    camera,
                    frame: frame.index,
                    detail: format!(
                        "frame is {}; the calibration expects {w}x{h} CV_8UC3 (BGR) frames",
                        describe_mat(img)
                    ),
                });
            }
        }
        // The prediction and its gate while tracking.
        let prediction = match &self.track {
            Some(t) => {
                let dt = self.elapsed_s(t, frame, check_skew);
                let p = t.position + t.velocity * dt;
                // The tip may turn at up to max speed: the prediction can be off by (max speed + |v|) dt.
                Some((
                    p,
                    self.tracking.gate_floor_m
                        + (self.tracking.max_speed_m_s + t.velocity.norm()) * dt,
                ))
            }
            None => None,
        };
        // The prediction seen by each camera, pixels.
        let predicted_px = match prediction {
            Some((p, _)) => [
                Some(self.rig.project(0, &[p.into()])?[0]),
                Some(self.rig.project(1, &[p.into()])?[0]),
            ],
            None => [None, None],
        };
        let mut windows = [None, None];
        if let Some((p, gate)) = prediction
            && self.search_half_width_px > 0
        {
            for (cam, w) in windows.iter_mut().enumerate() {
                *w = predicted_px[cam].and_then(|c| self.window(cam, p.into(), c, gate));
            }
        }
        let [dl, dr] = &self.detectors;
        let [wl, wr] = windows;
        let (left, right) = std::thread::scope(|s| {
            let hl = s.spawn(|| detect_in(dl, &frame.left, wl));
            let r = detect_in(dr, &frame.right, wr);
            // A panic in OpenCV-wrapping code is a bug, not bad input: propagate it.
            let l = hl.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            (l, r)
        });
        let (mut left, mut right) = (left?, right?);
        let mut res = FrameResult {
            index: frame.index,
            capture_time_ns: frame.capture_time_ns,
            left: None,
            right: None,
            triangulation: None,
            position_m: None,
            lost: None,
            covariance_m2: None,
        };
        // A pair grabbed too far apart is labelled so whatever else went wrong (a moving marker's skewed pair
        // also fails the epipolar gate).
        let skew_ms =
            (check_skew && frame.skew_ns > self.max_skew_ns).then_some(frame.skew_ns as f64 * 1e-6);
        if left.candidates.is_empty() || right.candidates.is_empty() {
            let reason = LostReason::NotDetected {
                left: left.candidates.is_empty(),
                right: right.candidates.is_empty(),
            };
            return Ok(self.lost_result(res, left, right, reason, skew_ms));
        }
        // Without a track the candidates are ranked by the detector's selection only: when some would be cut off,
        // the marker may be among them and a distractor pair could pass alone.
        let most = left.candidates.len().max(right.candidates.len());
        if prediction.is_none() && most > MAX_CANDIDATES {
            let reason = LostReason::Cluttered {
                candidates: most as u32,
            };
            return Ok(self.lost_result(res, left, right, reason, skew_ms));
        }
        let pick = |d: &Detection, cam: usize| -> Vec<usize> {
            let mut idx: Vec<usize> = (0..d.candidates.len()).collect();
            if let Some(c) = predicted_px[cam] {
                let dist =
                    |m: &MarkerDetection| (m.centroid_px[0] - c[0]).hypot(m.centroid_px[1] - c[1]);
                idx.sort_by(|&a, &b| dist(&d.candidates[a]).total_cmp(&dist(&d.candidates[b])));
            }
            idx.truncate(MAX_CANDIDATES);
            idx
        };
        let (li, ri) = (pick(&left, 0), pick(&right, 1));
        // Pairs consistent in geometry, size and motion (`true` = also seen well enough to report), and the
        // pair that came closest to passing.
        let mut consistent: Vec<(Triangulation, usize, usize, bool)> = Vec::new();
        let mut best_fail: Option<(PairOutcome, Option<Triangulation>)> = None;
        for &a in &li {
            for &b in &ri {
                let (o, t) = self.judge(&left.candidates[a], &right.candidates[b], prediction)?;
                match (o, t) {
                    (PairOutcome::Passed, Some(t)) => consistent.push((t, a, b, true)),
                    _ => {
                        if let (PairOutcome::Uncertain { .. }, Some(t)) = (o, t) {
                            consistent.push((t, a, b, false));
                        }
                        let better = best_fail.as_ref().is_none_or(|(f, _)| {
                            o.stage() > f.stage()
                                || (o.stage() == f.stage() && o.badness() < f.badness())
                        });
                        if better {
                            best_fail = Some((o, t));
                        }
                    }
                }
            }
        }
        // Distinct positions among the consistent pairs (closer than min_separation_m = one marker).
        let mut distinct: Vec<[f64; 3]> = Vec::new();
        for (t, ..) in &consistent {
            let p = nalgebra::Vector3::from(t.position_m);
            if !distinct
                .iter()
                .any(|q| (nalgebra::Vector3::from(*q) - p).norm() <= self.tracking.min_separation_m)
            {
                distinct.push(t.position_m);
            }
        }
        let chosen = if distinct.len() == 1 {
            consistent
                .iter()
                .filter(|c| c.3)
                .min_by(|x, y| x.0.epipolar_px.total_cmp(&y.0.epipolar_px))
                .map(|c| (c.0, c.1, c.2))
        } else {
            None
        };
        let Some((t, a, b)) = chosen.filter(|_| skew_ms.is_none()) else {
            let reason = if distinct.len() > 1 {
                LostReason::Ambiguous {
                    positions: distinct.len() as u32,
                }
            } else {
                match best_fail {
                    // (best_fail never holds a pair that passed.)
                    Some((
                        PairOutcome::Geometry(TriangulationFailure::AtInfinity)
                        | PairOutcome::Passed,
                        _,
                    ))
                    | None => LostReason::AtInfinity,
                    Some((PairOutcome::Geometry(TriangulationFailure::BehindCamera { .. }), _)) => {
                        LostReason::BehindCamera
                    }
                    Some((
                        PairOutcome::Inconsistent {
                            residual_px,
                            epipolar_px,
                        },
                        _,
                    )) => LostReason::Residual {
                        residual_px,
                        epipolar_px,
                    },
                    Some((PairOutcome::Size { ratio }, _)) => LostReason::SizeMismatch { ratio },
                    Some((PairOutcome::Uncertain { sigma_px }, _)) => {
                        LostReason::Uncertain { sigma_px }
                    }
                    Some((PairOutcome::Gate { distance_m }, _)) => LostReason::OutsideGate {
                        distance_m,
                        gate_m: prediction.map_or(0.0, |(_, g)| g),
                    },
                }
            };
            res.triangulation = chosen
                .map(|c| c.0)
                .or_else(|| best_fail.and_then(|(_, t)| t));
            return Ok(self.lost_result(res, left, right, reason, skew_ms));
        };
        let (ml, mr) = (left.candidates[a].clone(), right.candidates[b].clone());
        left.marker = Some(ml.clone());
        right.marker = Some(mr.clone());
        res.left = Some(left);
        res.right = Some(right);
        res.triangulation = Some(t);
        res.position_m = Some(match &self.base_from_camera {
            Some(b) => b.apply(t.position_m),
            None => t.position_m,
        });
        if self.centroid_sigma_px > 0.0 {
            // Each camera's centroid sigma (occlusion, fit), grown by the pair's own disagreement.
            let extra = 0.5 * t.epipolar_px;
            let sigma =
                [&ml, &mr].map(|m| m.centroid_sigma_px(self.centroid_sigma_px).hypot(extra));
            if let Some(c) =
                self.rig
                    .covariance_per_camera(ml.centroid_px, mr.centroid_px, sigma)?
            {
                let c = nalgebra::Matrix3::from_fn(|i, j| c[i][j]);
                let c = match &self.base_from_camera {
                    Some(b) => b.r() * c * b.r().transpose(),
                    None => c,
                };
                res.covariance_m2 = Some(
                    [
                        c[(0, 0)],
                        c[(0, 1)],
                        c[(0, 2)],
                        c[(1, 1)],
                        c[(1, 2)],
                        c[(2, 2)],
                    ]
                    .map(|v| v as f32),
                );
            }
        }
        self.valid_frame(frame, t.position_m, check_skew);
        Ok(res)
    }

    /// Finishes a lost frame: neither image has a chosen marker (its candidates stay in the detections), the
    /// reason is `unsynchronised` for a skewed pair, and the track counts the frame.
    fn lost_result(
        &mut self,
        mut res: FrameResult,
        mut left: Detection,
        mut right: Detection,
        reason: LostReason,
        skew_ms: Option<f64>,
    ) -> FrameResult {
        left.marker = None;
        right.marker = None;
        res.left = Some(left);
        res.right = Some(right);
        res.position_m = None;
        res.covariance_m2 = None;
        res.lost = Some(match skew_ms {
            Some(skew_ms) => LostReason::Unsynchronised { skew_ms },
            None => reason,
        });
        self.lost_frame();
        res
    }

    /// Counts a frame the cameras did not deliver (the loop calls it for [`CaptureEvent::Missed`]): like any
    /// frame without a position it brings the track's re-acquisition closer.
    pub fn missed_frame(&mut self) {
        self.lost_frame();
    }

    /// Updates the track with a valid position (left-camera frame).
    fn valid_frame(&mut self, frame: &StereoFrame, p: [f64; 3], live: bool) {
        let p = nalgebra::Vector3::from(p);
        let velocity = match &self.track {
            Some(t) if t.lost_frames == 0 => {
                let dt = self.elapsed_s(t, frame, live);
                let v = (p - t.position) / dt;
                // A light smoothing once a velocity is known (centroid noise differentiates badly).
                let v = if t.velocity_known {
                    0.7 * v + 0.3 * t.velocity
                } else {
                    v
                };
                let vmax = self.tracking.max_speed_m_s;
                if v.norm() > vmax && v.norm() > 0.0 {
                    Some(v * (vmax / v.norm()))
                } else {
                    Some(v)
                }
            }
            // After a gap (or on acquisition) the velocity is not known.
            _ => None,
        };
        self.track = Some(Track {
            position: p,
            velocity: velocity.unwrap_or_else(nalgebra::Vector3::zeros),
            velocity_known: velocity.is_some(),
            time_ns: frame.capture_time_ns,
            index: frame.index,
            lost_frames: 0,
        });
    }

    /// Counts a frame without a position; drops the track after `reacquire_after_frames` of them.
    fn lost_frame(&mut self) {
        if let Some(t) = &mut self.track {
            t.lost_frames += 1;
            if t.lost_frames >= self.tracking.reacquire_after_frames {
                self.track = None;
            }
        }
    }
}

/// Detects in the window when there is one, else in the whole image.
fn detect_in(
    det: &Detector,
    img: &opencv::core::Mat,
    window: Option<[i32; 4]>,
) -> Result<Detection, TrackError> {
    match window {
        Some(w) => det.detect_in_window(img, w),
        None => det.detect(img),
    }
}

/// Totals of a run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunReport {
    /// Frames processed (valid + lost).
    pub frames: u64,
    /// Frames with a position.
    pub valid: u64,
    /// Lost frames per reason label.
    pub lost: BTreeMap<&'static str, u64>,
    /// Datagrams sent.
    pub sent: u64,
    /// Datagrams that could not be sent (and the last error).
    pub send_errors: u64,
    /// The last send error, if any.
    pub last_send_error: Option<String>,
    /// Mean RMS residual of the valid frames, pixels.
    pub mean_residual_px: f64,
    /// Largest RMS residual of the valid frames, pixels.
    pub max_residual_px: f64,
    /// Wall-clock duration, seconds.
    pub elapsed_s: f64,
    /// Session id of the datagrams.
    pub session_id: u32,
}

impl RunReport {
    /// Frames per second over the run.
    pub fn rate_hz(&self) -> f64 {
        if self.elapsed_s > 0.0 {
            self.frames as f64 / self.elapsed_s
        } else {
            0.0
        }
    }

    /// Lost frames in total.
    pub fn lost_total(&self) -> u64 {
        self.lost.values().sum()
    }
}

/// The capture -> track -> send loop, with optional preview frames and a CSV record.
pub struct TrackLoop {
    source: StereoSource,
    tracker: Tracker,
    sender: TipSender,
    preview: Option<PreviewWriter>,
    record: Option<(csv::Writer<std::fs::File>, std::path::PathBuf)>,
    report: RunReport,
    residual_sum: f64,
    started: Instant,
}

impl std::fmt::Debug for TrackLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackLoop")
            .field("report", &self.report)
            .finish()
    }
}

/// Columns of the CSV record.
pub const RECORD_HEADER: [&str; 17] = [
    "frame",
    "capture_time_ns",
    "status",
    "x_m",
    "y_m",
    "z_m",
    "camera_x_m",
    "camera_y_m",
    "camera_z_m",
    "residual_px",
    "quality_m",
    "left_u_px",
    "left_v_px",
    "right_u_px",
    "right_v_px",
    "left_quality",
    "right_quality",
];

impl TrackLoop {
    /// A loop over `source` that sends to `sender`.
    pub fn new(source: StereoSource, tracker: Tracker, sender: TipSender) -> Self {
        let session_id = sender.session_id();
        TrackLoop {
            source,
            tracker,
            sender,
            preview: None,
            record: None,
            report: RunReport {
                session_id,
                ..RunReport::default()
            },
            residual_sum: 0.0,
            started: Instant::now(),
        }
    }

    /// Writes annotated preview frames.
    pub fn with_preview(mut self, preview: PreviewWriter) -> Self {
        self.preview = Some(preview);
        self
    }

    /// Writes one CSV row per frame ([`RECORD_HEADER`]) to `path`. Errors: the file cannot be created.
    pub fn with_record(mut self, path: &Path) -> Result<Self, TrackError> {
        let io = |source: std::io::Error| TrackError::Io {
            action: "creating",
            path: path.to_owned(),
            source,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut w = csv::Writer::from_writer(file);
        w.write_record(RECORD_HEADER)
            .map_err(|e| io(std::io::Error::other(e.to_string())))?;
        self.record = Some((w, path.to_owned()));
        Ok(self)
    }

    /// The tracker.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The totals so far.
    pub fn report(&self) -> &RunReport {
        &self.report
    }

    /// Captures, processes and sends one frame. Returns `None` at the end of a recorded source. Errors: capture,
    /// frame and file errors (send errors are counted in the report instead, so a missing receiver does not stop
    /// the tracker).
    pub fn step(&mut self) -> Result<Option<FrameResult>, TrackError> {
        let live = self.source.is_live();
        let Some(ev) = self.source.next_event()? else {
            return Ok(None);
        };
        let (res, frame) = match ev {
            CaptureEvent::Missed {
                index,
                capture_time_ns,
                camera,
                ..
            } => {
                self.tracker.missed_frame();
                (
                    FrameResult::lost(index, capture_time_ns, LostReason::CaptureMissed { camera }),
                    None,
                )
            }
            CaptureEvent::Frame(f) => (self.tracker.process(&f, live)?, Some(f)),
        };
        self.emit(&res)?;
        if let (Some(p), Some(f)) = (&mut self.preview, &frame) {
            p.write(f, &res, &self.tracker)?;
        }
        Ok(Some(res))
    }

    fn emit(&mut self, res: &FrameResult) -> Result<(), TrackError> {
        let r = &mut self.report;
        r.frames += 1;
        match res.lost {
            None => {
                r.valid += 1;
                if let Some(t) = res.triangulation {
                    self.residual_sum += t.residual_px;
                    r.max_residual_px = r.max_residual_px.max(t.residual_px);
                    r.mean_residual_px = self.residual_sum / r.valid as f64;
                }
            }
            Some(reason) => *r.lost.entry(reason.label()).or_insert(0) += 1,
        }
        let d = self.sender.next_datagram(
            res.capture_time_ns,
            res.position_m,
            res.quality_m(),
            res.covariance_m2,
        )?;
        match self.sender.send(&d) {
            Ok(()) => r.sent += 1,
            Err(e) => {
                r.send_errors += 1;
                r.last_send_error = Some(e.to_string());
            }
        }
        r.elapsed_s = self.started.elapsed().as_secs_f64();
        if let Some((w, path)) = &mut self.record {
            let f = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.9}"));
            let pos = |i: usize| f(res.position_m.map(|p| p[i]));
            let cam = |i: usize| f(res.triangulation.map(|t| t.position_m[i]));
            let c = |d: &Option<Detection>, k: usize| {
                f(d.as_ref()
                    .and_then(|d| d.marker.as_ref())
                    .map(|m| m.centroid_px[k]))
            };
            let q = |d: &Option<Detection>| f(d.as_ref().map(|d| d.quality()));
            let status = res.lost.map_or("valid", |l| l.label());
            let row = [
                res.index.to_string(),
                res.capture_time_ns.to_string(),
                status.to_owned(),
                pos(0),
                pos(1),
                pos(2),
                cam(0),
                cam(1),
                cam(2),
                f(res.triangulation.map(|t| t.residual_px)),
                f(res.triangulation.map(|t| t.residual_m)),
                c(&res.left, 0),
                c(&res.left, 1),
                c(&res.right, 0),
                c(&res.right, 1),
                q(&res.left),
                q(&res.right),
            ];
            w.write_record(&row).map_err(|e| TrackError::Io {
                action: "writing",
                path: path.clone(),
                source: std::io::Error::other(e.to_string()),
            })?;
        }
        Ok(())
    }

    /// Runs until the source ends or `max_frames` frames were processed; calls `on_frame` for every result.
    pub fn run(
        &mut self,
        max_frames: Option<u64>,
        mut on_frame: impl FnMut(&FrameResult),
    ) -> Result<RunReport, TrackError> {
        while max_frames.is_none_or(|m| self.report.frames < m) {
            match self.step()? {
                Some(res) => on_frame(&res),
                None => break,
            }
        }
        if let Some((w, path)) = &mut self.record {
            w.flush().map_err(|source| TrackError::Io {
                action: "writing",
                path: path.clone(),
                source,
            })?;
        }
        Ok(self.report.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::Mat;

    #[test]
    fn labels_are_distinct() {
        let all = [
            LostReason::NotDetected {
                left: true,
                right: true,
            },
            LostReason::NotDetected {
                left: true,
                right: false,
            },
            LostReason::NotDetected {
                left: false,
                right: true,
            },
            LostReason::Residual {
                residual_px: 3.0,
                epipolar_px: 4.0,
            },
            LostReason::SizeMismatch { ratio: 1.5 },
            LostReason::OutsideGate {
                distance_m: 0.01,
                gate_m: 0.005,
            },
            LostReason::Ambiguous { positions: 2 },
            LostReason::Uncertain { sigma_px: 3.0 },
            LostReason::Cluttered { candidates: 9 },
            LostReason::BehindCamera,
            LostReason::AtInfinity,
            LostReason::CaptureMissed { camera: "left" },
            LostReason::Unsynchronised { skew_ms: 20.0 },
        ];
        let labels: std::collections::BTreeSet<_> = all.iter().map(|r| r.label()).collect();
        assert_eq!(labels.len(), all.len());
    }

    fn calibration() -> StereoCalibration {
        use crate::geometry::CameraModel;
        StereoCalibration {
            format_version: 1,
            image_width_px: 1920,
            image_height_px: 1080,
            rms_reprojection_px: 0.1,
            left_rms_px: 0.1,
            right_rms_px: 0.1,
            views: 10,
            pattern: "test".into(),
            per_view_rms_px: vec![],
            left: CameraModel::new(1380.0, 1380.0, 960.0, 540.0, [0.0; 5]),
            right: CameraModel::new(1380.0, 1380.0, 960.0, 540.0, [0.0; 5]),
            right_from_left: Rigid {
                rotation: Rigid::IDENTITY.rotation,
                translation_m: [-0.08, 0.0, 0.0],
            },
        }
    }

    fn frame(w: i32, h: i32, typ: i32) -> Mat {
        Mat::new_rows_cols_with_default(h, w, typ, opencv::core::Scalar::all(90.0)).unwrap()
    }

    #[test]
    fn frames_that_do_not_match_the_calibration_are_errors_naming_camera_frame_and_size() {
        let mut t = Tracker::new(&TrackConfig::default(), &calibration(), None).unwrap();
        let f = StereoFrame {
            index: 4,
            capture_time_ns: 0,
            skew_ns: 0,
            left: frame(1920, 1080, opencv::core::CV_8UC3),
            right: frame(1280, 720, opencv::core::CV_8UC3),
        };
        let e = t.process(&f, false).unwrap_err().to_string();
        assert!(
            e.contains("right frame 4") && e.contains("1280x720") && e.contains("1920x1080"),
            "{e}"
        );
        let f = StereoFrame {
            left: frame(1920, 1080, opencv::core::CV_8UC1),
            right: frame(1920, 1080, opencv::core::CV_8UC3),
            ..f
        };
        let e = t.process(&f, false).unwrap_err().to_string();
        assert!(e.contains("left frame 4") && e.contains("CV_8UC1"), "{e}");
    }

    fn with_disc(mut m: Mat, x: f64, y: f64) -> Mat {
        let s = 256.0;
        opencv::imgproc::circle(
            &mut m,
            opencv::core::Point::new((x * s) as i32, (y * s) as i32),
            (10.0 * s) as i32,
            opencv::core::Scalar::new(30.0, 30.0, 220.0, 0.0),
            -1,
            opencv::imgproc::LINE_AA,
            8,
        )
        .unwrap();
        m
    }

    #[test]
    fn empty_scenes_are_lost_and_late_pairs_are_unsynchronised() {
        let mut t = Tracker::new(&TrackConfig::default(), &calibration(), None).unwrap();
        let empty = StereoFrame {
            index: 0,
            capture_time_ns: 0,
            skew_ns: 0,
            left: frame(1920, 1080, opencv::core::CV_8UC3),
            right: frame(1920, 1080, opencv::core::CV_8UC3),
        };
        let r = t.process(&empty, true).unwrap();
        assert_eq!(
            r.lost,
            Some(LostReason::NotDetected {
                left: true,
                right: true
            })
        );
        // A marker at (0, 0, 0.28) m: (960, 540) px left, 960 - 1380 * 0.08 / 0.28 px right.
        let marker = |skew_ns| StereoFrame {
            index: 1,
            capture_time_ns: 0,
            skew_ns,
            left: with_disc(frame(1920, 1080, opencv::core::CV_8UC3), 960.0, 540.0),
            right: with_disc(
                frame(1920, 1080, opencv::core::CV_8UC3),
                960.0 - 1380.0 * 0.08 / 0.28,
                540.0,
            ),
        };
        let r = t.process(&marker(1_000_000), true).unwrap();
        let p = r.position_m.expect("valid within the skew limit");
        assert!((p[2] - 0.28).abs() < 1e-4 && p[0].abs() < 1e-4, "{p:?}");
        let r = t.process(&marker(50_000_000), true).unwrap();
        assert!(
            matches!(r.lost, Some(LostReason::Unsynchronised { skew_ms }) if (skew_ms - 50.0).abs() < 1e-9)
        );
        assert!(r.position_m.is_none());
        assert!(
            t.process(&marker(50_000_000), false)
                .unwrap()
                .position_m
                .is_some(),
            "files skip the gate"
        );
        assert!(!t.reports_base_frame());
    }

    #[test]
    fn the_next_frame_is_searched_near_the_prediction_and_a_jump_is_lost_until_reacquired() {
        let cfg = TrackConfig {
            tracking: TrackingConfig {
                reacquire_after_frames: 3,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut t = Tracker::new(&cfg, &calibration(), None).unwrap();
        let d = 1380.0 * 0.08 / 0.28;
        let at = |index, x: f64, y: f64| StereoFrame {
            index,
            capture_time_ns: 0,
            skew_ns: 0,
            left: with_disc(frame(1920, 1080, opencv::core::CV_8UC3), x, y),
            right: with_disc(frame(1920, 1080, opencv::core::CV_8UC3), x - d, y),
        };
        let r0 = t.process(&at(0, 960.0, 540.0), false).unwrap();
        assert!(
            r0.left.as_ref().unwrap().window.is_none(),
            "the first frame searches everything"
        );
        assert!(r0.position_m.is_some() && t.is_tracking());
        let r1 = t.process(&at(1, 975.3, 531.6), false).unwrap();
        let l1 = r1.left.as_ref().unwrap();
        let w = l1.window.expect("searched in a window");
        assert!(w[2] < 400 && w[3] < 400, "{w:?}");
        let c = l1.marker.as_ref().unwrap().centroid_px;
        assert!(
            (c[0] - 975.3).abs() < 0.1 && (c[1] - 531.6).abs() < 0.1,
            "{c:?}"
        );
        assert!(r1.position_m.is_some());
        // A jump of 100 mm in one frame (33 ms at 30 Hz) is outside the window and the gate: lost, not followed,
        // until the track is dropped after 3 frames; then the whole image re-acquires it.
        for i in 2..5 {
            let r = t.process(&at(i, 1500.0, 200.0), false).unwrap();
            assert_eq!(
                r.lost,
                Some(LostReason::NotDetected {
                    left: true,
                    right: true
                }),
                "frame {i}"
            );
            assert!(r.left.as_ref().unwrap().window.is_some(), "frame {i}");
        }
        assert!(!t.is_tracking());
        let r = t.process(&at(5, 1500.0, 200.0), false).unwrap();
        assert!(r.position_m.is_some(), "{:?}", r.lost);
        assert!(r.left.as_ref().unwrap().window.is_none());
        // With the window off every frame searches the whole image, and the gate still applies.
        let cfg = TrackConfig {
            detection: crate::config::DetectionConfig {
                search_half_width_px: 0,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut full = Tracker::new(&cfg, &calibration(), None).unwrap();
        full.process(&at(0, 960.0, 540.0), false).unwrap();
        let r = full.process(&at(1, 961.0, 540.0), false).unwrap();
        assert!(r.left.as_ref().unwrap().window.is_none() && r.position_m.is_some());
        let r = full.process(&at(2, 1500.0, 200.0), false).unwrap();
        assert!(
            matches!(r.lost, Some(LostReason::OutsideGate { distance_m, gate_m })
                if distance_m > 0.05 && gate_m < 0.01),
            "{:?}",
            r.lost
        );
    }

    #[test]
    fn frames_the_cameras_miss_count_towards_dropping_the_track() {
        let cfg = TrackConfig {
            tracking: TrackingConfig {
                reacquire_after_frames: 2,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut t = Tracker::new(&cfg, &calibration(), None).unwrap();
        let d = 1380.0 * 0.08 / 0.28;
        let f = StereoFrame {
            index: 0,
            capture_time_ns: 0,
            skew_ns: 0,
            left: with_disc(frame(1920, 1080, opencv::core::CV_8UC3), 960.0, 540.0),
            right: with_disc(frame(1920, 1080, opencv::core::CV_8UC3), 960.0 - d, 540.0),
        };
        assert!(t.process(&f, false).unwrap().position_m.is_some());
        t.missed_frame();
        assert!(t.is_tracking());
        t.missed_frame();
        assert!(!t.is_tracking(), "two missed frames drop the track");
    }

    #[test]
    fn lost_results_have_no_position_and_nan_quality() {
        let r = FrameResult::lost(3, 100, LostReason::CaptureMissed { camera: "right" });
        assert!(r.position_m.is_none() && r.lost.is_some());
        assert!(r.quality_m().is_nan());
    }
}
