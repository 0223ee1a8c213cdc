//! Calibration data: measured configurations, and their CSV format.
//!
//! ## CSV format
//! One measured point per row; a header names the columns (any order):
//! - `config`: a label that groups the rows of one robot configuration (any text);
//! - `kind`: `tip` (the tip of tube 1; at most one per configuration) or `backbone` (a point
//!   anywhere on the robot between the entry point and the tip; any number, unordered);
//! - `beta1..betaN`, `theta1..thetaN`: the joints (m, rad), as in `ctr-control fk`. They may be
//!   left empty on all but one row of a configuration; where given they must agree;
//! - `x`, `y`, `z`: the measured point (m, measurement frame);
//! - optional `fx`, `fy`, `fz` (all three or none): a tip force (N, robot frame) acting in
//!   the configuration; empty means none. Like the joints, given once per configuration.
//!
//! Lines starting with `#` are comments; fields are trimmed. Every problem is reported with its
//! line (the header is line 1) and column. Values must be finite; measured coordinates are
//! refused beyond [`MAX_COORDINATE_M`] and force components beyond [`MAX_FORCE_N`] (a unit
//! or export mistake, which would otherwise dominate every residual sum).

use std::collections::HashMap;

use serde::Serialize;

use crate::error::{ModelError, Result};
use crate::robot::Robot;

/// One measured configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// A label for reports.
    pub label: String,
    /// Its first line in the data file (1-based, header = 1), or 0 for data made in code.
    pub line: usize,
    /// Joints `[beta (N), theta (N)]` (m, rad).
    pub q: Vec<f64>,
    /// Tip force (N, robot frame), if one acted.
    pub force: Option<[f64; 3]>,
    /// Measured tip position (m, measurement frame), if measured.
    pub tip: Option<[f64; 3]>,
    /// Measured backbone points (m, measurement frame), unordered.
    pub backbone: Vec<[f64; 3]>,
}

/// A data row that was skipped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RejectedRow {
    /// 1-based line in the file.
    pub line: usize,
    /// Why.
    pub reason: String,
}

/// The measured configurations of a calibration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CalibrationData {
    /// The configurations, in order of first appearance.
    pub measurements: Vec<Measurement>,
    /// Rows skipped when reading with `skip_invalid_rows` (empty otherwise).
    pub rejected: Vec<RejectedRow>,
}

/// The largest magnitude of a measured coordinate `x`, `y`, `z` (m): 10 m.
pub const MAX_COORDINATE_M: f64 = 10.0;

/// The largest magnitude of a tip force component `fx`, `fy`, `fz` (N): 100 N.
pub const MAX_FORCE_N: f64 = 100.0;

/// The first component of `v` above `max` in magnitude, as `(index, value)`.
fn beyond(v: &[f64; 3], max: f64) -> Option<(usize, f64)> {
    v.iter()
        .enumerate()
        .find(|(_, x)| x.abs() > max)
        .map(|(i, x)| (i, *x))
}

fn data_err(source: &str, line: usize, message: String) -> ModelError {
    ModelError::InvalidData {
        source_name: source.to_string(),
        line,
        message,
    }
}

/// The columns of the format for `n` tubes: required, then optional.
fn columns(n: usize) -> (Vec<String>, Vec<String>) {
    let mut req = vec!["config".to_string(), "kind".to_string()];
    req.extend((1..=n).map(|i| format!("beta{i}")));
    req.extend((1..=n).map(|i| format!("theta{i}")));
    req.extend(["x", "y", "z"].map(String::from));
    (req, ["fx", "fy", "fz"].map(String::from).to_vec())
}

struct Row {
    line: usize,
    label: String,
    tip: bool,
    q: Option<Vec<f64>>,
    force: Option<[f64; 3]>,
    point: [f64; 3],
}

impl CalibrationData {
    /// Data made in code, checked as [`CalibrationData::validate`] does.
    ///
    /// # Errors
    /// [`ModelError::InvalidData`] naming the measurement (1-based, as `line`).
    pub fn new(robot: &Robot, measurements: Vec<Measurement>) -> Result<Self> {
        let d = CalibrationData {
            measurements,
            rejected: Vec::new(),
        };
        d.validate(robot)?;
        Ok(d)
    }

    /// Checks that there is at least one measured point, and that every measurement has
    /// valid joints for `robot` ([`Robot::check_joints`]) and finite values.
    ///
    /// # Errors
    /// [`ModelError::InvalidData`] with the measurement's line, or for data made in code its
    /// 1-based index (`measurement 3`).
    pub fn validate(&self, robot: &Robot) -> Result<()> {
        let mut points = 0;
        for (k, m) in self.measurements.iter().enumerate() {
            let err = |msg: String| {
                let what = if m.line > 0 {
                    format!("`{}`: {msg}", m.label)
                } else {
                    format!("measurement {} `{}`: {msg}", k + 1, m.label)
                };
                data_err("<data>", m.line, what)
            };
            robot.check_joints(&m.q).map_err(|e| err(e.to_string()))?;
            let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
            if let Some(f) = &m.force
                && !finite(f)
            {
                return Err(err(format!("tip force {f:?} is not finite")));
            }
            if let Some(t) = &m.tip
                && !finite(t)
            {
                return Err(err(format!("tip position {t:?} is not finite")));
            }
            if let Some(p) = m.backbone.iter().find(|p| !finite(p)) {
                return Err(err(format!("backbone point {p:?} is not finite")));
            }
            if let Some((i, v)) = m.force.as_ref().and_then(|f| beyond(f, MAX_FORCE_N)) {
                return Err(err(format!(
                    "tip force component {} = {v:e} N is beyond +-{MAX_FORCE_N} N",
                    ["fx", "fy", "fz"][i]
                )));
            }
            let mut measured = m.tip.iter().chain(&m.backbone);
            if let Some((i, v)) = measured.find_map(|p| beyond(p, MAX_COORDINATE_M)) {
                return Err(err(format!(
                    "measured coordinate {} = {v:e} m is beyond +-{MAX_COORDINATE_M} m",
                    ["x", "y", "z"][i]
                )));
            }
            if m.tip.is_none() && m.backbone.is_empty() {
                return Err(err("has no measured point".to_string()));
            }
            points += m.tip.is_some() as usize + m.backbone.len();
        }
        if points == 0 {
            return Err(data_err("<data>", 0, "no measurements".to_string()));
        }
        Ok(())
    }

    /// Reads data in the CSV format of the module docs for `robot` (its number of tubes and
    /// joint ordering). With `skip_invalid_rows`, bad rows are left out and listed in
    /// [`CalibrationData::rejected`]; otherwise the first one is an error.
    ///
    /// # Errors
    /// [`ModelError::InvalidData`] with the line and column: a header without the required
    /// columns (or with unknown ones), unreadable numbers, NaN or infinite values, joints that
    /// break the kinematic ordering, an unknown `kind`, a second tip row or disagreeing joints
    /// within a configuration; and no valid rows at all.
    pub fn from_csv_str(
        robot: &Robot,
        text: &str,
        source_name: &str,
        skip_invalid_rows: bool,
    ) -> Result<Self> {
        let n = robot.n_tubes();
        // Comment and blank lines become a one-field record `#` that is skipped below: the
        // reader would skip them without counting them, and reported lines must be the file's.
        let text: String = text
            .lines()
            .map(|l| {
                let t = l.trim_start();
                if t.is_empty() || t.starts_with('#') {
                    "#"
                } else {
                    l
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(true)
            .has_headers(false)
            .from_reader(text.as_bytes());
        let is_comment = |r: &csv::StringRecord| r.len() == 1 && &r[0] == "#";
        let mut records = rdr.records();
        let header: Vec<String> = loop {
            match records.next() {
                None => return Err(data_err(source_name, 1, "no header".to_string())),
                Some(Err(e)) => {
                    return Err(data_err(source_name, 1, format!("unreadable header: {e}")));
                }
                Some(Ok(r)) if is_comment(&r) => continue,
                Some(Ok(r)) => break r.iter().map(String::from).collect(),
            }
        };
        let (req, opt) = columns(n);
        let col = |name: &str| header.iter().position(|h| h == name);
        for h in &header {
            if !req.contains(h) && !opt.contains(h) {
                return Err(data_err(
                    source_name,
                    1,
                    format!(
                        "unknown column `{h}` (this robot has {n} tubes; columns are {}, optionally {})",
                        req.join(","),
                        opt.join(",")
                    ),
                ));
            }
            if header.iter().filter(|g| *g == h).count() > 1 {
                return Err(data_err(
                    source_name,
                    1,
                    format!("column `{h}` appears twice"),
                ));
            }
        }
        if let Some(missing) = req.iter().find(|c| col(c).is_none()) {
            return Err(data_err(
                source_name,
                1,
                format!(
                    "missing column `{missing}` (this robot has {n} tubes; columns are {}, optionally {})",
                    req.join(","),
                    opt.join(",")
                ),
            ));
        }
        let fcols: Vec<Option<usize>> = opt.iter().map(|c| col(c)).collect();
        let with_force = match fcols.iter().filter(|c| c.is_some()).count() {
            0 => false,
            3 => true,
            _ => {
                return Err(data_err(
                    source_name,
                    1,
                    "the force columns fx,fy,fz come all three or not at all".to_string(),
                ));
            }
        };
        let idx = |name: &str| col(name).unwrap_or(0);
        let c_label = idx("config");
        let c_kind = idx("kind");
        let c_q: Vec<usize> = req[2..2 + 2 * n].iter().map(|c| idx(c)).collect();
        let c_p: Vec<usize> = ["x", "y", "z"].iter().map(|c| idx(c)).collect();

        let mut rows = Vec::new();
        let mut rejected = Vec::new();
        for rec in records {
            let (line, parsed) = match rec {
                Ok(r) if is_comment(&r) => continue,
                Ok(r) => {
                    let line = r.position().map(|p| p.line() as usize).unwrap_or(0);
                    (
                        line,
                        parse_row(
                            &r,
                            &header,
                            line,
                            with_force,
                            (c_label, c_kind),
                            &c_q,
                            &c_p,
                            &fcols,
                        ),
                    )
                }
                Err(e) => {
                    let line = e.position().map(|p| p.line() as usize).unwrap_or(0);
                    (line, Err(format!("unreadable CSV record: {e}")))
                }
            };
            let checked = parsed.and_then(|row| match &row.q {
                Some(q) => robot
                    .check_joints(q)
                    .map(|_| row)
                    .map_err(|e| e.to_string()),
                None => Ok(row),
            });
            match checked {
                Ok(row) => rows.push(row),
                Err(reason) if skip_invalid_rows => rejected.push(RejectedRow { line, reason }),
                Err(reason) => return Err(data_err(source_name, line, reason)),
            }
        }
        // group by configuration label
        let mut order: Vec<String> = Vec::new();
        let mut groups: HashMap<String, Vec<Row>> = HashMap::new();
        for r in rows {
            if !groups.contains_key(&r.label) {
                order.push(r.label.clone());
            }
            groups.entry(r.label.clone()).or_default().push(r);
        }
        let mut measurements = Vec::new();
        for label in order {
            let g = groups.remove(&label).unwrap_or_default();
            match assemble(&label, g) {
                Ok(m) => measurements.push(m),
                Err((line, reason)) if skip_invalid_rows => {
                    rejected.push(RejectedRow { line, reason })
                }
                Err((line, reason)) => return Err(data_err(source_name, line, reason)),
            }
        }
        if measurements.is_empty() {
            return Err(data_err(source_name, 1, "no valid data rows".to_string()));
        }
        rejected.sort_by_key(|r| r.line);
        Ok(CalibrationData {
            measurements,
            rejected,
        })
    }

    /// Reads a data file (see [`CalibrationData::from_csv_str`]).
    ///
    /// # Errors
    /// [`ModelError::Io`], or as [`CalibrationData::from_csv_str`].
    pub fn from_csv_file(
        robot: &Robot,
        path: impl AsRef<std::path::Path>,
        skip_invalid_rows: bool,
    ) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Io {
            what: "calibration data",
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_csv_str(robot, &text, &path.display().to_string(), skip_invalid_rows)
    }

    /// The data in the CSV format of the module docs (joints on every row; force columns when
    /// any measurement has a force), for a robot with `n_tubes` tubes.
    pub fn to_csv_string(&self, n_tubes: usize) -> String {
        let (req, opt) = columns(n_tubes);
        let with_force = self.measurements.iter().any(|m| m.force.is_some());
        let mut header = req[..2 + 2 * n_tubes].to_vec();
        if with_force {
            header.extend(opt);
        }
        header.extend(["x", "y", "z"].map(String::from));
        // the csv writer quotes a label with a comma, quote or line break
        let mut w = csv::Writer::from_writer(Vec::new());
        // (writing into memory: the writer's only errors are the sink's)
        let put = |w: &mut csv::Writer<Vec<u8>>, f: &[String]| {
            w.write_record(f).expect("CSV into memory");
        };
        put(&mut w, &header);
        for m in &self.measurements {
            let row = |kind: &str, p: &[f64; 3]| {
                let mut f = vec![m.label.clone(), kind.to_string()];
                f.extend(m.q.iter().map(|v| format!("{v:.9e}")));
                if with_force {
                    match m.force {
                        Some(fv) => f.extend(fv.iter().map(|v| format!("{v:.6e}"))),
                        None => f.extend(["", "", ""].map(String::from)),
                    }
                }
                f.extend(p.iter().map(|v| format!("{v:.9e}")));
                f
            };
            if let Some(t) = &m.tip {
                put(&mut w, &row("tip", t));
            }
            for p in &m.backbone {
                put(&mut w, &row("backbone", p));
            }
        }
        let bytes = w.into_inner().expect("CSV into memory");
        String::from_utf8(bytes).expect("the fields are UTF-8 strings")
    }

    /// Number of measured tips and backbone points.
    pub fn count_points(&self) -> (usize, usize) {
        self.measurements.iter().fold((0, 0), |(t, b), m| {
            (t + m.tip.is_some() as usize, b + m.backbone.len())
        })
    }
}

#[allow(clippy::too_many_arguments)]
fn parse_row(
    r: &csv::StringRecord,
    header: &[String],
    line: usize,
    with_force: bool,
    (c_label, c_kind): (usize, usize),
    c_q: &[usize],
    c_p: &[usize],
    c_f: &[Option<usize>],
) -> std::result::Result<Row, String> {
    if r.len() != header.len() {
        return Err(format!("{} fields, expected {}", r.len(), header.len()));
    }
    let num = |c: usize| -> std::result::Result<Option<f64>, String> {
        let s = &r[c];
        if s.is_empty() {
            return Ok(None);
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            Ok(v) => Err(format!("column {} is not finite ({v})", header[c])),
            Err(_) => Err(format!("column {} is not a number: `{s}`", header[c])),
        }
    };
    let label = r[c_label].to_string();
    if label.is_empty() {
        return Err("column config is empty".to_string());
    }
    let tip = match &r[c_kind] {
        "tip" => true,
        "backbone" => false,
        other => {
            return Err(format!(
                "column kind must be `tip` or `backbone`, found `{other}`"
            ));
        }
    };
    let mut point = [0.0; 3];
    for (k, &c) in c_p.iter().enumerate() {
        point[k] = num(c)?.ok_or_else(|| format!("column {} is empty", header[c]))?;
        if point[k].abs() > MAX_COORDINATE_M {
            return Err(format!(
                "column {} = {:e} m is beyond +-{MAX_COORDINATE_M} m (a measured coordinate)",
                header[c], point[k]
            ));
        }
    }
    let qv: Vec<Option<f64>> = c_q
        .iter()
        .map(|&c| num(c))
        .collect::<std::result::Result<_, _>>()?;
    let q = if qv.iter().all(|v| v.is_none()) {
        None
    } else if let Some(k) = qv.iter().position(|v| v.is_none()) {
        return Err(format!(
            "column {} is empty (give all joints or none)",
            header[c_q[k]]
        ));
    } else {
        Some(qv.into_iter().map(|v| v.unwrap_or(0.0)).collect())
    };
    let force = if with_force {
        let fv: Vec<Option<f64>> = c_f
            .iter()
            .map(|c| num(c.unwrap_or(0)))
            .collect::<std::result::Result<_, _>>()?;
        if let Some((k, v)) = fv
            .iter()
            .enumerate()
            .find_map(|(k, v)| v.filter(|v| v.abs() > MAX_FORCE_N).map(|v| (k, v)))
        {
            return Err(format!(
                "column {} = {v:e} N is beyond +-{MAX_FORCE_N} N (a tip force)",
                ["fx", "fy", "fz"][k]
            ));
        }
        match (fv[0], fv[1], fv[2]) {
            (None, None, None) => None,
            (Some(a), Some(b), Some(c)) => Some([a, b, c]),
            _ => return Err("give fx, fy and fz together or leave all three empty".to_string()),
        }
    } else {
        None
    };
    Ok(Row {
        line,
        label,
        tip,
        q,
        force,
        point,
    })
}

/// One configuration from its rows; on error, the line to blame and why.
fn assemble(label: &str, rows: Vec<Row>) -> std::result::Result<Measurement, (usize, String)> {
    let first = rows.first().map(|r| r.line).unwrap_or(0);
    let mut q: Option<(usize, Vec<f64>)> = None;
    let mut force: Option<(usize, [f64; 3])> = None;
    let mut tip: Option<(usize, [f64; 3])> = None;
    let mut backbone = Vec::new();
    for r in rows {
        if let Some(v) = &r.q {
            match &q {
                None => q = Some((r.line, v.clone())),
                Some((l0, q0)) => {
                    if let Some(k) = (0..v.len()).find(|&k| (v[k] - q0[k]).abs() > 1e-12) {
                        return Err((
                            r.line,
                            format!(
                                "configuration `{label}`: joint {} = {} differs from {} on line {l0}",
                                k + 1,
                                v[k],
                                q0[k]
                            ),
                        ));
                    }
                }
            }
        }
        if let Some(f) = r.force {
            match &force {
                None => force = Some((r.line, f)),
                Some((l0, f0)) if *f0 != f => {
                    return Err((
                        r.line,
                        format!(
                            "configuration `{label}`: force {f:?} differs from {f0:?} on line {l0}"
                        ),
                    ));
                }
                _ => {}
            }
        }
        if r.tip {
            if let Some((l0, _)) = tip {
                return Err((
                    r.line,
                    format!(
                        "configuration `{label}` has a second tip row (the first is on line {l0})"
                    ),
                ));
            }
            tip = Some((r.line, r.point));
        } else {
            backbone.push(r.point);
        }
    }
    let Some((_, q)) = q else {
        return Err((
            first,
            format!("configuration `{label}` has no row with its joints"),
        ));
    };
    Ok(Measurement {
        label: label.to_string(),
        line: first,
        q,
        force: force.map(|f| f.1),
        tip: tip.map(|t| t.1),
        backbone,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "\
config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z
# a comment line
a,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,0.01,0.02,0.2
a,backbone,,,,,,,0.0,0.001,0.05
b,backbone,-0.3,-0.25,-0.15,0,0,0,0.0,0.0,0.1
a,backbone,-0.25,-0.2,-0.1,0.3,-0.5,1.0,0.0,0.002,0.1
";

    #[test]
    fn labels_with_commas_and_quotes_round_trip() {
        let robot = Robot::khadem2020();
        let text = "config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z\n\
                    \"left, 1 \"\"a\"\"\",tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,0.01,0.02,0.2\n";
        let d = CalibrationData::from_csv_str(&robot, text, "<t>", false).unwrap();
        assert_eq!(d.measurements[0].label, "left, 1 \"a\"");
        let out = d.to_csv_string(3);
        let again = CalibrationData::from_csv_str(&robot, &out, "<t>", false).unwrap();
        assert_eq!(again.measurements.len(), 1, "{out}");
        assert_eq!(again.measurements[0].label, d.measurements[0].label);
        assert_eq!(again.measurements[0].tip, d.measurements[0].tip);
    }

    #[test]
    fn groups_rows_by_configuration_and_round_trips() {
        let robot = Robot::khadem2020();
        let d = CalibrationData::from_csv_str(&robot, GOOD, "<t>", false).unwrap();
        assert_eq!(d.measurements.len(), 2);
        let a = &d.measurements[0];
        assert_eq!((a.label.as_str(), a.line), ("a", 3));
        assert_eq!(a.tip, Some([0.01, 0.02, 0.2]));
        assert_eq!(a.backbone.len(), 2);
        assert_eq!(d.measurements[1].tip, None);
        assert_eq!(d.count_points(), (1, 3));
        let again =
            CalibrationData::from_csv_str(&robot, &d.to_csv_string(3), "<t>", false).unwrap();
        assert_eq!(again.measurements.len(), 2);
        assert_eq!(again.measurements[0].q, a.q);
        assert_eq!(again.measurements[0].backbone, a.backbone);
    }

    #[test]
    fn bad_rows_are_refused_with_their_line() {
        let robot = Robot::khadem2020();
        let err = |text: &str| {
            CalibrationData::from_csv_str(&robot, text, "d.csv", false)
                .unwrap_err()
                .to_string()
        };
        let h = "config,kind,beta1,beta2,beta3,theta1,theta2,theta3,x,y,z\n";
        let ok = "a,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,0.01,0.02,0.2\n";
        let e = err(&format!("{h}{ok}b,tip,-0.25,-0.2,-0.1,NaN,0,0,0,0,0.2\n"));
        assert!(
            e.contains("line 3") && e.contains("theta1") && e.contains("not finite"),
            "{e}"
        );
        let e = err(&format!("{h}{ok}{ok}"));
        assert!(e.contains("line 3") && e.contains("second tip row"), "{e}");
        let e = err(&format!("{h}b,tip,-0.1,-0.2,-0.1,0,0,0,0,0,0.2\n"));
        assert!(
            e.contains("line 2") && e.contains("beta_1 <= beta_2"),
            "{e}"
        );
        let e = err(&format!("{h}b,tp,-0.25,-0.2,-0.1,0,0,0,0,0,0.2\n"));
        assert!(e.contains("kind must be"), "{e}");
        let e = err(&format!("{h}b,tip,-0.25,,-0.1,0,0,0,0,0,0.2\n"));
        assert!(e.contains("beta2 is empty"), "{e}");
        let e = err(&format!("{h}b,backbone,,,,,,,0,0,0.2\n"));
        assert!(e.contains("no row with its joints"), "{e}");
        let e = err(&format!(
            "{h}{ok}a,backbone,-0.25,-0.2,-0.1,0.3,-0.5,1.1,0,0,0.1\n"
        ));
        assert!(e.contains("line 3") && e.contains("differs"), "{e}");
        let e = err("config,kind,beta1,beta2,theta1,theta2,x,y,z\n");
        assert!(
            e.contains("line 1") && e.contains("missing column `beta3`"),
            "{e}"
        );
        let e = err(&format!("{}extra\n", h.trim_end().to_string() + ","));
        assert!(e.contains("unknown column `extra`"), "{e}");
        let e = err(&format!("{},fx\n", h.trim_end()));
        assert!(e.contains("fx,fy,fz"), "{e}");
    }

    #[test]
    fn skipping_lists_the_rejected_rows() {
        let robot = Robot::khadem2020();
        let text = "\
config,kind,beta1,beta2,beta3,theta1,theta2,theta3,fx,fy,fz,x,y,z
a,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,0,0.01,0,0.01,0.02,0.2
b,tip,-0.25,-0.2,-0.1,0.3,-0.5,inf,,,,0.01,0.02,0.2
c,tip,-0.05,-0.2,-0.1,0.3,-0.5,1.0,,,,0.01,0.02,0.2
d,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,,,,0.01,0.02,0.2
";
        let d = CalibrationData::from_csv_str(&robot, text, "<t>", true).unwrap();
        assert_eq!(d.measurements.len(), 2);
        assert_eq!(d.measurements[0].force, Some([0.0, 0.01, 0.0]));
        assert_eq!(d.measurements[1].force, None);
        let lines: Vec<usize> = d.rejected.iter().map(|r| r.line).collect();
        assert_eq!(lines, [3, 4]);
        assert!(d.rejected[0].reason.contains("theta3"));
        assert!(d.rejected[1].reason.contains("beta_1 <= beta_2"));
    }

    #[test]
    fn absurd_coordinates_and_forces_are_refused_with_their_line() {
        let robot = Robot::khadem2020();
        let h = "config,kind,beta1,beta2,beta3,theta1,theta2,theta3,fx,fy,fz,x,y,z\n";
        let ok = "a,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,,,,0.01,0.02,0.2\n";
        let err = |row: &str| {
            CalibrationData::from_csv_str(&robot, &format!("{h}{ok}{row}"), "d.csv", false)
                .unwrap_err()
                .to_string()
        };
        let e = err("b,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,,,,1e300,0.02,0.2\n");
        assert!(
            e.contains("d.csv, line 3") && e.contains("column x") && e.contains("+-10 m"),
            "{e}"
        );
        let e = err("b,backbone,-0.25,-0.2,-0.1,0.3,-0.5,1.0,,,,0.01,-11,0.2\n");
        assert!(e.contains("line 3") && e.contains("column y"), "{e}");
        let e = err("b,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,0,1e300,0,0.01,0.02,0.2\n");
        assert!(
            e.contains("line 3") && e.contains("column fy") && e.contains("+-100 N"),
            "{e}"
        );
        // skipped and listed with --skip-bad-rows
        let text = format!("{h}{ok}b,tip,-0.25,-0.2,-0.1,0.3,-0.5,1.0,,,,0.01,0.02,1e300\n");
        let d = CalibrationData::from_csv_str(&robot, &text, "d.csv", true).unwrap();
        assert_eq!(d.measurements.len(), 1);
        assert_eq!(d.rejected.len(), 1);
        assert_eq!(d.rejected[0].line, 3);
        // data made in code is checked the same way
        let mut m = d.measurements[0].clone();
        m.backbone.push([0.0, 0.0, -1e300]);
        let e = CalibrationData::new(&robot, vec![m])
            .unwrap_err()
            .to_string();
        assert!(e.contains("coordinate z") && e.contains("+-10 m"), "{e}");
    }
}
