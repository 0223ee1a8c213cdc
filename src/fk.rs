//! `ctr-control fk`: forward kinematics of a CSV of joint configurations.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use ctr_model::{
    BackbonePoint, Equilibrium, ModelSettings, Robot, SolveStatus, Wrench, backbone,
    follow_or_solve,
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
    /// status, reason).
    #[arg(long)]
    pub output: PathBuf,
    /// Solve every row independently (cold), instead of following the branch from the previous
    /// row.
    #[arg(long)]
    pub cold: bool,
    /// Also write backbone samples at most this far apart (m) to OUTPUT with the extension
    /// `.backbone.csv` (columns row, s, x, y, z).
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

/// Runs the batch.
pub fn run(args: &FkArgs) -> Result<()> {
    let robot = Robot::from_toml_file(&args.robot).context("loading the robot description")?;
    let settings = ModelSettings::default();
    if let Some(step) = args.backbone_step
        && !(step.is_finite() && step > 0.0)
    {
        bail!("--backbone-step must be a positive length in metres, got {step}");
    }
    let n = robot.n_tubes();
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_path(&args.input)
        .with_context(|| format!("opening {}", args.input.display()))?;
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
    let (mut counts, mut rows) = ([0usize; 4], 0usize);
    for (row, rec) in rdr.records().enumerate() {
        rows += 1;
        let line = row + 2;
        // the row as given (cut or padded to the header), echoed before the results
        let mut fields: Vec<String> = rec
            .as_ref()
            .map(|r| r.iter().map(String::from).collect())
            .unwrap_or_default();
        fields.resize(header.len(), String::new());
        let parsed = rec
            .map_err(|e| format!("line {line}: unreadable CSV record: {e}"))
            .and_then(|r| parse_row(&r, &header, line));
        let outcome = parsed.and_then(|vals| {
            let q = &vals[..2 * n];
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
            res.map_err(|e| format!("line {line}: {e}"))
        });
        match outcome {
            Ok(eq) => {
                let status = eq.status;
                counts[match status {
                    SolveStatus::Converged => 0,
                    SolveStatus::NotConverged => 1,
                    SolveStatus::Snapped => 2,
                }] += 1;
                let mut rec = fields;
                let p = eq.tip.position;
                rec.extend([p.x, p.y, p.z].iter().map(|v| format!("{v:.12e}")));
                let r = eq.tip.rotation;
                for i in 0..3 {
                    for j in 0..3 {
                        rec.push(format!("{:.12e}", r[(i, j)]));
                    }
                }
                rec.extend(eq.psi().iter().map(|v| format!("{v:.12e}")));
                rec.push(format!("{:.3e}", eq.residual_norm));
                rec.push(format!("{:.6e}", eq.stability.measure()));
                rec.push(status.as_str().to_string());
                rec.push(String::new());
                wtr.write_record(&rec)?;
                if let (Some(w), Some(step)) = (bb_writer.as_mut(), args.backbone_step)
                    && !eq.loaded()
                    && status.is_solution()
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
                counts[3] += 1;
                let mut rec = fields;
                rec.extend(std::iter::repeat_n(String::new(), 3 + 9 + n + 2));
                rec.push("invalid_input".to_string());
                rec.push(reason);
                wtr.write_record(&rec)?;
            }
        }
    }
    wtr.flush()?;
    if let Some(mut w) = bb_writer {
        w.flush()?;
    }
    eprintln!(
        "fk: {rows} rows -> {}: {} converged, {} snapped, {} not converged, {} invalid",
        args.output.display(),
        counts[0],
        counts[2],
        counts[1],
        counts[3]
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
