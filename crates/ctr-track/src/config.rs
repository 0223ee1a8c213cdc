//! The tracker's TOML configuration: capture, detection, triangulation, output, calibration pattern, preview.
//!
//! Every section and field is optional (defaults on each field; `track.example.toml` in the crate is the
//! commented default file); unknown fields are errors. Parse with
//! [`TrackConfig::from_toml_str`] or [`TrackConfig::load`], which also run [`TrackConfig::validate`].

use crate::error::TrackError;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::Path;

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackConfig {
    /// Cameras and files.
    pub capture: CaptureConfig,
    /// Colour-marker detection.
    pub detection: DetectionConfig,
    /// Triangulation and its plausibility gate.
    pub triangulation: TriangulationConfig,
    /// Stereo matching of candidates and the motion track (marker size, gates, re-acquisition).
    pub tracking: TrackingConfig,
    /// UDP output.
    pub output: OutputConfig,
    /// The calibration pattern and calibration options.
    pub calibration: CalibrationConfig,
    /// Annotated preview frames.
    pub preview: PreviewConfig,
    /// What the rig is known to be: the baseline `run` expects, the registration fit `register` accepts.
    pub rig: RigConfig,
}

impl TrackConfig {
    /// Parses and validates TOML text; `file` names the source in errors (the parser adds line, column and
    /// field).
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, TrackError> {
        let cfg: TrackConfig = toml::from_str(text).map_err(|e| TrackError::Parse {
            file: file.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, TrackError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
            action: "reading",
            path: path.to_owned(),
            source,
        })?;
        let mut cfg = Self::from_toml_str(&text, &path.display().to_string())?;
        if let Some(k) = &cfg.output.key_file
            && k.is_relative()
            && let Some(dir) = path.parent()
        {
            cfg.output.key_file = Some(dir.join(k));
        }
        Ok(cfg)
    }

    /// The default configuration as commented TOML (what `ctr-track print-config` prints).
    pub fn default_toml() -> String {
        let body = toml::to_string_pretty(&TrackConfig::default()).unwrap_or_default();
        format!(
            "# ctr-track configuration (all fields optional; these are the defaults).\n\
             # Units are in the field names; HSV uses OpenCV's 8-bit ranges: H 0..=179, S and V 0..=255.\n\n{body}"
        )
    }

    /// Checks every field; the error names the field and the allowed range.
    pub fn validate(&self) -> Result<(), TrackError> {
        self.capture.validate()?;
        self.detection.validate()?;
        self.triangulation.validate()?;
        self.tracking.validate()?;
        if self.tracking.max_centroid_sigma_px <= self.triangulation.centroid_sigma_px {
            return Err(TrackError::config(
                "tracking.max_centroid_sigma_px",
                self.tracking.max_centroid_sigma_px,
                "> triangulation.centroid_sigma_px (a limit at or below a clean marker's centroid sigma loses \
                 every frame)",
            ));
        }
        self.output.validate()?;
        self.calibration.validate()?;
        self.preview.validate()?;
        self.rig.validate()
    }
}

fn positive(field: &str, v: f64) -> Result<(), TrackError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(TrackError::config(field, v, "finite and > 0"))
    }
}

/// Capture settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureConfig {
    /// Requested camera width in pixels; file frames must have the calibration's size. Default 1920.
    pub width_px: u32,
    /// Requested camera height in pixels. Default 1080.
    pub height_px: u32,
    /// Camera frame rate in Hz (requested from cameras; the pace of file sources unless `--fast`). Default 30.
    pub fps: f64,
    /// Give up after this many consecutive frames a camera failed to deliver (each one is sent as "lost").
    /// Default 30.
    pub max_missed_frames: u32,
    /// A stereo pair whose two capture times differ by more than this is flagged lost (cameras only), ms.
    /// Default 10.
    pub max_pair_skew_ms: f64,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        CaptureConfig {
            width_px: 1920,
            height_px: 1080,
            fps: 30.0,
            max_missed_frames: 30,
            max_pair_skew_ms: 10.0,
        }
    }
}

impl CaptureConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        for (name, v) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if !(16..=16384).contains(&v) {
                return Err(TrackError::config(
                    format!("capture.{name}"),
                    v,
                    "16..=16384",
                ));
            }
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return Err(TrackError::config(
                "capture.fps",
                self.fps,
                "finite, > 0 and <= 1000 Hz",
            ));
        }
        if self.max_missed_frames == 0 {
            return Err(TrackError::config("capture.max_missed_frames", 0, ">= 1"));
        }
        positive("capture.max_pair_skew_ms", self.max_pair_skew_ms)
    }
}

/// One HSV box in OpenCV's 8-bit HSV space (H 0..=179, S and V 0..=255), bounds inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HsvRange {
    /// Lowest hue, 0..=179.
    pub h_min: u8,
    /// Highest hue, 0..=179 (>= h_min; a red that wraps around 0 needs two ranges).
    pub h_max: u8,
    /// Lowest saturation, 0..=255.
    pub s_min: u8,
    /// Highest saturation, 0..=255.
    pub s_max: u8,
    /// Lowest value, 0..=255.
    pub v_min: u8,
    /// Highest value, 0..=255.
    pub v_max: u8,
}

/// How the centroid of the chosen blob is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentroidMethod {
    /// Image moments of the blob (sub-pixel; best when the marker is fully visible).
    Moments,
    /// Least-squares circle through the outer boundary (robust to partial occlusion).
    CircleFit,
    /// Moments when the blob fills its enclosing circle well (`full_fill_ratio`), else the circle fit.
    Auto,
}

/// Which plausible blob is the marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlobSelection {
    /// The largest plausible blob.
    Largest,
    /// The most circle-like plausible blob (circularity times fill ratio).
    BestCircle,
}

/// Colour-marker detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectionConfig {
    /// HSV boxes whose union is the marker colour. Default: red, `[0, 10]` and `[170, 179]` hue, S 100..=255,
    /// V 60..=255.
    pub hsv_ranges: Vec<HsvRange>,
    /// Radius of the elliptical opening kernel (removes specks), pixels; 0 = no opening. Default 1.
    pub open_radius_px: u32,
    /// Radius of the elliptical closing kernel (fills holes), pixels; 0 = no closing. Default 2.
    pub close_radius_px: u32,
    /// Smallest plausible blob area, pixels^2. Default 20.
    pub min_area_px: f64,
    /// Largest plausible blob area, pixels^2. Default 40000.
    pub max_area_px: f64,
    /// Smallest plausible circularity `4 pi area / perimeter^2` (1 = disc), 0..=1. Default 0.6.
    pub min_circularity: f64,
    /// Smallest plausible fill ratio `area / (pi r^2)` of the minimum enclosing circle, 0..=1. Default 0.45.
    pub min_fill_ratio: f64,
    /// With `centroid = "auto"`, blobs at or above this fill ratio use moments, others the circle fit, 0..=1.
    /// Default 0.85.
    pub full_fill_ratio: f64,
    /// Centroid method. Default `auto`.
    pub centroid: CentroidMethod,
    /// Blob selection. Default `largest`.
    pub selection: BlobSelection,
    /// While a track is held each camera is searched only in a window around the predicted marker, of
    /// half-width at least this and at least the motion gate seen at the marker's depth plus twice its radius
    /// and 16 px (so it grows while frames are lost); 0 = always search the whole image, 0..=4096. Default 96.
    pub search_half_width_px: u32,
}

impl Default for DetectionConfig {
    fn default() -> Self {
        DetectionConfig {
            hsv_ranges: vec![
                HsvRange {
                    h_min: 0,
                    h_max: 10,
                    s_min: 100,
                    s_max: 255,
                    v_min: 60,
                    v_max: 255,
                },
                HsvRange {
                    h_min: 170,
                    h_max: 179,
                    s_min: 100,
                    s_max: 255,
                    v_min: 60,
                    v_max: 255,
                },
            ],
            open_radius_px: 1,
            close_radius_px: 2,
            min_area_px: 20.0,
            max_area_px: 40000.0,
            min_circularity: 0.6,
            min_fill_ratio: 0.45,
            full_fill_ratio: 0.85,
            centroid: CentroidMethod::Auto,
            selection: BlobSelection::Largest,
            search_half_width_px: 96,
        }
    }
}

impl DetectionConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        if self.hsv_ranges.is_empty() {
            return Err(TrackError::config(
                "detection.hsv_ranges",
                "[]",
                "at least one range",
            ));
        }
        for (i, r) in self.hsv_ranges.iter().enumerate() {
            let f = |n: &str| format!("detection.hsv_ranges[{i}].{n}");
            if r.h_max > 179 {
                return Err(TrackError::config(
                    f("h_max"),
                    r.h_max,
                    "0..=179 (OpenCV 8-bit hue)",
                ));
            }
            for (lo_name, lo, hi_name, hi) in [
                ("h_min", r.h_min, "h_max", r.h_max),
                ("s_min", r.s_min, "s_max", r.s_max),
                ("v_min", r.v_min, "v_max", r.v_max),
            ] {
                if lo > hi {
                    return Err(TrackError::config(
                        f(lo_name),
                        format!("{lo} > {hi_name} {hi}"),
                        "<= the matching maximum (split a hue range that wraps around 0 into two ranges)",
                    ));
                }
            }
        }
        if self.search_half_width_px > 4096 {
            return Err(TrackError::config(
                "detection.search_half_width_px",
                self.search_half_width_px,
                "0..=4096",
            ));
        }
        for (name, v) in [
            ("open_radius_px", self.open_radius_px),
            ("close_radius_px", self.close_radius_px),
        ] {
            if v > 50 {
                return Err(TrackError::config(format!("detection.{name}"), v, "0..=50"));
            }
        }
        positive("detection.min_area_px", self.min_area_px)?;
        if !(self.max_area_px.is_finite() && self.max_area_px > self.min_area_px) {
            return Err(TrackError::config(
                "detection.max_area_px",
                self.max_area_px,
                "finite and > detection.min_area_px",
            ));
        }
        for (name, v) in [
            ("min_circularity", self.min_circularity),
            ("min_fill_ratio", self.min_fill_ratio),
            ("full_fill_ratio", self.full_fill_ratio),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(TrackError::config(format!("detection.{name}"), v, "0..=1"));
            }
        }
        Ok(())
    }
}

/// Triangulation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TriangulationConfig {
    /// A pair of centroids whose RMS reprojection residual over the four pixel coordinates exceeds this is not
    /// the marker, pixels. Default 2.
    pub max_reprojection_px: f64,
    /// A pair of centroids farther than this from each other's epipolar line (the mean of the two distances) is
    /// not the marker, pixels: a right centroid 3 px above where the left one's ray is seen fails a 2 px gate.
    /// Default 2.
    pub max_epipolar_px: f64,
    /// Assumed 1-sigma noise of each centroid coordinate, propagated to the position covariance sent in the
    /// datagrams (pixels, 0..=10); 0 = send no covariance. Default 0.1.
    pub centroid_sigma_px: f64,
}

impl Default for TriangulationConfig {
    fn default() -> Self {
        TriangulationConfig {
            max_reprojection_px: 2.0,
            max_epipolar_px: 2.0,
            centroid_sigma_px: 0.1,
        }
    }
}

impl TriangulationConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        positive(
            "triangulation.max_reprojection_px",
            self.max_reprojection_px,
        )?;
        positive("triangulation.max_epipolar_px", self.max_epipolar_px)?;
        if !(0.0..=10.0).contains(&self.centroid_sigma_px) {
            return Err(TrackError::config(
                "triangulation.centroid_sigma_px",
                self.centroid_sigma_px,
                "0..=10 pixels",
            ));
        }
        Ok(())
    }
}

/// Stereo matching and the motion track.
///
/// Every plausible blob of each image is a candidate; every left-right pair is triangulated and kept only when it
/// passes the epipolar and residual gates ([`TriangulationConfig`]), when both images' radii match the radius the
/// marker's known diameter has at the triangulated distance, and, while a track is held, when it lies within the
/// motion gate around the constant-velocity prediction (radius `gate_floor_m + (max_speed_m_s + |v|) dt`, `v` the
/// tracked velocity and `dt` the time since the last valid frame), and when both centroids are seen well enough
/// (`max_centroid_sigma_px`). One surviving position (pairs closer than `min_separation_m` count as one; pairs
/// consistent but too poorly seen still compete) is the marker; none makes the frame lost (`not_detected`,
/// `residual`, `size_mismatch`, `outside_gate`, `uncertain`), several too (`ambiguous`), as do more than
/// [`crate::tracker::MAX_CANDIDATES`] plausible blobs in an image without a track (`cluttered`): an ambiguous
/// frame is never guessed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// The marker's diameter, metres (0..=0.05); 0 = do not check the marker's image size against its distance
    /// (not recommended: the size check is what rejects a same-coloured disc at the wrong depth, and a calibration
    /// of the wrong scale). Default 0.004.
    pub marker_diameter_m: f64,
    /// Allowed relative difference between a candidate's radius and the radius expected at its triangulated
    /// distance, 0..=1 (at least 1.5 px is always allowed). Default 0.25.
    pub size_tolerance: f64,
    /// Fastest tip motion (and change of motion) the gate follows, m/s (0..=10). Default 0.1.
    pub max_speed_m_s: f64,
    /// Radius of the motion gate at zero elapsed time, metres (noise and the constant-velocity model's error;
    /// 0.0001..=0.1); the gate grows with the time since the last valid frame. Default 0.002.
    pub gate_floor_m: f64,
    /// After this many consecutive frames without a valid position the track is dropped and the marker is
    /// re-acquired from whole images (an unambiguous pair only), 1..=100000. Default 15 (0.5 s at 30 Hz).
    pub reacquire_after_frames: u32,
    /// Candidate positions closer than this are the same marker, metres (0..=0.05). Default 0.001.
    pub min_separation_m: f64,
    /// A candidate whose centroid uncertainty ([`crate::detect::MarkerDetection::centroid_sigma_px`] with
    /// `triangulation.centroid_sigma_px`) exceeds this is too poorly seen to report (mostly hidden, or a partial
    /// view whose arc was too short to fit), pixels (0.1..=100). Default 2.
    pub max_centroid_sigma_px: f64,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            marker_diameter_m: 0.004,
            size_tolerance: 0.25,
            max_speed_m_s: 0.1,
            gate_floor_m: 0.002,
            reacquire_after_frames: 15,
            min_separation_m: 0.001,
            max_centroid_sigma_px: 2.0,
        }
    }
}

impl TrackingConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        for (name, v, lo, hi, allowed) in [
            (
                "marker_diameter_m",
                self.marker_diameter_m,
                0.0,
                0.05,
                "0..=0.05 metres",
            ),
            ("size_tolerance", self.size_tolerance, 0.0, 1.0, "0..=1"),
            ("max_speed_m_s", self.max_speed_m_s, 0.0, 10.0, "0..=10 m/s"),
            (
                "gate_floor_m",
                self.gate_floor_m,
                1e-4,
                0.1,
                "0.0001..=0.1 metres",
            ),
            (
                "min_separation_m",
                self.min_separation_m,
                0.0,
                0.05,
                "0..=0.05 metres",
            ),
            (
                "max_centroid_sigma_px",
                self.max_centroid_sigma_px,
                0.1,
                100.0,
                "0.1..=100 pixels",
            ),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(TrackError::config(format!("tracking.{name}"), v, allowed));
            }
        }
        if !(1..=100_000).contains(&self.reacquire_after_frames) {
            return Err(TrackError::config(
                "tracking.reacquire_after_frames",
                self.reacquire_after_frames,
                "1..=100000",
            ));
        }
        Ok(())
    }
}

/// UDP output of CTRP tip datagrams (see `ctr_ctrp`): v1, or authenticated v2 with a key file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Where to send the datagrams (`IP:port`). Default `127.0.0.1:47800` (the receiver's default bind).
    pub target: String,
    /// Marker id written into every datagram. Default 0.
    pub marker_id: u16,
    /// CTRP v2 key file (hex digits, `#` comment lines; see `ctr_ctrp::auth`): every datagram is
    /// authenticated with HMAC-SHA-256. A relative path is taken from the config file's folder. Default none
    /// (unauthenticated v1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key_file: Option<std::path::PathBuf>,
    /// Key id of `key_file` (the receiver's `key_id`). Default 0.
    pub key_id: u32,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            target: "127.0.0.1:47800".to_owned(),
            marker_id: 0,
            key_file: None,
            key_id: 0,
        }
    }
}

impl OutputConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        self.target_addr().map(|_| ())
    }

    /// The CTRP v2 key of `key_file` (read from the file), or `None` to send v1.
    ///
    /// # Errors
    /// The key file cannot be read or is not a valid key.
    pub fn key(&self) -> Result<Option<ctr_ctrp::TipKey>, TrackError> {
        match &self.key_file {
            Some(p) => Ok(Some(ctr_ctrp::TipKey::from_file(self.key_id, p)?)),
            None => Ok(None),
        }
    }

    /// The parsed target address.
    pub fn target_addr(&self) -> Result<SocketAddr, TrackError> {
        self.target.parse().map_err(|_| {
            TrackError::config("output.target", &self.target, "an IP:port socket address")
        })
    }
}

/// Kind of calibration pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatternKind {
    /// OpenCV's asymmetric circle grid (`columns` circles per row, `rows` rows, every other row shifted).
    AsymmetricCircles,
    /// A symmetric grid of circles.
    SymmetricCircles,
    /// A checkerboard; `columns` x `rows` inner corners.
    Checkerboard,
}

/// The calibration pattern and options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Pattern kind. Default `asymmetric_circles` (the paper's circle grid).
    pub pattern: PatternKind,
    /// Circles per row (circle grids) or inner corners per row (checkerboard), 2..=64. Default 4.
    pub columns: u32,
    /// Rows of circles or inner corners per column, 2..=64. Default 11.
    pub rows: u32,
    /// Pattern spacing in metres: centre distance (symmetric grid), square size (checkerboard), or OpenCV's
    /// asymmetric-grid unit (half the distance between neighbouring circles of a row, also the row spacing).
    /// Default 0.008.
    pub spacing_m: f64,
    /// Fewest stereo views with the pattern found in both images, 3..=1000. Default 8.
    pub min_views: u32,
    /// Estimate only k1, k2, p1, p2 (fix k3 = 0), which avoids over-fitting with few views. Default true.
    pub fix_k3: bool,
    /// Reject a calibration whose stereo RMS reprojection error exceeds this, pixels. Default 1.
    pub max_rms_px: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            pattern: PatternKind::AsymmetricCircles,
            columns: 4,
            rows: 11,
            spacing_m: 0.008,
            min_views: 8,
            fix_k3: true,
            max_rms_px: 1.0,
        }
    }
}

impl CalibrationConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        for (name, v) in [("columns", self.columns), ("rows", self.rows)] {
            if !(2..=64).contains(&v) {
                return Err(TrackError::config(
                    format!("calibration.{name}"),
                    v,
                    "2..=64",
                ));
            }
        }
        if self.pattern == PatternKind::AsymmetricCircles && self.rows < 3 {
            return Err(TrackError::config(
                "calibration.rows",
                self.rows,
                ">= 3 for an asymmetric circle grid",
            ));
        }
        if !(self.spacing_m.is_finite() && self.spacing_m > 0.0 && self.spacing_m <= 1.0) {
            return Err(TrackError::config(
                "calibration.spacing_m",
                self.spacing_m,
                "finite, > 0 and <= 1 m",
            ));
        }
        if !(3..=1000).contains(&self.min_views) {
            return Err(TrackError::config(
                "calibration.min_views",
                self.min_views,
                "3..=1000",
            ));
        }
        positive("calibration.max_rms_px", self.max_rms_px)
    }
}

/// Annotated preview frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreviewConfig {
    /// Scale of the written side-by-side image relative to the camera images, 0.05..=1. Default 0.5.
    pub scale: f64,
    /// Write every n-th frame, >= 1. Default 1.
    pub every: u32,
}

impl Default for PreviewConfig {
    fn default() -> Self {
        PreviewConfig {
            scale: 0.5,
            every: 1,
        }
    }
}

impl PreviewConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        if !(0.05..=1.0).contains(&self.scale) {
            return Err(TrackError::config("preview.scale", self.scale, "0.05..=1"));
        }
        if self.every == 0 {
            return Err(TrackError::config("preview.every", 0, ">= 1"));
        }
        Ok(())
    }
}

/// What is known about the rig, checked against calibrations (`run`) and registrations (`register`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigConfig {
    /// The measured distance between the two camera centres, metres (0.005..=2); `run` refuses a calibration
    /// whose baseline `|right_from_left.t|` differs from it by more than `baseline_tolerance`. Default none (not
    /// checked).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected_baseline_m: Option<f64>,
    /// Allowed relative difference between the calibration's baseline and `expected_baseline_m`, 0.001..=0.5.
    /// Default 0.05.
    pub baseline_tolerance: f64,
    /// `register` refuses a fit whose RMS residual exceeds this, metres (> 0). Default 0.002.
    pub registration_max_rms_m: f64,
    /// A point pair is an outlier when its residual exceeds this many robust standard deviations of the residual
    /// components (1.4826 x their median absolute deviation, at least 0.05 mm), >= 2. Default 5.
    pub registration_outlier_k: f64,
    /// A point pair is also an outlier when its residual exceeds this distance, metres (> 0). Default 0.005.
    pub registration_outlier_m: f64,
    /// `register --reject-outliers` drops at most this fraction of the pairs (one at a time, refitting after
    /// each), 0..=0.5; more outliers than that fail the registration. Default 0.2.
    pub registration_max_reject_fraction: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig {
            expected_baseline_m: None,
            baseline_tolerance: 0.05,
            registration_max_rms_m: 0.002,
            registration_outlier_k: 5.0,
            registration_outlier_m: 0.005,
            registration_max_reject_fraction: 0.2,
        }
    }
}

impl RigConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrackError> {
        if let Some(b) = self.expected_baseline_m
            && !(b.is_finite() && (0.005..=2.0).contains(&b))
        {
            return Err(TrackError::config(
                "rig.expected_baseline_m",
                b,
                "finite, 0.005..=2 m",
            ));
        }
        if !(0.001..=0.5).contains(&self.baseline_tolerance) {
            return Err(TrackError::config(
                "rig.baseline_tolerance",
                self.baseline_tolerance,
                "0.001..=0.5 (relative)",
            ));
        }
        positive("rig.registration_max_rms_m", self.registration_max_rms_m)?;
        positive("rig.registration_outlier_m", self.registration_outlier_m)?;
        if !(self.registration_outlier_k.is_finite() && self.registration_outlier_k >= 2.0) {
            return Err(TrackError::config(
                "rig.registration_outlier_k",
                self.registration_outlier_k,
                "finite and >= 2",
            ));
        }
        if !(0.0..=0.5).contains(&self.registration_max_reject_fraction) {
            return Err(TrackError::config(
                "rig.registration_max_reject_fraction",
                self.registration_max_reject_fraction,
                "0..=0.5",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_its_toml() {
        TrackConfig::default().validate().unwrap();
        let text = TrackConfig::default_toml();
        let back = TrackConfig::from_toml_str(&text, "default").unwrap();
        assert_eq!(back, TrackConfig::default());
    }

    #[test]
    fn the_commented_example_file_is_the_default() {
        let text = include_str!("../track.example.toml");
        assert_eq!(
            TrackConfig::from_toml_str(text, "track.example.toml").unwrap(),
            TrackConfig::default()
        );
    }

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(
            TrackConfig::from_toml_str("", "e.toml").unwrap(),
            TrackConfig::default()
        );
    }

    #[test]
    fn unknown_field_names_file_line_and_field() {
        let e = TrackConfig::from_toml_str(
            "[detection]\nmin_area_px = 10.0\nmin_areaa = 3\n",
            "t.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("t.toml:"), "{e}");
        assert!(e.contains("min_areaa") && e.contains("line 3"), "{e}");
    }

    #[test]
    fn wrong_type_is_reported_with_the_field() {
        let e = TrackConfig::from_toml_str("[capture]\nfps = \"fast\"\n", "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("fps") && e.contains("line 2"), "{e}");
    }

    #[test]
    fn each_range_check_names_field_and_range() {
        let cases: &[(&str, &str, &str)] = &[
            ("[capture]\nfps = 0.0", "capture.fps", "> 0"),
            (
                "[tracking]\ngate_floor_m = 0.0\nmax_speed_m_s = 0.0",
                "tracking.gate_floor_m",
                "0.0001..=0.1",
            ),
            (
                "[tracking]\nmarker_diameter_m = 4.0",
                "tracking.marker_diameter_m",
                "0..=0.05 metres",
            ),
            (
                "[tracking]\nreacquire_after_frames = 0",
                "tracking.reacquire_after_frames",
                "1..=100000",
            ),
            (
                "[triangulation]\ncentroid_sigma_px = 3.0",
                "tracking.max_centroid_sigma_px",
                "loses every frame",
            ),
            (
                "[triangulation]\nmax_epipolar_px = 0.0",
                "triangulation.max_epipolar_px",
                "> 0",
            ),
            ("[capture]\nwidth_px = 8", "capture.width_px", "16..=16384"),
            (
                "[capture]\nmax_missed_frames = 0",
                "capture.max_missed_frames",
                ">= 1",
            ),
            (
                "[detection]\nhsv_ranges = []",
                "detection.hsv_ranges",
                "at least one",
            ),
            (
                "[[detection.hsv_ranges]]\nh_min = 0\nh_max = 200\ns_min = 0\ns_max = 255\nv_min = 0\nv_max = 255",
                "detection.hsv_ranges[0].h_max",
                "0..=179",
            ),
            (
                "[[detection.hsv_ranges]]\nh_min = 170\nh_max = 10\ns_min = 0\ns_max = 255\nv_min = 0\nv_max = 255",
                "detection.hsv_ranges[0].h_min",
                "wraps",
            ),
            (
                "[detection]\nmin_area_px = -1.0",
                "detection.min_area_px",
                "> 0",
            ),
            (
                "[detection]\nmax_area_px = 5.0",
                "detection.max_area_px",
                "> detection.min_area_px",
            ),
            (
                "[detection]\nmin_circularity = 1.5",
                "detection.min_circularity",
                "0..=1",
            ),
            (
                "[detection]\nopen_radius_px = 99",
                "detection.open_radius_px",
                "0..=50",
            ),
            (
                "[detection]\nsearch_half_width_px = 5000",
                "detection.search_half_width_px",
                "0..=4096",
            ),
            (
                "[triangulation]\ncentroid_sigma_px = -0.5",
                "triangulation.centroid_sigma_px",
                "0..=10",
            ),
            (
                "[triangulation]\nmax_reprojection_px = nan",
                "triangulation.max_reprojection_px",
                "finite",
            ),
            (
                "[output]\ntarget = \"localhost\"",
                "output.target",
                "IP:port",
            ),
            (
                "[calibration]\ncolumns = 1",
                "calibration.columns",
                "2..=64",
            ),
            (
                "[calibration]\nspacing_m = 0.0",
                "calibration.spacing_m",
                "> 0",
            ),
            (
                "[calibration]\nmin_views = 2",
                "calibration.min_views",
                "3..=1000",
            ),
            ("[preview]\nscale = 2.0", "preview.scale", "0.05..=1"),
            ("[preview]\nevery = 0", "preview.every", ">= 1"),
        ];
        for (text, field, rule) in cases {
            let e = TrackConfig::from_toml_str(text, "t.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(field) && e.contains(rule), "{text:?} gave {e}");
        }
    }

    #[test]
    fn hsv_bound_above_255_is_a_parse_error_naming_the_field() {
        let text = "[[detection.hsv_ranges]]\nh_min = 0\nh_max = 10\ns_min = 0\ns_max = 300\nv_min = 0\nv_max = 255";
        let e = TrackConfig::from_toml_str(text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("s_max") || e.contains("line 5"), "{e}");
    }
}
