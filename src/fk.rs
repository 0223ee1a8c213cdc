//! `ctr-control fk`: forward kinematics of a CSV of joint configurations.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use ctr_model::{
    BackbonePoint, Equilibrium, MAX_BACKBONE_POINTS, ModelError, ModelSettings, Robot, SolveStatus,
    Wrench, backbone, backbone_step_limit, follow_or_solve,
};
use nalgebra::Vector3;

/// Arguments of `fk`.
#[derive(Args, Debug)]
pub struct FkArgs {
    /// Robot description (TOML).
    #[arg(long)]
    pub robot: PathBuf,
    /// Input CSV: columns beta1..betaN,theta1..thetaN (m, rad), optionally fx,fy,fz,mx,my,mz
    /// (N, N m, world frame).
    #[arg(long)]
    pub input: PathBuf,
    /// Output CSV (the input columns, then x,y,z, r11..r33, psi1..psiN, residual, stability,
    /// status, reason). Status: converged, snapped, not_converged (the values are the last
    /// iterate), outside_limits (a row outside the robot's [limits], solved all the same) or
    /// invalid_input; every status but converged has a reason. A value that is not finite is
    /// left empty, never written as NaN.
    #[arg(long)]
    pub output: PathBuf,
    /// Solve every row independently (cold), instead of following the branch from the previous
    /// row.
    #[arg(long)]
    pub cold: bool,
    /// Also write backbone samples at most this far apart (m) to OUTPUT with the extension
    /// `.backbone.csv` (columns row, s, x, y, z), for unloaded rows. At most 100000 samples a
    /// row: a step below L_1 / 100000 is refused before anything is written.
    #[arg(long, value_name = "M")]
    pub backbone_step: Option<f64>,
}

fn expected_header(n: usize) -> (Vec<String>, Vec<String>) {
    let mut q: Vec<String> = (1..=n).map(|i| format!("beta{i}")).collect();
    q.extend((1..=n).map(|i| format!("theta{i}")));
    let w = ["fx", "fy", "fz", "mx", "my", "mz"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    (q, w)
}

/// What `fk` writes in a row's `status` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RowStatus {
    /// The solver's outcome for a row inside every joint limit.
    Solved(SolveStatus),
    /// A kinematically valid row outside the robot's `[limits]` (solved all the same; the
    /// reason names the limit and the solver's outcome).
    OutsideLimits,
    /// A row that could not be read or is not a valid configuration.
    InvalidInput,
}

impl RowStatus {
    const ALL: [RowStatus; 5] = [
        RowStatus::Solved(SolveStatus::Converged),
        RowStatus::Solved(SolveStatus::Snapped),
        RowStatus::Solved(SolveStatus::NotConverged),
        RowStatus::OutsideLimits,
        RowStatus::InvalidInput,
    ];

    fn as_str(self) -> &'static str {
        match self {
            RowStatus::Solved(s) => s.as_str(),
            RowStatus::OutsideLimits => "outside_limits",
            RowStatus::InvalidInput => "invalid_input",
        }
    }

    fn index(self) -> usize {
        RowStatus::ALL.iter().position(|s| *s == self).unwrap_or(0)
    }
}

/// A number for a result column: empty when it is not finite (a non-converged row's last
/// iterate can be NaN or infinite; no such value is written).
fn num(v: f64, precision: usize) -> String {
    if v.is_finite() {
        format!("{v:.precision$e}")
    } else {
        String::new()
    }
}

/// Why a solved row has the status it has (empty for `converged`).
fn solve_reason(eq: &Equilibrium, settings: &ModelSettings) -> String {
    match eq.status {
        SolveStatus::Converged => String::new(),
        SolveStatus::Snapped => format!(
            "the branch followed from the previous row ended (a fold): the solution jumped to \
             another stable branch ({} snap(s))",
            eq.snaps
        ),
        SolveStatus::NotConverged => {
            let load = eq.wrench.force.norm();
            let load = if load > 0.0 {
                format!(" with a tip force of {load:.3e} N")
            } else {
                String::new()
            };
            if eq.residual_norm.is_finite() {
                format!(
                    "the boundary-value problem did not converge{load}: residual {:.3e} 1/m \
                     after {} Newton iterations (tolerance {:.1e} 1/m); the values are the \
                     last iterate",
                    eq.residual_norm, eq.iterations, settings.bvp_tolerance
                )
            } else {
                format!(
                    "the boundary-value problem did not converge{load}: the iterate left the \
                     finite numbers after {} Newton iterations (no equilibrium found near \
                     this load); its values that are not finite are left empty",
                    eq.iterations
                )
            }
        }
    }
}

/// Runs the batch.
pub fn run(args: &FkArgs) -> Result<()> {
    let robot = Robot::from_toml_file(&args.robot).context("loading the robot description")?;
    let settings = ModelSettings::default();
    if let Some(step) = args.backbone_step {
        if !(step.is_finite() && step > 0.0) {
            bail!("--backbone-step must be a positive length in metres, got {step}");
        }
        let min = backbone_step_limit(&robot);
        if step < min {
            bail!(
                "--backbone-step {step} m would write up to {:.3e} samples per row along the \
                 {:.4} m innermost tube, more than the {MAX_BACKBONE_POINTS} allowed: the step \
                 must be >= {min:.3e} m",
                robot.tubes()[0].length / step,
                robot.tubes()[0].length
            );
        }
    }
    let n = robot.n_tubes();
    let text =
        std::fs::read(&args.input).with_context(|| format!("opening {}", args.input.display()))?;
    // Byte offsets of the line ends: the csv reader's own line count skips blank lines.
    let line_ends: Vec<usize> = text
        .iter()
        .enumerate()
        .filter(|(_, b)| **b == b'\n')
        .map(|(i, _)| i)
        .collect();
    // A record's position is where the reader started looking for it: skip the blank lines.
    let line_of = |byte: u64| {
        let mut b = usize::try_from(byte).unwrap_or(usize::MAX).min(text.len());
        while b < text.len() && matches!(text[b], b'\n' | b'\r') {
            b += 1;
        }
        line_ends.partition_point(|&e| e < b) + 1
    };
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(&text[..]);
    let header: Vec<String> = rdr
        .headers()
        .with_context(|| format!("reading the header of {}", args.input.display()))?
        .iter()
        .map(|s| s.to_string())
        .collect();
    let (qh, wh) = expected_header(n);
    let with_wrench = if header == qh {
        false
    } else if header.len() == qh.len() + 6
        && header[..qh.len()] == qh[..]
        && header[qh.len()..] == wh[..]
    {
        true
    } else {
        bail!(
            "{}: header must be `{}` (this robot has {n} tubes), optionally followed by `{}`; found `{}`",
            args.input.display(),
            qh.join(","),
            wh.join(","),
            header.join(",")
        );
    };
    if let Some(dir) = args.output.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut wtr = csv::Writer::from_path(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let mut out_header = header.clone();
    out_header.extend(["x", "y", "z"].map(String::from));
    for i in 1..=3 {
        for j in 1..=3 {
            out_header.push(format!("r{i}{j}"));
        }
    }
    out_header.extend((1..=n).map(|i| format!("psi{i}")));
    out_header.extend(["residual", "stability", "status", "reason"].map(String::from));
    wtr.write_record(&out_header)?;
    let mut bb_writer = match args.backbone_step {
        Some(_) => {
            let p = args.output.with_extension("backbone.csv");
            let mut w =
                csv::Writer::from_path(&p).with_context(|| format!("creating {}", p.display()))?;
            w.write_record(["row", "s", "x", "y", "z"])?;
            Some(w)
        }
        None => None,
    };
    let mut pts: Vec<BackbonePoint> = Vec::new();
    let mut prev: Option<Equilibrium> = None;
    let (mut counts, mut row) = ([0usize; RowStatus::ALL.len()], 0usize);
    let mut record = csv::StringRecord::new();
    loop {
        // the file's own line, from the record's byte offset (the reader does not count the
        // blank lines it skips)
        let read = rdr.read_record(&mut record);
        let line = line_of(rdr.position().byte());
        let rec = match read {
            Ok(false) => break,
            Ok(true) => Ok(&record),
            Err(e) => Err(e),
        };
        let line = match &rec {
            Ok(r) => r.position().map_or(line, |p| line_of(p.byte())),
            Err(e) => e.position().map_or(line, |p| line_of(p.byte())),
        };
        // the row as given (cut or padded to the header), echoed before the results
        let mut fields: Vec<String> = rec
            .as_ref()
            .map(|r| r.iter().map(String::from).collect())
            .unwrap_or_default();
        fields.resize(header.len(), String::new());
        let parsed = rec
            .map_err(|e| format!("line {line}: unreadable CSV record: {e}"))
            .and_then(|r| parse_row(r, &header, line));
        let outcome = parsed.and_then(|vals| {
            let q = &vals[..2 * n];
            let limits = match robot.check_limits(q) {
                Ok(()) => None,
                Err(ModelError::OutsideLimits(v)) => Some(v),
                Err(e) => return Err(format!("line {line}: {e}")),
            };
            let w = if with_wrench {
                Wrench {
                    force: Vector3::new(vals[2 * n], vals[2 * n + 1], vals[2 * n + 2]),
                    moment: Vector3::new(vals[2 * n + 3], vals[2 * n + 4], vals[2 * n + 5]),
                }
            } else {
                Wrench::default()
            };
            let wrench = (!w.is_zero()).then_some(w);
            let from = if args.cold { None } else { prev.as_ref() };
            let res = follow_or_solve(&robot, &settings, from, q, wrench.as_ref());
            res.map(|eq| (eq, limits))
                .map_err(|e| format!("line {line}: {e}"))
        });
        match outcome {
            Ok((eq, limits)) => {
                let solved = solve_reason(&eq, &settings);
                let (status, reason) = match limits {
                    None => (RowStatus::Solved(eq.status), solved),
                    Some(v) => (
                        RowStatus::OutsideLimits,
                        format!(
                            "line {line}: outside the joint limits: {v}; solved all the same: {}{}",
                            eq.status.as_str(),
                            if solved.is_empty() {
                                String::new()
                            } else {
                                format!(" ({solved})")
                            }
                        ),
                    ),
                };
                counts[status.index()] += 1;
                let mut rec = fields;
                let p = eq.tip.position;
                rec.extend([p.x, p.y, p.z].iter().map(|v| num(*v, 12)));
                let r = eq.tip.rotation;
                for i in 0..3 {
                    for j in 0..3 {
                        rec.push(num(r[(i, j)], 12));
                    }
                }
                rec.extend(eq.psi().iter().map(|v| num(*v, 12)));
                rec.push(num(eq.residual_norm, 3));
                rec.push(num(eq.stability.measure(), 6));
                rec.push(status.as_str().to_string());
                rec.push(reason);
                wtr.write_record(&rec)?;
                if let (Some(w), Some(step)) = (bb_writer.as_mut(), args.backbone_step)
                    && !eq.loaded()
                    && eq.status.is_solution()
                {
                    backbone(&robot, &settings, eq.q(), eq.psi(), step, &mut pts)?;
                    for pt in &pts {
                        w.write_record(&[
                            row.to_string(),
                            format!("{:.9e}", pt.s),
                            format!("{:.12e}", pt.position.x),
                            format!("{:.12e}", pt.position.y),
                            format!("{:.12e}", pt.position.z),
                        ])?;
                    }
                }
                prev = Some(eq);
            }
            Err(reason) => {
                counts[RowStatus::InvalidInput.index()] += 1;
                let mut rec = fields;
                rec.extend(std::iter::repeat_n(String::new(), 3 + 9 + n + 2));
                rec.push(RowStatus::InvalidInput.as_str().to_string());
                rec.push(reason);
                wtr.write_record(&rec)?;
            }
        }
        row += 1;
    }
    wtr.flush()?;
    if let Some(mut w) = bb_writer {
        w.flush()?;
    }
    let summary: Vec<String> = RowStatus::ALL
        .iter()
        .map(|s| format!("{} {}", counts[s.index()], s.as_str()))
        .collect();
    eprintln!(
        "fk: {row} rows -> {}: {}",
        args.output.display(),
        summary.join(", ")
    );
    Ok(())
}

fn parse_row(
    r: &csv::StringRecord,
    header: &[String],
    line: usize,
) -> std::result::Result<Vec<f64>, String> {
    if r.len() != header.len() {
        return Err(format!(
            "line {line}: {} fields, expected {}",
            r.len(),
            header.len()
        ));
    }
    r.iter()
        .zip(header)
        .map(|(s, h)| match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(v) => Err(format!("line {line}: column {h} is not finite ({v})")),
            Err(_) => Err(format!("line {line}: column {h} is not a number: `{s}`")),
        })
        .collect()
}
