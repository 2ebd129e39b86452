//! The report crate's error type: every failure to write or read a report file names the file.

use std::path::PathBuf;

/// Everything that can go wrong while writing or reading report files.
///
/// Each variant that touches a file names it, so a failed run says which file to look at.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("i/o error on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("JSON error on {path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("polars error on {path}: {source}")]
    Polars {
        path: PathBuf,
        #[source]
        source: polars::error::PolarsError,
    },
    #[error("drawing {path} failed: {message}")]
    Draw { path: PathBuf, message: String },
    /// A table that cannot be written; raised before any file is touched.
    #[error("invalid table `{table}`: {reason}")]
    InvalidTable { table: String, reason: String },
    /// typst could not lay out the report folder `path` (its diagnostic, with the generated markup quoted).
    #[error("typst could not lay out the reports in {path}:\n{diagnostic}")]
    Typst { path: PathBuf, diagnostic: String },
    /// The typst environment could not be installed or run.
    #[error("typst for report.pdf (the wheel from PyPI, in {path}): {reason}")]
    TypstSetup { path: PathBuf, reason: String },
    /// Arguments that cannot produce the asked file.
    #[error("cannot write {path}: {reason}")]
    InvalidInput { path: PathBuf, reason: String },
}

impl ReportError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }

    pub(crate) fn draw(path: impl Into<PathBuf>, message: impl ToString) -> Self {
        Self::Draw { path: path.into(), message: message.to_string() }
    }

    pub(crate) fn typst_setup(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::TypstSetup { path: path.into(), reason: reason.into() }
    }

    pub(crate) fn input(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::InvalidInput { path: path.into(), reason: reason.into() }
    }
}
