//! Atomic file writes: readers (and a crashed run) never see half a file.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::ReportError;

/// `dir/name.ext` -> `dir/.name.ext.PID.tmp`: unique to the process, so two processes writing one report
/// never share a temporary file.
pub(crate) fn tmp_path(path: &Path) -> PathBuf {
    less_core::runs::temp_path(path)
}

/// `dir/name.png` -> `dir/.name.PID.tmp.png`: for writers that pick the encoder from the extension
/// (plotters' `BitMapBackend` does), the temporary file must keep it.
pub(crate) fn tmp_path_keep_ext(path: &Path) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    match path.extension() {
        Some(ext) => path.with_file_name(format!(".{stem}.{}.tmp.{}", std::process::id(), ext.to_string_lossy())),
        None => tmp_path(path),
    }
}

/// Moves a finished temporary file into place; on failure the temporary file is removed.
pub(crate) fn commit(tmp: &Path, path: &Path) -> Result<(), ReportError> {
    fs::rename(tmp, path).map_err(|e| {
        let _ = fs::remove_file(tmp);
        ReportError::io(path, e)
    })
}

/// Writes `path` through `fill` into a sibling temporary file, then renames it into place.
/// `fill` returns its own error type, which is mapped by the caller-provided `on_err`.
pub(crate) fn write_atomic<E>(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
    on_err: impl FnOnce(E) -> ReportError,
) -> Result<(), ReportError> {
    let tmp = tmp_path(path);
    let file = File::create(&tmp).map_err(|e| ReportError::io(&tmp, e))?;
    let mut w = BufWriter::new(file);
    let filled = fill(&mut w);
    let flushed = w.into_inner().map_err(|e| e.into_error()).and_then(|f| f.sync_all());
    let result = match (filled, flushed) {
        (Err(e), _) => Err(on_err(e)),
        (Ok(()), Err(e)) => Err(ReportError::io(&tmp, e)),
        (Ok(()), Ok(())) => Ok(()),
    };
    match result {
        Ok(()) => commit(&tmp, path),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Writes bytes atomically.
pub(crate) fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    write_atomic(path, |w| w.write_all(bytes), |e| ReportError::io(path, e))
}
