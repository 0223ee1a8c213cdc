//! The per-frame pipeline (detect in both images, triangulate, gate, transform) and the capture-to-UDP loop.
//!
//! Every captured (or missed) frame yields exactly one [`FrameResult`] and one CTRP v1 datagram: a valid one with
//! the position (robot base frame when a registration is loaded, else the left-camera frame) and the residual in
//! metres as quality, or a "tracking lost" one (flag bit1 = 0) with the reason kept in the result, the preview and
//! the record. Nothing is silently dropped.

use crate::calibration::StereoCalibration;
use crate::capture::{CaptureEvent, StereoFrame, StereoSource};
use crate::config::TrackConfig;
use crate::detect::{Detection, Detector, describe_mat};
use crate::error::TrackError;
use crate::geometry::Rigid;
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
    /// The two centroids are inconsistent: RMS reprojection residual above the limit.
    Residual {
        /// The residual, pixels.
        residual_px: f64,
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
    /// The triangulation, when both markers were found (also kept for frames lost on the residual gate).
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

/// The tracker: one detector per camera, the calibrated rig, the optional registration and the gates.
#[derive(Debug)]
pub struct Tracker {
    detectors: [Detector; 2],
    /// Per camera: the search window `[x, y, w, h]` and the marker radius (px) of the last valid frame.
    windows: [Option<([i32; 4], f64)>; 2],
    search_half_width_px: u32,
    rig: StereoRig,
    base_from_camera: Option<Rigid>,
    max_residual_px: f64,
    max_skew_ns: u64,
    centroid_sigma_px: f64,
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
            windows: [None, None],
            search_half_width_px: cfg.detection.search_half_width_px,
            detectors: [
                Detector::new(cfg.detection.clone())?,
                Detector::new(cfg.detection.clone())?,
            ],
            rig: StereoRig::new(calibration)?,
            base_from_camera: registration.map(|r| r.base_from_camera),
            max_residual_px: cfg.triangulation.max_reprojection_px,
            max_skew_ns: (cfg.capture.max_pair_skew_ms * 1e6) as u64,
            centroid_sigma_px: cfg.triangulation.centroid_sigma_px,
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

    /// Processes one pair: checks the frames, detects in both images (in parallel), triangulates and gates.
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
        let [dl, dr] = &mut self.detectors;
        let [wl, wr] = self.windows;
        let (left, right) = std::thread::scope(|s| {
            let hl = s.spawn(|| detect_near(dl, &frame.left, wl));
            let r = detect_near(dr, &frame.right, wr);
            // A panic in OpenCV-wrapping code is a bug, not bad input: propagate it.
            let l = hl.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            (l, r)
        });
        let (left, right) = (left?, right?);
        let mut res = FrameResult {
            index: frame.index,
            capture_time_ns: frame.capture_time_ns,
            left: Some(left),
            right: Some(right),
            triangulation: None,
            position_m: None,
            lost: None,
            covariance_m2: None,
        };
        let (Some(ml), Some(mr)) = (
            res.left.as_ref().and_then(|d| d.marker.as_ref()),
            res.right.as_ref().and_then(|d| d.marker.as_ref()),
        ) else {
            res.lost = Some(LostReason::NotDetected {
                left: res.left.as_ref().is_none_or(|d| d.marker.is_none()),
                right: res.right.as_ref().is_none_or(|d| d.marker.is_none()),
            });
            return Ok(res);
        };
        match self.rig.triangulate(ml.centroid_px, mr.centroid_px)? {
            Err(TriangulationFailure::AtInfinity) => res.lost = Some(LostReason::AtInfinity),
            Err(TriangulationFailure::BehindCamera { .. }) => {
                res.lost = Some(LostReason::BehindCamera)
            }
            Ok(t) => {
                res.triangulation = Some(t);
                if t.residual_px > self.max_residual_px {
                    res.lost = Some(LostReason::Residual {
                        residual_px: t.residual_px,
                    });
                } else {
                    res.position_m = Some(match &self.base_from_camera {
                        Some(b) => b.apply(t.position_m),
                        None => t.position_m,
                    });
                }
            }
        }
        if check_skew && frame.skew_ns > self.max_skew_ns && res.lost.is_none() {
            res.lost = Some(LostReason::Unsynchronised {
                skew_ms: frame.skew_ns as f64 * 1e-6,
            });
            res.position_m = None;
        }
        if res.lost.is_none()
            && self.centroid_sigma_px > 0.0
            && let (Some(ml), Some(mr)) = (
                res.left.as_ref().and_then(|d| d.marker.as_ref()),
                res.right.as_ref().and_then(|d| d.marker.as_ref()),
            )
            && let Some(c) =
                self.rig
                    .covariance(ml.centroid_px, mr.centroid_px, self.centroid_sigma_px)?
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
        self.windows = [None, None];
        if res.lost.is_none() && self.search_half_width_px > 0 {
            for (w, d) in self.windows.iter_mut().zip([&res.left, &res.right]) {
                if let Some(m) = d.as_ref().and_then(|d| d.marker.as_ref()) {
                    let half = f64::from(self.search_half_width_px).max(4.0 * m.radius_px + 16.0);
                    let h = half.round() as i32;
                    *w = Some((
                        [
                            m.centroid_px[0].round() as i32 - h,
                            m.centroid_px[1].round() as i32 - h,
                            2 * h + 1,
                            2 * h + 1,
                        ],
                        m.radius_px,
                    ));
                }
            }
        }
        Ok(res)
    }
}

/// Detects in the search window when there is one, else (or when no marker of about the last radius is found
/// there) in the whole image.
fn detect_near(
    det: &Detector,
    img: &opencv::core::Mat,
    window: Option<([i32; 4], f64)>,
) -> Result<Detection, TrackError> {
    if let Some((w, last_radius)) = window {
        let d = det.detect_in_window(img, w)?;
        // The marker's image size changes slowly: a blob of another size in the window (a second bead, a
        // reflection) is not taken for it; the whole image decides then.
        if let Some(m) = &d.marker
            && (m.radius_px - last_radius).abs() <= 0.3 * last_radius + 1.0
        {
            return Ok(d);
        }
    }
    det.detect(img)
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
            } => (
                FrameResult::lost(index, capture_time_ns, LostReason::CaptureMissed { camera }),
                None,
            ),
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
            LostReason::Residual { residual_px: 3.0 },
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
    fn the_next_frame_is_searched_near_the_last_marker_and_a_jump_falls_back_to_the_whole_image() {
        let mut t = Tracker::new(&TrackConfig::default(), &calibration(), None).unwrap();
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
        // A jump far outside the window: found in the whole image in the same frame, not lost.
        let r2 = t.process(&at(2, 1500.0, 200.0), false).unwrap();
        assert!(r2.position_m.is_some(), "{:?}", r2.lost);
        assert!(r2.left.as_ref().unwrap().window.is_none());
        // With the window off every frame searches the whole image.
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
        assert!(r.left.unwrap().window.is_none());
    }

    #[test]
    fn lost_results_have_no_position_and_nan_quality() {
        let r = FrameResult::lost(3, 100, LostReason::CaptureMissed { camera: "right" });
        assert!(r.position_m.is_none() && r.lost.is_some());
        assert!(r.quality_m().is_nan());
    }
}
