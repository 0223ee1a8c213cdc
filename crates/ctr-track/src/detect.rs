//! Colour-marker detection in one BGR image: HSV threshold, morphological clean-up, blob plausibility checks,
//! blob selection and a sub-pixel centroid.
//!
//! Steps (all OpenCV): `cvtColor(BGR2HSV)`, `inRange` per configured HSV box (OR-ed), `morphologyEx` opening then
//! closing with elliptical kernels, `findContours` (external), per contour `contourArea`, `arcLength`,
//! `minEnclosingCircle`. A blob is plausible when its area, circularity `4 pi A / P^2` and fill ratio
//! `A / (pi r_enc^2)` are in the configured ranges. The centroid of the selected blob is either the image moments of
//! its filled region (sub-pixel, for a fully visible marker) or a least-squares circle (`cv::solve`) through its
//! outer boundary points, which ignores the straight edge left by a partial occlusion.

use crate::config::{BlobSelection, CentroidMethod, DetectionConfig};
use crate::error::{CvContext, TrackError};
use opencv::core::{self, Mat, Point, Point2f, Rect, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;

/// Why a blob was not taken as the marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum BlobRejection {
    /// Area below `min_area_px`.
    TooSmall,
    /// Area above `max_area_px`.
    TooLarge,
    /// Circularity below `min_circularity`.
    NotRound,
    /// Fill ratio below `min_fill_ratio` (elongated, ring-shaped or mostly occluded).
    NotFilled,
}

/// One connected blob of marker-coloured pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Blob {
    /// Area of the outer contour, pixels^2.
    pub area_px: f64,
    /// `4 pi area / perimeter^2` (1 for a disc).
    pub circularity: f64,
    /// `area / (pi r^2)` of the minimum enclosing circle.
    pub fill_ratio: f64,
    /// Minimum enclosing circle centre (pixels) and radius (pixels).
    pub enclosing_circle: ([f64; 2], f64),
    /// Why it was rejected (None = plausible).
    pub rejection: Option<BlobRejection>,
    /// Outer contour (pixel coordinates).
    pub contour: Vec<[i32; 2]>,
}

/// The marker found in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerDetection {
    /// Sub-pixel centre of the marker image, pixels (distorted image coordinates).
    pub centroid_px: [f64; 2],
    /// Radius estimate, pixels (enclosing circle or fitted circle).
    pub radius_px: f64,
    /// The method actually used.
    pub method: CentroidMethod,
    /// Index of the blob in [`Detection::blobs`].
    pub blob: usize,
    /// Visible fraction of the marker's disc, 0..=1: for the circle fit, the blob's area over `pi radius_px^2`
    /// (about 0.5 for a half-occluded marker); for moments, the blob's fill ratio (area over its enclosing
    /// circle's), which a clean disc keeps near 0.9-0.92 and an occluded or smeared one loses.
    pub visible_fraction: f64,
    /// RMS distance of the fitted boundary points from the fitted circle, pixels (circle fit only; 0 for moments).
    pub fit_rms_px: f64,
    /// How much longer the blob is than wide, pixels: the enclosing circle's radius minus [`Self::radius_px`]
    /// (a motion-blurred or partly hidden blob is narrower than long; 0 for the circle fit).
    pub smear_px: f64,
    /// True for a partial view: the blob's fill ratio is below [`DetectionConfig::full_fill_ratio`] (with the
    /// `auto` centroid, moments then only when the arc was too short for the circle fit).
    pub partial: bool,
}

impl MarkerDetection {
    /// The 1-sigma uncertainty of each centroid coordinate, pixels, for a marker whose fully visible centroid has
    /// `base_sigma_px`: `sqrt(base^2 + fit^2 + occlusion^2 + smear^2)` with
    /// * `fit` the circle fit's RMS residual over the square root of the number of independent boundary samples
    ///   (a tenth of the residual, conservatively);
    /// * `occlusion = k h R`, the bias a partial view leaves, with `h = 1 - v / v_full` (clamped to 0..=1) the
    ///   hidden fraction of the visible fraction `v`: for the circle fit `k` = [`OCCLUSION_SIGMA_PER_RADIUS`],
    ///   `v_full` = [`FULLY_VISIBLE_FRACTION`], `R` the fitted radius (its arc is shorter and its ends are blurred
    ///   by the occluder's edge); for moments `k` = [`MOMENTS_SIGMA_PER_RADIUS`], `v_full` =
    ///   [`MOMENTS_FULL_FILL`], `R` the enclosing radius (the centroid of the visible part moves away from the
    ///   hidden part: about `0.12 R` at 15 % of the diameter hidden, `0.42 R` for a half disc);
    /// * `smear` = [`SMEAR_SIGMA_PER_PX`] per pixel of [`Self::smear_px`] (a smeared centroid is the mean over
    ///   the exposure, not the position at the capture stamp).
    ///
    /// The constants are calibrated on rendered occlusions (`tests/robust_tracking.rs`) so that 2 sigma covers the
    /// true error of at least 90 % of the frames at 50 % occlusion, and of light occlusions on the moments path.
    pub fn centroid_sigma_px(&self, base_sigma_px: f64) -> f64 {
        let (k, v_full, r) = match self.method {
            CentroidMethod::CircleFit => (
                OCCLUSION_SIGMA_PER_RADIUS,
                FULLY_VISIBLE_FRACTION,
                self.radius_px,
            ),
            _ => (
                MOMENTS_SIGMA_PER_RADIUS,
                MOMENTS_FULL_FILL,
                self.radius_px + self.smear_px,
            ),
        };
        let hidden = (1.0 - self.visible_fraction / v_full).clamp(0.0, 1.0);
        let occlusion = k * hidden * r;
        let fit = 0.1 * self.fit_rms_px;
        let smear = SMEAR_SIGMA_PER_PX * self.smear_px;
        let s = (base_sigma_px * base_sigma_px + fit * fit + occlusion * occlusion + smear * smear)
            .sqrt();
        if s.is_finite() { s } else { f64::INFINITY }
    }
}

/// Centroid bias per pixel of radius per unit of hidden fraction (see [`MarkerDetection::centroid_sigma_px`]).
pub const OCCLUSION_SIGMA_PER_RADIUS: f64 = 0.25;

/// Centroid sigma per pixel of smear (see [`MarkerDetection::centroid_sigma_px`]).
pub const SMEAR_SIGMA_PER_PX: f64 = 0.1;

/// As [`OCCLUSION_SIGMA_PER_RADIUS`] for moments (the centroid of the visible part).
pub const MOMENTS_SIGMA_PER_RADIUS: f64 = 1.0;

/// The fill ratio from which a moments blob counts as fully visible (a clean rendered or real disc: 0.90-0.92).
pub const MOMENTS_FULL_FILL: f64 = 0.9;

/// Visible fraction from which a marker counts as fully visible in [`MarkerDetection::centroid_sigma_px`]'s
/// occlusion term: anti-aliased edges and the shading of a sphere leave a clean marker's blob slightly under
/// `pi r^2`.
pub const FULLY_VISIBLE_FRACTION: f64 = 0.92;

/// The result of [`Detector::detect`] on one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The marker: the best candidate by [`DetectionConfig::selection`] from the detector; in a
    /// [`crate::FrameResult`] the candidate the stereo matching chose (`None` when it chose none).
    pub marker: Option<MarkerDetection>,
    /// Every plausible blob measured as a marker candidate, best first by [`DetectionConfig::selection`]; a
    /// candidate whose blob touches the edge of a search window inside the image is not one.
    pub candidates: Vec<MarkerDetection>,
    /// Every blob with its measures and rejection reason (for quality reports and previews).
    pub blobs: Vec<Blob>,
    /// Pixels that passed the colour threshold, after clean-up.
    pub mask_pixels: u32,
    /// The search window `[x, y, width, height]` in pixels when only part of the image was searched.
    pub window: Option<[i32; 4]>,
}

impl Detection {
    /// Number of plausible blobs (1 in a clean scene; more means the choice needs the other camera).
    pub fn plausible(&self) -> usize {
        self.blobs.iter().filter(|b| b.rejection.is_none()).count()
    }

    /// A per-image quality score in 0..=1: circularity times fill ratio of the chosen blob, halved when other
    /// plausible blobs competed; 0 when nothing was found.
    pub fn quality(&self) -> f64 {
        match &self.marker {
            None => 0.0,
            Some(m) => {
                let b = &self.blobs[m.blob];
                let q = (b.circularity * b.fill_ratio).clamp(0.0, 1.0);
                if self.plausible() > 1 { q * 0.5 } else { q }
            }
        }
    }

    /// Short reason why no marker was found (`None` when one was).
    pub fn miss_reason(&self) -> Option<&'static str> {
        if self.marker.is_some() {
            return None;
        }
        Some(if self.mask_pixels == 0 {
            "no marker-coloured pixels"
        } else if self.blobs.is_empty() {
            "no blob after clean-up"
        } else {
            "no plausible blob (size, circularity or fill ratio out of range)"
        })
    }
}

/// The detector: a validated [`DetectionConfig`] plus the morphology kernels built once.
#[derive(Debug)]
pub struct Detector {
    cfg: DetectionConfig,
    open_kernel: Option<Mat>,
    close_kernel: Option<Mat>,
    ranges: Vec<(Scalar, Scalar)>,
}

// Mat is Send; the detector holds only read-only kernels.
fn kernel(radius: u32) -> Result<Option<Mat>, TrackError> {
    if radius == 0 {
        return Ok(None);
    }
    let d = 2 * radius as i32 + 1;
    imgproc::get_structuring_element_def(imgproc::MORPH_ELLIPSE, Size::new(d, d))
        .cv("building a morphology kernel")
        .map(Some)
}

impl Detector {
    /// A detector with a validated config. Errors: an invalid config (field and allowed range named).
    pub fn new(cfg: DetectionConfig) -> Result<Self, TrackError> {
        cfg.validate()?;
        let ranges = cfg
            .hsv_ranges
            .iter()
            .map(|r| {
                (
                    Scalar::new(
                        f64::from(r.h_min),
                        f64::from(r.s_min),
                        f64::from(r.v_min),
                        0.0,
                    ),
                    Scalar::new(
                        f64::from(r.h_max),
                        f64::from(r.s_max),
                        f64::from(r.v_max),
                        0.0,
                    ),
                )
            })
            .collect();
        Ok(Detector {
            open_kernel: kernel(cfg.open_radius_px)?,
            close_kernel: kernel(cfg.close_radius_px)?,
            ranges,
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DetectionConfig {
        &self.cfg
    }

    /// The cleaned binary mask (`CV_8UC1`, 255 = marker colour) of a BGR image. Errors: an image that is not
    /// 8-bit 3-channel (the caller names camera and frame), OpenCV failures. Allocates.
    pub fn mask(&self, bgr: &Mat) -> Result<Mat, TrackError> {
        check_bgr(bgr)?;
        let mut hsv = Mat::default();
        imgproc::cvt_color_def(bgr, &mut hsv, imgproc::COLOR_BGR2HSV)
            .cv("converting BGR to HSV")?;
        let mut mask = Mat::default();
        let mut part = Mat::default();
        for (i, (lo, hi)) in self.ranges.iter().enumerate() {
            if i == 0 {
                core::in_range(&hsv, lo, hi, &mut mask).cv("thresholding HSV")?;
            } else {
                core::in_range(&hsv, lo, hi, &mut part).cv("thresholding HSV")?;
                let prev = mask.clone();
                core::bitwise_or_def(&prev, &part, &mut mask).cv("combining HSV ranges")?;
            }
        }
        for (k, op) in [
            (&self.open_kernel, imgproc::MORPH_OPEN),
            (&self.close_kernel, imgproc::MORPH_CLOSE),
        ] {
            if let Some(k) = k {
                let src = mask.clone();
                imgproc::morphology_ex_def(&src, &mut mask, op, k).cv("cleaning the mask")?;
            }
        }
        Ok(mask)
    }

    /// Detects the marker in a BGR image (`CV_8UC3`). Errors: wrong image type, OpenCV failures; a missing
    /// marker is not an error ([`Detection::marker`] is `None`). Allocates.
    pub fn detect(&self, bgr: &Mat) -> Result<Detection, TrackError> {
        let mask = self.mask(bgr)?;
        self.detect_in_mask(&mask)
    }

    /// Detects the marker inside the window `[x, y, width, height]` (clipped to the image) only; coordinates
    /// stay full-image pixels. A candidate whose blob touches the window's edge inside the image is not one (it
    /// may be cut). Errors as [`Detector::detect`].
    pub fn detect_in_window(&self, bgr: &Mat, window: [i32; 4]) -> Result<Detection, TrackError> {
        check_bgr(bgr)?;
        let x0 = window[0].clamp(0, bgr.cols());
        let y0 = window[1].clamp(0, bgr.rows());
        let x1 = window[0].saturating_add(window[2]).clamp(x0, bgr.cols());
        let y1 = window[1].saturating_add(window[3]).clamp(y0, bgr.rows());
        let rect = Rect::new(x0, y0, x1 - x0, y1 - y0);
        if rect.width < 3 || rect.height < 3 {
            return self.detect(bgr);
        }
        let view = Mat::roi(bgr, rect)
            .cv("cutting the search window")?
            .try_clone()
            .cv("copying the window")?;
        let mask = self.mask(&view)?;
        let mut d = self.analyse(&mask, Point::new(rect.x, rect.y))?;
        d.window = Some([rect.x, rect.y, rect.width, rect.height]);
        let blobs = &d.blobs;
        let cut = |m: &MarkerDetection| {
            let b = &blobs[m.blob];
            let (mut bx0, mut by0, mut bx1, mut by1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
            for p in &b.contour {
                bx0 = bx0.min(p[0]);
                by0 = by0.min(p[1]);
                bx1 = bx1.max(p[0]);
                by1 = by1.max(p[1]);
            }
            (bx0 <= x0 && x0 > 0)
                || (by0 <= y0 && y0 > 0)
                || (bx1 >= x1 - 1 && x1 < bgr.cols())
                || (by1 >= y1 - 1 && y1 < bgr.rows())
        };
        d.candidates.retain(|m| !cut(m));
        if d.marker.as_ref().is_some_and(cut) {
            d.marker = d.candidates.first().cloned();
        }
        Ok(d)
    }

    /// Blob analysis and centroid on a cleaned mask from [`Detector::mask`].
    pub fn detect_in_mask(&self, mask: &Mat) -> Result<Detection, TrackError> {
        self.analyse(mask, Point::new(0, 0))
    }

    /// Blob analysis of a mask whose pixel (0, 0) is image pixel `offset`.
    fn analyse(&self, mask: &Mat, offset: Point) -> Result<Detection, TrackError> {
        let mask_pixels = core::count_non_zero(mask).cv("counting mask pixels")? as u32;
        let mut detection = Detection {
            marker: None,
            candidates: Vec::new(),
            blobs: Vec::new(),
            mask_pixels,
            window: None,
        };
        if mask_pixels == 0 {
            return Ok(detection);
        }
        let mut contours: Vector<Vector<Point>> = Vector::new();
        imgproc::find_contours(
            mask,
            &mut contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_NONE,
            offset,
        )
        .cv("finding contours")?;
        let c = &self.cfg;
        for contour in contours.iter() {
            let area = imgproc::contour_area_def(&contour).cv("measuring a blob")?;
            let perimeter = imgproc::arc_length(&contour, true).cv("measuring a blob")?;
            let mut centre = Point2f::default();
            let mut radius = 0f32;
            imgproc::min_enclosing_circle(&contour, &mut centre, &mut radius)
                .cv("enclosing a blob")?;
            let r = f64::from(radius);
            // Tiny blobs have zero contour area; count their pixels' extent instead of dividing by zero.
            let circularity = if perimeter > 0.0 {
                (4.0 * std::f64::consts::PI * area / (perimeter * perimeter)).min(1.0)
            } else {
                0.0
            };
            let fill_ratio = if r > 0.0 {
                (area / (std::f64::consts::PI * r * r)).min(1.0)
            } else {
                0.0
            };
            let rejection = if area < c.min_area_px {
                Some(BlobRejection::TooSmall)
            } else if area > c.max_area_px {
                Some(BlobRejection::TooLarge)
            } else if circularity < c.min_circularity {
                Some(BlobRejection::NotRound)
            } else if fill_ratio < c.min_fill_ratio {
                Some(BlobRejection::NotFilled)
            } else {
                None
            };
            detection.blobs.push(Blob {
                area_px: area,
                circularity,
                fill_ratio,
                enclosing_circle: ([f64::from(centre.x), f64::from(centre.y)], r),
                rejection,
                contour: contour.iter().map(|p| [p.x, p.y]).collect(),
            });
        }
        let score = |b: &Blob| match c.selection {
            BlobSelection::Largest => b.area_px,
            BlobSelection::BestCircle => b.circularity * b.fill_ratio,
        };
        let mut order: Vec<usize> = (0..detection.blobs.len())
            .filter(|&i| detection.blobs[i].rejection.is_none())
            .collect();
        order.sort_by(|&a, &b| score(&detection.blobs[b]).total_cmp(&score(&detection.blobs[a])));
        for i in order {
            let m = self.measure(&detection.blobs[i], i, mask, offset, &contours)?;
            detection.candidates.push(m);
        }
        detection.marker = detection.candidates.first().cloned();
        Ok(detection)
    }

    /// Centroid, radius and visibility of plausible blob `i` (moments for a full disc, else the circle fit).
    fn measure(
        &self,
        blob: &Blob,
        i: usize,
        mask: &Mat,
        offset: Point,
        contours: &Vector<Vector<Point>>,
    ) -> Result<MarkerDetection, TrackError> {
        let c = &self.cfg;
        let method = match c.centroid {
            CentroidMethod::Auto if blob.fill_ratio >= c.full_fill_ratio => CentroidMethod::Moments,
            CentroidMethod::Auto => CentroidMethod::CircleFit,
            m => m,
        };
        let visible = |r: f64| {
            if r > 0.0 {
                (blob.area_px / (std::f64::consts::PI * r * r)).clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        if method == CentroidMethod::CircleFit
            && let Some((centre, radius, rms)) = circle_fit(blob)?
        {
            return Ok(MarkerDetection {
                centroid_px: centre,
                radius_px: radius,
                method,
                blob: i,
                visible_fraction: visible(radius),
                fit_rms_px: rms,
                smear_px: 0.0,
                partial: blob.fill_ratio < c.full_fill_ratio,
            });
        }
        // Moments (also the fallback when the outer arc is too short for a circle fit). The radius is the
        // smaller of the enclosing circle's and half the blob's narrowest width (a motion-blurred disc is a
        // stadium whose width is still the marker's diameter).
        let contour = contours.get(i).cv("reading a contour")?;
        let r = if blob.fill_ratio >= c.full_fill_ratio || method != CentroidMethod::CircleFit {
            let rect = imgproc::min_area_rect(&contour).cv("measuring a blob's width")?;
            let half_width = 0.5 * f64::from(rect.size.width.min(rect.size.height)) + 0.5;
            blob.enclosing_circle.1.min(half_width)
        } else {
            // A partial view whose arc was too short to fit: the enclosing circle is the best radius.
            blob.enclosing_circle.1
        };
        Ok(MarkerDetection {
            centroid_px: region_centroid(mask, offset, &contour)?,
            radius_px: r,
            method: CentroidMethod::Moments,
            blob: i,
            visible_fraction: blob.fill_ratio.clamp(0.0, 1.0),
            fit_rms_px: 0.0,
            smear_px: (blob.enclosing_circle.1 - r).max(0.0),
            partial: blob.fill_ratio < c.full_fill_ratio,
        })
    }
}

/// Errors unless the image is a non-empty 8-bit 3-channel Mat.
pub(crate) fn check_bgr(img: &Mat) -> Result<(), TrackError> {
    if img.empty() || img.typ() != core::CV_8UC3 {
        return Err(TrackError::InvalidImage {
            found: describe_mat(img),
            expected: "a non-empty 8-bit 3-channel BGR image (CV_8UC3)",
        });
    }
    Ok(())
}

/// `"1920x1080 CV_8UC3"`-style description of a Mat for error messages.
pub fn describe_mat(m: &Mat) -> String {
    if m.empty() {
        return "an empty image".to_owned();
    }
    let depth = match m.depth() {
        core::CV_8U => "8U",
        core::CV_8S => "8S",
        core::CV_16U => "16U",
        core::CV_16S => "16S",
        core::CV_32S => "32S",
        core::CV_32F => "32F",
        core::CV_64F => "64F",
        _ => "?",
    };
    format!("{}x{} CV_{depth}C{}", m.cols(), m.rows(), m.channels())
}

/// Binary-region moments of the blob (its filled outer contour AND the mask), in full-image pixels; the mask's
/// pixel (0, 0) is image pixel `offset`.
fn region_centroid(
    mask: &Mat,
    offset: Point,
    contour: &Vector<Point>,
) -> Result<[f64; 2], TrackError> {
    let rect = imgproc::bounding_rect(contour).cv("bounding a blob")?;
    let local = Rect::new(
        rect.x - offset.x,
        rect.y - offset.y,
        rect.width,
        rect.height,
    );
    let roi = Mat::roi(mask, local).cv("cutting the blob region")?;
    let mut filled =
        Mat::new_rows_cols_with_default(rect.height, rect.width, core::CV_8UC1, Scalar::all(0.0))
            .cv("allocating a blob mask")?;
    let mut one: Vector<Vector<Point>> = Vector::new();
    one.push(contour.clone());
    imgproc::draw_contours(
        &mut filled,
        &one,
        0,
        Scalar::all(255.0),
        imgproc::FILLED,
        imgproc::LINE_8,
        &core::no_array(),
        0,
        Point::new(-rect.x, -rect.y),
    )
    .cv("filling a blob")?;
    let mut region = Mat::default();
    core::bitwise_and_def(&roi, &filled, &mut region).cv("masking a blob")?;
    let m = imgproc::moments(&region, true).cv("computing blob moments")?;
    if m.m00 <= 0.0 {
        let c = rect_centre(rect);
        return Ok(c);
    }
    Ok([
        f64::from(rect.x) + m.m10 / m.m00,
        f64::from(rect.y) + m.m01 / m.m00,
    ])
}

fn rect_centre(r: Rect) -> [f64; 2] {
    [
        f64::from(r.x) + f64::from(r.width - 1) / 2.0,
        f64::from(r.y) + f64::from(r.height - 1) / 2.0,
    ]
}

/// Boundary pixels dropped at each end of an arc cut by an occluder before the circle fit.
const ARC_END_TRIM_PX: usize = 2;

/// Least-squares circle `x^2 + y^2 = 2 a x + 2 b y + c` (solved by `cv::solve` with SVD) through the boundary points
/// that lie on the outer arc (within a band of the enclosing circle), which excludes the straight edge of an
/// occluder. Returns centre, radius and the RMS geometric residual of the fitted points, or `None` when fewer than
/// 8 points or too short an arc remain.
fn circle_fit(blob: &Blob) -> Result<Option<([f64; 2], f64, f64)>, TrackError> {
    let ([ex, ey], er) = blob.enclosing_circle;
    let band = (0.12 * er).max(1.0);
    let pts: Vec<[f64; 2]> = blob
        .contour
        .iter()
        .map(|p| [f64::from(p[0]) - ex, f64::from(p[1]) - ey])
        .collect();
    let on: Vec<bool> = pts
        .iter()
        .map(|p| (p[0].hypot(p[1]) - er).abs() <= band + 0.5)
        .collect();
    // Where the arc meets an occluder the boundary is blurred by the occluder's edge as well: drop
    // ARC_END_TRIM_PX of boundary at each end of every run of arc points (contours are closed, runs wrap).
    // Only gaps of at least ARC_END_TRIM_PX points are cuts; single pixels off the band are noise.
    let n = pts.len();
    let mut cut = vec![false; n];
    if on.iter().any(|&b| b) {
        let start = on.iter().position(|&b| b).unwrap_or(0);
        let mut i = 0;
        while i < n {
            let j0 = (start + i) % n;
            if on[j0] {
                i += 1;
                continue;
            }
            let mut len = 0;
            while i + len < n && !on[(start + i + len) % n] {
                len += 1;
            }
            if len >= ARC_END_TRIM_PX {
                for k in 0..len {
                    cut[(start + i + k) % n] = true;
                }
            }
            i += len;
        }
    }
    let mut keep = on.clone();
    if cut.iter().any(|&c| c) {
        for i in 0..n {
            if on[i] && (1..=ARC_END_TRIM_PX).any(|k| cut[(i + k) % n] || cut[(i + n - k) % n]) {
                keep[i] = false;
            }
        }
    }
    let arc: Vec<[f64; 2]> = pts
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    if arc.len() < 8 {
        return Ok(None);
    }
    let mut a =
        Mat::new_rows_cols_with_default(arc.len() as i32, 3, core::CV_64FC1, Scalar::all(0.0))
            .cv("allocating the circle fit")?;
    let mut b =
        Mat::new_rows_cols_with_default(arc.len() as i32, 1, core::CV_64FC1, Scalar::all(0.0))
            .cv("allocating the circle fit")?;
    for (i, p) in arc.iter().enumerate() {
        let row = a.at_row_mut::<f64>(i as i32).cv("filling the circle fit")?;
        row.copy_from_slice(&[2.0 * p[0], 2.0 * p[1], 1.0]);
        *b.at_2d_mut::<f64>(i as i32, 0)
            .cv("filling the circle fit")? = p[0] * p[0] + p[1] * p[1];
    }
    let mut x = Mat::default();
    let ok = core::solve(&a, &b, &mut x, core::DECOMP_SVD).cv("solving the circle fit")?;
    if !ok {
        return Ok(None);
    }
    let (ca, cb, cc) = (
        *x.at_2d::<f64>(0, 0).cv("reading the circle fit")?,
        *x.at_2d::<f64>(1, 0).cv("reading the circle fit")?,
        *x.at_2d::<f64>(2, 0).cv("reading the circle fit")?,
    );
    let r2 = cc + ca * ca + cb * cb;
    if !(r2.is_finite() && r2 > 0.0) || ca.hypot(cb) > er {
        return Ok(None);
    }
    let r = r2.sqrt();
    let rms = (arc
        .iter()
        .map(|p| ((p[0] - ca).hypot(p[1] - cb) - r).powi(2))
        .sum::<f64>()
        / arc.len() as f64)
        .sqrt();
    // Boundary pixel centres lie half a pixel inside the edge.
    Ok(Some(([ex + ca, ey + cb], r + 0.5, rms)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::HsvRange;

    fn canvas() -> Mat {
        Mat::new_rows_cols_with_default(200, 300, core::CV_8UC3, Scalar::new(90.0, 90.0, 90.0, 0.0))
            .unwrap()
    }

    fn red() -> Scalar {
        Scalar::new(30.0, 30.0, 220.0, 0.0)
    }

    fn disc(img: &mut Mat, x: f64, y: f64, r: f64, colour: Scalar) {
        // 8 fractional bits: sub-pixel centre.
        let s = 256.0;
        imgproc::circle(
            img,
            Point::new((x * s).round() as i32, (y * s).round() as i32),
            (r * s).round() as i32,
            colour,
            imgproc::FILLED,
            imgproc::LINE_AA,
            8,
        )
        .unwrap();
    }

    #[test]
    fn finds_a_sub_pixel_disc_centre() {
        let det = Detector::new(DetectionConfig::default()).unwrap();
        for (x, y) in [(100.3, 80.7), (151.55, 120.25), (60.0, 60.0)] {
            let mut img = canvas();
            disc(&mut img, x, y, 9.0, red());
            let d = det.detect(&img).unwrap();
            let m = d.marker.clone().expect("marker");
            assert_eq!(m.method, CentroidMethod::Moments);
            let e = (m.centroid_px[0] - x).hypot(m.centroid_px[1] - y);
            assert!(e < 0.1, "centroid error {e} px at ({x}, {y})");
            assert!((m.radius_px - 9.0).abs() < 1.0);
            assert!(d.quality() > 0.7, "quality {}", d.quality());
        }
    }

    #[test]
    fn empty_scene_reports_why() {
        let det = Detector::new(DetectionConfig::default()).unwrap();
        let d = det.detect(&canvas()).unwrap();
        assert!(d.marker.is_none());
        assert_eq!(d.miss_reason(), Some("no marker-coloured pixels"));
        assert_eq!(d.quality(), 0.0);
    }

    #[test]
    fn rejects_implausible_blobs_and_keeps_the_marker() {
        let det = Detector::new(DetectionConfig::default()).unwrap();
        let mut img = canvas();
        disc(&mut img, 200.0, 100.0, 8.0, red());
        // A long red bar (larger than the marker, not round) and a speck.
        imgproc::rectangle(
            &mut img,
            Rect::new(20, 20, 90, 8),
            red(),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        disc(&mut img, 60.0, 150.0, 2.0, red());
        let d = det.detect(&img).unwrap();
        let m = d.marker.clone().expect("marker");
        assert!((m.centroid_px[0] - 200.0).abs() < 0.15 && (m.centroid_px[1] - 100.0).abs() < 0.15);
        let reasons: Vec<_> = d.blobs.iter().map(|b| b.rejection).collect();
        assert!(
            reasons.contains(&Some(BlobRejection::NotRound)),
            "{reasons:?}"
        );
        assert!(
            reasons.contains(&Some(BlobRejection::TooSmall)),
            "{reasons:?}"
        );
        assert_eq!(d.plausible(), 1);
    }

    #[test]
    fn a_cut_at_the_contour_start_is_trimmed_like_any_other() {
        // findContours starts at the top-most boundary pixel: an occluder from above (or from the top left)
        // cuts the arc across contour index 0, where the runs wrap.
        let det = Detector::new(DetectionConfig::default()).unwrap();
        for (x, y, w, h) in [(100, 40, 110, 58), (100, 40, 48, 70)] {
            let mut img = canvas();
            disc(&mut img, 150.4, 100.6, 12.0, red());
            imgproc::rectangle(
                &mut img,
                Rect::new(x, y, w, h),
                Scalar::new(60.0, 60.0, 60.0, 0.0),
                imgproc::FILLED,
                imgproc::LINE_8,
                0,
            )
            .unwrap();
            let m = det.detect(&img).unwrap().marker.expect("marker");
            assert_eq!(m.method, CentroidMethod::CircleFit, "{x},{y}");
            let e = (m.centroid_px[0] - 150.4).hypot(m.centroid_px[1] - 100.6);
            assert!(e < 0.5, "occluder at ({x}, {y}): centroid error {e} px");
            assert!(m.partial && m.visible_fraction < 0.9, "{m:?}");
        }
    }

    #[test]
    fn occluded_disc_uses_the_circle_fit() {
        let det = Detector::new(DetectionConfig::default()).unwrap();
        let mut img = canvas();
        disc(&mut img, 150.4, 100.6, 12.0, red());
        // Cover the left 40% of the disc's diameter with a grey occluder.
        imgproc::rectangle(
            &mut img,
            Rect::new(120, 60, 150 - 120 - 2, 80),
            Scalar::new(60.0, 60.0, 60.0, 0.0),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        let d = det.detect(&img).unwrap();
        let m = d.marker.clone().expect("marker");
        assert_eq!(m.method, CentroidMethod::CircleFit);
        let e = (m.centroid_px[0] - 150.4).hypot(m.centroid_px[1] - 100.6);
        assert!(e < 0.5, "occluded centroid error {e} px");
        // Moments alone would be biased by several pixels.
        let cfg = DetectionConfig {
            centroid: CentroidMethod::Moments,
            ..DetectionConfig::default()
        };
        let biased = Detector::new(cfg)
            .unwrap()
            .detect(&img)
            .unwrap()
            .marker
            .unwrap();
        assert!((biased.centroid_px[0] - 150.4).abs() > 2.0);
    }

    #[test]
    fn colour_ranges_select_the_colour() {
        // Blue only (OpenCV hue ~120).
        let cfg = DetectionConfig {
            hsv_ranges: vec![HsvRange {
                h_min: 105,
                h_max: 135,
                s_min: 100,
                s_max: 255,
                v_min: 60,
                v_max: 255,
            }],
            ..DetectionConfig::default()
        };
        let det = Detector::new(cfg).unwrap();
        let mut img = canvas();
        disc(&mut img, 80.0, 80.0, 10.0, red());
        disc(
            &mut img,
            220.0,
            120.0,
            6.0,
            Scalar::new(220.0, 40.0, 30.0, 0.0),
        );
        let m = det.detect(&img).unwrap().marker.unwrap();
        assert!((m.centroid_px[0] - 220.0).abs() < 0.2);
    }

    #[test]
    fn best_circle_selection_prefers_round_over_large() {
        let mut img = canvas();
        disc(&mut img, 80.0, 100.0, 7.0, red());
        // A large, plausible but squarish blob.
        imgproc::rectangle(
            &mut img,
            Rect::new(180, 60, 40, 40),
            red(),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        let largest = Detector::new(DetectionConfig::default())
            .unwrap()
            .detect(&img)
            .unwrap();
        assert!(largest.marker.as_ref().unwrap().centroid_px[0] > 150.0);
        assert!(
            largest.quality() < 0.5,
            "two plausible blobs halve the quality"
        );
        let cfg = DetectionConfig {
            selection: BlobSelection::BestCircle,
            ..DetectionConfig::default()
        };
        let round = Detector::new(cfg).unwrap().detect(&img).unwrap();
        assert!((round.marker.unwrap().centroid_px[0] - 80.0).abs() < 0.2);
    }

    #[test]
    fn wrong_image_type_is_an_error() {
        let det = Detector::new(DetectionConfig::default()).unwrap();
        let gray =
            Mat::new_rows_cols_with_default(10, 10, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        let e = det.detect(&gray).unwrap_err().to_string();
        assert!(
            e.contains("10x10 CV_8UC1") && e.contains("3-channel"),
            "{e}"
        );
        assert!(
            det.detect(&Mat::default())
                .unwrap_err()
                .to_string()
                .contains("empty")
        );
    }
}
