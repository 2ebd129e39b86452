//! One annotation session, without HTTP: a sequence cut into the LESS campaign's sub-sequences (each fused and
//! pre-segmented by `less_core::campaign::prepare`, exactly as the simulated campaign sees it), the person's
//! click log, and the label files derived from the clicks after every change.
//!
//! Files under the labels folder `LABELS`:
//! - `clicks.jsonl`, the log (`less_core::dataset::clicks`), the only thing the labels depend on;
//! - `campaign.json`, the campaign the components were cut by, written at the first start and checked at every
//!   later one;
//! - `sequences/NN/labels/<scan>.label`: propagated labels as SemanticKITTI label words (raw id via the label
//!   space's `learning_map_inv`, instance 0; 0 where nothing was propagated);
//! - `sequences/NN/sparse/<scan>.label`: the clicked points, the same encoding;
//! - `sequences/NN/weak/<scan>.weak`: per point a little-endian u32 whose bit k is set when training class k
//!   was clicked in the point's component.
//!
//! The label files of a sub-sequence are rewritten from the log (via `less_core::labels::derive`) after each
//! click and whenever the sub-sequence is loaded, so a kill between the log's sync and the files' rewrite
//! leaves nothing stale once the tool restarts.

use std::fs::{self, File};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use less_core::annotate::Clicks;
use less_core::campaign::{self, CampaignConfig};
use less_core::dataset::clicks::{self, ClickLog, ClickRecord};
use less_core::dataset::{Dataset, DatasetError, Sequence};
use less_core::fuse::{subsequences, FusedCloud};
use less_core::labels;
use less_core::presegment::{Components, IGNORED};
use less_core::LabelSpace;
use serde::Serialize;

/// Why the tool cannot start or refuses a request.
#[derive(Debug, thiserror::Error)]
pub enum AnnotateError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: another annotation session holds these labels; stop it first (one writer per labels folder)")]
    Locked { path: PathBuf },
    #[error("cannot listen on {addr}: {source} (another server on that port? pick another with --port)")]
    Bind { addr: String, source: std::io::Error },
    /// A request the tool refuses: nothing was written.
    #[error("{0}")]
    Refused(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> AnnotateError + '_ {
    move |source| AnnotateError::Io { path: path.to_path_buf(), source }
}

/// What to annotate and where the labels go.
#[derive(Clone, Debug)]
pub struct SessionConfig {
    pub dataset: Dataset,
    pub sequence: String,
    /// The labels folder.
    pub out: PathBuf,
    /// The campaign that cuts and pre-segments the sub-sequences; training from the log must use the same
    /// (it is written to `campaign.json`).
    pub campaign: CampaignConfig,
}

/// One sub-sequence ready to show: its fused cloud and components.
pub struct Part {
    pub index: usize,
    pub cloud: FusedCloud,
    pub components: Components,
    /// Seconds fusing and pre-segmenting took.
    pub seconds: f64,
}

impl Part {
    /// Fuses and pre-segments sub-sequence `index` of `seq` (covering `scans`), as the campaign does.
    pub fn prepare(
        seq: &Sequence,
        space: LabelSpace,
        cfg: &CampaignConfig,
        index: usize,
        scans: Range<usize>,
    ) -> Result<Part, AnnotateError> {
        let t = Instant::now();
        let (cloud, components, _) = campaign::prepare(seq, space, cfg, index, scans)?;
        Ok(Part { index, cloud, components, seconds: t.elapsed().as_secs_f64() })
    }

    /// The page's binary buffer: `u32` points n, `u32` components, then n x 3 `f32` positions (the fused frame,
    /// metres), then n `u32` component ids (`u32::MAX`: no component), all little-endian.
    pub fn points_buffer(&self) -> Vec<u8> {
        let n = self.cloud.len();
        let mut out = Vec::with_capacity(8 + n * 16);
        out.extend_from_slice(&(n as u32).to_le_bytes());
        out.extend_from_slice(&(self.components.len() as u32).to_le_bytes());
        for p in &self.cloud.xyz {
            for v in p {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        for &c in &self.components.id {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out
    }
}

/// A click as the page sends it: a point of one scan of the shown sub-sequence, and a class.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClickRequest {
    pub scan: usize,
    pub point: u32,
    pub class: u8,
}

/// One effective click of a sub-sequence, as the page shows it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShownClick {
    /// Index into the fused cloud.
    pub fused: u32,
    pub class: u8,
    /// The point's component, or `None` for a point outside every component.
    pub component: Option<u32>,
}

/// One sub-sequence in the session's list.
#[derive(Clone, Debug, Serialize)]
pub struct PartSummary {
    pub index: usize,
    /// First and one-past-last scan.
    pub scans: [usize; 2],
    /// Effective clicks (undone ones not counted).
    pub clicks: usize,
}

/// An open session: the sequence, its sub-sequences and the log. One per labels folder (a lock file).
pub struct Session {
    pub seq: Sequence,
    pub space: LabelSpace,
    pub campaign: CampaignConfig,
    pub parts: Vec<Range<usize>>,
    out: PathBuf,
    log: ClickLog,
    records: Vec<ClickRecord>,
    /// Held for the session's life: `try_lock` on it keeps a second tool off the same labels.
    _lock: File,
    started: Instant,
    /// Annotation time already in the log when this session began, milliseconds.
    time_base: u64,
    /// Set when the log's torn last line was dropped at start.
    pub warning: Option<String>,
}

/// The file that keeps a second session off a labels folder.
pub const LOCK_FILE: &str = "annotate.lock";

impl Session {
    /// Opens the sequence and the labels folder: checks (or writes) the campaign, takes the folder's lock and
    /// resumes the log where it ends.
    pub fn open(cfg: SessionConfig) -> Result<Session, AnnotateError> {
        let seq = cfg.dataset.sequence(&cfg.sequence)?;
        let space = cfg.dataset.info.label_space;
        if seq.is_empty() {
            return Err(AnnotateError::Refused(format!("{}: sequence {} has no scans", seq.dir.display(), seq.id)));
        }
        // The campaign first: a folder labelled on other components is refused before anything is written.
        if let Some(old) = clicks::read_campaign(&cfg.out)? {
            if let Some(what) = clicks::components_differ(&old, &cfg.campaign) {
                return Err(DatasetError::Mismatch {
                    path: cfg.out.join(clicks::CAMPAIGN_FILE),
                    message: format!("these labels were made on other components ({what}); use another folder, or the settings it names"),
                }
                .into());
            }
        }
        fs::create_dir_all(&cfg.out).map_err(io(&cfg.out))?;
        let lock_path = cfg.out.join(LOCK_FILE);
        let lock = File::create(&lock_path).map_err(io(&lock_path))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => return Err(AnnotateError::Locked { path: cfg.out.clone() }),
            Err(fs::TryLockError::Error(e)) => return Err(AnnotateError::Io { path: lock_path, source: e }),
        }
        clicks::write_campaign(&cfg.out, &cfg.campaign)?;
        let opened = ClickLog::open(&cfg.out)?;
        let time_base = opened.records.iter().map(|r| r.time_ms).max().unwrap_or(0);
        let parts = subsequences(seq.len(), cfg.campaign.fused_scans.max(1));
        Ok(Session {
            seq,
            space,
            campaign: cfg.campaign,
            parts,
            out: cfg.out,
            log: opened.log,
            records: opened.records,
            _lock: lock,
            started: Instant::now(),
            time_base,
            warning: opened.warning,
        })
    }

    pub fn out(&self) -> &Path {
        &self.out
    }

    pub fn records(&self) -> &[ClickRecord] {
        &self.records
    }

    /// Annotation time so far: what the log held at start plus this session's wall time, milliseconds.
    pub fn time_ms(&self) -> u64 {
        self.time_base + self.started.elapsed().as_millis() as u64
    }

    /// Scans of sub-sequence `j`, or a refusal naming the valid range.
    pub fn scans_of(&self, j: usize) -> Result<Range<usize>, AnnotateError> {
        self.parts.get(j).cloned().ok_or_else(|| {
            AnnotateError::Refused(format!(
                "sub-sequence {j} does not exist (sequence {} has {})",
                self.seq.id,
                self.parts.len()
            ))
        })
    }

    /// The sub-sequence to show first: the one clicked last, else the first.
    pub fn resume_at(&self) -> usize {
        self.records
            .iter()
            .rev()
            .find(|r| r.sequence == self.seq.id)
            .map_or(0, |r| r.subsequence.min(self.parts.len() - 1))
    }

    /// Every sub-sequence with its effective clicks.
    pub fn summary(&self) -> Vec<PartSummary> {
        let mut counts = vec![std::collections::BTreeSet::new(); self.parts.len()];
        for r in self.records.iter().filter(|r| r.sequence == self.seq.id && r.subsequence < self.parts.len()) {
            let set = &mut counts[r.subsequence];
            if r.undo {
                set.remove(&(r.scan, r.point));
            } else {
                set.insert((r.scan, r.point));
            }
        }
        self.parts
            .iter()
            .zip(counts)
            .enumerate()
            .map(|(index, (s, c))| PartSummary { index, scans: [s.start, s.end], clicks: c.len() })
            .collect()
    }

    /// The effective clicks of `part`, from the log.
    pub fn clicks(&self, part: &Part) -> Result<Clicks, AnnotateError> {
        Ok(clicks::clicks_for(
            &self.records,
            &self.seq.id,
            part.index,
            &part.cloud,
            self.space.num_classes(),
            self.log.path(),
        )?)
    }

    /// The effective clicks of `part` as the page shows them.
    pub fn shown(&self, part: &Part) -> Result<Vec<ShownClick>, AnnotateError> {
        let c = self.clicks(part)?;
        Ok(c.point
            .iter()
            .zip(&c.class)
            .map(|(&p, &class)| {
                let id = part.components.id[p as usize];
                ShownClick { fused: p, class, component: (id != IGNORED).then_some(id) }
            })
            .collect())
    }

    /// Records a click on `part`: checked (class, scan of this sub-sequence, point within its scan), appended
    /// to the log and synced, then the sub-sequence's label files rewritten. A refused click writes nothing.
    pub fn click(&mut self, part: &Part, req: &ClickRequest) -> Result<ClickRecord, AnnotateError> {
        let record = self.record(part, req.scan, req.point, req.class, false)?;
        self.log.append_checked(&record, &part.cloud, self.space.num_classes()).map_err(refusal)?;
        self.records.push(record.clone());
        self.write_labels(part)?;
        Ok(record)
    }

    /// Takes back the last effective click of `part`, if any (an `undo` record in the log).
    pub fn undo(&mut self, part: &Part) -> Result<Option<ClickRecord>, AnnotateError> {
        let mut active: Vec<&ClickRecord> = Vec::new();
        for r in self.records.iter().filter(|r| r.sequence == self.seq.id && r.subsequence == part.index) {
            active.retain(|a| (a.scan, a.point) != (r.scan, r.point));
            if !r.undo {
                active.push(r);
            }
        }
        let Some(last) = active.last() else { return Ok(None) };
        let (scan, point, class) = (last.scan, last.point, last.class);
        let record = self.record(part, scan, point, class, true)?;
        self.log.append_checked(&record, &part.cloud, self.space.num_classes()).map_err(refusal)?;
        self.records.push(record.clone());
        self.write_labels(part)?;
        Ok(Some(record))
    }

    fn record(
        &self,
        part: &Part,
        scan: usize,
        point: u32,
        class: u8,
        undo: bool,
    ) -> Result<ClickRecord, AnnotateError> {
        // The component the point lies in (the log keeps it for the time per component); a scan or point
        // outside this sub-sequence gets none here and is refused by the log's check.
        let component = part.cloud.scan_ids.iter().position(|&s| s == scan).and_then(|k| {
            let i = part.cloud.scan_offsets[k] + point as usize;
            (i < part.cloud.scan_offsets[k + 1]).then(|| part.components.id[i]).filter(|&c| c != IGNORED)
        });
        Ok(ClickRecord {
            sequence: self.seq.id.clone(),
            subsequence: part.index,
            scan,
            point,
            class,
            time_ms: self.time_ms(),
            component,
            undo,
        })
    }

    /// Rewrites the sparse, weak and propagated label files of `part`'s scans from the log, each file written
    /// whole to a temporary name and renamed, so a reader never sees half of one.
    pub fn write_labels(&self, part: &Part) -> Result<(), AnnotateError> {
        let c = self.clicks(part)?;
        let derived = labels::derive(&part.cloud, Some((&part.components.id, part.components.len())), &c);
        let base = self.out.join("sequences").join(&self.seq.id);
        for t in derived {
            let name = self.seq.scan_name(t.scan);
            let words = |ids: &[u8]| -> Vec<u8> {
                ids.iter().flat_map(|&k| (self.space.learning_map_inv(k) as u32).to_le_bytes()).collect()
            };
            write_atomic(&base.join("labels"), &format!("{name}.label"), &words(&t.propagated))?;
            write_atomic(&base.join("sparse"), &format!("{name}.label"), &words(&t.sparse))?;
            let weak: Vec<u8> = t.weak.iter().flat_map(|m| m.to_le_bytes()).collect();
            write_atomic(&base.join("weak"), &format!("{name}.weak"), &weak)?;
        }
        Ok(())
    }
}

/// A click the log refused is the request's fault: nothing was written.
fn refusal(e: DatasetError) -> AnnotateError {
    match e {
        DatasetError::Mismatch { .. } => AnnotateError::Refused(e.to_string()),
        other => AnnotateError::Dataset(other),
    }
}

fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), AnnotateError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let tmp = dir.join(format!(".{name}.tmp"));
    fs::write(&tmp, bytes).map_err(io(&tmp))?;
    let path = dir.join(name);
    fs::rename(&tmp, &path).map_err(io(&path))
}
