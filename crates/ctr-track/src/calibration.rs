//! Stereo calibration from views of a circle grid (the paper's pattern) or a checkerboard, and the calibration
//! file.
//!
//! Pattern points are found with OpenCV's `findCirclesGrid` (a `SimpleBlobDetector` sized for 1080p images; for
//! the asymmetric grid also the clustering grid finder when the default one fails under strong perspective) or
//! `findChessboardCorners` + `cornerSubPix`. Each camera is calibrated with `calibrateCamera`, then the pair with
//! `stereoCalibrate` (intrinsics refined from the single-camera guesses). The result is a [`StereoCalibration`]: both
//! [`CameraModel`]s, the extrinsics `right_from_left` (metres), RMS reprojection errors and per-view errors, saved
//! and loaded as TOML.
//!
//! The tracker's camera frame is the **left camera's** frame (OpenCV axes: x right, y down, z forward).
//!
//! # A wrong pattern is found out early
//! The time spent on an image without the configured pattern is bounded: the checkerboard finder runs with
//! `CALIB_CB_FAST_CHECK` (a quick test for corners that ends the search in images without a board) on the image
//! reduced to at most 960 pixels across first, and at full size only where it found the board (the full-size
//! search takes minutes on a circle grid or a board of another size, the reduced one milliseconds to about 2 s);
//! the circle-grid finder only runs when the blob detector found at least as many blobs as the grid has circles (the
//! blobs are detected once per image and handed to both grid finders). A [`ViewCollector`] gives up with an error
//! naming the configured pattern when none of the first [`DEFAULT_GIVE_UP_AFTER`] image pairs shows it in either
//! image (a wrong kind, columns or rows), instead of searching a whole recording.

use crate::config::{CalibrationConfig, PatternKind, RigConfig};
use crate::error::{CvContext, TrackError};
use crate::geometry::{CameraModel, Rigid, mat_to_vec_f64};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::features2d;
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The calibration file's format version.
pub const CALIBRATION_FORMAT_VERSION: u32 = 1;

/// A calibrated stereo pair (what `ctr-track calibrate` writes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoCalibration {
    /// Always [`CALIBRATION_FORMAT_VERSION`].
    pub format_version: u32,
    /// Image width the calibration is valid for, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// Stereo RMS reprojection error over all views and both cameras (`stereoCalibrate`), pixels.
    pub rms_reprojection_px: f64,
    /// Single-camera RMS reprojection error of the left camera (`calibrateCamera`), pixels.
    pub left_rms_px: f64,
    /// Single-camera RMS reprojection error of the right camera, pixels.
    pub right_rms_px: f64,
    /// Number of stereo views used.
    pub views: u32,
    /// Human-readable description of the pattern.
    pub pattern: String,
    /// Per-view RMS reprojection error `[left, right]`, pixels.
    pub per_view_rms_px: Vec<[f64; 2]>,
    /// Left camera intrinsics and distortion.
    pub left: CameraModel,
    /// Right camera intrinsics and distortion.
    pub right: CameraModel,
    /// Pose of the right camera relative to the left: `p_right = R p_left + t` (metres).
    pub right_from_left: Rigid,
}

impl StereoCalibration {
    /// Checks the file's consistency; `file` names it in errors.
    pub fn validate(&self, file: &str) -> Result<(), TrackError> {
        let bad = |field: &str, value: String, constraint: &'static str| TrackError::InvalidFile {
            file: file.to_owned(),
            field: field.to_owned(),
            value,
            constraint,
        };
        if self.format_version != CALIBRATION_FORMAT_VERSION {
            return Err(bad(
                "format_version",
                self.format_version.to_string(),
                "1 (the only version this build reads)",
            ));
        }
        for (name, v) in [
            ("image_width_px", self.image_width_px),
            ("image_height_px", self.image_height_px),
        ] {
            if !(16..=16384).contains(&v) {
                return Err(bad(name, v.to_string(), "16..=16384"));
            }
        }
        for (name, v) in [
            ("rms_reprojection_px", self.rms_reprojection_px),
            ("left_rms_px", self.left_rms_px),
            ("right_rms_px", self.right_rms_px),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(name, v.to_string(), "finite and >= 0"));
            }
        }
        let wrap = |e: TrackError| match e {
            TrackError::InvalidConfig {
                field,
                value,
                constraint,
            } => bad(&field, value, constraint),
            other => other,
        };
        self.left
            .validate("left", self.image_width_px, self.image_height_px)
            .map_err(wrap)?;
        self.right
            .validate("right", self.image_width_px, self.image_height_px)
            .map_err(wrap)?;
        self.right_from_left
            .validate("right_from_left")
            .map_err(wrap)?;
        let baseline = self.right_from_left.t().norm();
        if baseline.is_nan() || baseline <= 1e-4 {
            return Err(bad(
                "right_from_left.translation_m",
                format!("{:?}", self.right_from_left.translation_m),
                "a baseline longer than 0.1 mm",
            ));
        }
        Ok(())
    }

    /// Writes the calibration as TOML (with a header comment).
    pub fn save(&self, path: &Path) -> Result<(), TrackError> {
        let body = toml::to_string(self).map_err(|e| TrackError::Parse {
            file: path.display().to_string(),
            message: format!("cannot serialise the calibration: {e}"),
        })?;
        let text = format!(
            "# ctr-track stereo calibration. Camera frame = left camera (x right, y down, z forward), metres.\n\
             # right_from_left: p_right = rotation * p_left + translation_m.\n{body}"
        );
        std::fs::write(path, text).map_err(|source| TrackError::Io {
            action: "writing",
            path: path.to_owned(),
            source,
        })
    }

    /// Parses and validates TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, TrackError> {
        let c: StereoCalibration = toml::from_str(text).map_err(|e| TrackError::Parse {
            file: file.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        c.validate(file)?;
        Ok(c)
    }

    /// Reads and validates a calibration file.
    pub fn load(path: &Path) -> Result<Self, TrackError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
            action: "reading",
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Baseline length in metres.
    pub fn baseline_m(&self) -> f64 {
        self.right_from_left.t().norm()
    }

    /// Checks that this calibration belongs to the configured rig before tracking with it: its baseline against
    /// `rig.expected_baseline_m` (within the relative `rig.baseline_tolerance`; not checked when unset) and, when
    /// `camera_size_px` is given (cameras, which deliver the configured `capture.width_px` x `capture.height_px`),
    /// its image size against that size. `file` names the calibration in errors.
    ///
    /// The stereo RMS cannot see a calibration of another rig (it fits its own views well), but its baseline and
    /// image size can. Errors: [`TrackError::Calibration`] naming the file, both values and the config field.
    /// Does not allocate unless it fails.
    pub fn check_rig(
        &self,
        rig: &RigConfig,
        camera_size_px: Option<(u32, u32)>,
        file: &str,
    ) -> Result<(), TrackError> {
        if let Some(expected) = rig.expected_baseline_m {
            let b = self.baseline_m();
            let rel = (b - expected).abs() / expected;
            if rel.is_nan() || rel > rig.baseline_tolerance {
                return Err(TrackError::Calibration {
                    detail: format!(
                        "{file}: the calibrated baseline |right_from_left.translation_m| is {:.2} mm but \
                         rig.expected_baseline_m is {:.2} mm ({:.1} % off, rig.baseline_tolerance allows {:.1} %); \
                         this calibration is from another rig or camera placement (or the pattern spacing is \
                         wrong): recalibrate, or correct rig.expected_baseline_m",
                        b * 1e3,
                        expected * 1e3,
                        rel * 100.0,
                        rig.baseline_tolerance * 100.0
                    ),
                });
            }
        }
        if let Some((w, h)) = camera_size_px
            && (w, h) != (self.image_width_px, self.image_height_px)
        {
            return Err(TrackError::Calibration {
                detail: format!(
                    "{file}: the calibration is for {}x{} images but capture.width_px x capture.height_px is \
                     {w}x{h}; calibrate at the size the cameras deliver, or set capture.width_px and \
                     capture.height_px to {} and {}",
                    self.image_width_px,
                    self.image_height_px,
                    self.image_width_px,
                    self.image_height_px
                ),
            });
        }
        Ok(())
    }
}

/// The pattern's model points (metres, pattern plane z = 0) in the order OpenCV's detectors return them.
pub fn pattern_points(cfg: &CalibrationConfig) -> Vec<[f64; 3]> {
    let s = cfg.spacing_m;
    let mut pts = Vec::with_capacity((cfg.columns * cfg.rows) as usize);
    for i in 0..cfg.rows {
        for j in 0..cfg.columns {
            let (x, y) = match cfg.pattern {
                PatternKind::AsymmetricCircles => (f64::from(2 * j + i % 2) * s, f64::from(i) * s),
                PatternKind::SymmetricCircles | PatternKind::Checkerboard => {
                    (f64::from(j) * s, f64::from(i) * s)
                }
            };
            pts.push([x, y, 0.0]);
        }
    }
    pts
}

/// A one-line description of the pattern, e.g. `asymmetric circle grid 4 x 11, spacing 8.0 mm`.
pub fn describe_pattern(cfg: &CalibrationConfig) -> String {
    let kind = match cfg.pattern {
        PatternKind::AsymmetricCircles => "asymmetric circle grid",
        PatternKind::SymmetricCircles => "symmetric circle grid",
        PatternKind::Checkerboard => "checkerboard (inner corners)",
    };
    format!(
        "{kind} {} x {}, spacing {:.1} mm",
        cfg.columns,
        cfg.rows,
        cfg.spacing_m * 1e3
    )
}

/// Finds the pattern in an image (8-bit, 1 or 3 channels). Returns the image points in model order, or `None` when
/// the full pattern is not visible. The time spent on an image without the pattern is bounded (see the module
/// docs). Errors: OpenCV failures. Allocates.
pub fn find_pattern(
    img: &Mat,
    cfg: &CalibrationConfig,
) -> Result<Option<Vec<[f32; 2]>>, TrackError> {
    Ok(search_pattern(img, cfg)?.points)
}

/// What one search for the pattern in an image saw.
struct Search {
    /// The pattern's image points in model order, when found.
    points: Option<Vec<[f32; 2]>>,
    /// Circle grids: how many blobs the blob detector found.
    blobs: Option<usize>,
}

fn search_pattern(img: &Mat, cfg: &CalibrationConfig) -> Result<Search, TrackError> {
    if img.empty() || img.depth() != core::CV_8U || !(img.channels() == 1 || img.channels() == 3) {
        return Err(TrackError::InvalidImage {
            found: crate::detect::describe_mat(img),
            expected: "a non-empty 8-bit grey or BGR image",
        });
    }
    let gray = if img.channels() == 3 {
        let mut g = Mat::default();
        imgproc::cvt_color_def(img, &mut g, imgproc::COLOR_BGR2GRAY).cv("converting to grey")?;
        g
    } else {
        img.clone()
    };
    let n = (cfg.columns * cfg.rows) as usize;
    let size = Size::new(cfg.columns as i32, cfg.rows as i32);
    let mut pts: Vector<Point2f> = Vector::new();
    let mut blobs = None;
    let found = match cfg.pattern {
        PatternKind::AsymmetricCircles | PatternKind::SymmetricCircles => {
            let flags = if cfg.pattern == PatternKind::AsymmetricCircles {
                calib3d::CALIB_CB_ASYMMETRIC_GRID
            } else {
                calib3d::CALIB_CB_SYMMETRIC_GRID
            };
            let mut params =
                features2d::SimpleBlobDetector_Params::default().cv("blob detector parameters")?;
            // 1080p images of a grid that fills part of the view: allow blobs from 4 to ~400 px across.
            params.min_area = 12.0;
            params.max_area = 120_000.0;
            let mut detector =
                features2d::SimpleBlobDetector::create(params).cv("creating the blob detector")?;
            // The blobs once, for the count check and both grid finders (which take candidate points instead of
            // an image when no detector is given).
            let mut keypoints: Vector<core::KeyPoint> = Vector::new();
            detector
                .detect_def(&gray, &mut keypoints)
                .cv("detecting the circles")?;
            blobs = Some(keypoints.len());
            let candidates: Vector<Point2f> = keypoints.iter().map(|k| k.pt()).collect();
            // Fewer blobs than circles: the grid cannot be there, and the grid finders would search long for it.
            // The default grid finder first. For the asymmetric grid, whose point order is unambiguous, the
            // clustering finder next: it copes better with strong perspective. (A symmetric grid looks the same
            // turned by 180 degrees, and the two finders may order it differently.)
            candidates.len() >= n
                && (calib3d::find_circles_grid(&candidates, size, &mut pts, flags, None)
                    .cv("finding the circle grid")?
                    || (cfg.pattern == PatternKind::AsymmetricCircles
                        && calib3d::find_circles_grid(
                            &candidates,
                            size,
                            &mut pts,
                            flags | calib3d::CALIB_CB_CLUSTERING,
                            None,
                        )
                        .cv("finding the circle grid")?))
        }
        PatternKind::Checkerboard => {
            let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH
                | calib3d::CALIB_CB_NORMALIZE_IMAGE
                | calib3d::CALIB_CB_FAST_CHECK;
            // Whether the board is there at all, on an image of at most CHECK_MAX_SIDE_PX: the full-size search
            // takes minutes on an image without this board (a circle grid, or a board of another size), the
            // reduced one milliseconds to about 2 s. FAST_CHECK ends the search early when no corners are seen.
            let side = gray.cols().max(gray.rows());
            let scale = if side > CHECK_MAX_SIDE_PX {
                f64::from(CHECK_MAX_SIDE_PX) / f64::from(side)
            } else {
                1.0
            };
            let found = if scale < 1.0 {
                let mut small = Mat::default();
                imgproc::resize(
                    &gray,
                    &mut small,
                    Size::new(0, 0),
                    scale,
                    scale,
                    imgproc::INTER_AREA,
                )
                .cv("reducing the image")?;
                let mut coarse: Vector<Point2f> = Vector::new();
                calib3d::find_chessboard_corners(&small, size, &mut coarse, flags)
                    .cv("finding the checkerboard")?
                    && {
                        // The full-size corners; should that search fail, the reduced ones scaled up (pixel
                        // centres: full = (reduced + 0.5) / scale - 0.5), refined below.
                        if !calib3d::find_chessboard_corners(&gray, size, &mut pts, flags)
                            .cv("finding the checkerboard")?
                        {
                            let s = scale as f32;
                            pts = coarse
                                .iter()
                                .map(|p| Point2f::new((p.x + 0.5) / s - 0.5, (p.y + 0.5) / s - 0.5))
                                .collect();
                        }
                        true
                    }
            } else {
                calib3d::find_chessboard_corners(&gray, size, &mut pts, flags)
                    .cv("finding the checkerboard")?
            };
            if found {
                let criteria =
                    TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-3)
                        .cv("termination criteria")?;
                imgproc::corner_sub_pix(
                    &gray,
                    &mut pts,
                    Size::new(5, 5),
                    Size::new(-1, -1),
                    criteria,
                )
                .cv("refining checkerboard corners")?;
            }
            found
        }
    };
    let points = (found && pts.len() == n).then(|| pts.iter().map(|p| [p.x, p.y]).collect());
    Ok(Search { points, blobs })
}

/// Longest side, pixels, of the reduced image on which [`find_pattern`] first checks that a checkerboard is there.
const CHECK_MAX_SIDE_PX: i32 = 960;

/// Pattern points of one stereo view (found in both images, model order).
#[derive(Debug, Clone, PartialEq)]
pub struct StereoView {
    /// Image points in the left image, pixels.
    pub left: Vec<[f32; 2]>,
    /// Image points in the right image, pixels.
    pub right: Vec<[f32; 2]>,
}

/// Where [`ViewCollector::offer`] found the full pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewOutcome {
    /// In both images: the view is used.
    Both,
    /// Only in the left image.
    LeftOnly,
    /// Only in the right image.
    RightOnly,
    /// In neither image.
    Neither,
}

impl ViewOutcome {
    /// A short description for progress output.
    pub fn describe(self) -> &'static str {
        match self {
            ViewOutcome::Both => "pattern in both images (used)",
            ViewOutcome::LeftOnly => "pattern in the left image only (skipped)",
            ViewOutcome::RightOnly => "pattern in the right image only (skipped)",
            ViewOutcome::Neither => "no pattern (skipped)",
        }
    }
}

/// How many image pairs without the pattern in either image a [`ViewCollector`] accepts at the start before it
/// concludes that the pattern is misconfigured (see [`ViewCollector::with_give_up_after`]).
pub const DEFAULT_GIVE_UP_AFTER: u32 = 5;

/// Collects stereo views from image pairs and counts what was found where.
#[derive(Debug, Clone)]
pub struct ViewCollector {
    cfg: CalibrationConfig,
    size: Option<(u32, u32)>,
    views: Vec<StereoView>,
    give_up_after: u32,
    first_index: Option<u64>,
    most_blobs: Option<usize>,
    /// Pairs offered.
    pub offered: u32,
    /// Pairs where only the left image showed the full pattern.
    pub left_only: u32,
    /// Pairs where only the right image showed it.
    pub right_only: u32,
}

impl ViewCollector {
    /// A collector for the configured pattern. Errors: an invalid calibration config.
    pub fn new(cfg: CalibrationConfig) -> Result<Self, TrackError> {
        cfg.validate()?;
        Ok(ViewCollector {
            cfg,
            size: None,
            views: Vec::new(),
            give_up_after: DEFAULT_GIVE_UP_AFTER,
            first_index: None,
            most_blobs: None,
            offered: 0,
            left_only: 0,
            right_only: 0,
        })
    }

    /// Sets after how many image pairs [`ViewCollector::offer`] gives up when none of them showed the pattern in
    /// either image; 0 = never (e.g. live cameras, where the pattern is brought into view by hand). Default
    /// [`DEFAULT_GIVE_UP_AFTER`].
    pub fn with_give_up_after(mut self, pairs: u32) -> Self {
        self.give_up_after = pairs;
        self
    }

    /// Offers one image pair; the view is kept when the pattern was found in both images. Errors: images of
    /// different sizes (named by `index`), OpenCV failures, and [`TrackError::Calibration`] when this is the
    /// `give_up_after`-th pair (or a later one) and no pair so far showed the pattern in either image: the message
    /// names the configured pattern, the pairs tried and what to check.
    pub fn offer(
        &mut self,
        index: u64,
        left: &Mat,
        right: &Mat,
    ) -> Result<ViewOutcome, TrackError> {
        self.offered += 1;
        let (lw, lh) = (left.cols() as u32, left.rows() as u32);
        let (rw, rh) = (right.cols() as u32, right.rows() as u32);
        let want = *self.size.get_or_insert((lw, lh));
        for (camera, got) in [("left", (lw, lh)), ("right", (rw, rh))] {
            if got != want {
                return Err(TrackError::BadFrame {
                    camera,
                    frame: index,
                    detail: format!(
                        "image is {}x{} but the first calibration image was {}x{}; all views must have one size",
                        got.0, got.1, want.0, want.1
                    ),
                });
            }
        }
        let first = *self.first_index.get_or_insert(index);
        let l = search_pattern(left, &self.cfg).map_err(|e| frame_err("left", index, e))?;
        let r = search_pattern(right, &self.cfg).map_err(|e| frame_err("right", index, e))?;
        for b in [l.blobs, r.blobs].into_iter().flatten() {
            self.most_blobs = Some(self.most_blobs.map_or(b, |m| m.max(b)));
        }
        let outcome = match (l.points, r.points) {
            (Some(left), Some(right)) => {
                self.views.push(StereoView { left, right });
                ViewOutcome::Both
            }
            (Some(_), None) => {
                self.left_only += 1;
                ViewOutcome::LeftOnly
            }
            (None, Some(_)) => {
                self.right_only += 1;
                ViewOutcome::RightOnly
            }
            (None, None) => ViewOutcome::Neither,
        };
        let never_seen = self.views.is_empty() && self.left_only == 0 && self.right_only == 0;
        if self.give_up_after > 0 && self.offered >= self.give_up_after && never_seen {
            return Err(self.not_found_error(first, index));
        }
        Ok(outcome)
    }

    fn not_found_error(&self, first: u64, last: u64) -> TrackError {
        let n = self.cfg.columns * self.cfg.rows;
        let hint = match self.cfg.pattern {
            PatternKind::Checkerboard => {
                "a checkerboard counts its inner corners, one less than its squares per row and per column"
                    .to_owned()
            }
            PatternKind::AsymmetricCircles | PatternKind::SymmetricCircles => {
                let seen = self.most_blobs.map_or(String::new(), |b| {
                    format!(
                        "; the blob detector found at most {b} circle candidates in one image, the grid has {n}{}",
                        if b < n as usize {
                            " (a checkerboard, or fewer circles than configured?)"
                        } else {
                            ""
                        }
                    )
                });
                format!(
                    "columns counts the circles of one row{}, rows the rows{seen}",
                    if self.cfg.pattern == PatternKind::AsymmetricCircles {
                        " (every other row shifted by half a spacing)"
                    } else {
                        ""
                    }
                )
            }
        };
        TrackError::Calibration {
            detail: format!(
                "the configured pattern ({}, {} points) was not found in either image of the first {} image pairs \
                 (frames {first}..={last}), so the calibration stops here; check calibration.pattern \
                 (asymmetric_circles, symmetric_circles or checkerboard), calibration.columns = {} and \
                 calibration.rows = {} against the printed pattern ({hint}), and that the whole pattern is in \
                 view of both cameras",
                describe_pattern(&self.cfg),
                n,
                self.offered,
                self.cfg.columns,
                self.cfg.rows
            ),
        }
    }

    /// The views found in both images so far.
    pub fn views(&self) -> &[StereoView] {
        &self.views
    }

    /// Calibrates from the collected views (see [`calibrate_stereo`]).
    pub fn calibrate(&self) -> Result<StereoCalibration, TrackError> {
        let (w, h) = self.size.ok_or_else(|| TrackError::Calibration {
            detail: "no image pairs were offered".to_owned(),
        })?;
        calibrate_stereo(&self.views, w, h, &self.cfg).map_err(|e| match e {
            TrackError::Calibration { detail } => TrackError::Calibration {
                detail: format!(
                    "{detail} ({} pairs offered, pattern in both images in {}, left only {}, right only {})",
                    self.offered,
                    self.views.len(),
                    self.left_only,
                    self.right_only
                ),
            },
            other => other,
        })
    }
}

fn frame_err(camera: &'static str, frame: u64, e: TrackError) -> TrackError {
    match e {
        TrackError::InvalidImage { found, expected } => TrackError::BadFrame {
            camera,
            frame,
            detail: format!("image is {found}; expected {expected}"),
        },
        other => other,
    }
}

/// Calibrates both cameras (`calibrateCamera`) and the pair (`stereoCalibrate`, intrinsics refined) from views of
/// the configured pattern in `width` x `height` images. Errors: fewer than `cfg.min_views` views, a stereo RMS
/// above `cfg.max_rms_px`, degenerate results, OpenCV failures. Allocates.
pub fn calibrate_stereo(
    views: &[StereoView],
    width: u32,
    height: u32,
    cfg: &CalibrationConfig,
) -> Result<StereoCalibration, TrackError> {
    cfg.validate()?;
    if views.len() < cfg.min_views as usize {
        return Err(TrackError::Calibration {
            detail: format!(
                "{} stereo views with the pattern in both images; calibration.min_views is {}",
                views.len(),
                cfg.min_views
            ),
        });
    }
    let model = pattern_points(cfg);
    let n = model.len();
    let mut obj: Vector<Vector<Point3f>> = Vector::new();
    let mut img_l: Vector<Vector<Point2f>> = Vector::new();
    let mut img_r: Vector<Vector<Point2f>> = Vector::new();
    let model_cv: Vector<Point3f> = model
        .iter()
        .map(|p| Point3f::new(p[0] as f32, p[1] as f32, p[2] as f32))
        .collect();
    for (i, v) in views.iter().enumerate() {
        if v.left.len() != n || v.right.len() != n {
            return Err(TrackError::Calibration {
                detail: format!(
                    "view {i} has {} left and {} right points; the pattern has {n}",
                    v.left.len(),
                    v.right.len()
                ),
            });
        }
        obj.push(model_cv.clone());
        img_l.push(v.left.iter().map(|p| Point2f::new(p[0], p[1])).collect());
        img_r.push(v.right.iter().map(|p| Point2f::new(p[0], p[1])).collect());
    }
    let size = Size::new(width as i32, height as i32);
    let k3 = if cfg.fix_k3 { calib3d::CALIB_FIX_K3 } else { 0 };
    let criteria = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 200, 1e-9)
        .cv("termination criteria")?;
    let mono =
        |pts: &Vector<Vector<Point2f>>, which: &str| -> Result<(Mat, Mat, f64), TrackError> {
            let mut k = Mat::default();
            let mut d = Mat::default();
            let mut rv: Vector<Mat> = Vector::new();
            let mut tv: Vector<Mat> = Vector::new();
            let rms = calib3d::calibrate_camera(
                &obj, pts, size, &mut k, &mut d, &mut rv, &mut tv, k3, criteria,
            )
            .cv(&format!("calibrating the {which} camera"))?;
            Ok((k, d, rms))
        };
    let (mut k1, mut d1, rms_l) = mono(&img_l, "left")?;
    let (mut k2, mut d2, rms_r) = mono(&img_r, "right")?;
    let mut r = Mat::default();
    let mut t = Mat::default();
    let mut e = Mat::default();
    let mut f = Mat::default();
    let mut per_view = Mat::default();
    let rms = calib3d::stereo_calibrate_extended(
        &obj,
        &img_l,
        &img_r,
        &mut k1,
        &mut d1,
        &mut k2,
        &mut d2,
        size,
        &mut r,
        &mut t,
        &mut e,
        &mut f,
        &mut per_view,
        calib3d::CALIB_USE_INTRINSIC_GUESS | k3,
        criteria,
    )
    .cv("stereo calibration")?;
    if !rms.is_finite() || rms > cfg.max_rms_px {
        return Err(TrackError::Calibration {
            detail: format!(
                "stereo RMS reprojection error {rms:.3} px exceeds calibration.max_rms_px {}; check the pattern \
                 kind, columns, rows and spacing, and discard blurred views",
                cfg.max_rms_px
            ),
        });
    }
    let pv = mat_to_vec_f64(&per_view, "per-view errors")?;
    let per_view_rms_px = pv.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    let cal = StereoCalibration {
        format_version: CALIBRATION_FORMAT_VERSION,
        image_width_px: width,
        image_height_px: height,
        rms_reprojection_px: rms,
        left_rms_px: rms_l,
        right_rms_px: rms_r,
        views: views.len() as u32,
        pattern: describe_pattern(cfg),
        per_view_rms_px,
        left: CameraModel::from_cv(&k1, &d1)?,
        right: CameraModel::from_cv(&k2, &d2)?,
        right_from_left: Rigid::from_cv(&r, &t)?,
    };
    cal.validate("<calibration result>")
        .map_err(|e| TrackError::Calibration {
            detail: format!("the result is degenerate: {e}"),
        })?;
    Ok(cal)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> StereoCalibration {
        StereoCalibration {
            format_version: 1,
            image_width_px: 1920,
            image_height_px: 1080,
            rms_reprojection_px: 0.1,
            left_rms_px: 0.09,
            right_rms_px: 0.11,
            views: 10,
            pattern: "test".into(),
            per_view_rms_px: vec![[0.1, 0.1]; 10],
            left: CameraModel::new(1400.0, 1400.0, 960.0, 540.0, [0.05, -0.1, 0.0, 0.0, 0.0]),
            right: CameraModel::new(1390.0, 1392.0, 950.0, 530.0, [0.04, -0.1, 0.0, 0.0, 0.0]),
            right_from_left: Rigid {
                rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                translation_m: [-0.08, 0.0, 0.0],
            },
        }
    }

    #[test]
    fn file_round_trip() {
        let dir = std::env::temp_dir().join(format!("ctr-track-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("cal.toml");
        sample().save(&p).unwrap();
        let back = StereoCalibration::load(&p).unwrap();
        assert_eq!(back, sample());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn invalid_files_name_file_and_field() {
        let text = toml::to_string(&sample()).unwrap();
        let bad = text.replace("format_version = 1", "format_version = 2");
        let e = StereoCalibration::from_toml_str(&bad, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.toml") && e.contains("format_version"), "{e}");
        let mut s = sample();
        s.right_from_left.translation_m = [0.0; 3];
        let e = StereoCalibration::from_toml_str(&toml::to_string(&s).unwrap(), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("right_from_left.translation_m") && e.contains("baseline"),
            "{e}"
        );
        let mut s = sample();
        s.left.camera_matrix[0][0] = 0.0;
        let e = StereoCalibration::from_toml_str(&toml::to_string(&s).unwrap(), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.toml: left.camera_matrix") && e.contains("fx > 0"),
            "{e}"
        );
        let e = StereoCalibration::from_toml_str("format_version = 1\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.toml") && e.contains("missing field"), "{e}");
    }

    #[test]
    fn asymmetric_grid_points_follow_opencv_layout() {
        let cfg = CalibrationConfig::default();
        let p = pattern_points(&cfg);
        assert_eq!(p.len(), 44);
        assert_eq!(p[0], [0.0, 0.0, 0.0]);
        assert_eq!(p[1], [2.0 * 0.008, 0.0, 0.0]);
        assert_eq!(p[4], [0.008, 0.008, 0.0]); // second row shifted by one unit
    }

    #[test]
    fn too_few_views_is_a_clear_error() {
        let cfg = CalibrationConfig::default();
        let e = calibrate_stereo(&[], 1920, 1080, &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("0 stereo views") && e.contains("min_views is 8"),
            "{e}"
        );
    }

    #[test]
    fn blank_image_has_no_pattern_and_grey_float_is_rejected() {
        let cfg = CalibrationConfig::default();
        let blank =
            Mat::new_rows_cols_with_default(240, 320, core::CV_8UC1, core::Scalar::all(200.0))
                .unwrap();
        assert_eq!(find_pattern(&blank, &cfg).unwrap(), None);
        let f = Mat::new_rows_cols_with_default(24, 32, core::CV_32FC1, core::Scalar::all(0.0))
            .unwrap();
        assert!(
            find_pattern(&f, &cfg)
                .unwrap_err()
                .to_string()
                .contains("32x24 CV_32FC1")
        );
    }

    #[test]
    fn check_rig_refuses_another_rigs_baseline_and_image_size() {
        let mut cal = sample(); // 80 mm baseline, 1920x1080
        let rig = RigConfig {
            expected_baseline_m: Some(0.08),
            ..RigConfig::default()
        };
        cal.check_rig(&rig, Some((1920, 1080)), "c.toml").unwrap();
        cal.check_rig(&RigConfig::default(), None, "c.toml")
            .unwrap();
        cal.right_from_left.translation_m = [-0.082, 0.0, 0.0]; // 2.5 % off: within the default 5 %
        cal.check_rig(&rig, None, "c.toml").unwrap();
        cal.right_from_left.translation_m = [-0.12, 0.0, 0.0];
        let e = cal.check_rig(&rig, None, "c.toml").unwrap_err().to_string();
        assert!(
            e.contains("c.toml")
                && e.contains("120.00 mm")
                && e.contains("rig.expected_baseline_m is 80.00 mm")
                && e.contains("50.0 % off"),
            "{e}"
        );
        // Without an expected baseline nothing is checked.
        cal.check_rig(&RigConfig::default(), None, "c.toml")
            .unwrap();
        let e = sample()
            .check_rig(&RigConfig::default(), Some((1280, 720)), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c.toml") && e.contains("1920x1080") && e.contains("1280x720"),
            "{e}"
        );
    }

    #[test]
    fn rig_config_ranges_are_checked() {
        use crate::config::TrackConfig;
        for (text, field) in [
            (
                "[rig]\nexpected_baseline_m = 80.0",
                "rig.expected_baseline_m",
            ),
            ("[rig]\nbaseline_tolerance = 0.0", "rig.baseline_tolerance"),
            (
                "[rig]\nregistration_max_rms_m = -1.0",
                "rig.registration_max_rms_m",
            ),
            (
                "[rig]\nregistration_outlier_k = 1.0",
                "rig.registration_outlier_k",
            ),
            (
                "[rig]\nregistration_outlier_m = 0.0",
                "rig.registration_outlier_m",
            ),
            (
                "[rig]\nregistration_max_reject_fraction = 0.9",
                "rig.registration_max_reject_fraction",
            ),
        ] {
            let e = TrackConfig::from_toml_str(text, "t.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{text:?} gave {e}");
        }
        let cfg =
            TrackConfig::from_toml_str("[rig]\nexpected_baseline_m = 0.08\n", "t.toml").unwrap();
        assert_eq!(cfg.rig.expected_baseline_m, Some(0.08));
        assert_eq!(
            TrackConfig::from_toml_str(&toml::to_string(&cfg).unwrap(), "t").unwrap(),
            cfg
        );
    }
}
