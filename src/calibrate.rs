//! `ctr-control calibrate`: fit a robot description to measured tips and backbone points.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use ctr_model::{CalibrationData, CalibrationSettings, Robot, calibrate};

/// Arguments of `calibrate`.
#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Nominal robot description (TOML): the starting point and everything that is not fitted.
    #[arg(long)]
    pub robot: PathBuf,
    /// Measurements (CSV): columns config,kind,beta1..betaN,theta1..thetaN,x,y,z and optionally
    /// fx,fy,fz; one measured point per row, kind `tip` or `backbone` (see the README).
    #[arg(long)]
    pub data: PathBuf,
    /// Where to write the calibrated robot description (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration settings (TOML): free parameters and bounds, weights, base frame. Default:
    /// E of tubes 2..N, G and curvature of every tube.
    #[arg(long)]
    pub settings: Option<PathBuf>,
    /// Where to write the full report (TOML). Default: OUT with the extension `report.toml`.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Leave out invalid data rows (listed in the report) instead of stopping at the first.
    #[arg(long)]
    pub skip_bad_rows: bool,
    /// Exit 0 even when the fit is not reliable (not converged, a parameter not identifiable
    /// or at a bound, residuals far above the stated noise); by default such a fit is still
    /// written, with its warnings, and the exit status is 2.
    #[arg(long)]
    pub accept_unreliable: bool,
}

/// Exit status of a calibration whose fit was written but is not reliable.
pub const UNRELIABLE_EXIT: u8 = 2;

fn write(path: &Path, text: &str) -> Result<()> {
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The same file, for paths that may not exist yet.
fn same_file(a: &Path, b: &Path) -> bool {
    let full = |p: &Path| std::fs::canonicalize(p).or_else(|_| std::path::absolute(p));
    matches!((full(a), full(b)), (Ok(x), Ok(y)) if x == y)
}

/// Refuses outputs that would overwrite an input or each other, and outputs that cannot be
/// written, before the fit runs (a fit can take minutes).
fn check_outputs(args: &CalibrateArgs, report: &Path) -> Result<()> {
    let inputs = [
        ("--robot", Some(&args.robot)),
        ("--data", Some(&args.data)),
        ("--settings", args.settings.as_ref()),
    ];
    for (flag, out) in [("--out", &args.out), ("--report", &report.to_path_buf())] {
        for (iflag, input) in inputs {
            if let Some(input) = input
                && same_file(out, input)
            {
                anyhow::bail!(
                    "{flag} {} is the {iflag} input: the calibration does not overwrite its \
                     inputs (write the calibrated description to another file)",
                    out.display()
                );
            }
        }
    }
    if same_file(&args.out, report) {
        anyhow::bail!(
            "--report {} is the --out file: give the report another path",
            report.display()
        );
    }
    for path in [&args.out, &report.to_path_buf()] {
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating {} for {}", dir.display(), path.display()))?;
        }
        // opened for appending, so that an existing file stays as it is until the fit is done
        let existed = path.exists();
        std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(path)
            .with_context(|| format!("{} cannot be written", path.display()))?;
        if !existed {
            let _ = std::fs::remove_file(path);
        }
    }
    Ok(())
}

/// Runs the calibration and writes the calibrated description and the report. Returns
/// whether the fit is reliable (or `--accept-unreliable` was given).
pub fn run(args: &CalibrateArgs) -> Result<bool> {
    let robot = Robot::from_toml_file(&args.robot).context("loading the robot description")?;
    let settings = match &args.settings {
        Some(p) => CalibrationSettings::from_toml_file(p).context("loading the settings")?,
        None => CalibrationSettings::default(),
    };
    settings
        .validate()
        .context("checking the calibration settings")?;
    let report = args
        .report
        .clone()
        .unwrap_or_else(|| args.out.with_extension("report.toml"));
    check_outputs(args, &report)?;
    let data = CalibrationData::from_csv_file(&robot, &args.data, args.skip_bad_rows)
        .context("reading the calibration data")?;
    let (tips, points) = data.count_points();
    eprintln!(
        "calibrate: {} configurations ({tips} tips, {points} backbone points){}",
        data.measurements.len(),
        if data.rejected.is_empty() {
            String::new()
        } else {
            format!(", {} rows left out", data.rejected.len())
        }
    );
    for r in &data.rejected {
        eprintln!("  left out line {}: {}", r.line, r.reason);
    }
    let t0 = Instant::now();
    let cal = calibrate(&robot, &data, &settings).context("calibrating")?;
    let secs = t0.elapsed().as_secs_f64();
    write(&args.out, &cal.robot_toml())?;
    write(&report, &cal.report_toml())?;
    eprintln!(
        "calibrate: {} after {} iterations ({} model evaluations, {secs:.1} s)",
        cal.status.as_str(),
        cal.iterations,
        cal.evaluations
    );
    let mm = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.3} mm", v * 1e3));
    eprintln!(
        "  RMS tip error {} -> {}, RMS backbone distance {} -> {}, residual scale {:.3}",
        mm(cal.initial_rms_tip_error_m),
        mm(cal.rms_tip_error_m),
        mm(cal.initial_rms_backbone_m),
        mm(cal.rms_backbone_m),
        cal.residual_scale
    );
    eprintln!(
        "  {:<20} {:>14} {:>14} {:>12}  {:.0}% interval",
        "parameter",
        "initial",
        "fitted",
        "std. error",
        100.0 * settings.confidence_level
    );
    for p in &cal.parameters {
        let (se, ci) = match (p.standard_error, p.confidence_interval) {
            (Some(e), Some([a, b])) => (format!("{e:.3e}"), format!("[{a:.5e}, {b:.5e}]")),
            _ if p.at_bound => ("-".to_string(), "at a bound".to_string()),
            _ if !p.identifiable => ("-".to_string(), "NOT IDENTIFIABLE".to_string()),
            _ => ("-".to_string(), "-".to_string()),
        };
        eprintln!(
            "  {:<20} {:>14.6e} {:>14.6e} {:>12}  {ci} {}",
            p.name, p.initial, p.value, se, p.unit
        );
    }
    for w in &cal.warnings {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "calibrate: wrote {} and {}",
        args.out.display(),
        report.display()
    );
    if !cal.reliable {
        eprintln!(
            "calibrate: the fit is NOT RELIABLE (see the warnings above){}",
            if args.accept_unreliable {
                "; exit status 0 (--accept-unreliable)".to_string()
            } else {
                format!("; exit status {UNRELIABLE_EXIT} (--accept-unreliable exits 0)")
            }
        );
    }
    Ok(cal.reliable || args.accept_unreliable)
}
