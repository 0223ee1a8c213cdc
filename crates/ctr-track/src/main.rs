//! `ctr-track`: the stereo tip tracker's command line.
//!
//! * `calibrate`: stereo calibration from pattern views (two cameras, videos or image directories) to a TOML file.
//! * `register`: camera-to-robot-base registration from a CSV of point pairs to a TOML file.
//! * `run`: capture, detect, triangulate and send CTRP v1 datagrams over UDP; `--preview DIR` writes annotated
//!   PNG frames, `--record CSV` one row per frame; `--self-test` runs the source as fast as possible and checks
//!   throughput against `[capture] fps` and the capture-to-send latency against `--max-latency-ms`.
//! * `synth`: renders a synthetic stereo data set (calibration views, a tip path, ground truth) to try the others.
//! * `print-config`: the default configuration as TOML.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use ctr_ctrp::TipSender;
use ctr_track::calibration::{DEFAULT_GIVE_UP_AFTER, ViewCollector, describe_pattern};
use ctr_track::capture::{CaptureClock, CaptureEvent, FrameTiming, stamp_sender};
use ctr_track::config::TrackConfig;
use ctr_track::preview::PreviewWriter;
use ctr_track::registration::{read_pairs_csv, register_checked};
use ctr_track::synth;
use ctr_track::{Registration, SourceSpec, StereoCalibration, StereoSource, TrackLoop, Tracker};
use opencv::core::Vector;
use opencv::imgcodecs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Stereo tip tracker for concentric tube robots.
#[derive(Parser, Debug)]
#[command(name = "ctr-track", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Stereo calibration from views of the configured pattern.
    Calibrate(CalibrateArgs),
    /// Registration of the camera frame to the robot base frame from point pairs.
    Register(RegisterArgs),
    /// Track the marker and send tip datagrams over UDP.
    Run(RunArgs),
    /// Render a synthetic stereo data set (calibration views, tip path, ground truth).
    Synth(SynthArgs),
    /// Print the default configuration (TOML).
    PrintConfig,
}

#[derive(Args, Debug)]
struct SourceArgs {
    /// Left source: `camera:N`, a video file or a directory of images.
    #[arg(long)]
    left: String,
    /// Right source, as for --left.
    #[arg(long)]
    right: String,
    /// Configuration TOML (defaults when omitted; see `print-config`).
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct CalibrateArgs {
    #[command(flatten)]
    sources: SourceArgs,
    /// Where to write the calibration TOML.
    #[arg(long)]
    output: PathBuf,
    /// Use every n-th frame (cameras and videos: let the pattern move between views).
    #[arg(long, default_value_t = 1)]
    every: u64,
    /// Stop after this many views with the pattern found in both images.
    #[arg(long, default_value_t = 40)]
    max_views: usize,
    /// Stop after this many frames (needed for cameras).
    #[arg(long)]
    max_frames: Option<u64>,
    /// Give up when none of the first N image pairs shows the pattern in either image (a misconfigured pattern);
    /// 0 = never. Default 5 for video files and image directories, 0 when a source is a camera.
    #[arg(long, value_name = "N")]
    give_up_after: Option<u32>,
}

#[derive(Args, Debug)]
struct RegisterArgs {
    /// CSV with camera_x_m,camera_y_m,camera_z_m,base_x_m,base_y_m,base_z_m.
    #[arg(long)]
    pairs: PathBuf,
    /// Where to write the registration TOML (only when every check passes).
    #[arg(long)]
    output: PathBuf,
    /// Configuration TOML: its `[rig]` section sets the outlier and RMS limits (defaults when omitted).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Drop outliers (one at a time, refitting after each; at most rig.registration_max_reject_fraction of the
    /// pairs) and report them, instead of failing.
    #[arg(long)]
    reject_outliers: bool,
}

#[derive(Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    sources: SourceArgs,
    /// Calibration TOML from `calibrate`.
    #[arg(long)]
    calibration: PathBuf,
    /// Registration TOML from `register`: positions are then sent in the robot base frame (else camera frame).
    #[arg(long)]
    registration: Option<PathBuf>,
    /// UDP target `IP:port` (overrides output.target).
    #[arg(long)]
    target: Option<String>,
    /// Write annotated PNG frames to this directory.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Write one CSV row per frame to this file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stop after this many frames.
    #[arg(long)]
    max_frames: Option<u64>,
    /// Process recorded sources as fast as possible instead of at capture.fps.
    #[arg(long)]
    fast: bool,
    /// Capture clock: `unix` (CLOCK_REALTIME, datagrams flagged UNIX time; the default for cameras) or
    /// `monotonic` (the default for files).
    #[arg(long)]
    clock: Option<String>,
    /// Process the source as fast as possible and report throughput and capture-to-send latency (the first frame,
    /// a whole-image search, reported apart); fails (exit status 1) when throughput is below `[capture] fps` or
    /// the p99 latency above --max-latency-ms.
    #[arg(long)]
    self_test: bool,
    /// The self-test's bound on the p99 latency from capture stamp to datagram sent, ms.
    #[arg(long, default_value_t = 15.0, requires = "self_test")]
    max_latency_ms: f64,
}

#[derive(Args, Debug)]
struct SynthArgs {
    /// Output directory (created).
    #[arg(long)]
    output: PathBuf,
    /// Configuration TOML (its calibration pattern is rendered).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of calibration views.
    #[arg(long, default_value_t = 14)]
    views: usize,
    /// Number of tracking frames.
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Baseline between the cameras, metres.
    #[arg(long, default_value_t = 0.08)]
    baseline_m: f64,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn load_config(path: Option<&Path>) -> Result<TrackConfig> {
    match path {
        Some(p) => Ok(TrackConfig::load(p)?),
        None => Ok(TrackConfig::default()),
    }
}

fn open_sources(a: &SourceArgs, cfg: &TrackConfig) -> Result<StereoSource> {
    let l = SourceSpec::parse(&a.left, "left")?;
    let r = SourceSpec::parse(&a.right, "right")?;
    Ok(StereoSource::open(&l, &r, &cfg.capture)?)
}

/// Whether either source is a live camera (`camera:N`).
fn has_camera(a: &SourceArgs) -> bool {
    [&a.left, &a.right]
        .into_iter()
        .any(|s| matches!(SourceSpec::parse(s, "left"), Ok(SourceSpec::Camera(_))))
}

fn calibrate(a: &CalibrateArgs) -> Result<()> {
    if a.every == 0 {
        bail!("--every must be >= 1");
    }
    let cfg = load_config(a.sources.config.as_deref())?;
    let mut src = open_sources(&a.sources, &cfg)?;
    let camera = has_camera(&a.sources);
    let give_up = a
        .give_up_after
        .unwrap_or(if camera { 0 } else { DEFAULT_GIVE_UP_AFTER });
    let mut col = ViewCollector::new(cfg.calibration.clone())?.with_give_up_after(give_up);
    eprintln!("looking for a {}", describe_pattern(&cfg.calibration));
    let mut seen = 0u64;
    while col.views().len() < a.max_views && a.max_frames.is_none_or(|m| seen < m) {
        let Some(ev) = src.next_event()? else { break };
        seen += 1;
        let CaptureEvent::Frame(f) = ev else { continue };
        if f.index % a.every != 0 {
            continue;
        }
        let outcome = col.offer(f.index, &f.left, &f.right)?;
        eprintln!("frame {:>5}: {}", f.index, outcome.describe());
    }
    let cal = col.calibrate()?;
    cal.save(&a.output)?;
    println!(
        "calibrated from {} views ({}x{}): stereo RMS {:.3} px, left {:.3} px, right {:.3} px",
        cal.views,
        cal.image_width_px,
        cal.image_height_px,
        cal.rms_reprojection_px,
        cal.left_rms_px,
        cal.right_rms_px
    );
    println!(
        "left f {:.1}/{:.1} px c ({:.1}, {:.1}); right f {:.1}/{:.1} px c ({:.1}, {:.1}); baseline {:.2} mm",
        cal.left.fx(),
        cal.left.fy(),
        cal.left.cx(),
        cal.left.cy(),
        cal.right.fx(),
        cal.right.fy(),
        cal.right.cx(),
        cal.right.cy(),
        cal.baseline_m() * 1e3
    );
    if let Some((i, worst)) = cal
        .per_view_rms_px
        .iter()
        .enumerate()
        .max_by(|a, b| a.1[0].max(a.1[1]).total_cmp(&b.1[0].max(b.1[1])))
    {
        println!(
            "worst view {i}: left {:.3} px, right {:.3} px",
            worst[0], worst[1]
        );
    }
    println!("wrote {}", a.output.display());
    Ok(())
}

fn register_cmd(a: &RegisterArgs) -> Result<()> {
    let cfg = load_config(a.config.as_deref())?;
    let pairs = read_pairs_csv(&a.pairs)?;
    let checked = register_checked(&pairs, &cfg.rig, a.reject_outliers)
        .with_context(|| format!("{}", a.pairs.display()))?;
    for o in &checked.dropped {
        eprintln!(
            "dropped {} line {}: residual {:.3} mm (outlier limit {:.3} mm)",
            a.pairs.display(),
            o.line,
            o.residual_m * 1e3,
            checked.outlier_limit_m * 1e3
        );
    }
    let reg = &checked.registration;
    reg.save(&a.output)?;
    println!(
        "registered from {} pairs{}: RMS residual {:.3} mm, max {:.3} mm (robust sigma {:.3} mm, outlier limit \
         {:.3} mm)",
        reg.pairs,
        if checked.dropped.is_empty() {
            String::new()
        } else {
            format!(
                " ({} of {} dropped as outliers)",
                checked.dropped.len(),
                pairs.len()
            )
        },
        reg.rms_residual_m * 1e3,
        reg.max_residual_m * 1e3,
        checked.robust_sigma_m * 1e3,
        checked.outlier_limit_m * 1e3
    );
    println!("wrote {}", a.output.display());
    Ok(())
}

fn run_cmd(a: &RunArgs) -> Result<()> {
    let mut cfg = load_config(a.sources.config.as_deref())?;
    if let Some(t) = &a.target {
        cfg.output.target = t.clone();
        cfg.validate()?;
    }
    let cal = StereoCalibration::load(&a.calibration)?;
    let camera = has_camera(&a.sources);
    cal.check_rig(
        &cfg.rig,
        camera.then_some((cfg.capture.width_px, cfg.capture.height_px)),
        &a.calibration.display().to_string(),
    )?;
    let reg = a
        .registration
        .as_deref()
        .map(Registration::load)
        .transpose()?;
    if a.self_test && !(a.max_latency_ms.is_finite() && a.max_latency_ms > 0.0) {
        bail!(
            "--max-latency-ms {} must be a positive number of milliseconds",
            a.max_latency_ms
        );
    }
    let tracker = Tracker::new(&cfg, &cal, reg.as_ref())?;
    let mut src = open_sources(&a.sources, &cfg)?;
    for note in src.notes() {
        eprintln!("{note}");
    }
    if let Some(c) = &a.clock {
        src.set_clock(CaptureClock::parse(c)?);
    }
    let clock = src.clock();
    if !a.fast && !a.self_test {
        src.pace(Some(cfg.capture.fps));
    }
    src.set_miss_log(Box::new(|m| {
        eprintln!("frame {}: lost at capture ({})", m.index, m.reason)
    }));
    let timings = std::sync::Arc::new(std::sync::Mutex::new(Vec::<FrameTiming>::new()));
    if a.self_test {
        let sink = timings.clone();
        src.set_timing_log(Box::new(move |t| {
            if let Ok(mut v) = sink.lock() {
                v.push(*t);
            }
        }));
    }
    let target = cfg.output.target_addr()?;
    let sender = TipSender::new(target, cfg.output.marker_id)
        .context("opening the UDP sender")?
        .with_key(cfg.output.key()?);
    let sender = stamp_sender(sender, clock);
    let mut lp = TrackLoop::new(src, tracker, sender);
    if let Some(dir) = &a.preview {
        lp = lp.with_preview(PreviewWriter::new(dir, cfg.preview.clone())?);
    }
    if let Some(p) = &a.record {
        lp = lp.with_record(p)?;
    }
    eprintln!(
        "tracking: sending to {target} (marker {}), positions in the {} frame, capture times on the {} clock{}",
        cfg.output.marker_id,
        if reg.is_some() {
            "robot base"
        } else {
            "camera"
        },
        clock.label(),
        if clock.is_unix() {
            " (datagrams flagged UNIX time)"
        } else {
            ""
        }
    );
    let mut last = Instant::now();
    // Capture stamp -> datagram sent (the callback runs right after the send), ns, one per frame.
    let mut latencies_ns: Vec<(u64, u64)> = Vec::new();
    // After the first EARLY_FRAMES frames, say at once when the gates lose most of them for one reason (a live
    // run may never end to print it).
    const EARLY_FRAMES: u64 = 30;
    let mut early: std::collections::BTreeMap<&'static str, u64> = Default::default();
    let mut seen = 0u64;
    let mut warned_early = false;
    let report = lp.run(a.max_frames, |res| {
        seen += 1;
        if let Some(l) = res.lost {
            *early.entry(l.label()).or_insert(0) += 1;
        }
        if seen == EARLY_FRAMES {
            for w in gate_warnings(&early, seen, &cfg) {
                eprintln!("warning (first {EARLY_FRAMES} frames): {w}");
                warned_early = true;
            }
        }
        if a.self_test {
            let sent = clock.now_ns();
            latencies_ns.push((res.index, sent.saturating_sub(res.capture_time_ns)));
            return;
        }
        if last.elapsed().as_secs_f64() >= 5.0 {
            last = Instant::now();
            match (res.position_m, res.lost) {
                (Some(p), _) => eprintln!(
                    "frame {}: ({:.2}, {:.2}, {:.2}) mm",
                    res.index,
                    p[0] * 1e3,
                    p[1] * 1e3,
                    p[2] * 1e3
                ),
                (None, Some(l)) => eprintln!("frame {}: lost ({})", res.index, l.label()),
                _ => {}
            }
        }
    })?;
    let lost: Vec<String> = report
        .lost
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    println!(
        "{} frames, {} valid, {} lost{}{}; mean residual {:.3} px (max {:.3}); {:.1} frames/s; {} datagrams sent, \
         session {:08x}",
        report.frames,
        report.valid,
        report.lost_total(),
        if lost.is_empty() { "" } else { ": " },
        lost.join(", "),
        report.mean_residual_px,
        report.max_residual_px,
        report.rate_hz(),
        report.sent,
        report.session_id
    );
    if !warned_early {
        for w in gate_warnings(&report.lost, report.frames, &cfg) {
            eprintln!("warning: {w}");
        }
    }
    if report.send_errors > 0 {
        eprintln!(
            "warning: {} datagrams could not be sent (last error: {})",
            report.send_errors,
            report.last_send_error.as_deref().unwrap_or("?")
        );
    }
    if a.self_test {
        let timings = timings.lock().map(|v| v.clone()).unwrap_or_default();
        self_test_verdict(
            report.rate_hz(),
            cfg.capture.fps,
            &latencies_ns,
            &timings,
            a.max_latency_ms,
        )?;
    }
    Ok(())
}

/// Warnings for a run whose frames were mostly lost to one gate, naming the likely cause.
fn gate_warnings(
    lost: &std::collections::BTreeMap<&'static str, u64>,
    frames: u64,
    cfg: &TrackConfig,
) -> Vec<String> {
    let share = |label: &str| lost.get(label).copied().unwrap_or(0) as f64 / frames.max(1) as f64;
    let mut out = Vec::new();
    if share("size_mismatch") > 0.5 {
        out.push(format!(
            "in most frames the marker's image size does not match its triangulated distance: the calibration's \
             scale (baseline) or [tracking] marker_diameter_m = {} m is wrong for this rig",
            cfg.tracking.marker_diameter_m
        ));
    }
    if share("ambiguous") + share("cluttered") > 0.5 {
        out.push(
            "in most frames several marker-like objects passed every gate: remove same-coloured objects from the \
             view, or narrow [detection] hsv_ranges"
                .to_owned(),
        );
    }
    if share("residual") > 0.5 {
        out.push(
            "in most frames the two cameras' candidates lie off each other's epipolar lines: a camera has moved \
             since calibration, or the calibration is of another rig"
                .to_owned(),
        );
    }
    out
}

/// Nearest-rank percentile of sorted values (`p` in 0..=1); 0 for none.
fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// `p50 a ms, p99 b ms, max c ms` of ns values.
fn spread_ms(values: &mut [u64]) -> (f64, String) {
    values.sort_unstable();
    let ms = |ns: u64| ns as f64 * 1e-6;
    let p99 = ms(percentile(values, 0.99));
    (
        p99,
        format!(
            "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            ms(percentile(values, 0.5)),
            p99,
            ms(values.last().copied().unwrap_or(0))
        ),
    )
}

/// Prints the self-test figures and fails when throughput or latency miss their bounds.
fn self_test_verdict(
    rate_hz: f64,
    fps: f64,
    latencies_ns: &[(u64, u64)],
    timings: &[FrameTiming],
    max_latency_ms: f64,
) -> Result<()> {
    let Some(&(first_index, first_ns)) = latencies_ns.first() else {
        bail!("self-test: the source delivered no frame, nothing was measured");
    };
    // The first pair is searched in whole images and allocates the buffers: a start-up cost, reported apart
    // (unless it is the only one).
    let steady = if latencies_ns.len() > 1 {
        &latencies_ns[1..]
    } else {
        latencies_ns
    };
    let mut total: Vec<u64> = steady.iter().map(|l| l.1).collect();
    let (p99, total_s) = spread_ms(&mut total);
    let ready: std::collections::HashMap<u64, u64> = timings
        .iter()
        .map(|t| (t.index, t.ready_ns.saturating_sub(t.capture_time_ns)))
        .collect();
    let mut capture: Vec<u64> = steady
        .iter()
        .filter_map(|(i, _)| ready.get(i).copied())
        .collect();
    let mut track: Vec<u64> = steady
        .iter()
        .filter_map(|(i, l)| ready.get(i).map(|r| l.saturating_sub(*r)))
        .collect();
    let first = if latencies_ns.len() > 1 {
        format!(
            "first frame {first_index}: {:.2} ms, not counted",
            first_ns as f64 * 1e-6
        )
    } else {
        "a single frame: start-up included".to_owned()
    };
    println!(
        "self-test: {} frames at {rate_hz:.1} frames/s (camera rate [capture] fps = {fps}); latency capture -> \
         datagram sent over {} frames: {total_s} ({first})",
        latencies_ns.len(),
        total.len(),
    );
    println!(
        "  where it goes: capture (read + decode both images) {}; tracking (detect, triangulate, send) {}",
        spread_ms(&mut capture).1,
        spread_ms(&mut track).1
    );
    let mut failures = Vec::new();
    if rate_hz < fps {
        failures.push(format!(
            "throughput {rate_hz:.1} frames/s is below the camera rate of {fps} frames/s ([capture] fps): \
             frames would queue up or be dropped"
        ));
    }
    if p99 > max_latency_ms {
        failures.push(format!(
            "p99 latency {p99:.2} ms is above the bound of {max_latency_ms} ms (--max-latency-ms)"
        ));
    }
    if failures.is_empty() {
        println!("self-test passed");
        Ok(())
    } else {
        bail!("self-test failed: {}", failures.join("; "))
    }
}

fn write_image(path: &Path, img: &opencv::core::Mat) -> Result<()> {
    let params: Vector<i32> = Vector::from_iter([imgcodecs::IMWRITE_JPEG_QUALITY, 95]);
    let ok = imgcodecs::imwrite(path, img, &params)
        .with_context(|| format!("writing {}", path.display()))?;
    if !ok {
        bail!("OpenCV could not write {}", path.display());
    }
    Ok(())
}

fn synth_cmd(a: &SynthArgs) -> Result<()> {
    if !(a.baseline_m.is_finite() && (0.01..=0.3).contains(&a.baseline_m)) {
        bail!("--baseline-m {} must be in 0.01..=0.3 m", a.baseline_m);
    }
    let cfg = load_config(a.config.as_deref())?;
    let rig = synth::paper_rig(a.baseline_m);
    let dirs = ["calib/left", "calib/right", "track/left", "track/right"];
    for d in dirs {
        let p = a.output.join(d);
        std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
    }
    let poses = synth::calibration_poses(&rig, &cfg.calibration, a.views, a.seed)?;
    for (i, pose) in poses.iter().enumerate() {
        for (side, name) in [(0, "left"), (1, "right")] {
            let imaging = synth::Imaging {
                seed: a.seed.wrapping_mul(1000).wrapping_add(i as u64),
                ..synth::Imaging::default()
            };
            let img = synth::render_pattern(&rig, side, &cfg.calibration, pose, &imaging)?;
            write_image(
                &a.output.join(format!("calib/{name}/view_{i:03}.jpg")),
                &img,
            )?;
        }
    }
    // Consecutive camera frames of a tip moving at 60 mm/s (what `run` replays at capture.fps).
    let path = synth::tip_path_timed(a.frames, a.seed, cfg.capture.fps, 0.06);
    let truth_path = a.output.join("truth.csv");
    let mut truth = std::fs::File::create(&truth_path)
        .with_context(|| format!("creating {}", truth_path.display()))?;
    writeln!(
        truth,
        "frame,x_m,y_m,z_m,camera_x_m,camera_y_m,camera_z_m,visible"
    )?;
    let cam_from_base = rig.left.camera_from_world;
    for (k, tip) in path.iter().enumerate() {
        let mut scene = synth::Scene::marker_at(
            *tip,
            synth::Imaging {
                seed: a.seed.wrapping_mul(7919).wrapping_add(k as u64),
                ..synth::Imaging::default()
            },
        );
        // Every tenth frame hides the marker from the right camera (a lost frame); others add challenges.
        let visible = k % 10 != 8;
        match k % 10 {
            3 => scene.overlays[0].push(synth::occluder_over_marker(&rig, 0, &scene, 0.3, 0.7)?),
            6 => {
                let c = synth::marker_centre_px(&rig, 1, &scene)?;
                scene.overlays[1].push(synth::ImageShape::Ellipse {
                    centre_px: [c[0] - 140.0, c[1] + 90.0],
                    axes_px: [60.0, 6.0],
                    angle_deg: 30.0,
                    bgr: synth::MARKER_BGR,
                });
            }
            8 => scene.overlays[1].push(synth::occluder_over_marker(&rig, 1, &scene, 1.2, 0.0)?),
            _ => {}
        }
        for (side, name) in [(0, "left"), (1, "right")] {
            let img = synth::render_scene(&rig, side, &scene)?;
            write_image(
                &a.output.join(format!("track/{name}/frame_{k:06}.jpg")),
                &img,
            )?;
        }
        let c = cam_from_base.apply(*tip);
        writeln!(
            truth,
            "{k},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{}",
            tip[0], tip[1], tip[2], c[0], c[1], c[2], visible as u8
        )?;
    }
    println!(
        "rendered {} calibration views and {} tracking frames (1920x1080, JPEG q95) to {}; ground truth in {}",
        poses.len(),
        path.len(),
        a.output.display(),
        truth_path.display()
    );
    Ok(())
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Calibrate(a) => calibrate(a),
        Command::Register(a) => register_cmd(a),
        Command::Run(a) => run_cmd(a),
        Command::Synth(a) => synth_cmd(a),
        Command::PrintConfig => {
            print!("{}", TrackConfig::default_toml());
            Ok(())
        }
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_lost_mostly_to_one_gate_is_told_the_likely_cause() {
        let cfg = TrackConfig::default();
        let mut lost = std::collections::BTreeMap::new();
        lost.insert("size_mismatch", 20);
        lost.insert("not_detected_right", 4);
        let w = gate_warnings(&lost, 30, &cfg);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("marker_diameter_m = 0.004") && w[0].contains("baseline"));
        // Half or fewer frames lost to a gate is not a pattern.
        lost.insert("size_mismatch", 15);
        assert!(gate_warnings(&lost, 30, &cfg).is_empty());
        let mut lost = std::collections::BTreeMap::new();
        lost.insert("ambiguous", 10);
        lost.insert("cluttered", 6);
        lost.insert("residual", 2);
        let w = gate_warnings(&lost, 30, &cfg);
        assert!(
            w.len() == 1 && w[0].contains("marker-like objects"),
            "{w:?}"
        );
        lost.insert("residual", 20);
        assert_eq!(gate_warnings(&lost, 30, &cfg).len(), 2);
    }
}
