//! The error type of the MPC crate.

use thiserror::Error;

/// Misuse and bad input of the controllers and the simulator.
///
/// Controller *outcomes* (converged, out of time, safe hold) are not errors: they are
/// [`crate::StepStatus`] values. `MpcError` is for bad settings, bad scenarios and bad arguments.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum MpcError {
    /// The robot model rejected an input (joints, torsions, description).
    #[error(transparent)]
    Model(#[from] ctr_model::ModelError),
    /// A settings or scenario file could not be parsed (TOML syntax, unknown field, wrong type).
    #[error("{source_name}: {message}")]
    Parse {
        /// Where the text came from (a file path, or `<string>`).
        source_name: String,
        /// The parser's message, which names the line, column and field.
        message: String,
    },
    /// A settings or scenario file could not be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The file path.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// A setting is outside its allowed range.
    #[error("{section}: field `{field}` = {value} is invalid: {constraint}")]
    InvalidSetting {
        /// Which settings (`mpc`, `jacobian`, `scenario`, ...).
        section: &'static str,
        /// The offending field.
        field: String,
        /// Its value as written.
        value: String,
        /// What is allowed.
        constraint: String,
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
    #[error("`{argument}` is not finite ({value})")]
    NotFinite {
        /// Argument name (with the index).
        argument: String,
        /// The value.
        value: f64,
    },
    /// The start of a simulation is not a valid, limit-respecting robot state.
    #[error("scenario start: {0}")]
    InvalidStart(String),
    /// Clarabel refused the QP data (a bug in the assembly, reported instead of a panic).
    #[error("QP solver setup failed: {0}")]
    Qp(String),
    /// Writing simulation output failed.
    #[error("cannot write {path}: {message}")]
    Output {
        /// The file path.
        path: String,
        /// The operating system's message.
        message: String,
    },
}

/// Short alias for results of this crate.
pub type Result<T> = std::result::Result<T, MpcError>;

/// `v` finite and in `[lo, hi]`, or [`MpcError::InvalidSetting`] naming `section`/`field` with
/// "must be in [lo, hi]" and `suffix` (a unit, or a note).
pub(crate) fn check_range(
    section: &'static str,
    field: &str,
    v: f64,
    lo: f64,
    hi: f64,
    suffix: &str,
) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(
            section,
            field,
            v,
            format!("must be in [{lo}, {hi}]{suffix}"),
        ))
    }
}

pub(crate) fn invalid(
    section: &'static str,
    field: impl Into<String>,
    value: impl std::fmt::Display,
    constraint: impl Into<String>,
) -> MpcError {
    MpcError::InvalidSetting {
        section,
        field: field.into(),
        value: value.to_string(),
        constraint: constraint.into(),
    }
}

pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    source_name: &str,
) -> Result<T> {
    toml::from_str(text).map_err(|e| MpcError::Parse {
        source_name: source_name.to_string(),
        message: ctr_model::config::describe_toml_error(text, &e),
    })
}

pub(crate) fn read_file(path: &std::path::Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| MpcError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}
