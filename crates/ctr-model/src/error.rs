//! The error type of the model crate.

use thiserror::Error;

/// Everything that can go wrong when describing a robot or asking the model for a solution.
///
/// Solver *outcomes* (converged, not converged, snapped) are not errors: they are returned as
/// [`crate::SolveStatus`] values. `ModelError` is for misuse and bad input.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum ModelError {
    /// A robot description could not be parsed (TOML syntax, unknown field, wrong type).
    #[error("robot description {source_name}: {message}")]
    Parse {
        /// Where the text came from (a file path, or `<string>`).
        source_name: String,
        /// The parser's message, which names the line, column and field.
        message: String,
    },
    /// A robot description could not be read from disk.
    #[error("cannot read robot description {path}: {message}")]
    Io {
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
    #[error("tube {tube} ({name}): field `{field}` = {value} is invalid: {constraint}")]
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
    },
    /// A joint-limit parameter is outside its allowed range.
    #[error("limits: field `{field}` = {value} is invalid: {constraint}")]
    InvalidLimit {
        /// The offending field (with a tube index where it is per tube, e.g. `min_base_m[2]`).
        field: String,
        /// Its value.
        value: f64,
        /// What is allowed.
        constraint: String,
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
    #[error("calibration data {source_name}, line {line}: {message}")]
    InvalidData {
        /// Where the data came from (a file path, or `<data>`).
        source_name: String,
        /// 1-based line in the file (the header is line 1); for data built in code, the
        /// 1-based index of the measurement.
        line: usize,
        /// What is wrong, naming the column.
        message: String,
    },
    /// The model has no solution for a measured configuration at the initial parameters.
    #[error("calibration: configuration `{label}` (line {line}): {message}")]
    CalibrationModel {
        /// The configuration's label.
        label: String,
        /// Its first line in the data file.
        line: usize,
        /// What failed.
        message: String,
    },
}

/// Short alias for results of this crate.
pub type Result<T> = std::result::Result<T, ModelError>;
