//! Frame capture from two cameras (OpenCV videoio), two video files, two directories of images or frames in
//! memory, with capture timestamps.
//!
//! A source is written `camera:N` (device index N, V4L2), a video file path, or a directory of images (`.png`,
//! `.jpg`, `.jpeg`, `.bmp`, `.tif`, `.tiff`).
//!
//! # Pairing
//! * Cameras and videos: the n-th frame of one with the n-th frame of the other. Two videos (or a video and an
//!   image directory) whose frame counts differ (OpenCV's `CAP_PROP_FRAME_COUNT`, the container's figure) are
//!   refused at open, both counts named.
//! * Two image directories: by frame key ([`frame_key`], [`PAIRING_RULE`]): the file name without extension,
//!   lower-cased, with a camera token (`left`, `right`, `l`, `r`, `cam0`, `cam1`) removed and numbers without
//!   leading zeros, so `left_0001.png` pairs with `right_0001.jpg` and with `1_R.png`, and `frame_000001.jpg` with
//!   `frame_000001.jpg` (what `ctr-track synth` writes).
//!   Pairs are processed in natural key order (digit runs compared as numbers: `frame_9` before `frame_10`).
//!   Before any frame is processed, an image file without a partner (a missing file, a stray `Thumbs.JPG`, ten
//!   files fewer on one side) refuses the pair of directories, naming the files and the rule; so do two files of
//!   one directory with the same key. Hidden files (`.name`), subdirectories and files without an image extension
//!   (`Thumbs.db`, `notes.txt`) are ignored and listed in [`StereoSource::notes`].
//!
//! # Capture, in parallel
//! The two cameras are served by two threads per frame: each grabs, stamps and retrieves (decodes) its own frame,
//! so the grabs are as close together as the threads start and the two decodes overlap (a 1080p JPEG or MJPEG
//! frame: about 10 ms in OpenCV, about 7 ms for a JPEG file on the `zune-jpeg` fast path). The pair's capture
//! time is the mean of the two stamps, their difference the pair's skew.
//!
//! # Clocks ([`CaptureClock`])
//! * Cameras (either side live): **UNIX time** (`CLOCK_REALTIME`, ns since 1970-01-01 UTC) read when `grab()`
//!   returns, a clock the robot PC shares through NTP/PTP; send with a [`stamp_sender`]-configured sender so the
//!   datagrams carry `FLAG_UNIX_TIME` and the receiver can measure latency.
//! * Video files, image directories, memory: the tracker's **monotonic** clock (ns since the source was opened),
//!   read when the frame is taken from the source (before the file is read and decoded); the datagram flag stays
//!   clear and the receiver estimates the offset.
//! * [`StereoSource::set_clock`] (`ctr-track run --clock`) overrides either choice.
//!
//! # Lost frames
//! A frame that cannot be had is one lost frame, not the end of the run: a live camera that delivers nothing or an
//! empty frame, a video frame that does not decode, an image file that is empty, truncated (a JPEG without its
//! end-of-image marker) or not an image, all produce [`CaptureEvent::Missed`] (the tracker sends a "lost" datagram
//! for it) and a [`MissedFrame`] with the reason to the [`StereoSource::set_miss_log`] hook. More than
//! `capture.max_missed_frames` in a row end the run with [`TrackError::CaptureLost`]. A frame that decodes but is
//! not 8-bit BGR (memory frames, odd camera drivers) is an error.

mod clock;
mod jpeg;
mod pairing;

pub use clock::{CaptureClock, stamp_sender};
pub use pairing::{PAIRING_RULE, SIDE_TOKENS, frame_key, natural_cmp};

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
    /// A directory of image files, paired with the other directory by frame key (module docs).
    Images(PathBuf),
}

/// Image file extensions read from an image directory (lower case; matched case-insensitively).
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
    /// `buf` holds the file being decoded, reused frame after frame.
    Images {
        files: Vec<PathBuf>,
        next: usize,
        buf: Vec<u8>,
    },
    Frames(VecDeque<Mat>),
}

/// What one camera produced for one frame.
#[derive(Debug)]
enum Shot {
    /// A recorded source has no more frames.
    End,
    /// No usable frame: stamp and reason.
    Missed { t_ns: u64, reason: String },
    /// A BGR frame and its stamp.
    Frame { t_ns: u64, mat: Mat },
}

/// One camera's frame source.
pub struct FrameSource {
    camera: &'static str,
    spec: String,
    backend: Backend,
    live: bool,
    notes: Vec<String>,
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
    /// against the calibration later); an image directory alone is read in natural frame-key order. Errors: a
    /// source that cannot be opened (named, with what is accepted), an image directory without image files or
    /// with two files of one frame key.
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
                let listing = pairing::list_dir(dir, camera)?;
                let files = listing
                    .in_order()
                    .into_iter()
                    .map(|(_, p)| p.to_owned())
                    .collect();
                let notes = ignored_notes(camera, &listing);
                return Ok(FrameSource {
                    notes,
                    ..Self::from_files(camera, dir, files)
                });
            }
        };
        Ok(FrameSource {
            camera,
            spec: label,
            backend,
            live: spec.is_live(),
            notes: Vec::new(),
        })
    }

    /// A source that reads these image files in this order (the pairing is the caller's).
    fn from_files(camera: &'static str, dir: &Path, files: Vec<PathBuf>) -> Self {
        FrameSource {
            camera,
            spec: dir.display().to_string(),
            backend: Backend::Images {
                files,
                next: 0,
                buf: Vec::new(),
            },
            live: false,
            notes: Vec::new(),
        }
    }

    /// A source that replays frames held in memory (tests, library users).
    pub fn from_frames(camera: &'static str, frames: Vec<Mat>) -> Self {
        FrameSource {
            camera,
            spec: "<memory>".to_owned(),
            backend: Backend::Frames(frames.into()),
            live: false,
            notes: Vec::new(),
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

    /// What opening the source left out, one line each (`left: ignored DIR/Thumbs.db (not an image file ...)`).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Number of frames left when known in advance: image directories and memory exactly, video files as OpenCV
    /// reports them (`CAP_PROP_FRAME_COUNT`, the container's figure, counted from the start); `None` for cameras
    /// and videos without a count.
    pub fn len_hint(&self) -> Option<usize> {
        match &self.backend {
            Backend::Images { files, next, .. } => Some(files.len() - next),
            Backend::Frames(f) => Some(f.len()),
            Backend::Capture(_) if self.live => None,
            Backend::Capture(cap) => cap
                .get(videoio::CAP_PROP_FRAME_COUNT)
                .ok()
                .filter(|n| n.is_finite() && *n >= 1.0)
                .map(|n| n.round() as usize),
        }
    }

    /// Takes this camera's next frame: grab, stamp on `clock`, retrieve or decode. Errors: OpenCV failures and
    /// decoded frames that are not 8-bit BGR (camera and frame named); everything else unusable is a
    /// [`Shot::Missed`] with the reason.
    fn shoot(&mut self, index: u64, clock: CaptureClock) -> Result<Shot, TrackError> {
        let mat = match &mut self.backend {
            Backend::Capture(cap) => {
                let ok = cap.grab().cv("grabbing a frame")?;
                let t_ns = clock.now_ns();
                if !ok {
                    if !self.live {
                        return Ok(Shot::End);
                    }
                    let reason = format!("{} delivered no frame (grab failed)", self.spec);
                    return Ok(Shot::Missed { t_ns, reason });
                }
                let mut m = Mat::default();
                let ok = cap.retrieve(&mut m, 0).cv("retrieving a frame")?;
                if !ok || m.empty() {
                    let reason = format!("{} delivered an empty or undecodable frame", self.spec);
                    return Ok(Shot::Missed { t_ns, reason });
                }
                (t_ns, m)
            }
            Backend::Images { files, next, buf } => {
                let Some(p) = files.get(*next) else {
                    return Ok(Shot::End);
                };
                *next += 1;
                let t_ns = clock.now_ns();
                match read_image(p, buf) {
                    Ok(m) => return Ok(Shot::Frame { t_ns, mat: m }),
                    Err(why) => {
                        let reason = format!("{} {why}", p.display());
                        return Ok(Shot::Missed { t_ns, reason });
                    }
                }
            }
            Backend::Frames(q) => match q.pop_front() {
                Some(m) => (clock.now_ns(), m),
                None => return Ok(Shot::End),
            },
        };
        let (t_ns, mat) = mat;
        if mat.empty() || mat.typ() != opencv::core::CV_8UC3 {
            return Err(TrackError::BadFrame {
                camera: self.camera,
                frame: index,
                detail: format!(
                    "frame is {}; expected a non-empty 8-bit 3-channel BGR image (CV_8UC3)",
                    describe_mat(&mat)
                ),
            });
        }
        Ok(Shot::Frame { t_ns, mat })
    }
}

fn ignored_notes(camera: &str, listing: &pairing::Listing) -> Vec<String> {
    listing
        .ignored
        .iter()
        .map(|(p, why)| format!("{camera}: ignored {} ({why})", p.display()))
        .collect()
}

/// True unless `b` is a JPEG cut short: its header segments are walked to the first start-of-scan marker
/// (`FF DA`), and an end-of-image marker (`FF D9`) must follow it (neither byte pair can occur inside
/// entropy-coded data, so only a complete file has one there; the search runs from the end, so a complete file
/// costs a few comparisons). Non-JPEG data and headers too odd to walk pass: the decoder judges those.
fn jpeg_is_complete(b: &[u8]) -> bool {
    if !b.starts_with(&[0xFF, 0xD8]) {
        return true;
    }
    let mut pos = 2;
    let sos = loop {
        while b.get(pos) == Some(&0xFF) && b.get(pos + 1) == Some(&0xFF) {
            pos += 1; // fill bytes
        }
        match (b.get(pos), b.get(pos + 1)) {
            (Some(0xFF), Some(0xDA)) => break pos,
            (Some(0xFF), Some(0x01 | 0xD0..=0xD7)) => pos += 2,
            (Some(0xFF), Some(_)) => match (b.get(pos + 2), b.get(pos + 3)) {
                (Some(&hi), Some(&lo)) => pos += 2 + usize::from(u16::from_be_bytes([hi, lo])),
                _ => return false,
            },
            (Some(0xFF), None) | (None, _) => return false,
            (Some(_), _) => return true,
        }
    };
    b[sos..].windows(2).rev().any(|w| w == [0xFF, 0xD9])
}

/// Reads (into `buf`, reused between frames) and decodes one image file to 8-bit BGR, or says why it cannot be a
/// frame. Plain JPEGs are decoded by [`jpeg::decode_bgr`] (the fast path), everything else by OpenCV.
fn read_image(p: &Path, buf: &mut Vec<u8>) -> Result<Mat, String> {
    use std::io::Read;
    buf.clear();
    std::fs::File::open(p)
        .and_then(|mut f| f.read_to_end(buf))
        .map_err(|e| format!("cannot be read ({e})"))?;
    let bytes = &buf[..];
    if bytes.is_empty() {
        return Err("is an empty (0-byte) file".to_owned());
    }
    if !jpeg_is_complete(bytes) {
        return Err("is a truncated JPEG (no end-of-image marker after the image data)".to_owned());
    }
    if let Some(m) = jpeg::decode_bgr(bytes) {
        return Ok(m);
    }
    let encoded = Mat::from_slice(bytes).map_err(|e| format!("cannot be decoded ({e})"))?;
    let m = imgcodecs::imdecode(&encoded, imgcodecs::IMREAD_COLOR)
        .map_err(|e| format!("cannot be decoded ({e})"))?;
    if m.empty() || m.typ() != opencv::core::CV_8UC3 {
        return Err(format!(
            "is not a readable image (OpenCV cannot decode its {} bytes; expected a {} file)",
            bytes.len(),
            IMAGE_EXTENSIONS.join("/")
        ));
    }
    Ok(m)
}

/// One synchronised stereo pair.
#[derive(Debug)]
pub struct StereoFrame {
    /// Frame index (0-based, counts missed frames too).
    pub index: u64,
    /// Capture time (mean of the two stamps), ns on the source's [`CaptureClock`].
    pub capture_time_ns: u64,
    /// Time between the two stamps, ns.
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
    /// A camera delivered no usable frame for this index (live camera failure, undecodable video frame,
    /// unreadable image file); the reason goes to [`StereoSource::set_miss_log`].
    Missed {
        /// Frame index.
        index: u64,
        /// Stamp of the failed frame, ns on the source's [`CaptureClock`].
        capture_time_ns: u64,
        /// Which camera failed (`left`/`right`; `left` when both did).
        camera: &'static str,
    },
}

/// A lost frame with its reason, as given to the [`StereoSource::set_miss_log`] hook.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MissedFrame {
    /// Frame index.
    pub index: u64,
    /// Stamp of the failed frame, ns on the source's [`CaptureClock`].
    pub capture_time_ns: u64,
    /// Which camera failed (`left`/`right`; `left` when both did).
    pub camera: &'static str,
    /// What was wrong, with the file or device (`DIR/0007.png is an empty (0-byte) file`); both cameras' reasons
    /// when both failed.
    pub reason: String,
}

/// When a pair was captured and when both its frames were ready (decoded), as given to the
/// [`StereoSource::set_timing_log`] hook.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameTiming {
    /// Frame index.
    pub index: u64,
    /// The pair's capture time, ns on the source's [`CaptureClock`].
    pub capture_time_ns: u64,
    /// When both frames were retrieved/decoded, ns on the same clock.
    pub ready_ns: u64,
}

/// A hook that receives every lost frame with its reason.
pub type MissLog = Box<dyn FnMut(&MissedFrame) + Send>;
/// A hook that receives every pair's capture and ready times.
pub type TimingLog = Box<dyn FnMut(&FrameTiming) + Send>;

/// Two frame sources triggered together.
pub struct StereoSource {
    left: FrameSource,
    right: FrameSource,
    clock: CaptureClock,
    index: u64,
    missed_in_a_row: u32,
    max_missed: u32,
    missed_total: u64,
    period: Option<Duration>,
    next_due: Option<Instant>,
    notes: Vec<String>,
    miss_log: Option<MissLog>,
    timing_log: Option<TimingLog>,
}

impl std::fmt::Debug for StereoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StereoSource")
            .field("left", &self.left)
            .field("right", &self.right)
            .field("clock", &self.clock)
            .field("index", &self.index)
            .field("missed_total", &self.missed_total)
            .finish()
    }
}

impl StereoSource {
    /// Opens both sources from their specs and pairs them (module docs: pairing, clocks). Errors: invalid
    /// `cfg`, a source that cannot be opened, image directories whose files do not pair up by frame key (every
    /// file without a partner named, up to five per side), two recorded sources with different frame counts.
    /// Nothing is read from the frames yet.
    pub fn open(
        left: &SourceSpec,
        right: &SourceSpec,
        cfg: &CaptureConfig,
    ) -> Result<Self, TrackError> {
        cfg.validate()?;
        let (l, r) = match (left, right) {
            (SourceSpec::Images(ld), SourceSpec::Images(rd)) => {
                let ll = pairing::list_dir(ld, "left")?;
                let rl = pairing::list_dir(rd, "right")?;
                let (lf, rf) = pairing::pair(&ll, &rl, ld, rd)?.into_iter().unzip();
                let l = FrameSource {
                    notes: ignored_notes("left", &ll),
                    ..FrameSource::from_files("left", ld, lf)
                };
                let r = FrameSource {
                    notes: ignored_notes("right", &rl),
                    ..FrameSource::from_files("right", rd, rf)
                };
                (l, r)
            }
            _ => {
                let l = FrameSource::open(left, "left", cfg)?;
                let r = FrameSource::open(right, "right", cfg)?;
                if let (Some(nl), Some(nr)) = (l.len_hint(), r.len_hint())
                    && nl != nr
                {
                    return Err(TrackError::SourceOpen {
                        camera: if nl < nr { "left" } else { "right" },
                        source_spec: if nl < nr {
                            l.spec.clone()
                        } else {
                            r.spec.clone()
                        },
                        detail: format!(
                            "the two sources have different frame counts (left {} has {nl}, right {} has {nr}; \
                             video counts are OpenCV's CAP_PROP_FRAME_COUNT); frames are paired by index, so \
                             trim the longer one to the same frames",
                            l.spec, r.spec
                        ),
                    });
                }
                (l, r)
            }
        };
        Ok(Self::from_sources(l, r, cfg))
    }

    /// Pairs two opened sources by index as they are (no count check; a recorded pair ends with the shorter
    /// source), with the default clock for their kinds ([`CaptureClock::for_liveness`]: UNIX time when either is
    /// live).
    pub fn from_sources(left: FrameSource, right: FrameSource, cfg: &CaptureConfig) -> Self {
        let clock = CaptureClock::for_liveness(left.is_live() || right.is_live());
        let notes = left.notes.iter().chain(&right.notes).cloned().collect();
        StereoSource {
            left,
            right,
            clock,
            index: 0,
            missed_in_a_row: 0,
            max_missed: cfg.max_missed_frames,
            missed_total: 0,
            period: None,
            next_due: None,
            notes,
            miss_log: None,
            timing_log: None,
        }
    }

    /// Replays recorded (file or memory) sources at `rate_hz` instead of as fast as possible; ignored for
    /// cameras, which set their own pace.
    pub fn pace(&mut self, rate_hz: Option<f64>) {
        self.period = rate_hz
            .filter(|r| r.is_finite() && *r > 0.0)
            .map(|r| Duration::from_secs_f64(1.0 / r));
    }

    /// Stamps captures on `clock` from now on (module docs: the defaults). Pair the sender with
    /// [`stamp_sender`].
    pub fn set_clock(&mut self, clock: CaptureClock) {
        self.clock = clock;
    }

    /// The clock capture times are read on.
    pub fn clock(&self) -> CaptureClock {
        self.clock
    }

    /// Calls `log` with every lost frame and its reason (the event itself carries no reason).
    pub fn set_miss_log(&mut self, log: MissLog) {
        self.miss_log = Some(log);
    }

    /// Calls `log` with every pair's capture and ready times.
    pub fn set_timing_log(&mut self, log: TimingLog) {
        self.timing_log = Some(log);
    }

    /// True when both sources are cameras.
    pub fn is_live(&self) -> bool {
        self.left.is_live() && self.right.is_live()
    }

    /// The two sources.
    pub fn sources(&self) -> (&FrameSource, &FrameSource) {
        (&self.left, &self.right)
    }

    /// What opening left out (ignored files of image directories), one line each.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Frames lost at capture so far.
    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }

    /// Now, ns on the capture clock ([`StereoSource::clock`]).
    pub fn clock_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// The next pair, a lost frame, or `None` at the end of a recorded source. The two cameras are served on two
    /// threads. Errors: more than `capture.max_missed_frames` lost frames in a row, decoded frames that are not
    /// 8-bit BGR (camera and frame named), OpenCV failures.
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
        let clock = self.clock;
        let (left, right) = (&mut self.left, &mut self.right);
        let (sl, sr) = std::thread::scope(|s| {
            let h = s.spawn(move || left.shoot(index, clock));
            let r = right.shoot(index, clock);
            // A panic in OpenCV-wrapping code is a bug, not bad input: propagate it.
            let l = h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            (l, r)
        });
        let (sl, sr) = (sl?, sr?);
        let (tl, tr, miss) = match (sl, sr) {
            (Shot::End, _) | (_, Shot::End) => return Ok(None),
            (Shot::Frame { t_ns: tl, mat: l }, Shot::Frame { t_ns: tr, mat: r }) => {
                (tl, tr, Ok((l, r)))
            }
            (Shot::Missed { t_ns, reason }, Shot::Missed { reason: rr, .. }) => (
                t_ns,
                t_ns,
                Err(("left", format!("left: {reason}; right: {rr}"))),
            ),
            (Shot::Missed { t_ns, reason }, Shot::Frame { .. }) => {
                (t_ns, t_ns, Err(("left", reason)))
            }
            (Shot::Frame { .. }, Shot::Missed { t_ns, reason }) => {
                (t_ns, t_ns, Err(("right", reason)))
            }
        };
        self.index += 1;
        let (left, right) = match miss {
            Ok(pair) => pair,
            Err((camera, reason)) => {
                self.missed_in_a_row += 1;
                self.missed_total += 1;
                if let Some(log) = &mut self.miss_log {
                    log(&MissedFrame {
                        index,
                        capture_time_ns: tl,
                        camera,
                        reason,
                    });
                }
                if self.missed_in_a_row > self.max_missed {
                    return Err(TrackError::CaptureLost {
                        camera,
                        failures: self.missed_in_a_row,
                        limit: self.max_missed,
                    });
                }
                return Ok(Some(CaptureEvent::Missed {
                    index,
                    capture_time_ns: tl,
                    camera,
                }));
            }
        };
        self.missed_in_a_row = 0;
        let capture_time_ns = tl / 2 + tr / 2;
        if let Some(log) = &mut self.timing_log {
            log(&FrameTiming {
                index,
                capture_time_ns,
                ready_ns: clock.now_ns(),
            });
        }
        Ok(Some(CaptureEvent::Frame(StereoFrame {
            index,
            capture_time_ns,
            skew_ns: tr.abs_diff(tl),
            left,
            right,
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ctr_ctrp::TipSender;
    use opencv::core::{CV_8UC1, CV_8UC3, Scalar};
    use std::time::SystemTime;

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
    fn empty_image_directory_is_an_error_and_a_bad_image_file_one_lost_frame() {
        let dir = std::env::temp_dir().join(format!("ctr-track-cap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = CaptureConfig::default();
        let e = FrameSource::open(&SourceSpec::Images(dir.clone()), "left", &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no image files"), "{e}");
        std::fs::write(dir.join("000.png"), b"not a png").unwrap();
        assert!(imgcodecs::imwrite_def(dir.join("001.png"), &img(9.0)).unwrap());
        let mut s = StereoSource::from_sources(
            FrameSource::open(&SourceSpec::Images(dir.clone()), "left", &cfg).unwrap(),
            FrameSource::from_frames("right", vec![img(0.0), img(0.0)]),
            &cfg,
        );
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = log.clone();
        s.set_miss_log(Box::new(move |m| sink.lock().unwrap().push(m.clone())));
        match s.next_event().unwrap() {
            Some(CaptureEvent::Missed {
                index: 0,
                camera: "left",
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        match s.next_event().unwrap() {
            Some(CaptureEvent::Frame(f)) => assert_eq!(f.index, 1),
            other => panic!("the run goes on: {other:?}"),
        }
        assert!(s.next_event().unwrap().is_none());
        let log = log.lock().unwrap();
        assert_eq!(log.len(), 1);
        assert!(
            log[0].reason.contains("000.png") && log[0].reason.contains("not a readable image"),
            "{:?}",
            log[0]
        );
        assert_eq!(s.missed_total(), 1);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn too_many_lost_frames_in_a_row_end_the_run() {
        let dir = std::env::temp_dir().join(format!("ctr-track-cap-lost-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for i in 0..3 {
            std::fs::write(dir.join(format!("{i}.png")), b"").unwrap();
        }
        let cfg = CaptureConfig {
            max_missed_frames: 2,
            ..CaptureConfig::default()
        };
        let mut s = StereoSource::from_sources(
            FrameSource::open(&SourceSpec::Images(dir.clone()), "left", &cfg).unwrap(),
            FrameSource::from_frames("right", vec![img(0.0); 3]),
            &cfg,
        );
        for _ in 0..2 {
            assert!(matches!(
                s.next_event().unwrap(),
                Some(CaptureEvent::Missed { .. })
            ));
        }
        let e = s.next_event().unwrap_err().to_string();
        assert!(e.contains("left") && e.contains("limit 2"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn truncated_jpegs_are_recognised() {
        let mut noisy = Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all(0.0)).unwrap();
        opencv::core::randu(&mut noisy, &Scalar::all(0.0), &Scalar::all(255.0)).unwrap();
        for progressive in [0, 1] {
            let mut buf = opencv::core::Vector::<u8>::new();
            let params =
                opencv::core::Vector::from_iter([imgcodecs::IMWRITE_JPEG_PROGRESSIVE, progressive]);
            assert!(imgcodecs::imencode(".jpg", &noisy, &mut buf, &params).unwrap());
            let jpg = buf.to_vec();
            assert!(jpeg_is_complete(&jpg), "progressive {progressive}");
            for cut in 2..jpg.len() {
                assert!(
                    !jpeg_is_complete(&jpg[..cut]),
                    "progressive {progressive}: cut at {cut} of {}",
                    jpg.len()
                );
            }
            let mut padded = jpg.clone();
            padded.extend_from_slice(&[0; 16]);
            assert!(
                jpeg_is_complete(&padded),
                "bytes after the end marker are allowed"
            );
        }
        assert!(
            jpeg_is_complete(b"\x89PNG...."),
            "not a JPEG: left to the decoder"
        );
    }

    #[test]
    fn cameras_stamp_unix_time_and_their_datagrams_say_so() {
        let cam = SourceSpec::Camera(0);
        let dir = SourceSpec::Images(std::env::temp_dir());
        let video = SourceSpec::Video("a.avi".into());
        assert_eq!(CaptureClock::for_sources(&cam, &cam), CaptureClock::Unix);
        assert_eq!(CaptureClock::for_sources(&cam, &video), CaptureClock::Unix);
        assert!(matches!(
            CaptureClock::for_sources(&dir, &dir),
            CaptureClock::Monotonic { .. }
        ));
        assert!(matches!(
            CaptureClock::for_sources(&video, &video),
            CaptureClock::Monotonic { .. }
        ));
        let target = "127.0.0.1:9".parse().unwrap();
        for (clock, flag) in [
            (CaptureClock::Unix, ctr_ctrp::FLAG_UNIX_TIME),
            (CaptureClock::monotonic(), 0),
        ] {
            assert_eq!(clock.datagram_flags(), flag);
            let mut tx = stamp_sender(TipSender::new(target, 0).unwrap(), clock);
            for p in [Some([0.0, 0.0, 0.1]), None] {
                let d = tx.next_datagram(1, p, 0.0, None).unwrap();
                assert_eq!(d.flags & ctr_ctrp::FLAG_UNIX_TIME, flag, "{clock:?} {p:?}");
            }
        }
        // A live pair stamps UNIX time; memory frames stand in for the cameras here.
        let cfg = CaptureConfig::default();
        let mut s = StereoSource::from_sources(
            FrameSource::from_frames("left", vec![img(0.0)]),
            FrameSource::from_frames("right", vec![img(0.0)]),
            &cfg,
        );
        assert!(matches!(s.clock(), CaptureClock::Monotonic { .. }));
        s.set_clock(CaptureClock::Unix);
        let now = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        let Some(CaptureEvent::Frame(f)) = s.next_event().unwrap() else {
            panic!("a frame")
        };
        assert!(
            f.capture_time_ns.abs_diff(now) < 60_000_000_000,
            "{}",
            f.capture_time_ns
        );
        assert!(
            CaptureClock::parse("utc")
                .unwrap_err()
                .to_string()
                .contains("unix or monotonic")
        );
        assert_eq!(CaptureClock::parse("unix").unwrap(), CaptureClock::Unix);
    }

    #[test]
    fn parallel_capture_keeps_each_camera_its_own_frames() {
        let cfg = CaptureConfig::default();
        let n: u8 = 20;
        let mut s = StereoSource::from_sources(
            FrameSource::from_frames("left", (0..n).map(|i| img(f64::from(i))).collect()),
            FrameSource::from_frames("right", (0..n).map(|i| img(f64::from(100 + i))).collect()),
            &cfg,
        );
        let px = |m: &Mat| m.at_2d::<opencv::core::Vec3b>(0, 0).unwrap()[0];
        for i in 0..n {
            let Some(CaptureEvent::Frame(f)) = s.next_event().unwrap() else {
                panic!("frame {i}")
            };
            assert_eq!(
                (f.index, px(&f.left), px(&f.right)),
                (u64::from(i), i, 100 + i)
            );
        }
        assert!(s.next_event().unwrap().is_none());
    }
}
