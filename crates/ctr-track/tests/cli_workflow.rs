//! The `ctr-track` binary end to end, as a lab would use it: `synth` renders a data set, `calibrate` computes the
//! stereo calibration from its circle-grid views, `run` tracks in the camera frame with a record, `register`
//! computes the camera-to-base registration from the recorded positions and the known base positions, and `run
//! --registration --preview` sends base-frame datagrams to the hardware crate's `TipReceiver` and writes annotated
//! PNG frames. Bad inputs end with exit code 1 and a message naming what was wrong: registration pairs in
//! millimetres or with an outlier (dropped with `--reject-outliers`), views of another pattern (`calibrate` gives up
//! after the first 5 pairs), a calibration of another rig (`run` checks `[rig] expected_baseline_m`).

mod common;

use common::dist;
use ctr_ctrp::{TipReceiver, TipReceiverConfig};
use ctr_track::config::TrackConfig;
use opencv::imgcodecs;
use opencv::prelude::*;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ctr-track"))
}

fn ok(out: Output, what: &str) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{what} failed: {}\nstdout: {stdout}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn fails(out: Output) -> String {
    assert_eq!(out.status.code(), Some(1), "expected exit code 1");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Rows of a CSV as header -> value maps.
fn read_csv(path: &Path) -> Vec<HashMap<String, String>> {
    let mut rd = csv::Reader::from_path(path).unwrap();
    let h: Vec<String> = rd.headers().unwrap().iter().map(str::to_owned).collect();
    rd.records()
        .map(|r| {
            h.iter()
                .cloned()
                .zip(r.unwrap().iter().map(str::to_owned))
                .collect()
        })
        .collect()
}

fn xyz(row: &HashMap<String, String>, prefix: &str) -> [f64; 3] {
    let g = |k: &str| row[&format!("{prefix}{k}_m")].parse::<f64>().unwrap();
    [g("x"), g("y"), g("z")]
}

const FRAMES: usize = 12;

#[test]
fn synth_calibrate_run_register_run_with_preview() {
    let dir: PathBuf = std::env::temp_dir().join(format!("ctr-track-cli-{}", std::process::id()));
    let out = ok(
        bin()
            .args([
                "synth",
                "--output",
                p(&dir),
                "--views",
                "10",
                "--frames",
                &FRAMES.to_string(),
                "--seed",
                "3",
            ])
            .output()
            .unwrap(),
        "synth",
    );
    assert!(
        out.contains("rendered 10 calibration views and 12 tracking frames"),
        "{out}"
    );

    let cal = dir.join("stereo.toml");
    let out = ok(
        bin()
            .args([
                "calibrate",
                "--left",
                p(&dir.join("calib/left")),
                "--right",
                p(&dir.join("calib/right")),
            ])
            .args(["--output", p(&cal)])
            .output()
            .unwrap(),
        "calibrate",
    );
    assert!(
        out.contains("calibrated from 10 views") && out.contains("stereo RMS"),
        "{out}"
    );
    let c = ctr_track::StereoCalibration::load(&cal).unwrap();
    assert!(
        c.rms_reprojection_px < 0.3,
        "JPEG views: RMS {}",
        c.rms_reprojection_px
    );
    assert!(
        (c.baseline_m() - 0.08).abs() < 0.5e-3,
        "baseline {} m",
        c.baseline_m()
    );

    // Track in the camera frame, recording every frame.
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let target = sink.local_addr().unwrap().to_string();
    let cam_csv = dir.join("camera.csv");
    let (track_l, track_r) = (dir.join("track/left"), dir.join("track/right"));
    let track_args = [
        "run",
        "--calibration",
        p(&cal),
        "--left",
        p(&track_l),
        "--right",
        p(&track_r),
        "--fast",
    ];
    // The calibration's baseline agrees with the rig's: `run` accepts it.
    let rig_cfg = dir.join("rig.toml");
    std::fs::write(&rig_cfg, "[rig]\nexpected_baseline_m = 0.08\n").unwrap();
    let out = ok(
        bin()
            .args(track_args)
            .args(["--config", p(&rig_cfg)])
            .args(["--target", &target, "--record", p(&cam_csv)])
            .output()
            .unwrap(),
        "run (camera frame)",
    );
    assert!(
        out.contains("12 frames, 11 valid, 1 lost: not_detected_right 1"),
        "{out}"
    );

    // Registration pairs: recorded camera-frame positions with the known base-frame positions.
    let truth = read_csv(&dir.join("truth.csv"));
    let rec = read_csv(&cam_csv);
    assert_eq!(rec.len(), FRAMES);
    let pairs = dir.join("pairs.csv");
    let mut f = std::fs::File::create(&pairs).unwrap();
    writeln!(
        f,
        "camera_x_m,camera_y_m,camera_z_m,base_x_m,base_y_m,base_z_m"
    )
    .unwrap();
    for (r, t) in rec.iter().zip(&truth) {
        if r["status"] == "valid" {
            let c = xyz(r, "camera_");
            let b = xyz(t, "");
            writeln!(f, "{},{},{},{},{},{}", c[0], c[1], c[2], b[0], b[1], b[2]).unwrap();
        } else {
            assert_eq!(t["visible"], "0", "only the hidden frame is lost");
        }
    }
    drop(f);
    let reg = dir.join("registration.toml");
    let out = ok(
        bin()
            .args(["register", "--pairs", p(&pairs), "--output", p(&reg)])
            .output()
            .unwrap(),
        "register",
    );
    assert!(out.contains("registered from 11 pairs"), "{out}");
    let r = ctr_track::Registration::load(&reg).unwrap();
    eprintln!(
        "CLI workflow: calibration RMS {:.3} px, registration RMS {:.3} mm",
        c.rms_reprojection_px,
        r.rms_residual_m * 1e3
    );
    assert!(
        r.rms_residual_m < 0.5e-3,
        "registration RMS {} m",
        r.rms_residual_m
    );

    // Track in the base frame into the hardware crate's receiver, with previews.
    let rx = TipReceiver::bind(TipReceiverConfig {
        bind: "127.0.0.1:0".into(),
        max_latency_ms: 2000.0, // a loaded test machine; latency is not what this test is about
        ..TipReceiverConfig::default()
    })
    .unwrap();
    let addr = rx.local_addr().unwrap().to_string();
    let slot = rx.slot();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = rx.spawn(Arc::clone(&stop));
    let preview = dir.join("preview");
    let base_csv = dir.join("base.csv");
    let out = ok(
        bin()
            .args(track_args)
            .args([
                "--registration",
                p(&reg),
                "--target",
                &addr,
                "--preview",
                p(&preview),
            ])
            .args(["--record", p(&base_csv)])
            .output()
            .unwrap(),
        "run (base frame)",
    );
    assert!(out.contains("12 datagrams sent"), "{out}");
    // The last frame is valid: wait (bounded) until the receiver thread has taken it, then stop it.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while slot.latest().map(|s| s.sequence) != Some((FRAMES - 1) as u32)
        && std::time::Instant::now() < deadline
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    stop.store(true, Ordering::Relaxed);
    let counters = handle.join().unwrap();
    assert_eq!(counters.accepted, 11, "{counters:?}");
    assert_eq!(counters.no_measurement, 1);
    assert_eq!(counters.lost, 0);
    assert_eq!(counters.rejected.iter().sum::<u64>(), 0, "{counters:?}");
    let mut errs = Vec::new();
    for (r, t) in read_csv(&base_csv).iter().zip(&truth) {
        if r["status"] == "valid" {
            errs.push(dist(xyz(r, ""), xyz(t, "")));
        }
    }
    let (mean, _, max) = common::stats(&errs);
    eprintln!(
        "CLI workflow (JPEG frames, calibrated and registered): base-frame error mean {:.3} mm, max {:.3} mm",
        mean * 1e3,
        max * 1e3
    );
    assert!(max < 1.0e-3, "max base-frame error {:.3} mm", max * 1e3);
    let last = slot.latest().unwrap();
    assert!(dist(last.position_m, xyz(&truth[FRAMES - 1], "")) < 1.0e-3);

    // One annotated PNG per frame, half size, side by side.
    let mut pngs: Vec<_> = std::fs::read_dir(&preview)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    pngs.sort();
    assert_eq!(pngs.len(), FRAMES);
    assert!(pngs[0].ends_with("frame_000000.png"));
    let img = imgcodecs::imread_def(p(&pngs[8])).unwrap();
    assert_eq!((img.cols(), img.rows()), (1920, 540));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn print_config_is_a_valid_config() {
    let text = ok(bin().arg("print-config").output().unwrap(), "print-config");
    assert_eq!(
        TrackConfig::from_toml_str(&text, "printed").unwrap(),
        TrackConfig::default()
    );
}

#[test]
fn bad_inputs_exit_1_naming_what_is_wrong() {
    let dir = std::env::temp_dir().join(format!("ctr-track-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("track.toml");
    std::fs::write(&cfg, "[detection]\nmin_area_px = 10.0\nmax_aera_px = 5.0\n").unwrap();
    let cal = dir.join("missing.toml");
    let err = fails(
        bin()
            .args([
                "run",
                "--config",
                p(&cfg),
                "--calibration",
                p(&cal),
                "--left",
                "camera:0",
                "--right",
                "camera:1",
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("track.toml") && err.contains("line 3") && err.contains("max_aera_px"),
        "{err}"
    );

    std::fs::write(&cfg, "[triangulation]\nmax_reprojection_px = -1.0\n").unwrap();
    let err = fails(
        bin()
            .args([
                "run",
                "--config",
                p(&cfg),
                "--calibration",
                p(&cal),
                "--left",
                "camera:0",
                "--right",
                "camera:1",
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("triangulation.max_reprojection_px") && err.contains("> 0"),
        "{err}"
    );

    let err = fails(
        bin()
            .args([
                "run",
                "--calibration",
                p(&cal),
                "--left",
                "camera:0",
                "--right",
                "camera:1",
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("reading") && err.contains("missing.toml"),
        "{err}"
    );

    std::fs::write(&cal, "format_version = 1\nimage_width_px = 1920\n").unwrap();
    let err = fails(
        bin()
            .args([
                "run",
                "--calibration",
                p(&cal),
                "--left",
                "camera:0",
                "--right",
                "camera:1",
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("missing.toml") && err.contains("missing field"),
        "{err}"
    );

    let err = fails(
        bin()
            .args([
                "calibrate",
                "--left",
                p(&dir.join("nope")),
                "--right",
                "camera:x",
                "--output",
                p(&cal),
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("left") && err.contains("nope") && err.contains("camera:N"),
        "{err}"
    );

    let pairs = dir.join("pairs.csv");
    std::fs::write(
        &pairs,
        "camera_x_m,camera_y_m,camera_z_m,base_x_m,base_y_m,base_z_m\n0,0,0.3,0,0,0.1\n",
    )
    .unwrap();
    let err = fails(
        bin()
            .args([
                "register",
                "--pairs",
                p(&pairs),
                "--output",
                p(&dir.join("r.toml")),
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("1 point pairs") && err.contains("at least 3"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Writes a pairs CSV (metres unless scaled) from the synthetic rig's camera-from-base transform: `n` base points in
/// a 6 cm workspace, 0.05 mm of deterministic noise; `edit` changes a row (camera xyz, base xyz) before it is
/// written.
fn write_pairs(path: &Path, n: usize, camera_scale: f64, edit: impl Fn(usize, &mut [f64; 6])) {
    let rig = ctr_track::synth::paper_rig(0.08);
    let cam_from_base = rig.left.camera_from_world;
    let mut f = std::fs::File::create(path).unwrap();
    writeln!(
        f,
        "# tip at known joint configurations\ncamera_x_m,camera_y_m,camera_z_m,base_x_m,base_y_m,base_z_m"
    )
    .unwrap();
    for i in 0..n {
        let k = i as f64;
        let b = [
            0.03 * (k * 1.3).sin(),
            0.03 * (k * 0.7).cos(),
            0.12 + 0.005 * k,
        ];
        let c = cam_from_base.apply(b);
        let noise = 5e-5 * ((k * 2.1).sin());
        let mut row = [
            c[0] * camera_scale,
            c[1] * camera_scale,
            c[2] * camera_scale,
            b[0] + noise,
            b[1] - noise,
            b[2],
        ];
        edit(i, &mut row);
        let cells: Vec<String> = row.iter().map(|v| format!("{v:.9}")).collect();
        writeln!(f, "{}", cells.join(",")).unwrap();
    }
}

#[test]
fn register_refuses_millimetres_and_outliers_and_writes_nothing() {
    let dir = std::env::temp_dir().join(format!("ctr-track-cli-reg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pairs = dir.join("pairs.csv");
    let reg = dir.join("registration.toml");
    let register = |extra: &[&str]| {
        bin()
            .args(["register", "--pairs", p(&pairs), "--output", p(&reg)])
            .args(extra)
            .output()
            .unwrap()
    };

    // Camera columns in millimetres: refused with the likely cause and the ratio.
    write_pairs(&pairs, 12, 1e3, |_, _| {});
    let err = fails(register(&[]));
    assert!(
        err.contains("pairs.csv")
            && err.contains("camera columns look like millimetres")
            && err.contains("a ratio of 1000."),
        "{err}"
    );
    assert!(!reg.exists(), "nothing is written");

    // One 20 mm outlier (the 8th data row, CSV line 10 after a comment and the header): named, not written.
    write_pairs(&pairs, 12, 1.0, |i, row| {
        if i == 7 {
            row[4] += 0.02;
        }
    });
    let err = fails(register(&[]));
    assert!(
        err.contains("pairs.csv")
            && err.contains("1 of 12 pairs are outliers")
            && err.contains("line 10 (residual 19.")
            && err.contains("--reject-outliers"),
        "{err}"
    );
    assert!(!reg.exists(), "nothing is written");

    // Dropped and reported on request; the rest fits to the noise.
    let out = register(&["--reject-outliers"]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let stdout = ok(out, "register --reject-outliers");
    assert!(
        stdout.contains("registered from 11 pairs (1 of 12 dropped as outliers)"),
        "{stdout}"
    );
    assert!(
        stderr.contains("pairs.csv line 10: residual 19."),
        "{stderr}"
    );
    let r = ctr_track::Registration::load(&reg).unwrap();
    assert_eq!(r.pairs, 11);
    assert!(r.rms_residual_m < 0.1e-3, "{}", r.rms_residual_m);
    let truth = ctr_track::synth::paper_rig(0.08).base_from_camera();
    assert!(r.base_from_camera.rotation_angle_to(&truth) < 1e-3);
    assert!((r.base_from_camera.t() - truth.t()).norm() < 0.2e-3);

    // A tighter RMS limit from the config refuses the same fit, and leaves the old file alone.
    let before = std::fs::read_to_string(&reg).unwrap();
    let cfg = dir.join("track.toml");
    std::fs::write(&cfg, "[rig]\nregistration_max_rms_m = 1e-6\n").unwrap();
    let err = fails(register(&["--reject-outliers", "--config", p(&cfg)]));
    assert!(
        err.contains("exceeds rig.registration_max_rms_m 0.001 mm"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&reg).unwrap(), before);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibrate_with_the_wrong_pattern_gives_up_after_5_pairs() {
    let dir = std::env::temp_dir().join(format!("ctr-track-cli-pat-{}", std::process::id()));
    // Circle-grid views (the default pattern) ...
    ok(
        bin()
            .args([
                "synth",
                "--output",
                p(&dir),
                "--views",
                "8",
                "--frames",
                "1",
            ])
            .output()
            .unwrap(),
        "synth",
    );
    // ... calibrated as a checkerboard.
    let cfg = dir.join("checkerboard.toml");
    std::fs::write(
        &cfg,
        "[calibration]\npattern = \"checkerboard\"\ncolumns = 9\nrows = 6\nspacing_m = 0.012\n",
    )
    .unwrap();
    let cal = dir.join("stereo.toml");
    let err = fails(
        bin()
            .args([
                "calibrate",
                "--left",
                p(&dir.join("calib/left")),
                "--right",
                p(&dir.join("calib/right")),
                "--config",
                p(&cfg),
                "--output",
                p(&cal),
            ])
            .output()
            .unwrap(),
    );
    assert!(
        err.contains("checkerboard (inner corners) 9 x 6")
            && err.contains("not found in either image of the first 5 image pairs (frames 0..=4)")
            && err.contains("calibration.pattern")
            && err.contains("one less than its squares"),
        "{err}"
    );
    // Frames 0..=3 were reported, the 5th ended the search: frames 5..=7 were never searched.
    let frames = err.lines().filter(|l| l.starts_with("frame ")).count();
    assert_eq!(frames, 4, "{err}");
    assert!(!cal.exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_refuses_a_calibration_of_another_rig() {
    let dir = std::env::temp_dir().join(format!("ctr-track-cli-rig-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cal = dir.join("other-rig.toml");
    common::true_calibration(&ctr_track::synth::paper_rig(0.12))
        .save(&cal)
        .unwrap();
    let cfg = dir.join("track.toml");
    std::fs::write(&cfg, "[rig]\nexpected_baseline_m = 0.08\n").unwrap();
    let run = |cfg: &Path| {
        bin()
            .args(["run", "--config", p(cfg), "--calibration", p(&cal)])
            .args(["--left", "camera:0", "--right", "camera:1"])
            .output()
            .unwrap()
    };
    let err = fails(run(&cfg));
    assert!(
        err.contains("other-rig.toml")
            && err.contains("baseline |right_from_left.translation_m| is 120.00 mm")
            && err.contains("rig.expected_baseline_m is 80.00 mm"),
        "{err}"
    );
    // Cameras that deliver another size than the calibration's.
    std::fs::write(&cfg, "[capture]\nwidth_px = 1280\nheight_px = 720\n").unwrap();
    let err = fails(run(&cfg));
    assert!(
        err.contains("other-rig.toml") && err.contains("1920x1080") && err.contains("1280x720"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
