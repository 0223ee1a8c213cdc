//! The crate's error type.

use std::path::PathBuf;

/// Every error the tracker reports.
///
/// Variants name what was wrong, where (file, line, field, camera, frame) and, for values, what is allowed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    /// A configuration value is out of its allowed range.
    #[error("invalid {field} = {value}: must be {constraint}")]
    InvalidConfig {
        /// Field path, e.g. `detection.hsv_ranges[1].h_max`.
        field: String,
        /// The offending value.
        value: String,
        /// The allowed range or rule.
        constraint: &'static str,
    },
    /// A TOML file (config, calibration, registration) could not be parsed; the message carries line and field.
    #[error("{file}: {message}")]
    Parse {
        /// File name (or `<string>`).
        file: String,
        /// The parser's message (line, column, field).
        message: String,
    },
    /// A file could not be read or written.
    #[error("{action} {path}: {source}")]
    Io {
        /// What was being done, e.g. `reading`.
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A socket operation failed.
    #[error("{context}: {source}")]
    Net {
        /// What was being done.
        context: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// OpenCV raised an error (a C++ exception) during an operation.
    #[error("OpenCV error while {context}: {source}")]
    OpenCv {
        /// What was being done.
        context: String,
        /// OpenCV's error (code and message).
        #[source]
        source: opencv::Error,
    },
    /// A capture source could not be opened.
    #[error("cannot open {camera} source {source_spec:?}: {detail}")]
    SourceOpen {
        /// `left` or `right` (or `calibration`).
        camera: &'static str,
        /// The source as given (`camera:0`, a video file, an image directory).
        source_spec: String,
        /// What went wrong and what is accepted.
        detail: String,
    },
    /// A frame is unusable (empty, wrong size, wrong pixel type, unreadable image file).
    #[error("{camera} frame {frame}: {detail}")]
    BadFrame {
        /// `left` or `right`.
        camera: &'static str,
        /// Frame index in its source (0-based).
        frame: u64,
        /// What is wrong and what is expected.
        detail: String,
    },
    /// An image handed to the library has the wrong type or is empty.
    #[error("image is {found}; expected {expected}")]
    InvalidImage {
        /// What the image is, e.g. `640x480 CV_8UC1`.
        found: String,
        /// What is accepted.
        expected: &'static str,
    },
    /// Calibration could not be computed (too few views, pattern not found, degenerate result).
    #[error("calibration: {detail}")]
    Calibration {
        /// What went wrong.
        detail: String,
    },
    /// A calibration or registration file is internally inconsistent.
    #[error("{file}: {field} = {value}: must be {constraint}")]
    InvalidFile {
        /// The file.
        file: String,
        /// The field.
        field: String,
        /// The offending value.
        value: String,
        /// The rule.
        constraint: &'static str,
    },
    /// Camera-to-robot registration could not be computed from the point pairs.
    #[error("registration: {detail}")]
    Registration {
        /// What went wrong.
        detail: String,
    },
    /// A CSV file of point pairs is malformed.
    #[error("{file}:{line}: {detail}")]
    Csv {
        /// The file.
        file: String,
        /// 1-based line (0 when unknown).
        line: u64,
        /// What is wrong and what is expected.
        detail: String,
    },
    /// The CTRP datagram layer (key file, sender) failed.
    #[error(transparent)]
    Ctrp(#[from] ctr_ctrp::CtrpError),
    /// A camera failed to deliver frames for too long.
    #[error(
        "{camera} camera delivered no frame {failures} times in a row (limit {limit}); check the cable and the device"
    )]
    CaptureLost {
        /// `left` or `right`.
        camera: &'static str,
        /// Consecutive failures.
        failures: u32,
        /// The configured limit.
        limit: u32,
    },
}

impl TrackError {
    /// An [`TrackError::OpenCv`] with context.
    pub fn cv(context: impl Into<String>, source: opencv::Error) -> Self {
        TrackError::OpenCv {
            context: context.into(),
            source,
        }
    }

    /// An [`TrackError::InvalidConfig`].
    pub fn config(
        field: impl Into<String>,
        value: impl ToString,
        constraint: &'static str,
    ) -> Self {
        TrackError::InvalidConfig {
            field: field.into(),
            value: value.to_string(),
            constraint,
        }
    }
}

/// Adds context to OpenCV results: `imgproc::cvt_color(..).cv("converting to HSV")?`.
pub(crate) trait CvContext<T> {
    /// Maps an OpenCV error to [`TrackError::OpenCv`] with the given context.
    fn cv(self, context: &str) -> Result<T, TrackError>;
}

impl<T> CvContext<T> for opencv::Result<T> {
    fn cv(self, context: &str) -> Result<T, TrackError> {
        self.map_err(|e| TrackError::cv(context, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_field_value_and_rule() {
        let e = TrackError::config("detection.min_area_px", 0, "> 0");
        assert_eq!(
            e.to_string(),
            "invalid detection.min_area_px = 0: must be > 0"
        );
        let e = TrackError::BadFrame {
            camera: "right",
            frame: 12,
            detail: "empty image".into(),
        };
        assert_eq!(e.to_string(), "right frame 12: empty image");
    }

    #[test]
    fn opencv_errors_keep_context() {
        let r: opencv::Result<()> = Err(opencv::Error::new(-215, "assertion failed"));
        let e = r.cv("converting to HSV").unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("converting to HSV") && s.contains("assertion failed"),
            "{s}"
        );
    }
}
