//! `ctr-control fk`: forward kinematics of a CSV of joint configurations.
//!
//! The rows are read in batches and solved in parallel on a pool of `--threads` worker threads;
//! the output is written in the input's row order and does not depend on the thread count.
//! With `--cold` every row is independent. Along a path (the default) the rows of a path are
//! followed in order within a piece; a path is cut where the path rule solves cold anyway
//! (`ctr_model::follow_or_solve`: the first valid row, and a row farther than
//! [`ctr_model::PATH_STEP`] from the previous valid row), so each piece starts with the same
//! cold solve as in one sequential pass and the results do not depend on the thread count.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use ctr_model::{
    BackbonePoint, Equilibrium, LimitViolation, MAX_BACKBONE_POINTS, ModelError, ModelSettings,
    PATH_STEP, Robot, SolveStatus, Wrench, backbone, backbone_step_limit, follow_or_solve,
};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Largest `--threads`.
const MAX_THREADS: usize = 1024;

/// Rows read before a batch is solved (and written), unless `--batch-rows` says otherwise:
/// bounds the memory of any input size.
const BATCH_ROWS: usize = 16_384;

/// Output bytes formatted in parallel before they are written (bounds the memory of the
/// backbone samples of a batch).
const WAVE_BYTES: usize = 64 << 20;

/// Stack of a worker thread: the size of a main thread, as the sequential solver had (the
/// solvers keep their work arrays on the stack).
const WORKER_STACK: usize = 8 << 20;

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
    /// iterate), outside_limits (a row outside the robot's `[limits]`, solved all the same) or
    /// invalid_input; every status but converged has a reason. A value that is not finite is
    /// left empty, never written as NaN.
    #[arg(long)]
    pub output: PathBuf,
    /// Solve every row independently (cold), instead of following the branch from the previous
    /// row. A row farther than ctr_model::PATH_STEP (20 mm, 1 rad, 0.25 N, 0.01 N m) from the
    /// previous valid row is solved cold in either mode.
    #[arg(long)]
    pub cold: bool,
    /// Also write backbone samples at most this far apart (m) to OUTPUT with the extension
    /// `.backbone.csv` (columns row, s, x, y, z), for unloaded rows. At most 100000 samples a
    /// row: a step below L_1 / 100000 is refused before anything is written.
    #[arg(long, value_name = "M")]
    pub backbone_step: Option<f64>,
    /// Worker threads solving the rows (1 to 1024; default: one per core). With --cold every
    /// row is independent; otherwise the rows of a path are followed in order within a piece,
    /// and a path is cut where the path rule solves cold anyway (its first valid row, a row
    /// farther than ctr_model::PATH_STEP from the previous valid row), so the results do not
    /// depend on the thread count: the output is the same, byte for byte, for every N.
    #[arg(long, value_name = "N", value_parser = parse_threads)]
    pub threads: Option<usize>,
    /// Rows read before a batch is solved and written (default 16384). A testing aid, hidden
    /// from the help: the output is the same for every value.
    #[arg(long, hide = true, value_name = "ROWS", value_parser = parse_batch_rows)]
    pub batch_rows: Option<usize>,
}

/// `--batch-rows`: a whole number >= 1.
fn parse_batch_rows(s: &str) -> std::result::Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("expected a number of rows >= 1, got `{s}`")),
    }
}

/// `--threads`: a whole number in `1..=MAX_THREADS`.
fn parse_threads(s: &str) -> std::result::Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if (1..=MAX_THREADS).contains(&n) => Ok(n),
        _ => Err(format!(
            "expected a number of worker threads from 1 to {MAX_THREADS}, got `{s}`"
        )),
    }
}

/// One thread per core (as the operating system reports them), at most [`MAX_THREADS`].
fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map_or(1, std::num::NonZeroUsize::get)
        .min(MAX_THREADS)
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

/// Rows of each status.
type Counts = [usize; RowStatus::ALL.len()];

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

/// A row that passed every check before the solve.
struct Input {
    /// The row's numbers: joints (2N), then the wrench if the file has one.
    values: Vec<f64>,
    /// Number of joints 2N.
    joints: usize,
    /// The tip wrench (`None` when zero or absent).
    wrench: Option<Wrench>,
    /// The first `[limits]` entry the row breaks (it is solved all the same).
    limits: Option<LimitViolation>,
}

impl Input {
    fn q(&self) -> &[f64] {
        &self.values[..self.joints]
    }
}

/// A row as read, before it is solved.
struct Row {
    /// The file's line of the record (1-based).
    line: usize,
    /// The fields as given (echoed, cut or padded to the header).
    fields: csv::StringRecord,
    /// The checked row, or why it is invalid input (the reason starts with the line).
    input: std::result::Result<Input, String>,
    /// The row starts a piece: it is solved cold whatever came before it (every valid row with
    /// `--cold`; along a path the first valid row and every one not within
    /// [`PATH_STEP`] of the previous valid row).
    starts_piece: bool,
}

/// A solved row (with the limit it breaks), or why it is invalid input.
type Outcome = std::result::Result<(Equilibrium, Option<LimitViolation>), String>;

/// What stays the same for every batch of a run.
struct Job<'a> {
    robot: &'a Robot,
    settings: &'a ModelSettings,
    cold: bool,
    backbone_step: Option<f64>,
    /// Fields of the input header.
    header_len: usize,
    /// Rows of a batch.
    batch_rows: usize,
    pool: rayon::ThreadPool,
}

/// The output files.
struct Output {
    fk: BufWriter<File>,
    backbone: Option<BufWriter<File>>,
}

impl Output {
    fn flush(&mut self) -> Result<()> {
        self.fk.flush().context("writing the output")?;
        if let Some(b) = self.backbone.as_mut() {
            b.flush().context("writing the backbone output")?;
        }
        Ok(())
    }
}

/// One record's CSV text, as a [`csv::Writer`] writes it.
fn csv_bytes<I, T>(record: I) -> Result<Vec<u8>>
where
    I: IntoIterator<Item = T>,
    T: AsRef<[u8]>,
{
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(record)?;
    w.into_inner().map_err(|e| anyhow!("{}", e.error()))
}

fn create(path: &std::path::Path) -> Result<BufWriter<File>> {
    File::create(path)
        .map(BufWriter::new)
        .with_context(|| format!("creating {}", path.display()))
}

/// Runs the batch.
pub fn run(args: &FkArgs) -> Result<()> {
    let t0 = Instant::now();
    let threads = args.threads.unwrap_or_else(default_threads);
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
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .stack_size(WORKER_STACK)
        .thread_name(|i| format!("fk-worker-{i}"))
        .build()
        .with_context(|| format!("starting {threads} worker thread(s)"))?;
    if let Some(dir) = args.output.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut out_header = header.clone();
    out_header.extend(["x", "y", "z"].map(String::from));
    for i in 1..=3 {
        for j in 1..=3 {
            out_header.push(format!("r{i}{j}"));
        }
    }
    out_header.extend((1..=n).map(|i| format!("psi{i}")));
    out_header.extend(["residual", "stability", "status", "reason"].map(String::from));
    let mut fk_file = create(&args.output)?;
    fk_file
        .write_all(&csv_bytes(&out_header)?)
        .context("writing the output")?;
    let backbone_file = match args.backbone_step {
        Some(_) => {
            let p = args.output.with_extension("backbone.csv");
            let mut w = create(&p)?;
            w.write_all(&csv_bytes(["row", "s", "x", "y", "z"])?)
                .context("writing the backbone output")?;
            Some(w)
        }
        None => None,
    };
    let mut output = Output {
        fk: fk_file,
        backbone: backbone_file,
    };
    let job = Job {
        robot: &robot,
        settings: &settings,
        cold: args.cold,
        backbone_step: args.backbone_step,
        header_len: header.len(),
        batch_rows: args.batch_rows.unwrap_or(BATCH_ROWS),
        pool,
    };
    let mut batch: Vec<Row> = Vec::with_capacity(job.batch_rows.min(BATCH_ROWS));
    // the previous valid row's joints and wrench (where a path is cut)
    let mut last_valid: Option<(Vec<f64>, Option<Wrench>)> = None;
    // the last equilibrium of the batches written so far (the path goes on from it)
    let mut carried: Option<Equilibrium> = None;
    let (mut counts, mut row) = (Counts::default(), 0usize);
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
        let fields = rec
            .as_ref()
            .map_or_else(|_| csv::StringRecord::new(), |r| (*r).clone());
        let input = rec
            .map_err(|e| format!("line {line}: unreadable CSV record: {e}"))
            .and_then(|r| parse_row(r, &header, line))
            .and_then(|values| check_row(&robot, values, n, with_wrench, line));
        let starts_piece = match &input {
            Ok(inp) => {
                let starts = args.cold
                    || last_valid.as_ref().is_none_or(|(q, w)| {
                        !PATH_STEP.contains(q, w.as_ref(), inp.q(), inp.wrench.as_ref())
                    });
                let (q, w) = last_valid.get_or_insert_with(|| (Vec::new(), None));
                q.clear();
                q.extend_from_slice(inp.q());
                *w = inp.wrench;
                starts
            }
            Err(_) => false,
        };
        batch.push(Row {
            line,
            fields,
            input,
            starts_piece,
        });
        if batch.len() >= job.batch_rows {
            write_batch(&job, &batch, row, &mut carried, &mut output, &mut counts)?;
            row += batch.len();
            batch.clear();
        }
    }
    write_batch(&job, &batch, row, &mut carried, &mut output, &mut counts)?;
    row += batch.len();
    output.flush()?;
    let summary: Vec<String> = RowStatus::ALL
        .iter()
        .map(|s| format!("{} {}", counts[s.index()], s.as_str()))
        .collect();
    let secs = t0.elapsed().as_secs_f64();
    let rate = if secs > 0.0 {
        format!(", {:.0} rows/s", row as f64 / secs)
    } else {
        String::new()
    };
    eprintln!(
        "fk: {row} rows -> {}: {} ({secs:.2} s{rate}, {threads} thread{})",
        args.output.display(),
        summary.join(", "),
        if threads == 1 { "" } else { "s" }
    );
    Ok(())
}

/// The checks of a parsed row before its solve: the kinematic ordering and the joint limits of
/// the robot, and the wrench (the same checks, and the same messages, as the solver's).
fn check_row(
    robot: &Robot,
    values: Vec<f64>,
    n: usize,
    with_wrench: bool,
    line: usize,
) -> std::result::Result<Input, String> {
    let q = &values[..2 * n];
    let limits = match robot.check_limits(q) {
        Ok(()) => None,
        Err(ModelError::OutsideLimits(v)) => Some(v),
        Err(e) => return Err(format!("line {line}: {e}")),
    };
    let w = if with_wrench {
        let v = &values[2 * n..];
        Wrench {
            force: Vector3::new(v[0], v[1], v[2]),
            moment: Vector3::new(v[3], v[4], v[5]),
        }
    } else {
        Wrench::default()
    };
    w.check().map_err(|e| format!("line {line}: {e}"))?;
    Ok(Input {
        values,
        joints: 2 * n,
        wrench: (!w.is_zero()).then_some(w),
        limits,
    })
}

/// Solves the rows of one piece in order, from `prev` (the equilibrium the piece goes on from,
/// if it continues a path of the previous batch): exactly what one sequential pass does with
/// these rows. Returns the outcomes and the last equilibrium (where the path goes on).
fn solve_piece(
    job: &Job<'_>,
    rows: &[Row],
    mut prev: Option<Equilibrium>,
) -> (Vec<Outcome>, Option<Equilibrium>) {
    let outcomes = rows
        .iter()
        .map(|row| {
            let inp = row.input.as_ref().map_err(Clone::clone)?;
            let from = if job.cold { None } else { prev.as_ref() };
            let eq = follow_or_solve(job.robot, job.settings, from, inp.q(), inp.wrench.as_ref())
                .map_err(|e| format!("line {}: {e}", row.line))?;
            prev = Some(eq);
            Ok((eq, inp.limits))
        })
        .collect();
    (outcomes, prev)
}

/// Solves a batch of rows (`first`: the index of its first row in the file) in parallel,
/// formats its output in parallel and writes it in row order. `carried`: the last
/// equilibrium of the rows before the batch, updated to the batch's last one.
fn write_batch(
    job: &Job<'_>,
    rows: &[Row],
    first: usize,
    carried: &mut Option<Equilibrium>,
    output: &mut Output,
    counts: &mut Counts,
) -> Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    // pieces: each starts at a row solved cold whatever came before (or at the batch's start,
    // going on from the path of the previous batch)
    let mut starts: Vec<usize> = std::iter::once(0)
        .chain((1..rows.len()).filter(|&i| rows[i].starts_piece))
        .collect();
    starts.push(rows.len());
    let pieces: Vec<(Vec<Outcome>, Option<Equilibrium>)> = job.pool.install(|| {
        starts
            .par_windows(2)
            .map(|w| {
                let prev = if rows[w[0]].starts_piece {
                    None
                } else {
                    *carried
                };
                solve_piece(job, &rows[w[0]..w[1]], prev)
            })
            .collect()
    });
    if let Some((_, last)) = pieces.last() {
        *carried = *last;
    }
    let outcomes: Vec<Outcome> = pieces.into_iter().flat_map(|(o, _)| o).collect();
    // format in parallel, a wave of rows at a time (the backbone samples of a row can take
    // megabytes), in blocks of rows
    let samples = job.backbone_step.map_or(0.0, |step| {
        (job.robot.tubes()[0].length / step).ceil() + 4.0 * job.robot.n_tubes() as f64
    });
    let row_bytes = 512.0 + 80.0 * samples;
    let wave = ((WAVE_BYTES as f64 / row_bytes) as usize).clamp(1, job.batch_rows);
    let block = (wave / (4 * job.pool.current_num_threads())).max(1);
    let mut start = 0;
    while start < rows.len() {
        let end = (start + wave).min(rows.len());
        let blocks: Vec<Formatted> = job.pool.install(|| {
            (start..end)
                .into_par_iter()
                .step_by(block)
                .map(|b| {
                    let e = (b + block).min(end);
                    format_rows(job, &rows[b..e], &outcomes[b..e], first + b)
                })
                .collect()
        });
        for f in blocks {
            output.fk.write_all(&f.fk).context("writing the output")?;
            if let Some(w) = output.backbone.as_mut() {
                w.write_all(&f.backbone)
                    .context("writing the backbone output")?;
            }
            for (c, k) in counts.iter_mut().zip(f.counts) {
                *c += k;
            }
            if let Some(e) = f.error {
                // what was written before the failing row stays, as in a sequential pass
                output.flush()?;
                return Err(e);
            }
        }
        start = end;
    }
    Ok(())
}

/// The CSV text of a block of rows.
struct Formatted {
    fk: Vec<u8>,
    backbone: Vec<u8>,
    counts: Counts,
    /// The error that stopped the block (after the failing row's result record; its backbone
    /// samples are not written).
    error: Option<anyhow::Error>,
}

/// Formats the results of `rows` (the first is the file's row `first`, 0-based) and their
/// backbone samples, in order, stopping at the first error.
fn format_rows(job: &Job<'_>, rows: &[Row], outcomes: &[Outcome], first: usize) -> Formatted {
    let mut f = Formatter {
        job,
        fk: csv::Writer::from_writer(Vec::new()),
        backbone: job
            .backbone_step
            .map(|_| csv::Writer::from_writer(Vec::new())),
        pts: Vec::new(),
        counts: Counts::default(),
    };
    let error = rows
        .iter()
        .zip(outcomes)
        .enumerate()
        .find_map(|(k, (row, outcome))| f.row(row, outcome, first + k).err());
    let into = |w: csv::Writer<Vec<u8>>| w.into_inner().map_err(|e| anyhow!("{}", e.error()));
    match (into(f.fk), f.backbone.map(into).transpose()) {
        (Ok(fk), Ok(backbone)) => Formatted {
            fk,
            backbone: backbone.unwrap_or_default(),
            counts: f.counts,
            error,
        },
        (Err(e), _) | (_, Err(e)) => Formatted {
            fk: Vec::new(),
            backbone: Vec::new(),
            counts: f.counts,
            error: Some(e),
        },
    }
}

/// Writes result records and backbone samples to memory.
struct Formatter<'a, 'j> {
    job: &'a Job<'j>,
    fk: csv::Writer<Vec<u8>>,
    backbone: Option<csv::Writer<Vec<u8>>>,
    /// Backbone samples of the current row.
    pts: Vec<BackbonePoint>,
    counts: Counts,
}

impl Formatter<'_, '_> {
    /// Writes one row's result record (and its backbone samples; `index`: the file's row,
    /// 0-based) and counts its status.
    fn row(&mut self, row: &Row, outcome: &Outcome, index: usize) -> Result<()> {
        let (job, n) = (self.job, self.job.robot.n_tubes());
        // the row as given (cut or padded to the header), echoed before the results
        let mut rec: Vec<String> = row
            .fields
            .iter()
            .map(String::from)
            .chain(std::iter::repeat(String::new()))
            .take(job.header_len)
            .collect();
        let (eq, limits) = match outcome {
            Ok(solved) => solved,
            Err(reason) => {
                self.counts[RowStatus::InvalidInput.index()] += 1;
                rec.extend(std::iter::repeat_n(String::new(), 3 + 9 + n + 2));
                rec.push(RowStatus::InvalidInput.as_str().to_string());
                rec.push(reason.clone());
                self.fk.write_record(&rec)?;
                return Ok(());
            }
        };
        let solved = solve_reason(eq, job.settings);
        let (status, reason) = match limits {
            None => (RowStatus::Solved(eq.status), solved),
            Some(v) => (
                RowStatus::OutsideLimits,
                format!(
                    "line {}: outside the joint limits: {v}; solved all the same: {}{}",
                    row.line,
                    eq.status.as_str(),
                    if solved.is_empty() {
                        String::new()
                    } else {
                        format!(" ({solved})")
                    }
                ),
            ),
        };
        self.counts[status.index()] += 1;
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
        self.fk.write_record(&rec)?;
        if let (Some(w), Some(step)) = (self.backbone.as_mut(), job.backbone_step)
            && !eq.loaded()
            && eq.status.is_solution()
        {
            backbone(
                job.robot,
                job.settings,
                eq.q(),
                eq.psi(),
                step,
                &mut self.pts,
            )?;
            for pt in &self.pts {
                w.write_record(&[
                    index.to_string(),
                    format!("{:.9e}", pt.s),
                    format!("{:.12e}", pt.position.x),
                    format!("{:.12e}", pt.position.y),
                    format!("{:.12e}", pt.position.z),
                ])?;
            }
        }
        Ok(())
    }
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
