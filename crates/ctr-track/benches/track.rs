//! What the tracking loop runs per stereo frame: `Tracker::process` on a synthetic 1080p pair (paper geometry),
//! with the search window (steady state) and searching the whole images (first frame, or after a loss). The pair
//! is rendered once with a fixed seed.
#![allow(missing_docs)] // criterion_group! generates an undocumented function

use criterion::{Criterion, criterion_group, criterion_main};
use ctr_track::calibration::CALIBRATION_FORMAT_VERSION;
use ctr_track::capture::StereoFrame;
use ctr_track::config::{DetectionConfig, TrackConfig};
use ctr_track::synth::{Imaging, Scene, paper_rig, render_scene};
use ctr_track::{StereoCalibration, Tracker};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let rig = paper_rig(0.08);
    let cal = StereoCalibration {
        format_version: CALIBRATION_FORMAT_VERSION,
        image_width_px: 1920,
        image_height_px: 1080,
        rms_reprojection_px: 0.0,
        left_rms_px: 0.0,
        right_rms_px: 0.0,
        views: 0,
        pattern: "exact".into(),
        per_view_rms_px: Vec::new(),
        left: rig.left.model,
        right: rig.right.model,
        right_from_left: rig.right_from_left(),
    };
    let scene = Scene::marker_at([0.004, -0.006, 0.18], Imaging::default());
    let frame = StereoFrame {
        index: 0,
        capture_time_ns: 0,
        skew_ns: 0,
        left: render_scene(&rig, 0, &scene).unwrap(),
        right: render_scene(&rig, 1, &scene).unwrap(),
    };
    let mut g = c.benchmark_group("tracker_process_1080p_pair");
    let mut windowed = Tracker::new(&TrackConfig::default(), &cal, None).unwrap();
    windowed.process(&frame, false).unwrap();
    g.bench_function("search_window", |b| {
        b.iter(|| black_box(windowed.process(black_box(&frame), false).unwrap()))
    });
    let full_cfg = TrackConfig {
        detection: DetectionConfig {
            search_half_width_px: 0,
            ..DetectionConfig::default()
        },
        ..TrackConfig::default()
    };
    let mut full = Tracker::new(&full_cfg, &cal, None).unwrap();
    g.bench_function("whole_images", |b| {
        b.iter(|| black_box(full.process(black_box(&frame), false).unwrap()))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
