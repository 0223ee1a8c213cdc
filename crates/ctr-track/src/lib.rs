//! Stereo tip tracker of the concentric tube robot stack, built on OpenCV (the `opencv` crate).
//!
//! As in Khadem et al. (2020), a spherical coloured marker on the robot tip is seen by two calibrated 1080p
//! webcams (about 0.2 mm per pixel), found by colour thresholding in each image and triangulated; every frame is
//! sent to the controller as a CTRP v1 tip datagram ([`ctr_ctrp`]).
//!
//! * [`capture`]: two cameras (V4L2), two video files or two image directories (paired by frame key; unpaired
//!   files refused by name, unreadable frames lost one by one), captured on two threads, timestamped at capture.
//! * [`calibration`]: stereo calibration from circle-grid (the paper's pattern) or checkerboard views, saved and
//!   loaded as TOML ([`StereoCalibration`]).
//! * [`registration`]: the camera frame to the robot base frame from known point pairs ([`Registration`]).
//! * [`detect`]: HSV threshold, morphological clean-up, plausibility checks (area, circularity, fill ratio) and
//!   every plausible blob measured as a candidate: a sub-pixel centroid (moments, or a circle fit under partial
//!   occlusion), its radius, visible fraction and centroid uncertainty.
//! * [`triangulate`]: undistortion, triangulation, the reprojection residual and the epipolar distance
//!   ([`StereoRig`]).
//! * [`tracker`]: the per-frame pipeline and the capture -> UDP loop ([`Tracker`], [`TrackLoop`]). Candidates of
//!   both images are paired through gates (epipolar distance in pixels, the marker's known size at the
//!   triangulated distance, the centroid uncertainty, and a motion gate around a constant-velocity prediction);
//!   exactly one surviving position is the marker, none or several make the frame lost (`ambiguous` frames are
//!   never guessed). Lost frames are sent flagged, never dropped.
//! * [`preview`]: annotated PNG frames. [`synth`]: synthetic stereo scenes from known cameras (tests and demo).
//! * [`config`]: the TOML configuration ([`TrackConfig`]); [`error`]: [`TrackError`].
//!
//! # Conventions
//! * Units: metres, seconds (capture times in ns), pixels. Rotations row-major; a [`Rigid`] named `b_from_a`
//!   maps frame `a` to frame `b`.
//! * Camera frame = the **left** camera's frame (OpenCV axes: x right, y down, z along the optical axis). Pixel
//!   coordinates are OpenCV's (origin at the centre of the top-left pixel), in the distorted image.
//! * Output frame: the robot base frame when a [`Registration`] is given (the receiver's `tracker_to_base` is then
//!   the identity), else the camera frame (put the registration into the receiver's `tracker_to_base_*` instead).
//! * Datagram quality = RMS reprojection residual of the triangulated point, converted to metres at its depth.
//! * Datagram covariance (flag bit 0) = the triangulation's first-order response to independent centroid noise per
//!   pixel coordinate: `triangulation.centroid_sigma_px` for a fully visible marker, grown for a partial view
//!   ([`detect::MarkerDetection::centroid_sigma_px`]) and by the pair's epipolar disagreement; in the output frame;
//!   absent on lost frames.
//! * Capture times: UNIX time for cameras (datagram flag bit 2 = 1, a clock the robot PC shares, so the loop can
//!   measure the tracker's latency); the monotonic clock since the source opened for recorded sources (bit 2 = 0;
//!   the receiver estimates the offset); `run --clock` overrides either. See [`capture`].
//!
//! # Real time
//! While a track is held each camera is searched only in a window around the predicted marker, as large as the
//! motion gate seen at the marker's depth (it grows while frames are lost); after
//! `tracking.reacquire_after_frames` lost frames the track is dropped and whole images are searched. The two
//! images are processed on two threads. `benches/track.rs` measures [`Tracker::process`] on a 1080p pair.

//! # Building
//! Needs OpenCV 4 with its headers and clang for the binding generator; on Debian 12:
//! `apt-get install --no-install-recommends libopencv-dev clang libclang-dev` (OpenCV 4.6). Only the OpenCV
//! modules used here are bound (core, imgproc, imgcodecs, videoio, calib3d with features2d and flann). The crate is
//! a workspace member, but the root package (`ctr-control`, what `cargo build` builds) does not depend on it, so a
//! machine without OpenCV can still build the controller and test the other crates (`cargo test -p ctr-model`);
//! `scripts/test` installs the packages and then runs the whole workspace, this crate included. The root
//! `Cargo.toml` builds the `opencv` crate (generated FFI glue) at opt-level 1 without debug info in the dev and test
//! profiles, which cuts its build to about 40 % of the CPU time.
//!
//! # Example: track a synthetic marker
//! ```
//! use ctr_track::synth::{paper_rig, render_scene, Imaging, Scene};
//! use ctr_track::{Detector, DetectionConfig};
//!
//! let rig = paper_rig(0.08); // two 1080p webcams 80 mm apart, 0.2 mm per pixel
//! let scene = Scene::marker_at([0.004, -0.003, 0.16], Imaging::default());
//! let left = render_scene(&rig, 0, &scene)?;
//! let found = Detector::new(DetectionConfig::default())?.detect(&left)?;
//! let truth = rig.left.project(&[scene.marker.centre_m])?[0];
//! let c = found.marker.expect("marker").centroid_px;
//! assert!((c[0] - truth[0]).hypot(c[1] - truth[1]) < 0.3);
//! # Ok::<(), ctr_track::TrackError>(())
//! ```

#![warn(missing_docs)]

pub mod calibration;
pub mod capture;
pub mod config;
pub mod detect;
pub mod error;
pub mod geometry;
pub mod preview;
pub mod registration;
pub mod synth;
pub mod tracker;
pub mod triangulate;

pub use calibration::StereoCalibration;
pub use capture::{SourceSpec, StereoSource};
pub use config::{DetectionConfig, TrackConfig};
pub use detect::Detector;
pub use error::TrackError;
pub use geometry::{CameraModel, Rigid};
pub use registration::Registration;
pub use tracker::{FrameResult, LostReason, TrackLoop, Tracker};
pub use triangulate::StereoRig;
