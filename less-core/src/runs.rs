//! Run folders: every run is named by the hash of its resolved config and seed, holds that config, its
//! metrics and timings, and is reused once finished. Files are written to a temporary name unique to the
//! process and renamed, and `metrics.json` is written last, so a run killed half-way is never taken for a
//! finished one. A run folder is owned by one process at a time ([`FolderLock`]): a second process asking
//! for the same run waits, then reuses what the first finished. `timings.json` sums every segment of a
//! run (a run killed and resumed has several) and records the resumes.

use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Serialize};
use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: unreadable metrics ({message}); delete the run folder to recompute it")]
    Corrupt { path: PathBuf, message: String },
    #[error("{path} is in use by process {holder}; wait for it to end or choose another folder")]
    Busy { path: PathBuf, holder: String },
}

/// A temporary name beside `path`, unique to this process (`.NAME.PID.tmp`): two processes writing the same
/// file never share a temporary file, and the final rename is atomic.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// An advisory lock on a folder, held through `DIR/.lock` (which names the holder's pid) until dropped. The
/// operating system releases it when the process ends, killed or not, so a stale lock cannot block a rerun.
#[derive(Debug)]
pub struct FolderLock {
    _file: std::fs::File,
    pub path: PathBuf,
}

impl FolderLock {
    fn open(dir: &Path) -> Result<(std::fs::File, PathBuf), RunError> {
        std::fs::create_dir_all(dir).map_err(|source| RunError::Io { path: dir.to_path_buf(), source })?;
        Self::open_file(dir.join(".lock"))
    }

    fn open_file(path: PathBuf) -> Result<(std::fs::File, PathBuf), RunError> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|source| RunError::Io { path: path.clone(), source })?;
        Ok((file, path))
    }

    fn holder(path: &Path) -> String {
        std::fs::read_to_string(path)
            .ok()
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| "unknown".into())
    }

    fn claim(file: std::fs::File, path: PathBuf) -> Result<FolderLock, RunError> {
        use std::io::Write;
        let io = |source| RunError::Io { path: path.clone(), source };
        file.set_len(0).map_err(io)?;
        (&file).write_all(std::process::id().to_string().as_bytes()).map_err(io)?;
        Ok(FolderLock { _file: file, path })
    }

    /// Take the lock of `dir` (created if needed), waiting while another process holds it; `what` names the
    /// folder in the message printed while waiting.
    pub fn wait(dir: &Path, what: &str) -> Result<FolderLock, RunError> {
        let (file, path) = Self::open(dir)?;
        Self::wait_on(file, path, dir, what)
    }

    /// [`FolderLock::wait`] on the lock file `lock` of something that is not yet a folder (a cache entry
    /// generated under another name and renamed into place).
    pub fn wait_file(lock: &Path, what: &str) -> Result<FolderLock, RunError> {
        let (file, path) = Self::open_file(lock.to_path_buf())?;
        Self::wait_on(file, path, lock, what)
    }

    fn wait_on(file: std::fs::File, path: PathBuf, dir: &Path, what: &str) -> Result<FolderLock, RunError> {
        match file.try_lock() {
            Ok(()) => Self::claim(file, path),
            Err(std::fs::TryLockError::WouldBlock) => {
                eprintln!("waiting for process {} to release {what} {}", Self::holder(&path), dir.display());
                file.lock().map_err(|source| RunError::Io { path: path.clone(), source })?;
                Self::claim(file, path)
            }
            Err(std::fs::TryLockError::Error(source)) => Err(RunError::Io { path, source }),
        }
    }

    /// Take the lock of `dir` or fail at once, naming the process that holds it.
    pub fn try_take(dir: &Path) -> Result<FolderLock, RunError> {
        let (file, path) = Self::open(dir)?;
        match file.try_lock() {
            Ok(()) => Self::claim(file, path),
            Err(std::fs::TryLockError::WouldBlock) => {
                Err(RunError::Busy { path: dir.to_path_buf(), holder: Self::holder(&path) })
            }
            Err(std::fs::TryLockError::Error(source)) => Err(RunError::Io { path, source }),
        }
    }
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

/// Write `bytes` to `path` through a temporary file and a rename, so a reader never sees half a file.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    let tmp = temp_path(path);
    let io = |source| RunError::Io { path: path.to_path_buf(), source };
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// One stretch of work on a run, by one process: when it started and ended (seconds since the Unix epoch).
/// A segment killed before it finished has no `end`; its `last_write` is the time of its last [`heartbeat`]
/// (its last checkpoint), the work a resume kept, or without one the time of the newest file in the folder.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Segment {
    pub start: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_write: Option<f64>,
}

/// `timings.json`: the wall time of every segment together, and the segments.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Timings {
    /// Seconds over all segments (a killed segment counts until its last write).
    pub wall_s: f64,
    /// Segments after the first: how often the run was resumed.
    pub resumes: usize,
    pub segments: Vec<Segment>,
}

impl Timings {
    fn from_segments(segments: Vec<Segment>) -> Timings {
        let wall_s = segments.iter().map(|s| (s.end.or(s.last_write).unwrap_or(s.start) - s.start).max(0.0)).sum();
        Timings { wall_s, resumes: segments.len().saturating_sub(1), segments }
    }
}

fn now_s() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// The newest modification time of a plain file in `dir` other than the lock and the segment log.
fn last_write(dir: &Path) -> Option<f64> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .filter(|e| {
            let n = e.file_name();
            n != ".lock" && n != SEGMENTS
        })
        .filter_map(|e| e.metadata().ok()?.modified().ok())
        .filter_map(|t| t.duration_since(std::time::UNIX_EPOCH).ok().map(|d| d.as_secs_f64()))
        .reduce(f64::max)
}

/// The segments of an unfinished run, kept while it runs (`timings.json` replaces it at the end).
const SEGMENTS: &str = "segments.json";

/// Record in the segment log of the run being computed in `dir` that its work up to now is kept (a
/// checkpoint was just written): a segment killed after it counts until here. The modification times of the
/// folder's files are only a fallback, since copying or checking out a folder renews them (a run resumed in
/// another session from a copied folder once counted 100 hours for its first segment). Does nothing for a
/// folder that no run store is computing.
pub fn heartbeat(dir: &Path) -> Result<(), RunError> {
    let path = dir.join(SEGMENTS);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
    let mut segments: Vec<Segment> =
        serde_json::from_str(&text).map_err(|e| RunError::Corrupt { path: path.clone(), message: e.to_string() })?;
    if let Some(last) = segments.last_mut() {
        last.last_write = Some(now_s());
    }
    write_atomic(&path, serde_json::to_string_pretty(&segments).expect("json").as_bytes())
}

impl RunStore {
    pub fn new(dir: impl Into<PathBuf>) -> RunStore {
        RunStore { dir: dir.into() }
    }

    /// Whether the run `key` has finished (its metrics are written last), without waiting on its lock.
    pub fn is_finished(&self, key: &str) -> bool {
        self.dir.join(key).join("metrics.json").is_file()
    }

    /// The timings of the finished run `key`; `None` when it has none or they cannot be read.
    pub fn timings(&self, key: &str) -> Option<Timings> {
        serde_json::from_str(&std::fs::read_to_string(self.dir.join(key).join("timings.json")).ok()?).ok()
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
        let finished = |dir: &Path| -> Result<Option<M>, RunError> {
            if !metrics_path.is_file() {
                return Ok(None);
            }
            let text = std::fs::read_to_string(&metrics_path)
                .map_err(|source| RunError::Io { path: metrics_path.clone(), source })?;
            let metrics = serde_json::from_str(&text)
                .map_err(|e| RunError::Corrupt { path: metrics_path.clone(), message: e.to_string() })?;
            note_used(dir);
            Ok(Some(metrics))
        };
        if let Some(metrics) = finished(&dir)? {
            return Ok(RunOutcome { key, dir, metrics, reused: true });
        }
        // One process per run: a second one waits here, then finds the run finished.
        let _lock = FolderLock::wait(&dir, "the run folder")?;
        if let Some(metrics) = finished(&dir)? {
            return Ok(RunOutcome { key, dir, metrics, reused: true });
        }
        // Earlier segments of this run (killed before they finished): each counts until its last write,
        // read before this segment writes anything.
        let seg_path = dir.join(SEGMENTS);
        let mut segments: Vec<Segment> =
            std::fs::read_to_string(&seg_path).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
        if let Some(last) = segments.last_mut() {
            if last.last_write.is_none() {
                last.last_write = last_write(&dir).map(|t| t.max(last.start));
            }
        }
        // Temporary files of a killed process are half-written and nobody else writes here: remove them.
        for e in std::fs::read_dir(&dir).map_err(|source| RunError::Io { path: dir.clone(), source })?.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && name.ends_with(".tmp") {
                let _ = std::fs::remove_file(e.path());
            }
        }
        let resolved = serde_json::json!({ "target": target, "seed": seed, "config": config });
        write_atomic(&dir.join("config.json"), serde_json::to_string_pretty(&resolved).expect("json").as_bytes())?;
        segments.push(Segment { start: now_s(), end: None, last_write: None });
        write_atomic(&seg_path, serde_json::to_string_pretty(&segments).expect("json").as_bytes())?;
        let metrics = f(&dir)?;
        segments.last_mut().expect("this segment").end = Some(now_s());
        let timings = Timings::from_segments(segments);
        write_atomic(&dir.join("timings.json"), serde_json::to_string_pretty(&timings).expect("json").as_bytes())?;
        write_atomic(&metrics_path, serde_json::to_string_pretty(&metrics).expect("metrics serialise").as_bytes())?;
        let _ = std::fs::remove_file(&seg_path);
        note_used(&dir);
        Ok(RunOutcome { key, dir, metrics, reused: false })
    }
}

/// Rewrite a finished run's metrics with fields added since it ran (derived from the same inputs, never a
/// re-measurement of what it already holds), atomically like the first write.
pub fn upgrade_metrics<M: Serialize>(dir: &Path, metrics: &M) -> Result<(), RunError> {
    let path = dir.join("metrics.json");
    if !path.is_file() {
        return Err(RunError::Io {
            path,
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a finished run"),
        });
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

    /// Two workers asking for the same run: one computes it while holding the folder's lock, the other waits
    /// and reuses it. (Locks on separate opens of the lock file exclude each other within a process too.)
    #[test]
    fn a_second_caller_waits_for_the_run_and_reuses_it() {
        let tmp = tempfile::tempdir().unwrap();
        let store = RunStore::new(tmp.path());
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let outcomes: Vec<RunOutcome<u32>> = std::thread::scope(|s| {
            let go = || {
                store
                    .get_or_run("t", &"same".to_string(), 0, |_| {
                        calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis(300));
                        Ok::<_, RunError>(7u32)
                    })
                    .unwrap()
            };
            let a = s.spawn(go);
            std::thread::sleep(std::time::Duration::from_millis(50));
            let b = s.spawn(go);
            vec![a.join().unwrap(), b.join().unwrap()]
        });
        assert_eq!(calls.into_inner(), 1, "computed once");
        assert_eq!(outcomes.iter().filter(|o| o.reused).count(), 1);
        assert!(outcomes.iter().all(|o| o.metrics == 7));
        // A folder taken without waiting is refused while held, naming this process.
        let held = FolderLock::try_take(&tmp.path().join("out")).unwrap();
        let err = FolderLock::try_take(&tmp.path().join("out")).unwrap_err().to_string();
        assert!(err.contains(&std::process::id().to_string()) && err.contains("in use"), "{err}");
        drop(held);
        FolderLock::try_take(&tmp.path().join("out")).unwrap();
    }

    /// A run killed part-way and finished later sums both segments and records the resume.
    #[test]
    fn timings_sum_every_segment_and_count_the_resumes() {
        let tmp = tempfile::tempdir().unwrap();
        let store = RunStore::new(tmp.path());
        // The first segment "dies": it writes a file and returns an error, as a killed run leaves its
        // segment log and checkpoint behind.
        let err = store.get_or_run("t", &1, 0, |dir| {
            std::thread::sleep(std::time::Duration::from_millis(200));
            std::fs::write(dir.join("checkpoint.safetensors"), b"x").unwrap();
            std::fs::write(dir.join(".metrics.json.999999.tmp"), b"half").unwrap();
            Err::<u32, _>(RunError::Corrupt { path: dir.to_path_buf(), message: "killed".into() })
        });
        assert!(err.is_err());
        std::thread::sleep(std::time::Duration::from_millis(300));
        // A second run dies after its checkpoint's heartbeat; then its folder is copied (every file renewed).
        let err = store.get_or_run("t", &2, 0, |dir| {
            std::thread::sleep(std::time::Duration::from_millis(200));
            std::fs::write(dir.join("checkpoint.safetensors"), b"x").unwrap();
            heartbeat(dir).unwrap();
            Err::<u32, _>(RunError::Corrupt { path: dir.to_path_buf(), message: "killed".into() })
        });
        assert!(err.is_err());
        std::thread::sleep(std::time::Duration::from_millis(300));
        let copied = tmp.path().join(run_key("t", &2, 0)).join("checkpoint.safetensors");
        std::fs::write(&copied, b"x").unwrap();
        let resumed = store.get_or_run("t", &2, 0, |_| Ok::<_, RunError>(2u32)).unwrap();
        let t2: Timings =
            serde_json::from_str(&std::fs::read_to_string(resumed.dir.join("timings.json")).unwrap()).unwrap();
        assert!(t2.wall_s >= 0.19 && t2.wall_s < 0.45, "counted until the heartbeat, not the copy: {}", t2.wall_s);
        let done = store
            .get_or_run("t", &1, 0, |_| {
                std::thread::sleep(std::time::Duration::from_millis(100));
                Ok::<_, RunError>(1u32)
            })
            .unwrap();
        let t: Timings =
            serde_json::from_str(&std::fs::read_to_string(done.dir.join("timings.json")).unwrap()).unwrap();
        assert_eq!((t.resumes, t.segments.len()), (1, 2));
        assert!(t.segments[0].end.is_none() && t.segments[0].last_write.is_some() && t.segments[1].end.is_some());
        // 0.2 s until the first segment's last write plus 0.1 s of the second; not the 0.3 s pause between.
        assert!(t.wall_s >= 0.29 && t.wall_s < 0.55, "{}", t.wall_s);
        assert!(!done.dir.join(SEGMENTS).exists());
        assert!(!done.dir.join(".metrics.json.999999.tmp").exists(), "a killed writer's temporary file is removed");
    }

    #[test]
    fn seed_is_part_of_the_key() {
        assert_ne!(run_key("t", &1, 1), run_key("t", &1, 2));
        assert_ne!(run_key("t", &1, 1), run_key("u", &1, 1));
    }
}
