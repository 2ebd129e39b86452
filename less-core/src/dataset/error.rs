//! Errors of dataset IO. Every variant names the file (or folder) at fault, so a bad dataset on disk can be
//! fixed from the message alone.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{}: is {bytes} bytes, not a multiple of 16 (x, y, z, remission as f32)", .path.display())]
    BinSize { path: PathBuf, bytes: u64 },

    #[error("{}: point {point} has a non-finite {component} ({value})", .path.display())]
    NonFinite {
        path: PathBuf,
        /// 0-based index of the point in the scan.
        point: usize,
        /// "x", "y", "z" or "remission".
        component: &'static str,
        value: f32,
    },

    /// A file larger than its format allows; refused from its size, before anything is read or allocated.
    #[error("{}: is {bytes} bytes, more than {max} bytes ({why})", .path.display())]
    TooLarge { path: PathBuf, bytes: u64, max: u64, why: &'static str },

    /// A path that must be a regular file (after following links) but is a folder, a device, a FIFO, ...
    #[error("{}: is {kind}, not a regular file", .path.display())]
    NotAFile { path: PathBuf, kind: &'static str },

    #[error("{}: is {bytes} bytes, not a multiple of 4 (one u32 label per point)", .path.display())]
    LabelSize { path: PathBuf, bytes: u64 },

    #[error("{}: has {labels} labels but its scan has {points} points", .path.display())]
    LabelLength { path: PathBuf, labels: usize, points: usize },

    #[error("{}: line {line}: {message}", .path.display())]
    Parse {
        path: PathBuf,
        /// 1-based; 0 when the parser could not say.
        line: usize,
        message: String,
    },

    #[error("{}: no sequence {id:?} under sequences/ (available: {})", .root.display(), list(.available))]
    MissingSequence { root: PathBuf, id: String, available: Vec<String> },

    /// Split sequences (`train` or `val` of the dataset's info) that are not on disk.
    #[error("{}: the split names sequences {} that are not under sequences/ (available: {})", .root.display(), list(.missing), list(.available))]
    MissingSplitSequences { root: PathBuf, missing: Vec<String>, available: Vec<String> },

    /// A sequence without `labels/` where ground truth is needed (statistics, training, evaluation).
    #[error("{}: sequence {id} has no labels/ folder, but its ground-truth labels are needed here", .path.display())]
    Unlabelled { path: PathBuf, id: String },

    /// A synthetic dataset whose writer stopped before the end: its marker file is still there.
    #[error("{}: an incomplete synthetic dataset ({marker} is present: the simulator stopped before finishing); delete it and simulate again", .root.display())]
    Incomplete { root: PathBuf, marker: &'static str },

    #[error("{}: {message}", .path.display())]
    Mismatch { path: PathBuf, message: String },

    /// A value handed to a writer that would not read back (non-finite, not affine, ...): refused at write
    /// time so that a bad simulator run fails where the bug is, not later in training.
    #[error("{}: cannot write: {message}", .path.display())]
    Invalid { path: PathBuf, message: String },
}

fn list(ids: &[String]) -> String {
    if ids.is_empty() {
        "none".into()
    } else {
        ids.join(", ")
    }
}

impl DatasetError {
    /// Adapter for `map_err`: an IO error on `path`.
    pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
        move |source| DatasetError::Io { path: path.to_path_buf(), source }
    }

    pub(crate) fn parse(path: &Path, line: usize, message: impl Into<String>) -> DatasetError {
        DatasetError::Parse { path: path.to_path_buf(), line, message: message.into() }
    }

    pub(crate) fn mismatch(path: &Path, message: impl Into<String>) -> DatasetError {
        DatasetError::Mismatch { path: path.to_path_buf(), message: message.into() }
    }

    pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> DatasetError {
        DatasetError::Invalid { path: path.to_path_buf(), message: message.into() }
    }
}
