//! Annotated preview frames: both camera images side by side, every blob outlined (green = chosen marker,
//! orange = rejected, yellow = plausible but not chosen), the centroid crossed, the triangulated point reprojected
//! (cyan circle), the search window (grey), a 4x magnified inset around each marker, and a status line (frame, valid/lost reason, position
//! in mm, residual). Written as PNG files `frame_NNNNNN.png` to a directory, scaled by `preview.scale`.

use crate::capture::StereoFrame;
use crate::config::PreviewConfig;
use crate::detect::Detection;
use crate::error::{CvContext, TrackError};
use crate::tracker::{FrameResult, Tracker};
use opencv::core::{self, Mat, Point, Scalar, Size, Vector};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use std::path::{Path, PathBuf};

/// Writes annotated stereo frames as PNG files.
#[derive(Debug)]
pub struct PreviewWriter {
    dir: PathBuf,
    cfg: PreviewConfig,
    written: u64,
}

impl PreviewWriter {
    /// Creates the directory if needed. Errors: invalid config, the directory cannot be created.
    pub fn new(dir: &Path, cfg: PreviewConfig) -> Result<Self, TrackError> {
        cfg.validate()?;
        std::fs::create_dir_all(dir).map_err(|source| TrackError::Io {
            action: "creating the preview directory",
            path: dir.to_owned(),
            source,
        })?;
        Ok(PreviewWriter {
            dir: dir.to_owned(),
            cfg,
            written: 0,
        })
    }

    /// Files written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// The path of frame `index`.
    pub fn path_of(&self, index: u64) -> PathBuf {
        self.dir.join(format!("frame_{index:06}.png"))
    }

    /// Annotates and writes the frame if its index is a multiple of `preview.every`. Errors: OpenCV and file
    /// errors. Allocates (copies and scales the images).
    pub fn write(
        &mut self,
        frame: &StereoFrame,
        res: &FrameResult,
        tracker: &Tracker,
    ) -> Result<(), TrackError> {
        if !frame.index.is_multiple_of(u64::from(self.cfg.every)) {
            return Ok(());
        }
        let img = annotate(frame, res, tracker, self.cfg.scale)?;
        let path = self.path_of(frame.index);
        let ok = imgcodecs::imwrite_def(&path, &img).cv("writing a preview PNG")?;
        if !ok {
            return Err(TrackError::Io {
                action: "writing",
                path,
                source: std::io::Error::other("OpenCV could not write the PNG"),
            });
        }
        self.written += 1;
        Ok(())
    }
}

const GREEN: (f64, f64, f64) = (60.0, 220.0, 60.0);
const ORANGE: (f64, f64, f64) = (0.0, 140.0, 255.0);
const YELLOW: (f64, f64, f64) = (0.0, 230.0, 230.0);
const CYAN: (f64, f64, f64) = (255.0, 255.0, 0.0);
const RED: (f64, f64, f64) = (40.0, 40.0, 255.0);

fn colour(c: (f64, f64, f64)) -> Scalar {
    Scalar::new(c.0, c.1, c.2, 0.0)
}

fn pt(p: [f64; 2]) -> Point {
    Point::new(p[0].round() as i32, p[1].round() as i32)
}

fn draw_detection(
    img: &mut Mat,
    det: Option<&Detection>,
    reprojected: Option<[f64; 2]>,
) -> Result<(), TrackError> {
    let Some(det) = det else {
        return Ok(());
    };
    if let Some([x, y, w, h]) = det.window {
        imgproc::rectangle(
            img,
            core::Rect::new(x, y, w, h),
            Scalar::all(200.0),
            1,
            imgproc::LINE_8,
            0,
        )
        .cv("drawing the search window")?;
    }
    let chosen = det.marker.as_ref().map(|m| m.blob);
    for (i, b) in det.blobs.iter().enumerate() {
        let c = if Some(i) == chosen {
            GREEN
        } else if b.rejection.is_some() {
            ORANGE
        } else {
            YELLOW
        };
        let mut one: Vector<Vector<Point>> = Vector::new();
        one.push(b.contour.iter().map(|p| Point::new(p[0], p[1])).collect());
        imgproc::draw_contours(
            img,
            &one,
            0,
            colour(c),
            2,
            imgproc::LINE_8,
            &core::no_array(),
            0,
            Point::new(0, 0),
        )
        .cv("drawing a contour")?;
    }
    if let Some(m) = &det.marker {
        let c = pt(m.centroid_px);
        let r = (m.radius_px.round() as i32 + 6).max(8);
        imgproc::line(
            img,
            Point::new(c.x - r, c.y),
            Point::new(c.x + r, c.y),
            colour(GREEN),
            1,
            imgproc::LINE_AA,
            0,
        )
        .cv("drawing a cross")?;
        imgproc::line(
            img,
            Point::new(c.x, c.y - r),
            Point::new(c.x, c.y + r),
            colour(GREEN),
            1,
            imgproc::LINE_AA,
            0,
        )
        .cv("drawing a cross")?;
        if let Some(p) = reprojected {
            imgproc::circle(img, pt(p), r, colour(CYAN), 2, imgproc::LINE_AA, 0)
                .cv("drawing the reprojection")?;
        }
    }
    Ok(())
}

fn status_line(res: &FrameResult, base_frame: bool) -> String {
    let frame = if base_frame { "base" } else { "camera" };
    match (res.position_m, res.lost) {
        (Some(p), _) => format!(
            "frame {}  VALID  {frame} x {:.2} y {:.2} z {:.2} mm  residual {:.2} px",
            res.index,
            p[0] * 1e3,
            p[1] * 1e3,
            p[2] * 1e3,
            res.triangulation.map_or(f64::NAN, |t| t.residual_px)
        ),
        (None, Some(l)) => match res.triangulation {
            Some(t) => format!(
                "frame {}  LOST ({})  residual {:.2} px",
                res.index,
                l.label(),
                t.residual_px
            ),
            None => format!("frame {}  LOST ({})", res.index, l.label()),
        },
        (None, None) => format!("frame {}", res.index),
    }
}

/// Side of the magnified inset in the preview, pixels, and its magnification.
const INSET_PX: i32 = 240;
const ZOOM: i32 = 4;

/// A `ZOOM`x magnified square of the annotated full-resolution image around `centre`.
fn inset(src: &Mat, centre: [f64; 2]) -> Result<Option<Mat>, TrackError> {
    let side = INSET_PX / ZOOM;
    if src.cols() < side || src.rows() < side {
        return Ok(None);
    }
    let x = (centre[0].round() as i32 - side / 2).clamp(0, src.cols() - side);
    let y = (centre[1].round() as i32 - side / 2).clamp(0, src.rows() - side);
    let roi = Mat::roi(src, core::Rect::new(x, y, side, side)).cv("cutting the inset")?;
    let mut big = Mat::default();
    imgproc::resize(
        &roi,
        &mut big,
        Size::new(INSET_PX, INSET_PX),
        0.0,
        0.0,
        imgproc::INTER_NEAREST,
    )
    .cv("magnifying the inset")?;
    Ok(Some(big))
}

/// Pastes an inset at (x, y) of `dst` with a white frame, if it fits.
fn paste(dst: &mut Mat, img: &Mat, x: i32, y: i32) -> Result<(), TrackError> {
    if x < 0 || y < 0 || x + img.cols() > dst.cols() || y + img.rows() > dst.rows() {
        return Ok(());
    }
    let rect = core::Rect::new(x, y, img.cols(), img.rows());
    {
        let mut roi = Mat::roi_mut(dst, rect).cv("placing the inset")?;
        img.copy_to(&mut roi).cv("placing the inset")?;
    }
    imgproc::rectangle(dst, rect, Scalar::all(255.0), 1, imgproc::LINE_8, 0).cv("framing the inset")
}

/// The annotated side-by-side image (scaled), as written by [`PreviewWriter::write`].
pub fn annotate(
    frame: &StereoFrame,
    res: &FrameResult,
    tracker: &Tracker,
    scale: f64,
) -> Result<Mat, TrackError> {
    let mut l = frame.left.clone();
    let mut r = frame.right.clone();
    let rep = res.triangulation.map(|t| t.reprojected_px);
    draw_detection(&mut l, res.left.as_ref(), rep.map(|p| p[0]))?;
    draw_detection(&mut r, res.right.as_ref(), rep.map(|p| p[1]))?;
    let insets = [
        match res.left.as_ref().and_then(|d| d.marker.as_ref()) {
            Some(m) => inset(&l, m.centroid_px)?,
            None => None,
        },
        match res.right.as_ref().and_then(|d| d.marker.as_ref()) {
            Some(m) => inset(&r, m.centroid_px)?,
            None => None,
        },
    ];
    let mut both = Mat::default();
    let pair: Vector<Mat> = Vector::from_iter([l, r]);
    core::hconcat(&pair, &mut both).cv("joining the two views")?;
    let mut out = Mat::default();
    imgproc::resize(
        &both,
        &mut out,
        Size::new(0, 0),
        scale,
        scale,
        imgproc::INTER_AREA,
    )
    .cv("scaling the preview")?;
    let text = status_line(res, tracker.reports_base_frame());
    let c = if res.lost.is_some() { RED } else { GREEN };
    let bar = core::Rect::new(0, 0, out.cols(), 30);
    imgproc::rectangle(
        &mut out,
        bar,
        Scalar::all(0.0),
        imgproc::FILLED,
        imgproc::LINE_8,
        0,
    )
    .cv("drawing the status bar")?;
    imgproc::put_text(
        &mut out,
        &text,
        Point::new(8, 21),
        imgproc::FONT_HERSHEY_SIMPLEX,
        0.6,
        colour(c),
        1,
        imgproc::LINE_AA,
        false,
    )
    .cv("writing the status text")?;
    for (k, img) in insets.iter().enumerate() {
        if let Some(img) = img {
            let (x, y) = (k as i32 * out.cols() / 2 + 8, out.rows() - INSET_PX - 8);
            paste(&mut out, img, x, y)?;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracker::LostReason;

    #[test]
    fn status_lines_say_valid_or_why_lost() {
        let mut res = FrameResult {
            index: 7,
            capture_time_ns: 0,
            left: None,
            right: None,
            triangulation: None,
            position_m: Some([0.001, -0.002, 0.15]),
            lost: None,
            covariance_m2: None,
        };
        let s = status_line(&res, true);
        assert!(
            s.contains("VALID") && s.contains("base") && s.contains("z 150.00 mm"),
            "{s}"
        );
        res.position_m = None;
        res.lost = Some(LostReason::NotDetected {
            left: false,
            right: true,
        });
        let s = status_line(&res, false);
        assert!(s.contains("LOST (not_detected_right)"), "{s}");
    }
}
