//! The error type of the model crate.

use thiserror::Error;

/// Everything that can go wrong when describing a robot or asking the model for a solution.
///
/// Solver *outcomes* (converged, not converged, snapped) are not errors: they are returned as
/// [`crate::SolveStatus`] values. `ModelError` is for misuse and bad input.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum ModelError {
    /// A robot description or settings could not be parsed (TOML syntax, unknown field,
    /// wrong type).
    #[error("{what} {source_name}: {message}")]
    Parse {
        /// What was read: `robot description`, `model settings`, `calibration settings`.
        what: &'static str,
        /// Where the text came from (a file path, or `<string>`).
        source_name: String,
        /// The parser's message, which names the line, column and field.
        message: String,
    },
    /// A robot description, settings or data file could not be read from disk.
    #[error("cannot read {what} {path}: {message}")]
    Io {
        /// What was read: `robot description`, `calibration settings`, `calibration data`.
        what: &'static str,
        /// The file path.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// The number of tubes is outside 1..=6.
    #[error("a robot has 1 to {max} tubes, this description has {count}")]
    TubeCount {
        /// Tubes in the description.
        count: usize,
        /// The largest supported number of tubes.
        max: usize,
    },
    /// A tube parameter is outside its allowed range.
    #[error(
        "{}tube {tube} ({name}): field `{field}` = {value} is invalid: {constraint}",
        located(.at)
    )]
    InvalidTube {
        /// 1-based tube index (1 = innermost).
        tube: usize,
        /// The tube's name from the description.
        name: String,
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        constraint: String,
        /// Where the value is written, for descriptions read from TOML (`None` for a
        /// description built in code).
        at: Option<Box<SourceLocation>>,
    },
    /// A joint-limit parameter is outside its allowed range.
    #[error(
        "{}limits: field `{field}` = {value} is invalid: {constraint}",
        located(.at)
    )]
    InvalidLimit {
        /// The offending field (with a tube index where it is per tube, e.g. `min_base_m[2]`).
        field: String,
        /// Its value.
        value: f64,
        /// What is allowed.
        constraint: String,
        /// Where the value is written, for descriptions read from TOML (`None` for a
        /// description built in code).
        at: Option<Box<SourceLocation>>,
    },
    /// A model setting (integration step, tolerance, ...) is outside its allowed range.
    #[error("model settings: field `{field}` = {value} is invalid: {constraint}")]
    InvalidSetting {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        constraint: &'static str,
    },
    /// A vector argument has the wrong length.
    #[error("`{argument}` has length {actual}, expected {expected}")]
    Dimension {
        /// Argument name.
        argument: &'static str,
        /// Expected length.
        expected: usize,
        /// Given length.
        actual: usize,
    },
    /// A value is NaN or infinite.
    #[error("`{argument}[{index}]` is not finite ({value})")]
    NotFinite {
        /// Argument name.
        argument: &'static str,
        /// 0-based index in the argument.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A kinematically valid joint configuration is outside the actuation unit's joint limits
    /// (see [`crate::Robot::check_limits`]).
    #[error("outside the joint limits: {0}")]
    OutsideLimits(crate::robot::LimitViolation),
    /// An argument asks for more output than the documented maximum (e.g. a backbone step
    /// that would give more than [`crate::ivp::MAX_BACKBONE_POINTS`] points).
    #[error("`{argument}` = {value} is invalid: {constraint}")]
    TooLarge {
        /// Argument name.
        argument: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        constraint: String,
    },
    /// A joint configuration breaks the kinematic ordering of the tubes.
    #[error("invalid joint configuration: {constraint} (violated by {violation:.3e} m)")]
    InvalidJoint {
        /// The violated inequality, written with 1-based tube indices, e.g. `beta_2 <= beta_3`.
        constraint: String,
        /// By how much it is violated (m, positive).
        violation: f64,
    },
    /// A calibration setting is outside its allowed range (see
    /// [`crate::calibrate::CalibrationSettings::validate`]).
    #[error("calibration settings: `{field}` = {value} is invalid: {constraint}")]
    InvalidCalibrationSetting {
        /// The offending field (with an index where it is in a list, e.g. `free[2].max`).
        field: String,
        /// Its value, as text.
        value: String,
        /// What is allowed.
        constraint: String,
    },
    /// A row of calibration data is invalid (see [`crate::calibrate::CalibrationData`]).
    #[error("calibration data {source_name}{}: {message}", at_line(", line ", *.line, ""))]
    InvalidData {
        /// Where the data came from (a file path, or `<data>`).
        source_name: String,
        /// 1-based line in the file (the header is line 1); 0 for data built in code (the
        /// message names the measurement).
        line: usize,
        /// What is wrong, naming the column.
        message: String,
    },
    /// The integration of the rod equations left the finite numbers although its inputs were
    /// finite and valid (e.g. base torsions far beyond any equilibrium's): no result is
    /// returned rather than a NaN one.
    #[error(
        "the integration of the rod equations overflowed (non-finite tip {quantity}) at \
         q = {q:?}, psi = {psi:?}: these inputs are beyond what the model can integrate"
    )]
    Overflow {
        /// What came out non-finite (`position`, `rotation`, `residual`, `energy`).
        quantity: &'static str,
        /// The joints.
        q: Vec<f64>,
        /// The base torsions.
        psi: Vec<f64>,
    },
    /// The model has no solution for a measured configuration at the initial parameters.
    #[error("calibration: configuration `{label}`{}: {message}", at_line(" (line ", *.line, ")"))]
    CalibrationModel {
        /// The configuration's label.
        label: String,
        /// Its first line in the data file.
        line: usize,
        /// What failed.
        message: String,
    },
}

/// Where a value of a TOML file is written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceLocation {
    /// The file path (or `<string>`).
    pub source_name: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
}

impl std::fmt::Display for SourceLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}, line {}, column {}",
            self.source_name, self.line, self.column
        )
    }
}

/// `robot description FILE, line L, column C: ` for a located error, nothing otherwise.
fn located(at: &Option<Box<SourceLocation>>) -> String {
    match at {
        Some(a) => format!("robot description {a}: "),
        None => String::new(),
    }
}

/// `before N after` for a 1-based file line `N`, nothing for 0 (data made in code).
pub(crate) fn at_line(before: &str, line: usize, after: &str) -> String {
    if line == 0 {
        String::new()
    } else {
        format!("{before}{line}{after}")
    }
}

/// Short alias for results of this crate.
pub type Result<T> = std::result::Result<T, ModelError>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_errors_name_a_file_line_only_where_there_is_one() {
        let data = |line| ModelError::InvalidData {
            source_name: "d.csv".into(),
            line,
            message: "column `x` is not finite".into(),
        };
        assert_eq!(
            data(4).to_string(),
            "calibration data d.csv, line 4: column `x` is not finite"
        );
        assert_eq!(
            data(0).to_string(),
            "calibration data d.csv: column `x` is not finite"
        );
        let model = |line| ModelError::CalibrationModel {
            label: "row 2".into(),
            line,
            message: "no equilibrium".into(),
        };
        assert_eq!(
            model(9).to_string(),
            "calibration: configuration `row 2` (line 9): no equilibrium"
        );
        assert_eq!(
            model(0).to_string(),
            "calibration: configuration `row 2`: no equilibrium"
        );
    }
}
