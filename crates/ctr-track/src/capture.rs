//! Frame capture from two cameras (OpenCV videoio), two video files, two directories of images or frames in
//! memory, with capture timestamps.
//!
//! A source is written `camera:N` (device index N, V4L2), a video file path, or a directory of images (`.png`,
//! `.jpg`, `.jpeg`, `.bmp`, `.tif`, `.tiff`, read in file-name order). Cameras are triggered together: both are
//! `grab()`bed first, then both frames `retrieve()`d, and each grab is timestamped on one monotonic clock (ns since
//! the [`StereoSource`] was opened); the pair's capture time is the mean of the two, and their difference is the
//! pair's skew. A live camera that fails to deliver a frame produces [`CaptureEvent::Missed`] (the tracker sends a
//! "lost" datagram for it); file sources end the stream instead.

use crate::config::CaptureConfig;
use crate::detect::describe_mat;
use crate::error::{CvContext, TrackError};
use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where one camera's frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// A camera by device index (`camera:N`).
    Camera(i32),
    /// A video file.
    Video(PathBuf),
    /// A directory of image files, read in name order.
    Images(PathBuf),
}

/// Image file extensions read from an image directory (lower case).
pub const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff"];

impl SourceSpec {
    /// Parses `camera:N`, a directory or a file; `camera` (`left`/`right`) names it in errors.
    pub fn parse(spec: &str, camera: &'static str) -> Result<Self, TrackError> {
        let err = |detail: String| TrackError::SourceOpen {
            camera,
            source_spec: spec.to_owned(),
            detail,
        };
        if let Some(n) = spec.strip_prefix("camera:") {
            return n
                .parse::<i32>()
                .ok()
                .filter(|n| (0..=255).contains(n))
                .map(SourceSpec::Camera)
                .ok_or_else(|| err(format!("camera index {n:?} is not an integer in 0..=255")));
        }
        let p = Path::new(spec);
        if p.is_dir() {
            Ok(SourceSpec::Images(p.to_owned()))
        } else if p.is_file() {
            Ok(SourceSpec::Video(p.to_owned()))
        } else {
            Err(err(
                "no such file or directory; expected camera:N, a video file or a directory of images".to_owned(),
            ))
        }
    }

    /// True for cameras (frames can be missed; timing is real).
    pub fn is_live(&self) -> bool {
        matches!(self, SourceSpec::Camera(_))
    }
}

enum Backend {
    Capture(Box<VideoCapture>),
    Images { files: Vec<PathBuf>, next: usize },
    Frames(VecDeque<Mat>),
}

/// What one grab produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Grab {
    Ok,
    Failed,
    End,
}

/// One camera's frame source.
pub struct FrameSource {
    camera: &'static str,
    spec: String,
    backend: Backend,
    live: bool,
    pending_file: Option<PathBuf>,
    pending_frame: Option<Mat>,
}

impl std::fmt::Debug for FrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSource")
            .field("camera", &self.camera)
            .field("spec", &self.spec)
            .field("live", &self.live)
            .finish()
    }
}

impl FrameSource {
    /// Opens a source; cameras get the configured size and rate requested (the frames' real size is checked
    /// against the calibration later). Errors: a source that cannot be opened (named, with what is accepted),
    /// an empty image directory.
    pub fn open(
        spec: &SourceSpec,
        camera: &'static str,
        cfg: &CaptureConfig,
    ) -> Result<Self, TrackError> {
        let label = match spec {
            SourceSpec::Camera(n) => format!("camera:{n}"),
            SourceSpec::Video(p) | SourceSpec::Images(p) => p.display().to_string(),
        };
        let open_err = |detail: String| TrackError::SourceOpen {
            camera,
            source_spec: label.clone(),
            detail,
        };
        let backend = match spec {
            SourceSpec::Camera(n) => {
                let mut cap = VideoCapture::new(*n, videoio::CAP_V4L2).cv("opening a camera")?;
                if !cap.is_opened().cv("opening a camera")? {
                    return Err(open_err(format!(
                        "no camera at /dev/video{n} could be opened (check `v4l2-ctl --list-devices`)"
                    )));
                }
                for (prop, v) in [
                    (videoio::CAP_PROP_FRAME_WIDTH, f64::from(cfg.width_px)),
                    (videoio::CAP_PROP_FRAME_HEIGHT, f64::from(cfg.height_px)),
                    (videoio::CAP_PROP_FPS, cfg.fps),
                    (videoio::CAP_PROP_BUFFERSIZE, 1.0),
                ] {
                    // Not every driver supports every property; the frames' real size is checked later.
                    let _ = cap.set(prop, v);
                }
                Backend::Capture(Box::new(cap))
            }
            SourceSpec::Video(p) => {
                let cap =
                    VideoCapture::from_file(p, videoio::CAP_ANY).cv("opening a video file")?;
                if !cap.is_opened().cv("opening a video file")? {
                    return Err(open_err(
                        "OpenCV cannot decode this file as a video (is it a video? codecs come from FFmpeg)"
                            .to_owned(),
                    ));
                }
                Backend::Capture(Box::new(cap))
            }
            SourceSpec::Images(dir) => {
                let rd = std::fs::read_dir(dir).map_err(|source| TrackError::Io {
                    action: "listing",
                    path: dir.clone(),
                    source,
                })?;
                let mut files: Vec<PathBuf> = rd
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| {
                        p.is_file()
                            && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                                IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str())
                            })
                    })
                    .collect();
                files.sort();
                if files.is_empty() {
                    return Err(open_err(format!(
                        "the directory has no image files (extensions {})",
                        IMAGE_EXTENSIONS.join(", ")
                    )));
                }
                Backend::Images { files, next: 0 }
            }
        };
        Ok(FrameSource {
            camera,
            spec: label,
            backend,
            live: spec.is_live(),
            pending_file: None,
            pending_frame: None,
        })
    }

    /// A source that replays frames held in memory (tests, library users).
    pub fn from_frames(camera: &'static str, frames: Vec<Mat>) -> Self {
        FrameSource {
            camera,
            spec: "<memory>".to_owned(),
            backend: Backend::Frames(frames.into()),
            live: false,
            pending_file: None,
            pending_frame: None,
        }
    }

    /// The source as given (`camera:0`, a path, `<memory>`).
    pub fn spec(&self) -> &str {
        &self.spec
    }

    /// True for cameras.
    pub fn is_live(&self) -> bool {
        self.live
    }

    /// Number of frames when known in advance (image directories and memory), else `None`.
    pub fn len_hint(&self) -> Option<usize> {
        match &self.backend {
            Backend::Images { files, next } => Some(files.len() - next),
            Backend::Frames(f) => Some(f.len()),
            Backend::Capture(_) => None,
        }
    }

    fn grab(&mut self) -> Result<Grab, TrackError> {
        match &mut self.backend {
            Backend::Capture(cap) => {
                let ok = cap.grab().cv("grabbing a frame")?;
                Ok(match (ok, self.live) {
                    (true, _) => Grab::Ok,
                    (false, true) => Grab::Failed,
                    (false, false) => Grab::End,
                })
            }
            Backend::Images { files, next } => match files.get(*next) {
                Some(p) => {
                    self.pending_file = Some(p.clone());
                    *next += 1;
                    Ok(Grab::Ok)
                }
                None => Ok(Grab::End),
            },
            Backend::Frames(q) => match q.pop_front() {
                Some(m) => {
                    self.pending_frame = Some(m);
                    Ok(Grab::Ok)
                }
                None => Ok(Grab::End),
            },
        }
    }

    fn retrieve(&mut self, index: u64) -> Result<Mat, TrackError> {
        let frame = match &mut self.backend {
            Backend::Capture(cap) => {
                let mut m = Mat::default();
                let ok = cap.retrieve(&mut m, 0).cv("retrieving a frame")?;
                if !ok || m.empty() {
                    return Err(TrackError::BadFrame {
                        camera: self.camera,
                        frame: index,
                        detail: format!("{} delivered an empty frame", self.spec),
                    });
                }
                m
            }
            Backend::Images { .. } => {
                let p = self.pending_file.take().unwrap_or_default();
                let m =
                    imgcodecs::imread(&p, imgcodecs::IMREAD_COLOR).cv("reading an image file")?;
                if m.empty() {
                    return Err(TrackError::BadFrame {
                        camera: self.camera,
                        frame: index,
                        detail: format!("{} is not a readable image", p.display()),
                    });
                }
                m
            }
            Backend::Frames(_) => self.pending_frame.take().unwrap_or_default(),
        };
        if frame.empty() || frame.typ() != opencv::core::CV_8UC3 {
            return Err(TrackError::BadFrame {
                camera: self.camera,
                frame: index,
                detail: format!(
                    "frame is {}; expected a non-empty 8-bit 3-channel BGR image (CV_8UC3)",
                    describe_mat(&frame)
                ),
            });
        }
        Ok(frame)
    }
}

/// One synchronised stereo pair.
#[derive(Debug)]
pub struct StereoFrame {
    /// Frame index (0-based, counts missed frames too).
    pub index: u64,
    /// Capture time (mean of the two grabs), ns on the source's monotonic clock.
    pub capture_time_ns: u64,
    /// Time between the two grabs, ns.
    pub skew_ns: u64,
    /// Left image (BGR, `CV_8UC3`).
    pub left: Mat,
    /// Right image (BGR, `CV_8UC3`).
    pub right: Mat,
}

/// What [`StereoSource::next_event`] produced.
#[derive(Debug)]
pub enum CaptureEvent {
    /// A pair of frames.
    Frame(StereoFrame),
    /// A live camera failed to deliver this frame.
    Missed {
        /// Frame index.
        index: u64,
        /// Time of the failed grab, ns.
        capture_time_ns: u64,
        /// Which camera failed (`left`/`right`).
        camera: &'static str,
    },
}

/// Two frame sources triggered together.
#[derive(Debug)]
pub struct StereoSource {
    left: FrameSource,
    right: FrameSource,
    origin: Instant,
    index: u64,
    missed_in_a_row: u32,
    max_missed: u32,
    period: Option<Duration>,
    next_due: Option<Instant>,
}

impl StereoSource {
    /// Opens both sources from their specs (see the module docs).
    pub fn open(
        left: &SourceSpec,
        right: &SourceSpec,
        cfg: &CaptureConfig,
    ) -> Result<Self, TrackError> {
        cfg.validate()?;
        Ok(Self::from_sources(
            FrameSource::open(left, "left", cfg)?,
            FrameSource::open(right, "right", cfg)?,
            cfg,
        ))
    }

    /// Pairs two opened sources.
    pub fn from_sources(left: FrameSource, right: FrameSource, cfg: &CaptureConfig) -> Self {
        StereoSource {
            left,
            right,
            origin: Instant::now(),
            index: 0,
            missed_in_a_row: 0,
            max_missed: cfg.max_missed_frames,
            period: None,
            next_due: None,
        }
    }

    /// Replays recorded (file or memory) sources at `rate_hz` instead of as fast as possible; ignored for
    /// cameras, which set their own pace.
    pub fn pace(&mut self, rate_hz: Option<f64>) {
        self.period = rate_hz
            .filter(|r| r.is_finite() && *r > 0.0)
            .map(|r| Duration::from_secs_f64(1.0 / r));
    }

    /// True when both sources are cameras.
    pub fn is_live(&self) -> bool {
        self.left.is_live() && self.right.is_live()
    }

    /// The two sources.
    pub fn sources(&self) -> (&FrameSource, &FrameSource) {
        (&self.left, &self.right)
    }

    /// Nanoseconds since the source was opened (the capture-time clock).
    pub fn clock_ns(&self) -> u64 {
        self.origin.elapsed().as_nanos() as u64
    }

    /// The next pair, a missed frame of a live camera, or `None` at the end of a recorded source. Errors: a
    /// camera that missed more than `capture.max_missed_frames` frames in a row, unreadable or non-BGR frames
    /// (camera and frame named), OpenCV failures.
    pub fn next_event(&mut self) -> Result<Option<CaptureEvent>, TrackError> {
        if let Some(p) = self.period.filter(|_| !self.is_live()) {
            let now = Instant::now();
            let due = *self.next_due.get_or_insert(now);
            if due > now {
                std::thread::sleep(due - now);
            }
            self.next_due = Some(due.max(now) + p);
        }
        let index = self.index;
        let gl = self.left.grab()?;
        let tl = self.clock_ns();
        let gr = self.right.grab()?;
        let tr = self.clock_ns();
        if gl == Grab::End || gr == Grab::End {
            return Ok(None);
        }
        self.index += 1;
        let failed = match (gl, gr) {
            (Grab::Failed, _) => Some((self.left.camera, tl)),
            (_, Grab::Failed) => Some((self.right.camera, tr)),
            _ => None,
        };
        if let Some((camera, t)) = failed {
            self.missed_in_a_row += 1;
            if self.missed_in_a_row > self.max_missed {
                return Err(TrackError::CaptureLost {
                    camera,
                    failures: self.missed_in_a_row,
                    limit: self.max_missed,
                });
            }
            return Ok(Some(CaptureEvent::Missed {
                index,
                capture_time_ns: t,
                camera,
            }));
        }
        self.missed_in_a_row = 0;
        let left = self.left.retrieve(index)?;
        let right = self.right.retrieve(index)?;
        Ok(Some(CaptureEvent::Frame(StereoFrame {
            index,
            capture_time_ns: tl / 2 + tr / 2,
            skew_ns: tr.abs_diff(tl),
            left,
            right,
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{CV_8UC1, CV_8UC3, Scalar};

    fn img(v: f64) -> Mat {
        Mat::new_rows_cols_with_default(4, 6, CV_8UC3, Scalar::all(v)).unwrap()
    }

    #[test]
    fn memory_pairs_in_order_with_increasing_times() {
        let cfg = CaptureConfig::default();
        let mut s = StereoSource::from_sources(
            FrameSource::from_frames("left", vec![img(1.0), img(2.0)]),
            FrameSource::from_frames("right", vec![img(3.0), img(4.0), img(5.0)]),
            &cfg,
        );
        let mut last = 0;
        for i in 0..2 {
            match s.next_event().unwrap() {
                Some(CaptureEvent::Frame(f)) => {
                    assert_eq!(f.index, i);
                    assert!(f.capture_time_ns >= last);
                    last = f.capture_time_ns;
                    assert_eq!(
                        *f.left.at_2d::<opencv::core::Vec3b>(0, 0).unwrap(),
                        [1 + i as u8; 3].into()
                    );
                }
                other => panic!("{other:?}"),
            }
        }
        assert!(
            s.next_event().unwrap().is_none(),
            "ends with the shorter source"
        );
    }

    #[test]
    fn pacing_holds_the_rate() {
        let cfg = CaptureConfig::default();
        let mut s = StereoSource::from_sources(
            FrameSource::from_frames("left", vec![img(0.0); 4]),
            FrameSource::from_frames("right", vec![img(0.0); 4]),
            &cfg,
        );
        s.pace(Some(100.0));
        let t0 = Instant::now();
        while s.next_event().unwrap().is_some() {}
        assert!(
            t0.elapsed() >= Duration::from_millis(29),
            "{:?}",
            t0.elapsed()
        );
    }

    #[test]
    fn grey_frames_are_rejected_with_camera_and_index() {
        let cfg = CaptureConfig::default();
        let grey = Mat::new_rows_cols_with_default(4, 6, CV_8UC1, Scalar::all(0.0)).unwrap();
        let mut s = StereoSource::from_sources(
            FrameSource::from_frames("left", vec![img(0.0), img(0.0)]),
            FrameSource::from_frames("right", vec![img(0.0), grey]),
            &cfg,
        );
        assert!(s.next_event().unwrap().is_some());
        let e = s.next_event().unwrap_err().to_string();
        assert!(
            e.contains("right frame 1") && e.contains("6x4 CV_8UC1"),
            "{e}"
        );
    }

    #[test]
    fn specs_parse_or_explain() {
        assert_eq!(
            SourceSpec::parse("camera:2", "left").unwrap(),
            SourceSpec::Camera(2)
        );
        let e = SourceSpec::parse("camera:x", "left")
            .unwrap_err()
            .to_string();
        assert!(e.contains("left") && e.contains("0..=255"), "{e}");
        let e = SourceSpec::parse("/nonexistent/video.avi", "right")
            .unwrap_err()
            .to_string();
        assert!(e.contains("right") && e.contains("camera:N"), "{e}");
        let dir = std::env::temp_dir();
        assert!(matches!(
            SourceSpec::parse(dir.to_str().unwrap(), "left").unwrap(),
            SourceSpec::Images(_)
        ));
    }

    #[test]
    fn empty_image_directory_and_bad_image_files_are_errors() {
        let dir = std::env::temp_dir().join(format!("ctr-track-cap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = CaptureConfig::default();
        let e = FrameSource::open(&SourceSpec::Images(dir.clone()), "left", &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no image files"), "{e}");
        std::fs::write(dir.join("000.png"), b"not a png").unwrap();
        let mut s = StereoSource::from_sources(
            FrameSource::open(&SourceSpec::Images(dir.clone()), "left", &cfg).unwrap(),
            FrameSource::from_frames("right", vec![img(0.0)]),
            &cfg,
        );
        let e = s.next_event().unwrap_err().to_string();
        assert!(
            e.contains("left frame 0")
                && e.contains("000.png")
                && e.contains("not a readable image"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
