//! Declarative experiment files (`experiments/*.toml`, `ablations/*.toml`): which data a paper table is
//! measured on, the paper's own numbers for it, and the claims to check. Unknown keys and unknown variants are
//! errors at parse time, with the file, line and column.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::sim::Flavour;

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// toml's message carries the line, the column and the offending text.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// Where a dataset comes from: the embedded synthetic benchmark, or a SemanticKITTI-layout folder on disk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DataSource {
    Synthetic {
        flavour: Flavour,
        /// The benchmark edition (`sim::EDITIONS`); absent means the current one. A target whose committed
        /// runs were made on an earlier edition names it until it is re-run.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        edition: Option<u32>,
    },
    Disk {
        root: PathBuf,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetRef {
    /// Name used in tables, e.g. "SemanticKITTI-like".
    pub name: String,
    /// Which real dataset this one stands for ("semantickitti" or "nuscenes"): the paper column to compare to.
    pub paper: String,
    /// `{ source = "synthetic", flavour = "kitti" }` or `{ source = "disk", root = "/data/kitti" }`.
    pub data: DataSource,
    /// How this dataset is pre-segmented and annotated, for targets that annotate; omitted keys take the
    /// paper's SemanticKITTI values.
    #[serde(default)]
    pub campaign: Option<crate::campaign::CampaignConfig>,
}

/// A claim of the paper, checked against our numbers by a typed rule: `check` for a statistic of the data or
/// the labels, `compare` for trained rows (decided over seeds, [`crate::verdict`]). Its threshold is the
/// paper's own statement, written in the file before the runs that decide it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimSpec {
    pub text: String,
    /// The paper's statement and numbers the claim comes from, as the report quotes them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub check: Option<Check>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compare: Option<crate::verdict::RowCheck>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Check {
    /// points(numerator) / points(denominator) lies in [min, max] on every dataset.
    RatioRange { numerator: String, denominator: String, min: f64, max: f64 },
    /// Every class of the label space has at least `min_points` points on every dataset.
    AllClassesPresent { min_points: u64 },
    /// The class has at least `min_instances` instances on every dataset and no instance holds more than
    /// `max_share` of the class's points.
    ManySmallInstances { class: String, min_instances: usize, max_share: f64 },
    /// A named statistic of the target's table lies in [min, max] on every dataset.
    StatRange { stat: String, min: f64, max: f64 },
}

/// One experiment file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// The reproduce target this file serves ("table1", ...).
    pub target: String,
    pub title: String,
    /// Where in the paper the table is.
    pub paper_ref: String,
    pub datasets: Vec<DatasetRef>,
    /// The paper's numbers, as in paper/tables.toml (free-form per target).
    #[serde(default)]
    pub paper: BTreeMap<String, toml::Value>,
    #[serde(default)]
    pub claims: Vec<ClaimSpec>,
    /// Training settings, for targets that train: the base every row overrides.
    #[serde(default)]
    pub learning: Option<crate::learning::Learning>,
    /// The arms of a training target (Fig. 2's three, Table 4's ablation rows): each names its labels and
    /// overrides keys of `[learning]`.
    #[serde(default)]
    pub rows: Vec<RowSpec>,
    /// Seeds every row is trained with, for targets that aggregate over seeds (`train.seed` plus 0, 1, ...);
    /// absent: one.
    #[serde(default)]
    pub seeds: Option<std::num::NonZeroU32>,
    /// A goal of a study beyond the paper (the learning curves'), decided over the seeds like a claim.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<crate::verdict::Goal>,
}

/// Where a row's training labels come from.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabelSource {
    /// Every point's ground truth (the 100% arm).
    Dense,
    /// Random points under the learning budget.
    RandomPoints,
    /// Every point of randomly drawn scans under the learning budget.
    RandomScans,
    /// Pre-segmentation and the LESS rule: sparse clicks and the weak and propagated labels derived from them.
    Less,
    /// Square cells of the fused cloud as components, labelled with the LESS rule at LESS's budget.
    UniformGrid,
    /// Geometric superpoints as components, labelled with the LESS rule at LESS's budget.
    Geometric,
    /// Active labeling (ContrastiveSceneContext): points chosen from contrastively pre-trained features at the
    /// budget ([`crate::active`]); needs an `active` section in the row's `[learning]`.
    Active,
    /// A person's clicks: the click log in this folder (`dataset::clicks`), turned into sparse, weak and
    /// propagated labels exactly as the LESS campaign turns the simulated annotator's
    /// ([`crate::campaign::run_human`]). In an experiment file `labels = { clicks = "FOLDER" }`, a relative
    /// folder taken from the file's own.
    Clicks(std::path::PathBuf),
    /// The part of a person's click log made within `seconds` of annotation time (`dataset::clicks::within`):
    /// what the labels would have been had the person stopped then, for mIoU against annotator minutes. In an
    /// experiment file `labels = { clicks-within = { clicks = "FOLDER", seconds = 600 } }`.
    ClicksWithin { clicks: std::path::PathBuf, seconds: u64 },
}

impl LabelSource {
    /// The annotation policy behind the labels: none for dense labels, and none for active labeling, whose
    /// clicks come from a pre-trained model ([`crate::campaign::run_selected`]).
    pub fn policy(&self) -> Option<crate::campaign::Policy> {
        use crate::campaign::Policy;
        match self {
            LabelSource::Dense | LabelSource::Active | LabelSource::Clicks(_) | LabelSource::ClicksWithin { .. } => {
                None
            }
            LabelSource::RandomPoints => Some(Policy::RandomPoints),
            LabelSource::RandomScans => Some(Policy::RandomScans),
            LabelSource::Less => Some(Policy::Less),
            LabelSource::UniformGrid => Some(Policy::UniformGrid {
                min_cell_m: crate::campaign::default_min_cell(),
                max_cell_m: crate::campaign::default_max_cell(),
            }),
            LabelSource::Geometric => Some(Policy::Geometric { config: Default::default() }),
        }
    }
}

/// One row (arm) of a training target: a name, its labels, and overrides of the base `[learning]` as dotted
/// keys, e.g. `set = { "train.terms.weak" = false }`. The overridden learning section is checked like the
/// base, so a typo in a key fails when the file is read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RowSpec {
    pub name: String,
    pub labels: LabelSource,
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
    /// The paper's number for this row (mIoU %), when it states one.
    #[serde(default)]
    pub paper_miou: Option<f64>,
    /// Fine-tune an earlier row (the student) against another earlier row (a multi-scan teacher) with the
    /// distillation term (paper Sec. 3.6); this row's `[learning]` gives the fine-tune's steps and rates.
    #[serde(default)]
    pub distill: Option<DistillSpec>,
    /// Trained because another row needs it (a teacher), but not itself a row of the target's table.
    #[serde(default)]
    pub auxiliary: bool,
    /// Share of the sparse clicks changed to another class before weak and propagated labels are derived
    /// (supplement S.6; overrides the dataset campaign's `noise`).
    #[serde(default)]
    pub noise: Option<f64>,
    /// Overrides of the dataset's `campaign` by dotted keys, e.g. `campaign = { fused_scans = 100 }` for the
    /// 0.01% setting, or `{ "rule.points_per_class" = 4 }`; checked at parse time like `set`.
    #[serde(default)]
    pub campaign: BTreeMap<String, toml::Value>,
    /// Model in the loop ([`crate::inloop`]): the trained model of an earlier row picks which LESS components
    /// are labeled under this row's budget (`labels = "less"`, `budget = { less-share = f }`).
    #[serde(default)]
    pub inloop: Option<InLoopSpec>,
}

/// Which model chooses a model-in-the-loop row's components, and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InLoopSpec {
    /// Name of a row above whose trained model scores the components.
    pub model: String,
    /// Keep the components that row labeled (they were paid in its round) and spend the rest of the budget on
    /// new ones; the model row must then label LESS components under a `less-share` budget of its own.
    #[serde(default = "yes")]
    pub keep: bool,
    #[serde(default)]
    pub score: crate::inloop::ScoreConfig,
}

fn yes() -> bool {
    true
}

/// Which rows a distillation row starts from and learns from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistillSpec {
    /// Name of the row whose trained weights the fine-tune starts from.
    pub student: String,
    /// Name of the row trained on multi-scan clouds (its `[learning]` has a `teacher` section).
    pub teacher: String,
    /// Softening temperature (supp. S.1: T = 4).
    #[serde(default = "default_temperature")]
    pub temperature: f64,
}

fn default_temperature() -> f64 {
    4.0
}

/// Add the line and column to a row's error (messages start with the row's name in backticks): the position
/// of the word the error names, at or after the row's `name = "..."` line.
fn locate(e: ExperimentError, text: &str) -> ExperimentError {
    let ExperimentError::Invalid { path, message } = e else { return e };
    let ticked: Vec<&str> = message.split('`').skip(1).step_by(2).collect();
    let Some(row) = ticked.first() else { return ExperimentError::Invalid { path, message } };
    let name_at = text.find(&format!("name = \"{row}\"")).unwrap_or(0);
    // The offending word: the first backticked word after the row's name (toml names the bad key or variant
    // first, then the allowed ones), searched from the row on; the row's own line when it is not found.
    let at = ticked[1..].iter().find_map(|w| text[name_at..].find(*w).map(|k| name_at + k)).unwrap_or(name_at);
    let line = text[..at].matches('\n').count() + 1;
    let column = at - text[..at].rfind('\n').map_or(0, |k| k + 1) + 1;
    ExperimentError::Invalid { path, message: format!("line {line}, column {column}: {message}") }
}

/// Which part of the file a setting comes from: a row's `[learning]` (its `set` or the base), its campaign
/// (its `campaign` overrides or the dataset's), or the row itself (`distill`, `inloop`, `noise`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Section {
    Learning,
    /// `[learning]` on one dataset profile only, after its `[learning.profile.*]` overrides.
    LearningOn(crate::sim::RunProfile),
    Campaign,
    Row,
}

/// A setting out of its range, and where: the row (none for a dataset's campaign) and the section.
#[derive(Clone, Debug, PartialEq)]
pub struct Violation {
    pub row: Option<String>,
    pub section: Section,
    pub v: crate::settings::OutOfRange,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let section = match self.section {
            Section::Learning => "[learning]".to_string(),
            Section::LearningOn(p) => format!("[learning] on the {} profile", p.name()),
            Section::Campaign => "campaign".into(),
            Section::Row => "the row".into(),
        };
        match &self.row {
            Some(r) => write!(f, "row `{r}`: {section}: {}", self.v),
            None => write!(f, "dataset campaign: {}", self.v),
        }
    }
}

/// `line L, column C: ` of the text that sets a violating key: the row's own override when it has one (the
/// dotted key in its `set`/`campaign`, or the key's last word after the row's name), else the key's last word
/// in the section it comes from (`[learning]`, or the datasets' campaign); empty when the value is no
/// word of the file (a default can still be out of range after another key changed, e.g. bins vs depth).
fn locate_key(text: &str, v: &Violation) -> String {
    let key = &v.v.key;
    let word = key.rsplit('.').next().unwrap_or(key).split('[').next().unwrap_or(key);
    let find_word = |from: usize, to: usize| -> Option<usize> {
        let hay = &text[from..to];
        hay.match_indices(word).find_map(|(i, _)| {
            let before = hay[..i].chars().next_back();
            let after = hay[i + word.len()..].trim_start();
            let boundary = before.is_none_or(|c| !(c.is_alphanumeric() || c == '_' || c == '-'));
            (boundary && (after.starts_with('=') || after.starts_with('"') && after[1..].trim_start().starts_with('=')))
                .then_some(from + i)
        })
    };
    let row_at = v.row.as_ref().and_then(|r| text.find(&format!("name = \"{r}\"")));
    let row_end = row_at.map(|a| text[a..].find("[[rows]]").map_or(text.len(), |k| a + k));
    let quoted = row_at.zip(row_end).and_then(|(a, e)| text[a..e].find(&format!("\"{key}\"")).map(|k| a + k + 1));
    let in_row = row_at.zip(row_end).and_then(|(a, e)| {
        if v.section == Section::Row || quoted.is_none() {
            find_word(a, e)
        } else {
            None
        }
    });
    let section_start = match v.section {
        Section::Learning => text.find("[learning]"),
        Section::LearningOn(_) => text.find("[learning.profile.").or_else(|| text.find("[learning]")),
        Section::Campaign => text.find("[[datasets]]"),
        Section::Row => None,
    };
    let section_end = section_start.map(|s| text[s..].find("[[rows]]").map_or(text.len(), |k| s + k));
    let at = quoted.or(in_row).or_else(|| section_start.zip(section_end).and_then(|(s, e)| find_word(s, e))).or(row_at);
    match at {
        Some(at) => {
            let line = text[..at].matches('\n').count() + 1;
            let column = at - text[..at].rfind('\n').map_or(0, |k| k + 1) + 1;
            format!("line {line}, column {column}: ")
        }
        None => String::new(),
    }
}

/// Set a dotted key (`a.b.c`) in a TOML table, creating the tables on the way.
fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("`{key}` is not a dotted key"));
    }
    let mut t = table;
    for (i, p) in parts[..parts.len() - 1].iter().enumerate() {
        let entry = t.entry(p.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
        t = entry.as_table_mut().ok_or_else(|| format!("`{}` is a value, not a table", parts[..=i].join(".")))?;
    }
    t.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// The top-level key naming the files of shared settings (Pointcept's `_base_`): a path, or a list of paths,
/// relative to the file that names them. The bases are laid over one another in order and the file over them,
/// key by key (a later base wins over an earlier one, the file over every base).
pub const BASE_KEY: &str = "base";

/// `over` laid onto `base`: tables merge key by key, any other value of `over` replaces `base`'s (an array
/// of tables such as `[[datasets]]` is replaced whole).
fn lay_over(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => lay_over(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The experiment table of `text`, laid over its base files when it names any.
fn with_base(path: &Path, text: &str) -> Result<Option<toml::Table>, ExperimentError> {
    let parse = |p: &Path, t: &str| {
        t.parse::<toml::Table>().map_err(|e| ExperimentError::Parse { path: p.to_path_buf(), message: e.to_string() })
    };
    let mut table = parse(path, text)?;
    let Some(base) = table.remove(BASE_KEY) else { return Ok(None) };
    let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
    let not_a_path =
        || invalid(format!("`{BASE_KEY}` must be the path of a settings file or a list of them, not {base}"));
    let rels: Vec<&str> = match &base {
        toml::Value::String(s) => vec![s.as_str()],
        toml::Value::Array(a) if !a.is_empty() => {
            a.iter().map(|v| v.as_str().ok_or_else(not_a_path)).collect::<Result<_, _>>()?
        }
        _ => return Err(not_a_path()),
    };
    let mut merged = toml::Table::new();
    for rel in rels {
        let bpath = path.parent().unwrap_or(Path::new("")).join(rel);
        let btext = std::fs::read_to_string(&bpath).map_err(|e| {
            invalid(format!(
                "{BASE_KEY} = \"{rel}\": cannot read {}: {e} (the path is relative to this file)",
                bpath.display()
            ))
        })?;
        let b = parse(&bpath, &btext)?;
        if b.contains_key(BASE_KEY) {
            return Err(ExperimentError::Invalid {
                path: bpath,
                message: format!("a base file cannot name a `{BASE_KEY}` of its own"),
            });
        }
        lay_over(&mut merged, b);
    }
    lay_over(&mut merged, table);
    Ok(Some(merged))
}

impl Experiment {
    /// An experiment file's settings, laid over the file its `base` key names, if any.
    pub fn parse(path: &Path, text: &str) -> Result<Experiment, ExperimentError> {
        let mut exp: Experiment = match with_base(path, text)? {
            // Straight from the text, so toml's messages keep their lines and columns.
            None => toml::from_str(text)
                .map_err(|e| ExperimentError::Parse { path: path.to_path_buf(), message: e.to_string() })?,
            Some(merged) => {
                toml::Value::Table(merged).try_into().map_err(|e: toml::de::Error| ExperimentError::Parse {
                    path: path.to_path_buf(),
                    message: format!("{} (with the settings of its {BASE_KEY})", e.message()),
                })?
            }
        };
        // A click log's folder is named from the file's own folder, wherever the runner is started.
        let folder = path.parent().unwrap_or(Path::new(""));
        for row in &mut exp.rows {
            if let LabelSource::Clicks(dir) | LabelSource::ClicksWithin { clicks: dir, .. } = &mut row.labels {
                if dir.is_relative() {
                    *dir = folder.join(&*dir);
                }
            }
        }
        exp.check_names(path, text)?;
        exp.check(path).map_err(|e| locate(e, text))?;
        exp.check_claims(path, text)?;
        if let Some(v) = exp.range_violations(path)?.into_iter().next() {
            let at = locate_key(text, &v);
            return Err(ExperimentError::Invalid { path: path.to_path_buf(), message: format!("{at}{v}") });
        }
        Ok(exp)
    }

    /// Row names are what reports, distillation rows and sweep records refer to: two rows of one name would
    /// be merged as if they were seeds of one row.
    fn check_names(&self, path: &Path, text: &str) -> Result<(), ExperimentError> {
        for (k, row) in self.rows.iter().enumerate() {
            if self.rows[..k].iter().any(|r| r.name == row.name) {
                let rows_at = text.find("[[rows]]").unwrap_or(0);
                let lines: Vec<usize> = text[rows_at..]
                    .match_indices(&format!("name = \"{}\"", row.name))
                    .map(|(at, _)| text[..rows_at + at].matches('\n').count() + 1)
                    .collect();
                let lines = match lines.as_slice() {
                    [a, b, ..] => format!("lines {a} and {b}"),
                    _ => "two [[rows]]".into(),
                };
                return Err(ExperimentError::Invalid {
                    path: path.to_path_buf(),
                    message: format!(
                        "{lines}: two rows are named `{}`; row names must be unique within a file",
                        row.name
                    ),
                });
            }
        }
        Ok(())
    }

    /// Every numeric setting outside its stated range ([`crate::settings`]), after each row's overrides: the
    /// datasets' campaigns, then per row its learning section, campaign, distillation and in-loop scoring.
    pub fn range_violations(&self, path: &Path) -> Result<Vec<Violation>, ExperimentError> {
        use crate::settings::Checked;
        let mut out = Vec::new();
        for d in &self.datasets {
            if let Some(c) = &d.campaign {
                out.extend(c.violations().into_iter().map(|v| Violation { row: None, section: Section::Campaign, v }));
            }
        }
        let base_campaign = self.datasets.first().and_then(|d| d.campaign.clone()).unwrap_or_default();
        for row in &self.rows {
            let at = |section: Section| move |v| Violation { row: Some(row.name.clone()), section, v };
            // Each profile's settings: a profile's overrides may move a value out of its range there only.
            let everywhere = self.row_learning(path, row, crate::sim::RunProfile::Default)?.violations();
            for profile in crate::sim::RunProfile::ALL.into_iter().filter(|&p| p != crate::sim::RunProfile::Default) {
                let own =
                    self.row_learning(path, row, profile)?.violations().into_iter().filter(|v| !everywhere.contains(v));
                out.extend(own.map(at(Section::LearningOn(profile))));
            }
            out.extend(everywhere.into_iter().map(at(Section::Learning)));
            out.extend(
                self.row_campaign(path, row, &base_campaign)?.violations().into_iter().map(at(Section::Campaign)),
            );
            let mut r = crate::settings::Ranges::new();
            if let Some(d) = &row.distill {
                r.within("distill", |r| r.positive("temperature", d.temperature, "a softening temperature"));
            }
            if let Some(m) = &row.inloop {
                r.within("inloop", |r| r.within("score", |r| m.score.check_ranges(r)));
            }
            if let Some(n) = row.noise {
                r.share("noise", n, false, true, "the share of clicks flipped");
            }
            out.extend(r.violations.into_iter().map(at(Section::Row)));
        }
        Ok(out)
    }

    /// This experiment with `overrides` (dotted keys of `[learning]`, as in a row's `set`) applied to every
    /// row on top of the row's own overrides (a sweep point: the point wins), checked like a parsed file.
    pub fn with_overrides(
        &self,
        path: &Path,
        overrides: &[(String, toml::Value)],
    ) -> Result<Experiment, ExperimentError> {
        let mut exp = self.clone();
        for row in &mut exp.rows {
            for (k, v) in overrides {
                row.set.insert(k.clone(), v.clone());
            }
        }
        exp.check(path)?;
        if let Some(v) = exp.range_violations(path)?.into_iter().next() {
            return Err(ExperimentError::Invalid { path: path.to_path_buf(), message: v.to_string() });
        }
        Ok(exp)
    }

    /// The experiment of seed offset `seed`: every row's training seed moved by it from the row's own (on
    /// `profile`), and with `vary_labels` its campaign seed too (the annotator's draws, the random policies'
    /// and the pre-segmentation's RANSAC), so that each seed labels the data anew. Offset 0 is the file as
    /// written, so its runs keep their keys.
    pub fn with_seed(
        &self,
        path: &Path,
        profile: crate::sim::RunProfile,
        seed: u64,
        vary_labels: bool,
    ) -> Result<Experiment, ExperimentError> {
        if seed == 0 {
            return Ok(self.clone());
        }
        let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
        let int = |base: u64| i64::try_from(base.checked_add(seed)?).ok().map(toml::Value::Integer);
        let base_campaign = self.datasets.first().and_then(|d| d.campaign.clone()).unwrap_or_default();
        let mut e = self.clone();
        for (row, orig) in e.rows.iter_mut().zip(&self.rows) {
            let base = self.row_learning(path, orig, profile)?.train.seed;
            let moved = int(base)
                .ok_or_else(|| invalid(format!("row `{}`: train.seed {base} + {seed} is out of range", orig.name)))?;
            row.set.insert("train.seed".into(), moved);
            // A person's clicks stay what they are: they were made on the components of one campaign seed, so
            // only the training moves for their rows.
            let fixed_clicks = matches!(orig.labels, LabelSource::Clicks(_) | LabelSource::ClicksWithin { .. });
            if vary_labels && !fixed_clicks {
                let c = self.row_campaign(path, orig, &base_campaign)?.seed;
                let moved = int(c).ok_or_else(|| {
                    invalid(format!("row `{}`: campaign seed {c} + {seed} is out of range", orig.name))
                })?;
                row.campaign.insert("seed".into(), moved);
            }
        }
        e.check(path)?;
        Ok(e)
    }

    /// Every row's resolved learning section, and the rows a distillation row names, are checked when the
    /// file is read, not when the row comes to run.
    fn check(&self, path: &Path) -> Result<(), ExperimentError> {
        let exp = self;
        for d in &exp.datasets {
            if let DataSource::Synthetic { edition: Some(e), .. } = d.data {
                if !crate::sim::EDITIONS.contains(&e) {
                    return Err(ExperimentError::Invalid {
                        path: path.to_path_buf(),
                        message: format!(
                            "dataset `{}`: benchmark edition {e} is unknown (this build generates editions {:?})",
                            d.name,
                            crate::sim::EDITIONS
                        ),
                    });
                }
            }
        }
        let base_campaign = exp.datasets.first().and_then(|d| d.campaign.clone()).unwrap_or_default();
        for (k, row) in exp.rows.iter().enumerate() {
            // A profile overrides `train` only, so what is checked here is the same on every profile; each
            // profile's resolved section must still parse.
            for profile in crate::sim::RunProfile::ALL {
                exp.row_learning(path, row, profile)?;
            }
            let learning = exp.row_learning(path, row, crate::sim::RunProfile::Default)?;
            exp.row_campaign(path, row, &base_campaign)?;
            if (row.labels == LabelSource::Active) != learning.active.is_some() {
                return Err(ExperimentError::Invalid {
                    path: path.to_path_buf(),
                    message: if learning.active.is_some() {
                        format!("row `{}`: an `active` section is only for labels = \"active\"", row.name)
                    } else {
                        format!("row `{}`: labels = \"active\" needs an `active` section, e.g. set = {{ active = {{ steps = {{ quick = 5, default = 300, full = 100000 }} }} }}", row.name)
                    },
                });
            }
            if let crate::learning::LabelBudget::LessShare(f) = learning.budget {
                if !(f > 0.0 && f.is_finite()) || (row.labels == LabelSource::Less && f > 1.0) {
                    return Err(ExperimentError::Invalid {
                        path: path.to_path_buf(),
                        message: format!("row `{}`: budget less-share = {f}: a share of LESS's clicks must be above 0 (and at most 1 for LESS's own components)", row.name),
                    });
                }
            }
            let share_of_less = row.labels == LabelSource::Less
                && matches!(learning.budget.normalized(), crate::learning::LabelBudget::LessShare(_));
            if share_of_less && (learning.teacher.is_some() || row.distill.is_some()) {
                return Err(ExperimentError::Invalid {
                    path: path.to_path_buf(),
                    message: format!("row `{}`: a share of LESS's components (budget less-share < 1) is for single-scan rows without distill", row.name),
                });
            }
            if let Some(m) = &row.inloop {
                let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
                if row.labels != LabelSource::Less
                    || !matches!(learning.budget, crate::learning::LabelBudget::LessShare(_))
                    || row.distill.is_some()
                {
                    return Err(invalid(format!(
                        "row `{}`: a model-in-the-loop row labels LESS components under a share of LESS's clicks: labels = \"less\", budget = {{ less-share = ... }}, no distill",
                        row.name
                    )));
                }
                let j = exp.rows.iter().position(|r| r.name == m.model).filter(|&j| j < k).ok_or_else(|| {
                    invalid(format!("row `{}`: inloop.model `{}` is not a row above it", row.name, m.model))
                })?;
                let model = &exp.rows[j];
                let ml = exp.row_learning(path, model, crate::sim::RunProfile::Default)?;
                if ml.teacher.is_some() {
                    return Err(invalid(format!(
                        "row `{}`: inloop.model `{}` is a multi-scan row; it predicts single scans",
                        row.name, m.model
                    )));
                }
                if m.keep {
                    let subset = model.labels == LabelSource::Less
                        && matches!(ml.budget, crate::learning::LabelBudget::LessShare(f) if f < 1.0);
                    if !subset || model.campaign != row.campaign || model.noise != row.noise {
                        return Err(invalid(format!(
                            "row `{}`: inloop.keep needs `{}` to label a share of the same LESS components (labels = \"less\", budget = {{ less-share = f }} with f < 1, the same campaign and noise)",
                            row.name, m.model
                        )));
                    }
                }
            }
            if let Some(d) = &row.distill {
                let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
                for (role, name) in [("student", &d.student), ("teacher", &d.teacher)] {
                    let j = exp.rows.iter().position(|r| &r.name == name).filter(|&j| j < k).ok_or_else(|| {
                        invalid(format!("row `{}`: distill.{role} `{name}` is not a row above it", row.name))
                    })?;
                    if exp.rows[j].campaign != row.campaign || exp.rows[j].noise != row.noise {
                        return Err(invalid(format!(
                            "row `{}`: distill.{role} `{name}` annotates with other campaign overrides or noise; the three rows must share their labels",
                            row.name
                        )));
                    }
                    let is_teacher =
                        exp.row_learning(path, &exp.rows[j], crate::sim::RunProfile::Default)?.teacher.is_some();
                    if is_teacher != (role == "teacher") {
                        return Err(invalid(format!(
                            "row `{}`: distill.{role} `{name}` {} a multi-scan row",
                            row.name,
                            if is_teacher { "is" } else { "is not" }
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Each claim has one rule; a `compare` names rows of this file and a class of every dataset's label
    /// space. Errors give the line and column of the claim (or of the unknown name) in `text`.
    fn check_claims(&self, path: &Path, text: &str) -> Result<(), ExperimentError> {
        let at = |needle: &str, from: usize| -> String {
            let k = text[from..].find(needle).map_or(from, |k| from + k);
            let line = text[..k].matches('\n').count() + 1;
            let column = k - text[..k].rfind('\n').map_or(0, |j| j + 1) + 1;
            format!("line {line}, column {column}: ")
        };
        let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
        let names: Vec<&str> = self.rows.iter().map(|r| r.name.as_str()).collect();
        for c in &self.claims {
            // The claim's own text, quoted as toml writes it, locates it in the file.
            let from = text.find(&format!("{:?}", c.text)).unwrap_or(0);
            let compare = match (&c.check, &c.compare) {
                (Some(_), None) => continue,
                (Some(_), Some(_)) | (None, None) => {
                    return Err(invalid(format!(
                        "{}claim `{}`: give one rule, `check` (a statistic of the data or labels) or `compare` (trained rows)",
                        at("", from),
                        c.text
                    )))
                }
                (None, Some(r)) => r,
            };
            if let Some(m) = compare.malformed() {
                return Err(invalid(format!("{}claim `{}`: {m}", at("", from), c.text)));
            }
            for row in compare.rows() {
                if !names.contains(&row) {
                    let allowed = names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ");
                    return Err(invalid(format!(
                        "{}claim `{}`: `{row}` is not a row of this file (rows: {})",
                        at(&format!("{row:?}"), from),
                        c.text,
                        if allowed.is_empty() { "none".into() } else { allowed }
                    )));
                }
            }
            for class in compare.metrics().into_iter().flat_map(|m| m.classes()) {
                for d in &self.datasets {
                    let space = match &d.data {
                        DataSource::Synthetic { flavour, .. } => flavour.label_space(),
                        DataSource::Disk { .. } => match d.paper.as_str() {
                            "nuscenes" => crate::LabelSpace::Nuscenes,
                            _ => crate::LabelSpace::SemanticKitti,
                        },
                    };
                    if !space.class_names().contains(&class) {
                        return Err(invalid(format!(
                            "{}claim `{}`: `{class}` is not a class of dataset `{}` ({})",
                            at(&format!("{class:?}"), from),
                            c.text,
                            d.name,
                            space.class_names().join(", ")
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// The campaign a row annotates with: `base` (its dataset's) with the row's `campaign` overrides and its
    /// `noise`.
    pub fn row_campaign(
        &self,
        path: &Path,
        row: &RowSpec,
        base: &crate::campaign::CampaignConfig,
    ) -> Result<crate::campaign::CampaignConfig, ExperimentError> {
        let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
        let mut table = toml::Table::try_from(base).map_err(|e| invalid(format!("campaign: {e}")))?;
        for (key, value) in &row.campaign {
            set_dotted(&mut table, key, value.clone())
                .map_err(|e| invalid(format!("row `{}`: campaign: {e}", row.name)))?;
        }
        let mut c: crate::campaign::CampaignConfig =
            toml::Value::Table(table).try_into().map_err(|e: toml::de::Error| {
                invalid(format!("row `{}`: campaign after its overrides: {}", row.name, e.message()))
            })?;
        if let Some(noise) = row.noise {
            c.noise = noise;
        }
        Ok(c)
    }

    /// The base `[learning]` on a dataset profile, with that profile's `[learning.profile.*]` overrides and
    /// then the row's own applied.
    pub fn row_learning(
        &self,
        path: &Path,
        row: &RowSpec,
        profile: crate::sim::RunProfile,
    ) -> Result<crate::learning::Learning, ExperimentError> {
        self.resolve_learning(path, profile, &row.set, &format!("row `{}`", row.name))
    }

    /// The `[learning]` every row starts from on a dataset profile (the base with that profile's overrides,
    /// before any row's `set`): the recipe a report states; `None` for a file without a `[learning]` section.
    pub fn base_learning(
        &self,
        path: &Path,
        profile: crate::sim::RunProfile,
    ) -> Result<Option<crate::learning::Learning>, ExperimentError> {
        if self.learning.is_none() {
            return Ok(None);
        }
        self.resolve_learning(path, profile, &BTreeMap::new(), "[learning]").map(Some)
    }

    /// `[learning]` with `profile`'s overrides and then `set` applied; `who` names the overrides in errors.
    fn resolve_learning(
        &self,
        path: &Path,
        profile: crate::sim::RunProfile,
        set: &BTreeMap<String, toml::Value>,
        who: &str,
    ) -> Result<crate::learning::Learning, ExperimentError> {
        let invalid = |message: String| ExperimentError::Invalid { path: path.to_path_buf(), message };
        let mut base =
            self.learning.clone().ok_or_else(|| invalid(format!("{who} needs a [learning] section to override")))?;
        let on_profile = std::mem::take(&mut base.profile);
        let mut table = toml::Table::try_from(&base).map_err(|e| invalid(format!("[learning]: {e}")))?;
        let name = profile.name();
        for (key, value) in on_profile.get(profile) {
            if !(key.starts_with("train.") || key == "eval_every") {
                return Err(invalid(format!("[learning.profile.{name}]: `{key}`: a profile overrides keys of `train` (`train.lr`, ...) and `eval_every` only")));
            }
            set_dotted(&mut table, key, value.clone())
                .map_err(|e| invalid(format!("[learning.profile.{name}]: {e}")))?;
        }
        for (key, value) in set {
            set_dotted(&mut table, key, value.clone()).map_err(|e| invalid(format!("{who}: set: {e}")))?;
        }
        toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| invalid(format!("{who}: [learning] after its overrides: {}", e.message())))
    }

    pub fn load(path: &Path) -> Result<Experiment, ExperimentError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ExperimentError::Io { path: path.to_path_buf(), source })?;
        Experiment::parse(path, &text)
    }

    /// A list of numbers or strings from the `[paper]` table, with a clear error when absent or mistyped.
    pub fn paper_list<T: serde::de::DeserializeOwned>(&self, path: &Path, key: &str) -> Result<T, ExperimentError> {
        let v = self.paper.get(key).ok_or_else(|| ExperimentError::Invalid {
            path: path.to_path_buf(),
            message: format!("[paper] has no `{key}`"),
        })?;
        v.clone().try_into().map_err(|e: toml::de::Error| ExperimentError::Invalid {
            path: path.to_path_buf(),
            message: format!("[paper].{key}: {e}"),
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn committed(name: &str) -> (std::path::PathBuf, Experiment) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments").join(name);
        let exp = Experiment::load(&path).unwrap_or_else(|e| panic!("{e}"));
        (path, exp)
    }

    #[test]
    fn a_file_is_laid_over_its_base_key_by_key() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("_base_")).unwrap();
        std::fs::write(
            dir.path().join("_base_/recipe.toml"),
            "[learning.train]\nbatch = 3\nlr = 5e-4\nmax_points = 1234\n",
        )
        .unwrap();
        let file = dir.path().join("t.toml");
        let text = ROWS.replacen("target = \"table4\"", "base = \"_base_/recipe.toml\"\ntarget = \"table4\"", 1);
        assert_ne!(text, ROWS);
        // The file's own train keys win; the base fills in the rest; the rest of the file is untouched.
        let text = text.replacen("train = {", "train = { lr = 2e-3,", 1);
        std::fs::write(&file, &text).unwrap();
        let e = Experiment::load(&file).unwrap();
        let plain = Experiment::parse(Path::new("x.toml"), ROWS).unwrap();
        let (t, p) = (&e.learning.as_ref().unwrap().train, &plain.learning.as_ref().unwrap().train);
        assert_eq!(
            (t.batch, t.lr, t.max_points),
            (1, 2e-3, 1234),
            "batch and lr from the file, max_points from the base"
        );
        assert_eq!((t.seed, &t.terms, t.steps), (p.seed, &p.terms, p.steps));
        assert_eq!(e.rows, plain.rows);

        // A base that is missing, broken or names a base of its own is an error naming the file at fault.
        std::fs::write(&file, text.replace("_base_/recipe.toml", "_base_/nope.toml")).unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(err.contains("t.toml") && err.contains("nope.toml") && err.contains("relative to this file"), "{err}");
        std::fs::write(dir.path().join("_base_/recipe.toml"), "[learning.train\nbatch = 3\n").unwrap();
        std::fs::write(&file, &text).unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(err.contains("recipe.toml"), "{err}");
        std::fs::write(dir.path().join("_base_/recipe.toml"), "base = \"other.toml\"\n").unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(err.contains("recipe.toml") && err.contains("cannot name"), "{err}");
        // A mistyped key in the base is refused like one in the file.
        std::fs::write(dir.path().join("_base_/recipe.toml"), "[learning.train]\nbatchsize = 3\n").unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(err.contains("t.toml") && err.contains("batchsize"), "{err}");
    }

    #[test]
    fn several_bases_are_laid_in_order_and_may_hold_the_datasets() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("_base_")).unwrap();
        std::fs::write(dir.path().join("_base_/recipe.toml"), "[learning.train]\nbatch = 3\nlr = 5e-4\n").unwrap();
        let datasets = ROWS[ROWS.find("[[datasets]]").unwrap()..ROWS.find("[learning]").unwrap()]
            .replace("flavour = \"kitti\" }", "flavour = \"kitti\", edition = 5 }\ncampaign = { fused_scans = 7 }");
        std::fs::write(dir.path().join("_base_/data.toml"), format!("{datasets}[learning.train]\nlr = 1e-3\n"))
            .unwrap();
        // The file without its [[datasets]]: they come from the second base, whose lr wins over the first's.
        let own = ROWS.replacen(&ROWS[ROWS.find("[[datasets]]").unwrap()..ROWS.find("[learning]").unwrap()], "", 1);
        let text = own.replacen(
            "target = \"table4\"",
            "base = [\"_base_/recipe.toml\", \"_base_/data.toml\"]\ntarget = \"table4\"",
            1,
        );
        let file = dir.path().join("t.toml");
        std::fs::write(&file, &text).unwrap();
        let e = Experiment::load(&file).unwrap();
        assert_eq!(e.datasets.len(), 1);
        assert_eq!(e.datasets[0].data, DataSource::Synthetic { flavour: Flavour::Kitti, edition: Some(5) });
        assert_eq!(e.datasets[0].campaign.as_ref().unwrap().fused_scans, 7);
        let t = &e.learning.as_ref().unwrap().train;
        assert_eq!((t.batch, t.lr), (1, 1e-3), "the file's batch, the later base's lr");
        // A file's own [[datasets]] replace the base's whole.
        let mine = text.replacen("[learning]", "[[datasets]]\nname = \"mine\"\npaper = \"semantickitti\"\ndata = { source = \"synthetic\", flavour = \"kitti\" }\n[learning]", 1);
        std::fs::write(&file, &mine).unwrap();
        let e = Experiment::load(&file).unwrap();
        assert_eq!(e.datasets.iter().map(|d| d.name.as_str()).collect::<Vec<_>>(), ["mine"]);
        // An empty list, or a list with a number in it, is refused.
        for bad in ["base = []", "base = [\"_base_/recipe.toml\", 3]"] {
            std::fs::write(&file, text.replacen("base = [\"_base_/recipe.toml\", \"_base_/data.toml\"]", bad, 1))
                .unwrap();
            let err = Experiment::load(&file).unwrap_err().to_string();
            assert!(err.contains("t.toml") && err.contains("list of them"), "{bad}: {err}");
        }
    }

    #[test]
    fn a_profile_overrides_train_on_that_profile_only_and_a_rows_set_still_wins() {
        use crate::sim::RunProfile;
        use crate::train::Schedule;
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("_base_")).unwrap();
        let base = dir.path().join("_base_/recipe.toml");
        std::fs::write(
            &base,
            "[learning.train]\nlr = 1e-2\nschedule = { kind = \"cosine\", warmup = 0.05 }\n\
             [learning.profile.full]\n\"train.lr\" = 1e-3\n\"train.schedule\" = { kind = \"step\" }\n\"train.batch\" = 4\n",
        )
        .unwrap();
        let file = dir.path().join("t.toml");
        std::fs::write(
            &file,
            ROWS.replacen("target = \"table4\"", "base = \"_base_/recipe.toml\"\ntarget = \"table4\"", 1),
        )
        .unwrap();
        let e = Experiment::load(&file).unwrap();
        let sparse = &e.rows[0];
        for p in [RunProfile::Quick, RunProfile::Default] {
            let t = e.row_learning(&file, sparse, p).unwrap().train;
            assert_eq!(
                (t.lr, t.schedule, t.batch),
                (1e-2, Schedule::Cosine { warmup: 0.05 }, 1),
                "{p:?}: the file's batch, the base's recipe"
            );
        }
        // A profile may also thin the validation scans a row is scored on.
        let thin = std::fs::read_to_string(&base).unwrap() + "[learning.profile.default]\neval_every = 20\n";
        std::fs::write(&base, thin).unwrap();
        let e = Experiment::load(&file).unwrap();
        let every = |p| e.row_learning(&file, &e.rows[0], p).unwrap().eval_every.map(|k| k.get());
        assert_eq!(
            (every(RunProfile::Quick), every(RunProfile::Default), every(RunProfile::Full)),
            (None, Some(20), None)
        );
        let (sparse, weak) = (&e.rows[0], &e.rows[1]);
        let full = e.row_learning(&file, sparse, RunProfile::Full).unwrap();
        assert_eq!(
            (full.train.lr, full.train.schedule, full.train.batch),
            (1e-3, Schedule::Step, 4),
            "the profile's keys win over the file's"
        );
        assert!(full.profile.is_empty(), "a resolved row carries no profile overrides");
        // The `+ weak` row sets its own lr: it wins on every profile; the profile's other keys still apply.
        let t = e.row_learning(&file, weak, RunProfile::Full).unwrap().train;
        assert_eq!((t.lr, t.schedule, t.terms.weak), (0.01, Schedule::Step, true));
        // The recipe a report states: the base on each profile, before any row's own keys.
        let b = |p| e.base_learning(&file, p).unwrap().unwrap().train;
        assert_eq!(
            (
                b(RunProfile::Default).lr,
                b(RunProfile::Default).schedule,
                b(RunProfile::Full).lr,
                b(RunProfile::Full).batch
            ),
            (1e-2, Schedule::Cosine { warmup: 0.05 }, 1e-3, 4)
        );
        assert!(!b(RunProfile::Full).terms.weak, "the `+ weak` row's own key is not the base's");
        let stats = ROWS.split("[learning]").next().unwrap().replace("table4", "table1");
        assert_eq!(
            Experiment::parse(Path::new("x.toml"), &stats)
                .unwrap()
                .base_learning(Path::new("x.toml"), RunProfile::Full)
                .unwrap(),
            None
        );
        // Without overrides the resolved section serialises as before (run keys of files without profiles stand).
        let plain = Experiment::parse(Path::new("x.toml"), ROWS).unwrap();
        let l = plain.row_learning(Path::new("x.toml"), &plain.rows[0], RunProfile::Full).unwrap();
        assert!(!toml::to_string(&l).unwrap().contains("profile"));

        // A key outside `train`, and a value out of its range on one profile, are errors naming the section.
        std::fs::write(&base, "[learning.profile.full]\n\"steps.full\" = 3\n").unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(
            err.contains("t.toml") && err.contains("[learning.profile.full]") && err.contains("steps.full"),
            "{err}"
        );
        std::fs::write(&base, "[learning.profile.full]\n\"train.lr\" = -1.0\n").unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(
            err.contains("t.toml") && err.contains("lr") && err.contains("-1") && err.contains("on the full profile"),
            "{err}"
        );
        std::fs::write(&base, "[learning.profile.fulll]\n\"train.lr\" = 1e-3\n").unwrap();
        let err = Experiment::load(&file).unwrap_err().to_string();
        assert!(err.contains("fulll"), "{err}");
    }

    #[test]
    fn the_recipe_study_varies_one_choice_at_a_time_and_its_pick_is_the_curves_default_row() {
        use crate::train::{Sampling, Schedule};
        let (rp, recipe) = committed("recipe.toml");
        let (cp, curve) = committed("curve.toml");
        let rows: Vec<crate::learning::Learning> =
            recipe.rows.iter().map(|r| recipe.row_learning(&rp, r, crate::sim::RunProfile::Default).unwrap()).collect();
        let at =
            |name: &str| recipe.rows.iter().position(|r| r.name == name).unwrap_or_else(|| panic!("no row `{name}`"));
        // The shared recipe is the study's pick: the curve's default-backbone row, trained with the shared
        // base, is that row of the study, so both targets share its runs.
        let pick = &rows[at("cosine, peak 1e-2 + Lovász-softmax")];
        assert_eq!(pick, &curve.row_learning(&cp, &curve.rows[0], crate::sim::RunProfile::Default).unwrap());
        // The paper row keeps supplement S.1's settings, and so does the shared base on the full profile.
        let paper = &rows[0].train;
        assert_eq!(
            (paper.schedule, paper.lr, paper.lr_final, paper.decay_at, paper.terms.lovasz),
            (Schedule::Step, 1e-3, 1e-4, 0.7, false)
        );
        let full = curve.row_learning(&cp, &curve.rows[0], crate::sim::RunProfile::Full).unwrap().train;
        assert_eq!(
            (full.schedule, full.lr, full.lr_final, full.decay_at, full.terms.lovasz),
            (Schedule::Step, 1e-3, 1e-4, 0.7, false)
        );
        let row = |name: &str| &rows[at(name)].train;
        let base = row("base: cosine, peak 3e-3");
        assert_eq!((base.schedule, base.lr), (Schedule::Cosine { warmup: 0.05 }, 3e-3));
        // Every other row differs from the base in the one setting its name states.
        let changed = |t: &crate::train::TrainConfig| {
            let (a, b) = (serde_json::to_value(t).unwrap(), serde_json::to_value(base).unwrap());
            let (a, b) = (a.as_object().unwrap(), b.as_object().unwrap());
            let keys: std::collections::BTreeSet<String> =
                a.keys().chain(b.keys()).filter(|k| a.get(*k) != b.get(*k)).cloned().collect();
            keys.into_iter().collect::<Vec<_>>()
        };
        for (name, lr) in [("cosine, peak 1e-3", 1e-3), ("cosine, peak 1e-2", 1e-2), ("cosine, peak 3e-2", 3e-2)] {
            assert_eq!((changed(row(name)), row(name).lr), (vec!["lr".to_string()], lr), "{name}");
        }
        assert_eq!(changed(row("base + Lovász-softmax")), ["terms"]);
        assert!(row("base + Lovász-softmax").terms.lovasz);
        assert_eq!(changed(row("base + class-balanced points")), ["sampling"]);
        assert_eq!(row("base + class-balanced points").sampling, Sampling::ClassBalanced);
        assert_eq!(changed(row("base + width 32")), ["net"]);
        assert_eq!(row("base + width 32").net.width, 32);
        assert_eq!(
            (changed(row("base + 20,000 points per scan")), row("base + 20,000 points per scan").max_points),
            (vec!["max_points".to_string()], 20000)
        );
        assert_eq!((changed(row("base + batch 4")), row("base + batch 4").batch), (vec!["batch".to_string()], 4));
        let lovasz = row("cosine, peak 1e-2 + Lovász-softmax");
        assert_eq!(
            (changed(lovasz), lovasz.lr, lovasz.terms.lovasz),
            (vec!["lr".to_string(), "terms".to_string()], 1e-2, true)
        );
        let balanced = row("cosine, peak 1e-2 + class-balanced points");
        assert_eq!(
            (changed(balanced), balanced.lr, balanced.sampling),
            (vec!["lr".to_string(), "sampling".to_string()], 1e-2, Sampling::ClassBalanced)
        );
        assert_eq!(rows.len(), 12);
        for (row, l) in recipe.rows.iter().zip(&rows) {
            assert_eq!(
                (l.budget, l.eval_every, &l.eval_at),
                (rows[0].budget, rows[0].eval_every, &rows[0].eval_at),
                "{}",
                row.name
            );
        }
    }

    const GOOD: &str = r#"
target = "table1"
title = "t"
paper_ref = "Table 1"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }
[paper]
classes = ["road"]
[[claims]]
text = "road dominates"
check = { kind = "ratio-range", numerator = "road", denominator = "bicycle", min = 100.0, max = 5000.0 }
"#;

    /// A training file of two rows, `sparse only` and `+ weak` (shared with other modules' tests).
    pub(crate) const ROWS: &str = r#"
target = "table4"
title = "t"
paper_ref = "Table 4"
[[datasets]]
name = "SemanticKITTI-like"
paper = "semantickitti"
data = { source = "synthetic", flavour = "kitti" }
[learning]
budget = "less-clicks"
steps = { quick = 2, default = 10, full = 20 }
train = { batch = 1, terms = { sparse = true, propagated = false, weak = false, proto = false } }
[[rows]]
name = "sparse only"
labels = "less"
[[rows]]
name = "+ weak"
labels = "less"
set = { "train.terms.weak" = true, "train.lr" = 0.01 }
paper_miou = 61.6
"#;

    #[test]
    fn rows_override_the_base_learning_section() {
        let p = Path::new("ablations/t.toml");
        let e = Experiment::parse(p, ROWS).unwrap();
        let base = e.row_learning(p, &e.rows[0], crate::sim::RunProfile::Default).unwrap();
        assert!(!base.train.terms.weak && base.train.terms.sparse);
        assert_eq!(base.train.batch, 1);
        let weak = e.row_learning(p, &e.rows[1], crate::sim::RunProfile::Default).unwrap();
        assert!(weak.train.terms.weak && weak.train.terms.sparse && !weak.train.terms.proto);
        assert_eq!(weak.train.lr, 0.01);
        // Everything not overridden stays the base's.
        assert_eq!(weak.train.batch, 1);
        assert_eq!(weak.steps, base.steps);
        assert_eq!(e.rows[1].paper_miou, Some(61.6));
    }

    #[test]
    fn a_claim_comparing_rows_is_read_and_a_typo_in_it_is_named_with_its_line() {
        let p = Path::new("ablations/t.toml");
        let good = format!(
            "{ROWS}[[claims]]\ntext = \"weak labels add\"\npaper = \"59.3 -> 61.6\"\ncompare = {{ kind = \"beats\", better = \"+ weak\", worse = [\"sparse only\"] }}\n"
        );
        let e = Experiment::parse(p, &good).unwrap();
        let want = crate::verdict::RowCheck::Beats {
            better: crate::verdict::Names::One("+ weak".into()),
            worse: vec!["sparse only".into()],
            metric: crate::verdict::Metric::Miou,
            by: 0.0,
        };
        assert_eq!(e.claims[0].compare.as_ref(), Some(&want));
        assert_eq!(e.claims[0].paper.as_deref(), Some("59.3 -> 61.6"));
        let line_of = |text: &str, needle: &str| text[..text.find(needle).unwrap()].matches('\n').count() + 1;
        // A row name that no row has: the file, the line and column of the name, and the names allowed.
        let typo = good.replace("worse = [\"sparse only\"]", "worse = [\"sparse-only\"]");
        let err = Experiment::parse(p, &typo).unwrap_err().to_string();
        let line = line_of(&typo, "\"sparse-only\"");
        assert!(err.starts_with(&format!("ablations/t.toml: line {line}, column ")), "{err}");
        assert!(err.contains("`sparse-only` is not a row of this file (rows: `sparse only`, `+ weak`)"), "{err}");
        // A class metric must be a class of the dataset's label space.
        let class =
            good.replace("worse = [\"sparse only\"]", "worse = [\"sparse only\"], metric = { class = \"pedestrian\" }");
        let err = Experiment::parse(p, &class).unwrap_err().to_string();
        assert!(err.contains("`pedestrian` is not a class of dataset `SemanticKITTI-like`"), "{err}");
        let person =
            good.replace("worse = [\"sparse only\"]", "worse = [\"sparse only\"], metric = { class = \"person\" }");
        let e = Experiment::parse(p, &person).unwrap();
        assert_eq!(
            e.claims[0].compare.as_ref().unwrap().metrics(),
            vec![&crate::verdict::Metric::Class("person".into())]
        );
        // One rule per claim, and a well-formed one.
        let none = good.replace("compare = ", "# compare = ");
        let err = Experiment::parse(p, &none).unwrap_err().to_string();
        assert!(
            err.contains(&format!(
                "line {}, column 8: claim `weak labels add`: give one rule",
                line_of(&none, "text = \"weak")
            )),
            "{err}"
        );
        let itself = good.replace("worse = [\"sparse only\"]", "worse = [\"+ weak\"]");
        assert!(Experiment::parse(p, &itself).unwrap_err().to_string().contains("compared with itself"));
        // An unknown kind of comparison is refused by the parser, with its position.
        let kind = good.replace("kind = \"beats\"", "kind = \"beat\"");
        assert!(Experiment::parse(p, &kind).unwrap_err().to_string().contains("beat"));
    }

    #[test]
    fn a_seed_offset_moves_each_rows_own_training_and_campaign_seeds() {
        let p = Path::new("ablations/t.toml");
        let text = ROWS.replacen(
            "set = { \"train.terms.weak\" = true",
            "campaign = { seed = 7 }\nset = { \"train.seed\" = 40, \"train.terms.weak\" = true",
            1,
        );
        let e = Experiment::parse(p, &text).unwrap();
        let base_campaign = crate::campaign::CampaignConfig::default();
        let seeds = |e: &Experiment| -> Vec<(u64, u64)> {
            e.rows
                .iter()
                .map(|r| {
                    (
                        e.row_learning(p, r, crate::sim::RunProfile::Default).unwrap().train.seed,
                        e.row_campaign(p, r, &base_campaign).unwrap().seed,
                    )
                })
                .collect()
        };
        let (s0, c0) = seeds(&e)[0];
        assert_eq!(seeds(&e)[1], (40, 7));
        assert_eq!(
            e.with_seed(p, crate::sim::RunProfile::Default, 0, true).unwrap(),
            e,
            "offset 0 is the file as written"
        );
        let moved = e.with_seed(p, crate::sim::RunProfile::Default, 2, true).unwrap();
        assert_eq!(seeds(&moved), vec![(s0 + 2, c0 + 2), (42, 9)]);
        // Without vary_labels the labels stay those of the file.
        let same_labels = e.with_seed(p, crate::sim::RunProfile::Default, 2, false).unwrap();
        assert_eq!(seeds(&same_labels), vec![(s0 + 2, c0), (42, 7)]);
    }

    #[test]
    fn a_typo_in_an_override_fails_when_the_file_is_read() {
        let p = Path::new("ablations/t.toml");
        let bad = ROWS.replace("train.terms.weak\" = true", "train.terms.waek\" = true");
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(err.contains("ablations/t.toml") && err.contains("+ weak") && err.contains("waek"), "{err}");
        assert!(err.contains("weak") && err.contains("proto"), "lists the allowed keys: {err}");
        // The error points into the file: the typo's line and column.
        let line = bad.lines().position(|l| l.contains("waek")).unwrap() + 1;
        let col = bad.lines().nth(line - 1).unwrap().find("waek").unwrap() + 1;
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(err.contains(&format!("line {line}, column {col}")), "{err}");
        let bad = ROWS.replace("labels = \"less\"\nset", "labels = \"lesss\"\nset");
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(err.contains("lesss") && err.contains("random-points") && err.contains("line"), "{err}");
        // A wrong variant inside an override too.
        let bad_variant = ROWS.replace("\"train.lr\" = 0.01", "\"budget\" = \"les-clicks\"");
        let err = Experiment::parse(p, &bad_variant).unwrap_err().to_string();
        let line = bad_variant.lines().position(|l| l.contains("les-clicks")).unwrap() + 1;
        assert!(err.contains(&format!("line {line}, column")) && err.contains("less-clicks"), "{err}");
        let bad = ROWS.replace("\"train.lr\" = 0.01", "\"train.lr.x\" = 0.01");
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(err.contains("train.lr") && err.contains("not a table"), "{err}");
    }

    #[test]
    fn a_distillation_row_must_name_a_student_and_a_teacher_above_it() {
        let p = Path::new("t.toml");
        let teacher =
            "\n[[rows]]\nname = \"teacher\"\nlabels = \"less\"\nset = { \"teacher\" = { other_points = 10 } }\n";
        let distill = |student: &str, t: &str| {
            format!("\n[[rows]]\nname = \"after\"\nlabels = \"less\"\ndistill = {{ student = \"{student}\", teacher = \"{t}\" }}\n")
        };
        let good = format!("{ROWS}{teacher}{}", distill("sparse only", "teacher"));
        let e = Experiment::parse(p, &good).unwrap();
        assert_eq!(e.rows[3].distill.as_ref().unwrap().temperature, 4.0);
        assert!(e.row_learning(p, &e.rows[2], crate::sim::RunProfile::Default).unwrap().teacher.is_some());
        let missing = format!("{ROWS}{teacher}{}", distill("sparse onyl", "teacher"));
        let err = Experiment::parse(p, &missing).unwrap_err().to_string();
        assert!(err.contains("sparse onyl") && err.contains("not a row above"), "{err}");
        let swapped = format!("{ROWS}{teacher}{}", distill("teacher", "sparse only"));
        let err = Experiment::parse(p, &swapped).unwrap_err().to_string();
        assert!(err.contains("is a multi-scan row") || err.contains("is not a multi-scan row"), "{err}");
    }

    #[test]
    fn an_active_row_needs_its_section_and_only_it_may_have_one() {
        let p = Path::new("t.toml");
        let active = "\n[[rows]]\nname = \"active\"\nlabels = \"active\"\nset = { active = { steps = { quick = 1, default = 2, full = 3 }, selection = { iterations = 4 } } }\n";
        let e = Experiment::parse(p, &format!("{ROWS}{active}")).unwrap();
        let a = e.row_learning(p, &e.rows[2], crate::sim::RunProfile::Default).unwrap().active.unwrap();
        assert_eq!((a.steps.default, a.selection.iterations, a.fine_tune), (2, 4, true));
        assert_eq!(a.contrastive, crate::active::ContrastiveConfig::default());
        let bare = "\n[[rows]]\nname = \"active\"\nlabels = \"active\"\n";
        let err = Experiment::parse(p, &format!("{ROWS}{bare}")).unwrap_err().to_string();
        assert!(err.contains("row `active`") && err.contains("needs an `active` section"), "{err}");
        let misplaced = active.replace("labels = \"active\"", "labels = \"less\"");
        let err = Experiment::parse(p, &format!("{ROWS}{misplaced}")).unwrap_err().to_string();
        assert!(err.contains("only for labels = \"active\""), "{err}");
        let typo = active.replace("iterations", "iteratoins");
        let err = Experiment::parse(p, &format!("{ROWS}{typo}")).unwrap_err().to_string();
        assert!(err.contains("iteratoins") && err.contains("sample_points"), "{err}");
    }

    #[test]
    fn rows_override_the_campaign() {
        let p = Path::new("t.toml");
        let rows = format!("{ROWS}\n[[rows]]\nname = \"0.01%\"\nlabels = \"less\"\ncampaign = {{ fused_scans = 100, \"rule.points_per_class\" = 4 }}\nnoise = 0.1\n");
        let e = Experiment::parse(p, &rows).unwrap();
        let base = crate::campaign::CampaignConfig::default();
        let c = e.row_campaign(p, &e.rows[2], &base).unwrap();
        assert_eq!((c.fused_scans, c.rule.points_per_class, c.noise), (100, 4, 0.1));
        assert_eq!(c.preseg, base.preseg, "everything else stays the dataset's");
        assert_eq!(e.row_campaign(p, &e.rows[0], &base).unwrap(), base);
        let err = Experiment::parse(p, &rows.replace("fused_scans = 100", "fused_scan = 100")).unwrap_err().to_string();
        assert!(err.contains("0.01%") && err.contains("fused_scan") && err.contains("fused_scans"), "{err}");
    }

    /// The line (1-based) of the first line of `text` holding `needle`.
    fn line_of(text: &str, needle: &str) -> usize {
        text.lines().position(|l| l.contains(needle)).unwrap_or_else(|| panic!("{needle} not in the text")) + 1
    }

    #[test]
    fn settings_out_of_range_fail_when_the_file_is_read_with_key_line_and_range() {
        let p = Path::new("ablations/t.toml");
        // (what is replaced, by what, the key named, the text on the line named, words of the range)
        let cases = [
            ("\"train.lr\" = 0.01", "\"train.lr\" = -0.01", "train.lr", "\"train.lr\" = -0.01", "(0, inf)"),
            ("\"train.lr\" = 0.01", "\"train.decay_at\" = 7", "train.decay_at", "decay_at", "[0, 1]"),
            ("budget = \"less-clicks\"", "budget = { share = 0.0 }", "budget.share", "budget = {", "(0, 1]"),
            ("budget = \"less-clicks\"", "budget = { share = 1.5 }", "budget.share", "budget = {", "(0, 1]"),
            ("batch = 1,", "batch = 0,", "train.batch", "train = {", "1..=1024"),
            ("quick = 2,", "quick = 0,", "steps.quick", "steps = {", "1..="),
            (
                "paper_miou = 61.6",
                "paper_miou = 61.6\ncampaign = { fused_scans = 0 }",
                "fused_scans",
                "fused_scans = 0",
                "1..=",
            ),
            (
                "paper_miou = 61.6",
                "paper_miou = 61.6\ncampaign = { \"rule.class_share\" = -0.1 }",
                "rule.class_share",
                "class_share",
                "[0, 1)",
            ),
            ("paper_miou = 61.6", "paper_miou = 61.6\nnoise = 1.5", "noise", "noise = 1.5", "[0, 1)"),
            (
                "terms = {",
                "proto_temperature = -1.0, terms = {",
                "train.proto_temperature",
                "proto_temperature",
                "(0, inf)",
            ),
            (
                "\"train.lr\" = 0.01",
                "\"train.net.depth\" = 4, \"train.net.range_bins\" = 60",
                "train.net.range_bins",
                "range_bins",
                "multiple of",
            ),
        ];
        for (from, to, key, line_text, range) in cases {
            let bad = ROWS.replace(from, to);
            assert_ne!(bad, ROWS, "{from}");
            let err = Experiment::parse(p, &bad).unwrap_err().to_string();
            let line = line_of(&bad, line_text);
            assert!(err.contains(key) && err.contains(range) && err.contains("ablations/t.toml"), "{to}: {err}");
            assert!(err.contains(&format!("line {line},")), "{to}: want line {line}: {err}");
        }
        // A dataset's own campaign is checked too.
        let bad = ROWS.replace("flavour = \"kitti\" }", "flavour = \"kitti\" }\ncampaign = { noise = -0.5 }");
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(
            err.contains("dataset campaign")
                && err.contains("noise")
                && err.contains(&format!("line {},", line_of(&bad, "noise = -0.5"))),
            "{err}"
        );
        // A sweep point out of range fails before anything runs.
        let e = Experiment::parse(p, ROWS).unwrap();
        let err = e.with_overrides(p, &[("train.batch".into(), toml::Value::Integer(0))]).unwrap_err().to_string();
        assert!(err.contains("train.batch") && err.contains("1..=1024"), "{err}");
        // The shipped defaults are all in range.
        use crate::settings::Checked;
        assert!(crate::train::TrainConfig::default().violations().is_empty());
        assert!(crate::campaign::CampaignConfig::default().violations().is_empty());
        assert!(crate::active::ContrastiveConfig::default().violations().is_empty());
    }

    #[test]
    fn two_rows_of_one_name_are_an_error_naming_both_lines() {
        let p = Path::new("ablations/t.toml");
        let bad = ROWS.replace("name = \"+ weak\"", "name = \"sparse only\"");
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        let first = line_of(&bad, "name = \"sparse only\"");
        let second =
            bad.lines().enumerate().filter(|(_, l)| l.contains("name = \"sparse only\"")).nth(1).unwrap().0 + 1;
        assert!(
            err.contains(&format!("lines {first} and {second}"))
                && err.contains("sparse only")
                && err.contains("unique"),
            "{err}"
        );
    }

    #[test]
    fn parses_a_good_file() {
        let e = Experiment::parse(Path::new("x.toml"), GOOD).unwrap();
        assert_eq!(e.datasets[0].data, DataSource::Synthetic { flavour: Flavour::Kitti, edition: None });
        let classes: Vec<String> = e.paper_list(Path::new("x.toml"), "classes").unwrap();
        assert_eq!(classes, vec!["road"]);
    }

    #[test]
    fn a_click_log_row_names_its_folder_from_the_file_and_may_cut_it_by_time() {
        let p = Path::new("experiments/mine/x.toml");
        let text = ROWS.replacen("labels = \"less\"", "labels = { clicks = \"annotator\" }", 1).replacen(
            "labels = \"less\"",
            "labels = { clicks-within = { clicks = \"/data/labels\", seconds = 600 } }",
            1,
        );
        let e = Experiment::parse(p, &text).unwrap();
        assert_eq!(e.rows[0].labels, LabelSource::Clicks(PathBuf::from("experiments/mine/annotator")));
        assert_eq!(e.rows[1].labels, LabelSource::ClicksWithin { clicks: PathBuf::from("/data/labels"), seconds: 600 });
        // Seeds move the training of a row on a person's clicks, never the campaign its clicks were made on.
        let moved = e.with_seed(p, crate::sim::RunProfile::Default, 2, true).unwrap();
        for (k, row) in moved.rows.iter().enumerate() {
            assert!(row.set.contains_key("train.seed"), "row {k}: its training seed moves");
            assert!(!row.campaign.contains_key("seed"), "row {k}: its campaign stays");
        }
        let simulated =
            Experiment::parse(p, ROWS).unwrap().with_seed(p, crate::sim::RunProfile::Default, 2, true).unwrap();
        assert!(simulated.rows.iter().all(|r| r.campaign.contains_key("seed")), "the simulated annotator draws anew");
        let bad =
            ROWS.replacen("labels = \"less\"", "labels = { clicks-within = { clicks = \"a\", minutes = 10 } }", 1);
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(err.contains("minutes") && err.contains("seconds"), "{err}");
    }

    #[test]
    fn a_benchmark_edition_is_one_this_build_generates() {
        let p = Path::new("experiments/x.toml");
        let old = GOOD.replace("flavour = \"kitti\" }", "flavour = \"kitti\", edition = 4 }");
        assert_eq!(
            Experiment::parse(p, &old).unwrap().datasets[0].data,
            DataSource::Synthetic { flavour: Flavour::Kitti, edition: Some(4) }
        );
        let bad = GOOD.replace("flavour = \"kitti\" }", "flavour = \"kitti\", edition = 3 }");
        let err = Experiment::parse(p, &bad).unwrap_err().to_string();
        assert!(err.contains("experiments/x.toml") && err.contains("edition 3"), "{err}");
    }

    #[test]
    fn a_typo_in_a_key_names_file_line_and_column() {
        let bad = GOOD.replace("paper_ref", "paper_rfe");
        let err = Experiment::parse(Path::new("experiments/x.toml"), &bad).unwrap_err().to_string();
        assert!(err.contains("experiments/x.toml"), "{err}");
        assert!(err.contains("paper_rfe") && err.contains("line 4"), "{err}");
    }

    #[test]
    fn a_wrong_variant_lists_the_allowed_ones() {
        let bad = GOOD.replace("flavour = \"kitti\"", "flavour = \"kity\"");
        let err = Experiment::parse(Path::new("x.toml"), &bad).unwrap_err().to_string();
        assert!(err.contains("kity") && err.contains("kitti") && err.contains("nuscenes"), "{err}");
        let bad = GOOD.replace("ratio-range", "ratio-rnage");
        let err = Experiment::parse(Path::new("x.toml"), &bad).unwrap_err().to_string();
        assert!(err.contains("ratio-rnage") && err.contains("line"), "{err}");
    }

    #[test]
    fn model_in_the_loop_rows_are_checked_when_the_file_is_read() {
        let p = Path::new("clicks.toml");
        let subset = "\n[[rows]]\nname = \"eighth\"\nlabels = \"less\"\nset = { budget = { less-share = 0.125 } }\n";
        let looped = |model: &str, extra: &str| {
            format!("\n[[rows]]\nname = \"round 1\"\nlabels = \"less\"\nset = {{ budget = {{ less-share = 0.25 }} }}\ninloop = {{ model = \"{model}\"{extra} }}\n")
        };
        let good = format!("{ROWS}{subset}{}", looped("eighth", ""));
        let e = Experiment::parse(p, &good).unwrap();
        let m = e.rows[3].inloop.as_ref().unwrap();
        assert!(m.keep);
        assert_eq!(m.score, crate::inloop::ScoreConfig { entropy: 1.0, rarity: 1.0 });
        assert_eq!(
            e.row_learning(p, &e.rows[3], crate::sim::RunProfile::Default).unwrap().budget,
            crate::learning::LabelBudget::LessShare(0.25)
        );
        // The model must be a row above.
        let err = Experiment::parse(p, &format!("{ROWS}{}{subset}", looped("eighth", ""))).unwrap_err().to_string();
        assert!(err.contains("round 1") && err.contains("not a row above"), "{err}");
        // Keeping needs a model row that labeled a share of the same components...
        let err = Experiment::parse(p, &format!("{ROWS}{}", looped("sparse only", ""))).unwrap_err().to_string();
        assert!(err.contains("inloop.keep") && err.contains("sparse only"), "{err}");
        // ...and without keeping, any single-scan row may choose.
        Experiment::parse(p, &format!("{ROWS}{}", looped("sparse only", ", keep = false"))).unwrap();
        // A typo in the score is a parse error with its line.
        let err = Experiment::parse(p, &format!("{ROWS}{subset}{}", looped("eighth", ", score = { entropi = 1.0 }")))
            .unwrap_err()
            .to_string();
        assert!(err.contains("entropi") && err.contains("rarity") && err.contains("line"), "{err}");
        // An in-loop row labels LESS components under a share of LESS's clicks.
        let wrong = format!("{ROWS}{subset}{}", looped("eighth", "")).replace("less-share = 0.25", "share = 0.001");
        let err = Experiment::parse(p, &wrong).unwrap_err().to_string();
        assert!(err.contains("round 1") && err.contains("less-share"), "{err}");
        // LESS cannot spend more than its own clicks, and a share must be positive.
        for bad in ["1.5", "0.0", "-0.25"] {
            let text = format!("{ROWS}{subset}").replace("less-share = 0.125", &format!("less-share = {bad}"));
            let err = Experiment::parse(p, &text).unwrap_err().to_string();
            assert!(err.contains("eighth") && err.contains("at most 1"), "{bad}: {err}");
        }
        // Random points may spend more than LESS does.
        let text = format!("{ROWS}\n[[rows]]\nname = \"more\"\nlabels = \"random-points\"\nset = {{ budget = {{ less-share = 2.0 }} }}\n");
        Experiment::parse(p, &text).unwrap();
        // A share of LESS's components is for single-scan rows.
        let teacher = format!("{ROWS}\n[[rows]]\nname = \"t\"\nlabels = \"less\"\nset = {{ budget = {{ less-share = 0.5 }}, \"teacher\" = {{ other_points = 10 }} }}\n");
        let err = Experiment::parse(p, &teacher).unwrap_err().to_string();
        assert!(err.contains("single-scan rows"), "{err}");
        // `less-share = 1` is LESS's own budget.
        assert_eq!(crate::learning::LabelBudget::LessShare(1.0).normalized(), crate::learning::LabelBudget::LessClicks);
        assert_eq!(
            crate::learning::LabelBudget::LessShare(0.5).normalized(),
            crate::learning::LabelBudget::LessShare(0.5)
        );
    }
}
