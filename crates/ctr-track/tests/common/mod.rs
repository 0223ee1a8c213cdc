//! Helpers shared by the integration tests: the synthetic paper rig and its exact calibration.

#![allow(dead_code)]

use ctr_track::StereoCalibration;
use ctr_track::calibration::CALIBRATION_FORMAT_VERSION;
use ctr_track::synth::SynthRig;

/// The exact calibration of a synthetic rig (what a perfect `calibrate` would write).
pub fn true_calibration(rig: &SynthRig) -> StereoCalibration {
    StereoCalibration {
        format_version: CALIBRATION_FORMAT_VERSION,
        image_width_px: rig.left.width,
        image_height_px: rig.left.height,
        rms_reprojection_px: 0.0,
        left_rms_px: 0.0,
        right_rms_px: 0.0,
        views: 0,
        pattern: "exact (synthetic)".into(),
        per_view_rms_px: Vec::new(),
        left: rig.left.model,
        right: rig.right.model,
        right_from_left: rig.right_from_left(),
    }
}

/// Euclidean distance, metres.
pub fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Mean, RMS and max of a list of errors.
pub fn stats(e: &[f64]) -> (f64, f64, f64) {
    let n = e.len().max(1) as f64;
    let mean = e.iter().sum::<f64>() / n;
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    let max = e.iter().copied().fold(0.0, f64::max);
    (mean, rms, max)
}
