//! Run folders: every run is named by the hash of its resolved config and seed, holds that config, its
//! metrics and timings, and is reused once finished. Files are written to a temporary name and renamed, and
//! `metrics.json` is written last, so a run killed half-way is never taken for a finished one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{de::DeserializeOwned, Serialize};
use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: unreadable metrics ({message}); delete the run folder to recompute it")]
    Corrupt { path: PathBuf, message: String },
}

/// Run folders handed out by [`RunStore::get_or_run`] since the last [`take_used`]: the runner records them
/// as the sources of the report it writes next, so a report can be checked against its runs later.
static USED: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

/// The run folders used since the last call, in first-use order, each once.
pub fn take_used() -> Vec<PathBuf> {
    let mut v = std::mem::take(&mut *USED.lock().expect("run registry lock"));
    let mut seen = std::collections::HashSet::new();
    v.retain(|p| seen.insert(p.clone()));
    v
}

fn note_used(dir: &Path) {
    USED.lock().expect("run registry lock").push(dir.to_path_buf());
}

/// SHA-256 of a finished run's `metrics.json`, hex: what a report rendered from the run records.
pub fn metrics_digest(dir: &Path) -> Result<String, RunError> {
    let path = dir.join("metrics.json");
    let bytes = std::fs::read(&path).map_err(|source| RunError::Io { path, source })?;
    Ok(Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// A folder of runs, `DIR/<hash>/`.
#[derive(Clone, Debug)]
pub struct RunStore {
    pub dir: PathBuf,
}

/// A run's identity: the target it belongs to and its resolved config, serialised canonically.
pub fn run_key<C: Serialize>(target: &str, config: &C, seed: u64) -> String {
    let json = serde_json::to_string(&(target, config, seed)).expect("config serialises");
    let digest = Sha256::digest(json.as_bytes());
    digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// What a finished run left behind.
#[derive(Clone, Debug)]
pub struct RunOutcome<M> {
    pub key: String,
    pub dir: PathBuf,
    pub metrics: M,
    /// Whether the metrics came from an earlier run.
    pub reused: bool,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    let tmp = path.with_extension("tmp");
    let io = |source| RunError::Io { path: path.to_path_buf(), source };
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

impl RunStore {
    pub fn new(dir: impl Into<PathBuf>) -> RunStore {
        RunStore { dir: dir.into() }
    }

    /// Return the run's metrics, computing them with `f` only if no finished run with this key exists.
    pub fn get_or_run<C, M, E>(
        &self,
        target: &str,
        config: &C,
        seed: u64,
        f: impl FnOnce(&Path) -> Result<M, E>,
    ) -> Result<RunOutcome<M>, E>
    where
        C: Serialize,
        M: Serialize + DeserializeOwned,
        E: From<RunError>,
    {
        let key = run_key(target, config, seed);
        let dir = self.dir.join(&key);
        let metrics_path = dir.join("metrics.json");
        if metrics_path.is_file() {
            let text = std::fs::read_to_string(&metrics_path)
                .map_err(|source| RunError::Io { path: metrics_path.clone(), source })?;
            let metrics = serde_json::from_str(&text)
                .map_err(|e| RunError::Corrupt { path: metrics_path.clone(), message: e.to_string() })?;
            note_used(&dir);
            return Ok(RunOutcome { key, dir, metrics, reused: true });
        }
        std::fs::create_dir_all(&dir).map_err(|source| RunError::Io { path: dir.clone(), source })?;
        let resolved = serde_json::json!({ "target": target, "seed": seed, "config": config });
        write_atomic(&dir.join("config.json"), serde_json::to_string_pretty(&resolved).expect("json").as_bytes())?;
        let start = Instant::now();
        let metrics = f(&dir)?;
        let timings = serde_json::json!({ "wall_s": start.elapsed().as_secs_f64() });
        write_atomic(&dir.join("timings.json"), serde_json::to_string_pretty(&timings).expect("json").as_bytes())?;
        write_atomic(&metrics_path, serde_json::to_string_pretty(&metrics).expect("metrics serialise").as_bytes())?;
        note_used(&dir);
        Ok(RunOutcome { key, dir, metrics, reused: false })
    }
}

/// Rewrite a finished run's metrics with fields added since it ran (derived from the same inputs, never a
/// re-measurement of what it already holds), atomically like the first write.
pub fn upgrade_metrics<M: Serialize>(dir: &Path, metrics: &M) -> Result<(), RunError> {
    let path = dir.join("metrics.json");
    if !path.is_file() {
        return Err(RunError::Io { path, source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a finished run") });
    }
    write_atomic(&path, serde_json::to_string_pretty(metrics).expect("metrics serialise").as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finished_runs_are_reused_and_half_runs_redone() {
        let tmp = tempfile::tempdir().unwrap();
        let store = RunStore::new(tmp.path());
        let mut calls = 0;
        let mut run = |cfg: &str| {
            store
                .get_or_run("t", &cfg.to_string(), 1, |_| {
                    calls += 1;
                    Ok::<_, RunError>(vec![1.5f64, 2.0])
                })
                .unwrap()
        };
        let a = run("a");
        assert!(!a.reused);
        let b = run("a");
        assert!(b.reused);
        assert_eq!(b.metrics, vec![1.5, 2.0]);
        let c = run("b");
        assert_ne!(c.key, a.key);
        assert_eq!(calls, 2);
        // A run killed before its metrics were written is recomputed, not taken as finished.
        std::fs::remove_file(a.dir.join("metrics.json")).unwrap();
        let again = store.get_or_run("t", &"a".to_string(), 1, |_| Ok::<_, RunError>(vec![3.0f64])).unwrap();
        assert!(!again.reused);
        assert_eq!(again.metrics, vec![3.0]);
        assert!(a.dir.join("config.json").is_file() && a.dir.join("timings.json").is_file());
    }

    #[test]
    fn seed_is_part_of_the_key() {
        assert_ne!(run_key("t", &1, 1), run_key("t", &1, 2));
        assert_ne!(run_key("t", &1, 1), run_key("u", &1, 1));
    }
}
