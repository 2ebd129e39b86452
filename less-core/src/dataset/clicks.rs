//! A person's clicks on disk: the LESS labelling rule (paper Sec. 3.4, supplement S.1) applied by a human
//! annotator instead of simulated from the ground truth.
//!
//! `LABELS/clicks.jsonl` holds one JSON object per click ([`ClickRecord`]): the sequence, the sub-sequence
//! (its index among the campaign's `fuse::subsequences`), the scan and the point's index within that scan
//! (so a record does not depend on how a cloud was fused), the class (training id, 1..=classes) and the
//! milliseconds since the annotation began. A record with `undo` takes back the click on the same point.
//! [`ClickLog::append`] writes a line and syncs it to disk before returning, so a click the tool reported
//! saved survives a kill; [`ClickLog::open`] resumes a log whose last line was torn by one, dropping that line
//! with a warning. [`clicks_for`] turns the records of a sub-sequence into the [`Clicks`] of its fused cloud,
//! which the labels are derived from exactly as for the simulated annotator. `LABELS/campaign.json` holds the
//! campaign the components were cut by ([`write_campaign`]): the clicks only mean something on those
//! components, so training from the log uses it ([`read_campaign`]). [`annotation_cost`] divides the tool's time among
//! the clicks and the components they fell in; [`within`] is the part of a log made within a given time.

use std::fs::{self, File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::DatasetError;
use crate::annotate::Clicks;
use crate::fuse::FusedCloud;

/// The log's file name in a labels folder.
pub const LOG_FILE: &str = "clicks.jsonl";

/// The campaign's file name in a labels folder.
pub const CAMPAIGN_FILE: &str = "campaign.json";

/// The campaign a labels folder's clicks were made on, if it names one (a log written by other means may not).
pub fn read_campaign(dir: &Path) -> Result<Option<crate::campaign::CampaignConfig>, DatasetError> {
    let path = dir.join(CAMPAIGN_FILE);
    let text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(DatasetError::Io { path, source: e }),
    };
    serde_json::from_str(&text).map(Some).map_err(|e| {
        DatasetError::parse(&path, e.line(), format!("not a campaign (fused_scans, preseg, rule, noise, seed): {e}"))
    })
}

/// Writes the campaign of a labels folder, or checks it against the one already there: clicks made on one
/// pre-segmentation must not be mixed with clicks on another. Only the fields that shape the components
/// (scans per sub-sequence, pre-segmentation, seed) must agree.
pub fn write_campaign(dir: &Path, cfg: &crate::campaign::CampaignConfig) -> Result<(), DatasetError> {
    let path = dir.join(CAMPAIGN_FILE);
    if let Some(old) = read_campaign(dir)? {
        if let Some(what) = components_differ(&old, cfg) {
            return Err(DatasetError::mismatch(
                &path,
                format!(
                    "these labels were made on other components ({what}); use another folder, or the settings it names"
                ),
            ));
        }
        return Ok(());
    }
    fs::create_dir_all(dir).map_err(DatasetError::io(dir))?;
    let text = serde_json::to_string_pretty(cfg).expect("a campaign serialises");
    fs::write(&path, text + "\n").map_err(DatasetError::io(&path))
}

/// What differs between two campaigns in the fields that shape the components, if anything.
pub fn components_differ(a: &crate::campaign::CampaignConfig, b: &crate::campaign::CampaignConfig) -> Option<String> {
    if a.fused_scans != b.fused_scans {
        return Some(format!("{} scans per sub-sequence, not {}", a.fused_scans, b.fused_scans));
    }
    if a.seed != b.seed {
        return Some(format!("campaign seed {}, not {}", a.seed, b.seed));
    }
    if a.preseg != b.preseg {
        return Some(format!(
            "pre-segmentation {}, not {}",
            serde_json::to_string(&a.preseg).unwrap_or_default(),
            serde_json::to_string(&b.preseg).unwrap_or_default()
        ));
    }
    None
}

/// One click, as the tool showed the point.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClickRecord {
    pub sequence: String,
    /// Index of the sub-sequence among the campaign's (`fuse::subsequences(len, fused_scans)`).
    pub subsequence: usize,
    /// Scan index in the sequence.
    pub scan: usize,
    /// Point index within the scan (the order of its file).
    pub point: u32,
    /// Training id, 1..=classes of the label space.
    pub class: u8,
    /// Milliseconds since the annotation began, as the tool measured them.
    pub time_ms: u64,
    /// The component the tool showed, for the time spent per component; absent where unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub component: Option<u32>,
    /// Takes back the earlier click on the same point (its class is the one taken back).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub undo: bool,
}

/// What a log's annotation cost: the time the tool ran, and that time divided among the clicks and the
/// components they fell in. A click's time is the gap since the record before it (the first click's, since the
/// start); an undo's gap counts for the component it undoes in, so a correction costs what it took.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AnnotationCost {
    /// The last record's time, seconds.
    pub seconds: f64,
    /// Records (clicks and undos).
    pub records: usize,
    /// Clicks still standing once the undos are replayed.
    pub effective_clicks: usize,
    /// Components with at least one record, over the sub-sequences.
    pub components: usize,
    /// Median gap per record, seconds.
    pub median_seconds_per_click: f64,
    /// Median time per component (the sum of its records' gaps), seconds.
    pub median_seconds_per_component: f64,
}

/// The cost of `records`, in the log's order (empty: `None`).
pub fn annotation_cost(records: &[ClickRecord]) -> Option<AnnotationCost> {
    let last = records.last()?;
    let mut gaps = Vec::with_capacity(records.len());
    let mut per_component: std::collections::BTreeMap<(&str, usize, u32), u64> = Default::default();
    let mut standing = std::collections::BTreeSet::new();
    let mut before = 0u64;
    for r in records {
        // The tool's clock only moves forward; a log written otherwise must not give negative gaps.
        let gap = r.time_ms.saturating_sub(before);
        before = before.max(r.time_ms);
        gaps.push(gap);
        if let Some(c) = r.component {
            *per_component.entry((r.sequence.as_str(), r.subsequence, c)).or_default() += gap;
        }
        let at = (r.sequence.as_str(), r.subsequence, r.scan, r.point);
        if r.undo {
            standing.remove(&at);
        } else {
            standing.insert(at);
        }
    }
    let median = |mut v: Vec<u64>| -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        v.sort_unstable();
        let n = v.len();
        let m = if n % 2 == 1 { v[n / 2] as f64 } else { (v[n / 2 - 1] + v[n / 2]) as f64 / 2.0 };
        m / 1000.0
    };
    Some(AnnotationCost {
        seconds: last.time_ms.max(before) as f64 / 1000.0,
        records: records.len(),
        effective_clicks: standing.len(),
        components: per_component.len(),
        median_seconds_per_click: median(gaps),
        median_seconds_per_component: median(per_component.into_values().collect()),
    })
}

/// The records a person had made within `seconds` of annotation time (the log's prefix up to that time; a log
/// is in time order, as the tool writes it).
pub fn within(records: &[ClickRecord], seconds: u64) -> &[ClickRecord] {
    let limit = seconds.saturating_mul(1000);
    let n = records.iter().position(|r| r.time_ms > limit).unwrap_or(records.len());
    &records[..n]
}

/// An open click log, appended to.
#[derive(Debug)]
pub struct ClickLog {
    path: PathBuf,
    file: File,
}

/// What [`ClickLog::open`] found.
#[derive(Debug)]
pub struct Opened {
    pub log: ClickLog,
    /// Every record already in the log, in order.
    pub records: Vec<ClickRecord>,
    /// Set when a torn last line was dropped: what and where.
    pub warning: Option<String>,
}

/// The records of the log at `path`, and a warning when its last line was torn (and left out). A line that
/// does not parse before the last one is an error: that is damage, not an interrupted write.
pub fn read_log(path: &Path) -> Result<(Vec<ClickRecord>, Option<String>, u64), DatasetError> {
    let text = match fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), None, 0)),
        Err(e) => return Err(DatasetError::Io { path: path.to_path_buf(), source: e }),
    };
    let mut records = Vec::new();
    let mut good_end = 0u64;
    let mut start = 0usize;
    let mut line_no = 0usize;
    while start < text.len() {
        line_no += 1;
        let end = text[start..].iter().position(|&b| b == b'\n').map(|k| start + k);
        let line = &text[start..end.unwrap_or(text.len())];
        let parsed = std::str::from_utf8(line).ok().and_then(|l| serde_json::from_str::<ClickRecord>(l).ok());
        match (parsed, end) {
            (Some(r), Some(e)) => {
                records.push(r);
                good_end = e as u64 + 1;
                start = e + 1;
            }
            // The last line, cut before its newline or unparsable: a write the kill interrupted.
            (_, None) => {
                let warning = format!(
                    "{}: line {line_no} is incomplete ({} bytes, no newline); it is ignored and will be overwritten",
                    path.display(),
                    line.len()
                );
                return Ok((records, Some(warning), good_end));
            }
            (None, Some(e)) if e + 1 == text.len() => {
                let warning = format!(
                    "{}: line {line_no}, the last, does not parse as a click; it is ignored and will be overwritten",
                    path.display()
                );
                return Ok((records, Some(warning), good_end));
            }
            (None, Some(_)) => {
                let shown: String = String::from_utf8_lossy(line).chars().take(120).collect();
                return Err(DatasetError::parse(
                    path,
                    line_no,
                    format!("not a click record (sequence, subsequence, scan, point, class, time_ms): {shown}"),
                ));
            }
        }
    }
    Ok((records, None, good_end))
}

impl ClickLog {
    /// Opens (creating) `dir/clicks.jsonl` for appending and reads what it holds; a torn last line is cut off
    /// the file, so the next click starts on a line of its own.
    pub fn open(dir: &Path) -> Result<Opened, DatasetError> {
        fs::create_dir_all(dir).map_err(DatasetError::io(dir))?;
        let path = dir.join(LOG_FILE);
        let (records, warning, good_end) = read_log(&path)?;
        let file = OpenOptions::new().create(true).append(true).open(&path).map_err(DatasetError::io(&path))?;
        if warning.is_some() {
            file.set_len(good_end).map_err(DatasetError::io(&path))?;
            file.sync_all().map_err(DatasetError::io(&path))?;
        }
        Ok(Opened { log: ClickLog { path, file }, records, warning })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one record for the sub-sequence whose fused cloud is `cloud`, after checking it as
    /// [`clicks_for`] will read it (class, scan, point): a bad click is refused and nothing is written.
    pub fn append_checked(
        &mut self,
        record: &ClickRecord,
        cloud: &FusedCloud,
        classes: usize,
    ) -> Result<(), DatasetError> {
        fused_point(record, cloud, classes, &self.path, 0)?;
        self.append(record)
    }

    /// Appends one record and syncs it to disk; only then may the tool tell the annotator it is saved.
    pub fn append(&mut self, record: &ClickRecord) -> Result<(), DatasetError> {
        let mut line = serde_json::to_string(record).expect("a click record serialises");
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(DatasetError::io(&self.path))?;
        self.file.sync_data().map_err(DatasetError::io(&self.path))
    }
}

/// The clicks of sub-sequence `subsequence` of `sequence` as indices into its fused cloud `cloud`: its
/// records replayed in order (an `undo` removes the point's click; a later click on a point replaces the
/// earlier one), each (scan, point) mapped to the fused point. A class outside 1..=`classes`, a scan not in
/// this sub-sequence or a point index past its scan's end is an error naming the log and the record; nothing
/// is dropped silently.
pub fn clicks_for(
    records: &[ClickRecord],
    sequence: &str,
    subsequence: usize,
    cloud: &FusedCloud,
    classes: usize,
    log: &Path,
) -> Result<Clicks, DatasetError> {
    let mut chosen: std::collections::BTreeMap<u32, u8> = std::collections::BTreeMap::new();
    for (k, r) in records.iter().enumerate() {
        if r.sequence != sequence || r.subsequence != subsequence {
            continue;
        }
        let p = fused_point(r, cloud, classes, log, k + 1)?;
        if r.undo {
            chosen.remove(&p);
        } else {
            chosen.insert(p, r.class);
        }
    }
    Ok(Clicks::sorted(chosen.into_iter().collect()))
}

/// The fused point a record names in `cloud`, its sub-sequence's cloud; `n` numbers the record in errors
/// (0: a record not yet in the log).
fn fused_point(r: &ClickRecord, cloud: &FusedCloud, classes: usize, log: &Path, n: usize) -> Result<u32, DatasetError> {
    let which = if n == 0 { "the click".to_string() } else { format!("record {n}") };
    let bad = |what: String| {
        DatasetError::mismatch(
            log,
            format!("{which} (sequence {}, sub-sequence {}): {what}", r.sequence, r.subsequence),
        )
    };
    if r.class == 0 || r.class as usize > classes {
        return Err(bad(format!("class {} is not a class of this label space (1..={classes})", r.class)));
    }
    let Some(f) = cloud.scan_ids.iter().position(|&s| s == r.scan) else {
        return Err(bad(format!("scan {} is not in this sub-sequence (scans {:?})", r.scan, cloud.scan_ids)));
    };
    let (start, end) = (cloud.scan_offsets[f], cloud.scan_offsets[f + 1]);
    if r.point as usize >= end - start {
        return Err(bad(format!("point {} is past the end of scan {} ({} points)", r.point, r.scan, end - start)));
    }
    // Fused points of a scan keep the scan's order (`fuse` keeps every point), so the offset is the index.
    let p = (start + r.point as usize) as u32;
    debug_assert_eq!(cloud.index[p as usize], r.point);
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(point: u32, class: u8, t: u64) -> ClickRecord {
        ClickRecord {
            sequence: "00".into(),
            subsequence: 0,
            scan: 3,
            point,
            class,
            time_ms: t,
            component: Some(7),
            undo: false,
        }
    }

    #[test]
    fn a_log_appends_resumes_and_drops_only_a_torn_last_line() {
        let d = tempfile::tempdir().unwrap();
        let mut o = ClickLog::open(d.path()).unwrap();
        assert!(o.records.is_empty() && o.warning.is_none());
        o.log.append(&rec(10, 2, 1500)).unwrap();
        o.log.append(&ClickRecord { undo: true, ..rec(10, 2, 2100) }).unwrap();
        drop(o);
        let path = d.path().join(LOG_FILE);
        // A kill half-way through a write leaves a partial line.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(br#"{"sequence":"00","subseq"#).unwrap();
        drop(f);
        let mut o = ClickLog::open(d.path()).unwrap();
        assert_eq!(o.records, vec![rec(10, 2, 1500), ClickRecord { undo: true, ..rec(10, 2, 2100) }]);
        let w = o.warning.unwrap();
        assert!(w.contains("line 3") && w.contains(LOG_FILE), "{w}");
        o.log.append(&rec(11, 4, 3000)).unwrap();
        let (again, warning, _) = read_log(&path).unwrap();
        assert!(warning.is_none(), "the torn line was cut off before appending");
        assert_eq!(again.len(), 3);
        assert_eq!(again[2], rec(11, 4, 3000));
        // Damage before the last line is an error with its line, not a silent skip.
        let text = fs::read_to_string(&path).unwrap();
        fs::write(&path, format!("{}garbage\n{text}", "")).unwrap();
        let e = read_log(&path).unwrap_err();
        assert!(matches!(e, DatasetError::Parse { line: 1, .. }), "{e:?}");
    }

    #[test]
    fn undo_and_replace_replay_in_order() {
        let cloud = FusedCloud {
            scan_ids: vec![2, 3],
            scan_offsets: vec![0, 5, 9],
            index: vec![0, 1, 2, 3, 4, 0, 1, 2, 3],
            ..Default::default()
        };
        let log = Path::new("LABELS/clicks.jsonl");
        let records =
            vec![rec(1, 5, 0), rec(2, 6, 1), ClickRecord { undo: true, ..rec(1, 5, 2) }, rec(2, 7, 3), rec(0, 1, 4)];
        let c = clicks_for(&records, "00", 0, &cloud, 19, log).unwrap();
        // Scan 3 starts at fused point 5: point 0 -> 5, point 2 -> 7 (class replaced by 7); point 1 undone.
        assert_eq!(c, Clicks { point: vec![5, 7], class: vec![1, 7] });
        // Another sub-sequence's records are not this one's.
        assert!(clicks_for(&records, "00", 1, &cloud, 19, log).unwrap().is_empty());
        let d = tempfile::tempdir().unwrap();
        let mut open = ClickLog::open(d.path()).unwrap().log;
        for (bad, says) in [
            (rec(4, 2, 0), "past the end"),
            (rec(1, 0, 0), "not a class"),
            (rec(1, 20, 0), "not a class"),
            (ClickRecord { scan: 9, ..rec(1, 2, 0) }, "not in this sub-sequence"),
        ] {
            let e = clicks_for(std::slice::from_ref(&bad), "00", 0, &cloud, 19, log).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("LABELS/clicks.jsonl") && e.contains("record 1"), "{e}");
            // The tool checks a click before it writes it: refused, the log untouched.
            let e = open.append_checked(&bad, &cloud, 19).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("the click"), "{e}");
            assert_eq!(fs::metadata(open.path()).unwrap().len(), 0);
        }
        open.append_checked(&rec(0, 3, 9), &cloud, 19).unwrap();
        assert_eq!(read_log(open.path()).unwrap().0, vec![rec(0, 3, 9)]);
    }

    #[test]
    fn a_labels_folder_keeps_the_campaign_its_components_were_cut_by() {
        use crate::campaign::CampaignConfig;
        let d = tempfile::tempdir().unwrap();
        assert_eq!(read_campaign(d.path()).unwrap(), None);
        let cfg = CampaignConfig { fused_scans: 3, seed: 4, ..Default::default() };
        write_campaign(d.path(), &cfg).unwrap();
        assert_eq!(read_campaign(d.path()).unwrap(), Some(cfg.clone()));
        // The noise and the rule do not shape the components: the same folder accepts them.
        write_campaign(d.path(), &CampaignConfig { noise: 0.1, ..cfg.clone() }).unwrap();
        assert_eq!(read_campaign(d.path()).unwrap(), Some(cfg.clone()), "the first campaign stays");
        for (other, says) in [
            (CampaignConfig { seed: 5, ..cfg.clone() }, "campaign seed 4, not 5"),
            (CampaignConfig { fused_scans: 5, ..cfg.clone() }, "3 scans per sub-sequence, not 5"),
            (
                CampaignConfig {
                    preseg: crate::presegment::PresegConfig {
                        min_points: cfg.preseg.min_points + 1,
                        ..cfg.preseg.clone()
                    },
                    ..cfg.clone()
                },
                "pre-segmentation",
            ),
        ] {
            let e = write_campaign(d.path(), &other).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains(CAMPAIGN_FILE), "{e}");
        }
        fs::write(d.path().join(CAMPAIGN_FILE), "{\"fused\": 3}").unwrap();
        let e = read_campaign(d.path()).unwrap_err().to_string();
        assert!(e.contains(CAMPAIGN_FILE) && e.contains("not a campaign"), "{e}");
    }

    #[test]
    fn the_cost_divides_the_time_among_clicks_and_components_and_a_prefix_is_cut_by_time() {
        assert_eq!(annotation_cost(&[]), None);
        let at = |point: u32, t: u64, component: Option<u32>, undo: bool| ClickRecord {
            component,
            undo,
            ..rec(point, 2, t)
        };
        // Component 7: 4 s, then 2 s; component 8: 3 s, an undo in it after 5 s; a click without a component.
        let records = vec![
            at(1, 4000, Some(7), false),
            at(2, 6000, Some(7), false),
            at(3, 9000, Some(8), false),
            at(3, 14000, Some(8), true),
            at(4, 15000, None, false),
        ];
        let c = annotation_cost(&records).unwrap();
        assert_eq!(c.seconds, 15.0);
        assert_eq!((c.records, c.effective_clicks, c.components), (5, 3, 2));
        // Gaps 4, 2, 3, 5, 1 s: median 3; components 7 (6 s) and 8 (8 s): median 7.
        assert_eq!(c.median_seconds_per_click, 3.0);
        assert_eq!(c.median_seconds_per_component, 7.0);
        assert_eq!(within(&records, 3).len(), 0);
        assert_eq!(within(&records, 9).len(), 3, "a click at exactly the limit counts");
        assert_eq!(within(&records, 13).len(), 3);
        assert_eq!(within(&records, 60).len(), 5);
    }
}
