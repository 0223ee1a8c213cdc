//! Stereo tip tracker of the concentric tube robot stack, built on OpenCV (the `opencv` crate).
//!
//! As in Khadem et al. (2020), a spherical coloured marker on the robot tip is seen by two calibrated 1080p
//! webcams (about 0.2 mm per pixel), found by colour thresholding in each image and triangulated; every frame is
//! sent to the controller as a CTRP v1 tip datagram ([`ctr_ctrp`]).
//!
//! * [`capture`]: two cameras (V4L2), two video files or two image directories, timestamped at capture.
//! * [`calibration`]: stereo calibration from circle-grid (the paper's pattern) or checkerboard views, saved and
//!   loaded as TOML ([`StereoCalibration`]).
//! * [`registration`]: the camera frame to the robot base frame from known point pairs ([`Registration`]).
//! * [`detect`]: HSV threshold, morphological clean-up, plausibility checks (area, circularity, fill ratio), blob
//!   selection and a sub-pixel centroid (moments, or a circle fit under partial occlusion) with a per-image
//!   quality.
//! * [`triangulate`]: undistortion, triangulation and the reprojection residual ([`StereoRig`]).
//! * [`tracker`]: the per-frame pipeline and the capture -> UDP loop ([`Tracker`], [`TrackLoop`]); lost frames
//!   are sent flagged, never dropped.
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
//! * Datagram covariance (flag bit 0) = the triangulation's first-order response to independent centroid noise of
//!   `triangulation.centroid_sigma_px` per pixel coordinate, in the output frame; absent on lost frames.
//! * Capture times are on the tracker's monotonic clock (datagram flag bit 2 = 0); the receiver estimates the
//!   offset.
//!
//! # Real time
//! After a valid frame each camera is searched only in a window around the last marker (the whole image, in the
//! same frame, when no blob of the marker's last size is found there), and the two images are processed on two
//! threads.
//! `benches/track.rs` measures [`Tracker::process`] on a 1080p pair: about 7 ms with the window and 140 ms for
//! whole images on the shared 2-core development machine under load, so 30 fps cameras are followed frame by frame.
//!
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
