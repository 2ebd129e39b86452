//! The row engine of every training target (paper Sec. 4 and supplement S.1): a training experiment's rows
//! labelled once per label source ([`LabelCache`]), each trained in its own run folder keyed by everything its
//! numbers depend on ([`RowKey`]; checkpoints inside, so an interrupted row resumes and a finished one is never
//! retrained), scored on the validation sequences, and the file's claims decided over seeds ([`claims`]).
//! Rows are plain rows, multi-scan teachers (Sec. 3.6), distillation fine-tunes from a student and a teacher
//! row above them, active-labeling rows after a contrastive pre-training, and LESS rows on components chosen
//! at random or by a model in the loop. The caller brings the data ([`RowData`]), where runs are stored and how
//! progress is shown ([`RowEnv`]); nothing here parses a command line or writes a report.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::active::{ActiveConfig, PairSource};
use crate::campaign::CampaignConfig;
use crate::dataset::{Dataset, DatasetError};
use crate::experiment::{Experiment, ExperimentError, InLoopSpec, LabelSource, RowSpec};
use crate::inloop;
use crate::labels::TrainingLabels;
use crate::learning::{LabelBudget, Learning};
use crate::nn::model::{PolarNet, Segmenter};
use crate::runs::{RunError, RunStore};
use crate::sim::RunProfile;
use crate::train::{load_run, predict_points, train_with, ScanSet, Start, Teacher, TrainConfig, TrainError, TrainScan};
use crate::LabelSpace;

/// `return Err(RowError::Invalid(format!(..)))`: a row that cannot be trained as declared.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::rows::RowError::Invalid(format!($($t)*)))
    };
}

mod cache;
pub mod claims;
mod key;
mod metrics;

pub use cache::{Chooser, LabelCache, Need, Selection, Splits};
pub use key::{ActiveKey, DistillKey, InLoopKey, RowKey, PRETRAIN_TARGET};
pub use metrics::{Curve, CurvePoint, CurveSegment, RowMetrics};

use cache::{for_validation, for_validation_multi, label_quality};
use key::{PretrainKey, PretrainMetrics};
use metrics::per_class_counts;

/// Why a row could not be trained or scored.
#[derive(Debug, thiserror::Error)]
pub enum RowError {
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Experiment(#[from] ExperimentError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The caller's data could not be opened (found on disk, or generated).
    #[error(transparent)]
    Data(Box<dyn std::error::Error + Send + Sync>),
    #[error(transparent)]
    NotStored(#[from] NotStored),
    #[error("{0}")]
    Invalid(String),
    /// What was being done when `source` failed.
    #[error("{context}")]
    Context {
        context: String,
        #[source]
        source: Box<RowError>,
    },
}

impl RowError {
    /// Whether the error is, or was caused by, a row that `stored_only` would have had to train.
    pub fn is_not_stored(&self) -> bool {
        match self {
            RowError::NotStored(_) => true,
            RowError::Context { source, .. } => source.is_not_stored(),
            _ => false,
        }
    }
}

pub type Result<T, E = RowError> = std::result::Result<T, E>;

/// What was being done when an error happened, as `anyhow`'s `Context` says it (the library keeps typed errors).
pub(crate) trait Context<T> {
    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T>;
}

impl<T, E: Into<RowError>> Context<T> for std::result::Result<T, E> {
    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T> {
        self.map_err(|e| RowError::Context { context: f().into(), source: Box::new(e.into()) })
    }
}

impl<T> Context<T> for Option<T> {
    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T> {
        self.ok_or_else(|| RowError::Invalid(f().into()))
    }
}

/// A row that `stored_only` needs whose run has not finished: it is left out, never trained.
#[derive(Debug, thiserror::Error)]
#[error("row `{row}`: run {run} is not stored (--stored never trains)")]
pub struct NotStored {
    pub row: String,
    pub run: String,
}

/// Where rows run and how they speak: the dataset profile, the run store, and the caller's progress bars.
pub struct RowEnv<'a> {
    pub profile: RunProfile,
    /// The run store's folder: every row's run folder is `runs/<key>`.
    pub runs: PathBuf,
    /// Use finished runs only: a row whose run is not stored fails with [`NotStored`] instead of training.
    pub stored_only: bool,
    /// A progress bar of `len` steps (0: not known yet) with a message; the caller decides how it shows.
    pub progress: &'a dyn Fn(u64, &str) -> indicatif::ProgressBar,
    /// One line for the user: a reused run, the components a row labels.
    pub note: &'a dyn Fn(&str),
}

/// Data opener: the dataset of a row, opened (or generated) the first time a run reads a scan.
pub type Opener<'a> = dyn Fn() -> std::result::Result<Dataset, Box<dyn std::error::Error + Send + Sync>> + 'a;

/// The dataset a training experiment is measured on, as its run keys know it.
pub struct RowData<'a> {
    /// The experiment's name for it (`SemanticKITTI-like`).
    pub name: &'a str,
    /// What identifies the data in a run key: the simulator config's hash, or the folder of a real dataset.
    pub identity: &'a str,
    pub space: LabelSpace,
    /// How the experiment pre-segments and annotates it; each row's `campaign` is laid over it.
    pub campaign: CampaignConfig,
    pub open: &'a Opener<'a>,
    /// The identity of a dataset whose training split is this one's byte for byte and whose validation
    /// split differs (an earlier edition of the synthetic benchmark that changed only its validation drive):
    /// a row whose run on it is stored with its checkpoint is scored from those weights rather than trained
    /// again, since training never reads a validation scan. `None`: every row trains.
    pub same_training: Option<&'a str>,
}

/// The files of a finished run a row that scores its weights takes with them: the weights (and the legacy
/// prototypes file), for the rows that start from it, and a LESS row's chosen components.
const WEIGHT_FILES: [&str; 3] = [crate::checkpoint::CHECKPOINT_FILE, "checkpoint.json", "selection.json"];

/// Where a row's weights came from when it scored another run's instead of training (`weights.json`).
#[derive(serde::Serialize, serde::Deserialize)]
pub struct WeightsFrom {
    /// The run folder (key) that trained them, on the same training data.
    pub run: String,
    /// That run's wall time, seconds: what training this row cost.
    pub trained_wall_s: Option<f64>,
}

/// The file that records [`WeightsFrom`] in a run folder.
pub const WEIGHTS_FROM_FILE: &str = "weights.json";

/// A finished row: its metrics and its run folder.
pub struct RowOutcome {
    pub metrics: RowMetrics,
    pub key: String,
    pub dir: PathBuf,
}

/// The run store's target name for trained rows (shared by every training target, so the same row declared
/// by two experiment files is trained once).
pub const RUN_TARGET: &str = "train";

/// A row resolved on a profile: its `[learning]` (budget normalised), training settings (steps of the
/// profile) and campaign.
struct Plan {
    learning: Learning,
    tcfg: TrainConfig,
    campaign: CampaignConfig,
}

fn plan(profile: RunProfile, data: &RowData, exp: &Experiment, path: &Path, row: &RowSpec) -> Result<Plan> {
    let mut learning: Learning = exp.row_learning(path, row, profile)?;
    learning.budget = learning.budget.normalized();
    let mut tcfg = learning.train.clone();
    tcfg.steps = learning.steps_for(profile);
    let campaign = exp.row_campaign(path, row, &data.campaign)?;
    Ok(Plan { learning, tcfg, campaign })
}

/// The run key of an active row's contrastive pre-training, trained with `ptrain` ([`pretrain_config`]).
fn pretrain_key<'a>(
    data: &'a RowData,
    a: &'a ActiveConfig,
    ptrain: &'a TrainConfig,
    classes: usize,
) -> PretrainKey<'a> {
    PretrainKey { dataset: data.name, identity: data.identity, classes, train: ptrain, contrastive: &a.contrastive }
}

/// The settings an active row's pre-training trains with: the row's, for the pre-training's steps.
fn pretrain_config(profile: RunProfile, a: &ActiveConfig, tcfg: &TrainConfig) -> TrainConfig {
    TrainConfig { steps: a.steps.get(profile), ..tcfg.clone() }
}

/// The labels as a run key names them: a click log by the digest of its content, which is what the labels
/// depend on wherever its folder lies; every other source as it is (so no earlier key changes).
fn key_labels(labels: &LabelSource) -> Result<LabelSource> {
    Ok(match labels {
        LabelSource::Clicks(dir) => LabelSource::Clicks(log_digest(dir)?),
        LabelSource::ClicksWithin { clicks, seconds } => {
            LabelSource::ClicksWithin { clicks: log_digest(clicks)?, seconds: *seconds }
        }
        other => other.clone(),
    })
}

/// `sha256:<hex>` of a labels folder's click log and, where there is one, the campaign beside it, which
/// decides the components the clicks mean (its absence keeps the digest of the log alone).
fn log_digest(dir: &Path) -> Result<PathBuf> {
    use sha2::{Digest, Sha256};
    let path = dir.join(crate::dataset::clicks::LOG_FILE);
    let mut bytes = std::fs::read(&path).with_context(|| format!("reading the click log {}", path.display()))?;
    let campaign = dir.join(crate::dataset::clicks::CAMPAIGN_FILE);
    match std::fs::read(&campaign) {
        Ok(c) => bytes.extend_from_slice(&c),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("reading {}", campaign.display())),
    }
    let hex: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
    Ok(PathBuf::from(format!("sha256:{hex}")))
}

/// The key of `row` under `plan`; `above` gives the run keys of the rows it starts from or is chosen by.
fn row_key<'a>(
    data: &'a RowData,
    row: &'a RowSpec,
    plan: &'a Plan,
    above: &dyn Fn(&str) -> Result<String>,
    pretrain: Option<String>,
) -> Result<RowKey<'a>> {
    let learning = &plan.learning;
    Ok(RowKey {
        inloop: match &row.inloop {
            Some(m) => Some(InLoopKey { model: above(&m.model)?, keep: m.keep, score: &m.score }),
            None => None,
        },
        partition_trim: matches!(&row.labels, LabelSource::UniformGrid | LabelSource::Geometric)
            .then_some("whole-components"),
        active: learning.active.as_ref().zip(pretrain).map(|(a, k)| ActiveKey {
            pretrain: k,
            selection: &a.selection,
            fine_tune: a.fine_tune,
        }),
        dataset: data.name,
        identity: data.identity,
        labels: key_labels(&row.labels)?,
        budget: learning.budget,
        campaign: &plan.campaign,
        train: &plan.tcfg,
        teacher: learning.teacher.as_ref(),
        distill: match &row.distill {
            Some(d) => Some(DistillKey {
                student: above(&d.student)?,
                teacher: above(&d.teacher)?,
                temperature: d.temperature,
            }),
            None => None,
        },
        eval_every: learning.eval_every,
    })
}

/// The label sets `rows` read (see [`LabelCache::retain`]): each row's own source under its campaign, with
/// its teacher settings for a teacher row; a distillation row also reads its teacher row's fused clouds.
pub fn needs(
    profile: RunProfile,
    data: &RowData,
    exp: &Experiment,
    path: &Path,
    rows: &[RowSpec],
) -> Result<Vec<Need>> {
    let mut out = Vec::new();
    for row in rows {
        let p = plan(profile, data, exp, path, row)?;
        let campaign = serde_json::to_string(&p.campaign)?;
        let budget = format!("{:?}", p.learning.budget);
        let need = |source, budget: &str, teacher: Option<String>| Need {
            source,
            budget: budget.to_string(),
            campaign: campaign.clone(),
            teacher,
        };
        out.push(need(row.labels.clone(), &budget, None));
        if let Some(t) = &p.learning.teacher {
            out.push(need(row.labels.clone(), &budget, Some(serde_json::to_string(t)?)));
        }
        if let Some(d) = &row.distill {
            let teacher_row = exp.rows.iter().find(|r| r.name == d.teacher).expect("checked at parse");
            let tl = exp.row_learning(path, teacher_row, profile)?;
            if let Some(t) = &tl.teacher {
                out.push(need(
                    teacher_row.labels.clone(),
                    &format!("{:?}", tl.budget.normalized()),
                    Some(serde_json::to_string(t)?),
                ));
            }
        }
    }
    Ok(out)
}

/// Every row's run key on `profile`, in file order, without training or reading any data: what
/// [`run_rows`] trains into or reuses. A row's key holds the keys of the rows it starts from.
pub fn run_keys(profile: RunProfile, data: &RowData, exp: &Experiment, path: &Path) -> Result<Vec<String>> {
    let mut keys: HashMap<String, String> = HashMap::new();
    let mut out = Vec::with_capacity(exp.rows.len());
    for row in &exp.rows {
        let p = plan(profile, data, exp, path, row)?;
        let above = |name: &str| {
            keys.get(name).cloned().with_context(|| format!("row `{}` needs row `{name}` above it", row.name))
        };
        let pretrain = match &p.learning.active {
            Some(a) => {
                let ptrain = pretrain_config(profile, a, &p.tcfg);
                let key = pretrain_key(data, a, &ptrain, data.space.num_classes());
                Some(crate::runs::run_key(PRETRAIN_TARGET, &key, ptrain.seed))
            }
            None => None,
        };
        let key = crate::runs::run_key(RUN_TARGET, &row_key(data, row, &p, &above, pretrain)?, p.tcfg.seed);
        keys.insert(row.name.clone(), key.clone());
        out.push(key);
    }
    Ok(out)
}

/// Per row, in file order, its run key on the dataset of the same training data ([`RowData::same_training`]):
/// the run whose weights it may score instead of training. `None` for every row when there is no such
/// dataset, and for a learning-curve row, whose points were scored at steps whose checkpoints are gone.
pub fn same_training_keys(
    profile: RunProfile,
    data: &RowData,
    exp: &Experiment,
    path: &Path,
) -> Result<Vec<Option<String>>> {
    let Some(identity) = data.same_training else { return Ok(vec![None; exp.rows.len()]) };
    let earlier = RowData { identity, same_training: None, campaign: data.campaign.clone(), ..*data };
    let keys = run_keys(profile, &earlier, exp, path)?;
    let mut out = Vec::with_capacity(keys.len());
    for (row, key) in exp.rows.iter().zip(keys) {
        let curve = exp.row_learning(path, row, profile)?.eval_at.is_some();
        out.push((!curve).then_some(key));
    }
    Ok(out)
}

/// Whether the run folder `dir` holds weights a row on the same training data may score: finished, with its
/// checkpoint.
pub fn has_weights(dir: &Path) -> bool {
    dir.join("metrics.json").is_file() && dir.join(crate::checkpoint::CHECKPOINT_FILE).is_file()
}

/// Train and score one row (reusing its finished run when there is one); `done` holds the rows above it.
/// `earlier` is the row's run on the same training data under another validation split
/// ([`same_training_keys`], which leaves learning-curve rows out): when it is stored with its weights, the
/// row scores those weights instead of training.
#[allow(clippy::too_many_arguments)]
pub fn run_row(
    env: &RowEnv,
    sp: &Splits,
    exp: &Experiment,
    path: &Path,
    row: &RowSpec,
    cache: &mut LabelCache,
    done: &HashMap<String, RowOutcome>,
    earlier: Option<&str>,
) -> Result<RowOutcome> {
    let data = &sp.data;
    let plan = plan(env.profile, data, exp, path, row)?;
    let (learning, tcfg, campaign) = (&plan.learning, &plan.tcfg, &plan.campaign);
    let above = |name: &str| done.get(name).with_context(|| format!("row `{}` needs row `{name}` above it", row.name));
    let distill = match &row.distill {
        Some(d) => Some((d, above(&d.student)?, above(&d.teacher)?)),
        None => None,
    };
    let classes = sp.space.num_classes();
    let pretrained = match &learning.active {
        Some(a) => Some(pretrain_run(env, sp, a, tcfg, classes)?),
        None => None,
    };
    let inloop_model = match &row.inloop {
        Some(m) => Some((m, above(&m.model)?)),
        None => None,
    };
    let key =
        row_key(data, row, &plan, &|name| Ok(above(name)?.key.clone()), pretrained.as_ref().map(|(k, _)| k.clone()))?;
    let store = RunStore::new(env.runs.clone());
    refuse_unstored(env, &store, RUN_TARGET, &key, tcfg.seed, &row.name)?;
    // Each scored validation scan's confusion, then their sum, and the intervals over the scans.
    let every = learning.eval_every.map_or(1, |k| k.get());
    let score = |model: &Segmenter<PolarNet>| -> Result<(crate::eval::Confusion, crate::eval::Intervals)> {
        let mut per_scan: Vec<crate::eval::Confusion> = Vec::new();
        match &learning.teacher {
            None => for_validation(sp, every, |pts, truth| {
                let mut c = crate::eval::Confusion::new(classes);
                c.add(&predict_points(model, &tcfg.net, pts)?, truth);
                per_scan.push(c);
                Ok(())
            })?,
            Some(t) => for_validation_multi(sp, t, every, |pts, center, truth| {
                let batch = tcfg.net.batch(&[pts], &candle_core::Device::Cpu)?;
                let pred = model.predict(&batch)?;
                let mut c = crate::eval::Confusion::new(classes);
                c.add(&pred[..center], truth);
                per_scan.push(c);
                Ok(())
            })?,
        }
        let mut conf = crate::eval::Confusion::new(classes);
        per_scan.iter().for_each(|c| conf.merge(c));
        let counts: Vec<crate::eval::ScanCounts> = per_scan.iter().map(crate::eval::ScanCounts::of).collect();
        Ok((conf, crate::eval::bootstrap_iou(&counts, crate::eval::BOOTSTRAP_RESAMPLES, 0, 0.95)))
    };
    let reusable = earlier.map(|k| env.runs.join(k)).filter(|d| has_weights(d));
    let outcome = store.get_or_run(RUN_TARGET, &key, tcfg.seed, |dir| -> Result<RowMetrics> {
        if let Some(from) = &reusable {
            let (m, run) = score_weights_of(from, dir, tcfg, classes, &score)?;
            (env.note)(&format!(
                "{}: row `{}`: scored the weights of run {run} (the same training data; only the validation split differs)",
                exp.target, row.name
            ));
            return Ok(m);
        }
        let scans: std::rc::Rc<dyn ScanSet> = match &learning.teacher {
            Some(t) => cache.multi_scan(env, sp, &row.labels, learning.budget, t, campaign).with_context(|| format!("row `{}`", row.name))?,
            None => match (&learning.active, &pretrained) {
                (Some(a), Some((pkey, pdir))) => {
                    let (pcfg, model) = load_run(pdir, classes)?;
                    cache.active(env, sp, learning.budget, campaign, (pkey, &model, &pcfg.net), &a.selection)?
                }
                _ => match (&row.labels, learning.budget) {
                    (LabelSource::Less, LabelBudget::LessShare(share)) => {
                        let (scans, selection) = choose_components(env, sp, cache, campaign, share, inloop_model, classes)?;
                        let spath = dir.join("selection.json");
                        std::fs::write(&spath, serde_json::to_string(&selection)?).with_context(|| format!("writing {}", spath.display()))?;
                        (env.note)(&format!(
                            "{}: row `{}`: {} of {} clicks on chosen components ({} kept), chosen by {}",
                            exp.target, row.name, selection.clicks, selection.budget, selection.kept_clicks, selection.chooser
                        ));
                        std::rc::Rc::new(scans)
                    }
                    _ => cache.get(env, sp, &row.labels, learning.budget, campaign)?,
                },
            },
        };
        let count = |f: &dyn Fn(&TrainingLabels, usize) -> bool| -> u64 {
            (0..scans.len())
                .map(|j| {
                    let s = scans.scan(j);
                    (0..s.points.len()).filter(|&i| f(&s.labels, i)).count() as u64
                })
                .sum()
        };
        let sparse_points = count(&|l, i| l.sparse[i] > 0);
        let propagated_points = count(&|l, i| l.propagated[i] > 0);
        let weak_points = count(&|l, i| l.weak[i] != 0);
        let training_points: u64 = (0..scans.len()).map(|j| scans.scan(j).points.len() as u64).sum();
        let (sparse_per_class, propagated_per_class) = per_class_counts(&*scans, classes);
        let quality = match learning.teacher {
            None => Some(label_quality(sp, &*scans)?),
            Some(_) => None,
        };
        let pb = (env.progress)(0, &format!("training `{}`", row.name));
        // Where training starts: fresh, from the pre-trained network (active labeling fine-tunes it, CSC's
        // protocol, unless told otherwise), or from the student with its teacher (distillation).
        let teacher = match distill {
            None => None,
            Some((d, _, teacher)) => {
                let teacher_row = exp.rows.iter().find(|r| r.name == d.teacher).expect("checked at parse");
                let tl = exp.row_learning(path, teacher_row, env.profile)?;
                let tc = tl.teacher.as_ref().expect("checked at parse");
                // The teacher's extra points are matched to the student's scans by position in the list: both
                // must be the same labelled scans.
                if row.labels != teacher_row.labels {
                    bail!("row `{}`: a distillation row needs the teacher's labels ({:?}), not {:?}", row.name, teacher_row.labels, row.labels);
                }
                let fused = cache.multi_scan(env, sp, &teacher_row.labels, tl.budget.normalized(), tc, campaign)?;
                let student = fused.centres();
                if student.len() != scans.len() || (0..scans.len()).any(|j| student[j] != *scans.scan(j)) {
                    bail!("row `{}`: the student's training scans are not the teacher's centre scans", row.name);
                }
                let (teacher_cfg, model) = load_run(&teacher.dir, classes)?;
                Some(Teacher { model, net: teacher_cfg.net, others: fused.other_points(), temperature: d.temperature })
            }
        };
        let init = match (distill, &learning.active, &pretrained) {
            (Some((_, student, _)), _, _) => Some(student.dir.as_path()),
            (None, Some(a), Some((_, pdir))) if a.fine_tune => Some(pdir.as_path()),
            _ => None,
        };
        let start = Start { init, teacher: teacher.as_ref() };
        // Trained in segments that end at the curve's evaluation steps (one segment without a curve); each
        // segment resumes from the checkpoint the one before it left, so the run is the same as one trained
        // straight through. A curve row keeps its points and segment times in `curve.json` as they come, so a
        // killed run evaluates no step twice.
        let mut curve = match learning.eval_at {
            Some(_) => Some(Curve::load(dir)?),
            None => None,
        };
        let mut trained = None;
        for until in learning.eval_steps(tcfg.steps) {
            if until < tcfg.steps && curve.as_ref().is_some_and(|c| c.points.iter().any(|p| p.step == until)) {
                continue;
            }
            let done = crate::checkpoint::checkpoint_log(dir)?.map_or(0, |(step, _)| step);
            let t0 = std::time::Instant::now();
            let t = train_with(&*scans, classes, tcfg, dir, until, &start, &pb)?;
            if let Some(c) = curve.as_mut() {
                c.segments.push(CurveSegment { steps: until.saturating_sub(done), seconds: t0.elapsed().as_secs_f64() });
                if until < tcfg.steps {
                    let (conf, intervals) = score(&t.model)?;
                    c.points.push(CurvePoint { step: until, scores: conf.scores(), intervals });
                }
                c.save(dir)?;
            }
            trained = Some(t);
        }
        let trained = trained.expect("the last step is always trained");
        pb.finish_and_clear();
        let (conf, intervals) = score(&trained.model)?;
        if let Some(c) = curve.as_mut() {
            c.points.push(CurvePoint { step: tcfg.steps, scores: conf.scores(), intervals: intervals.clone() });
        }
        // The confusion matrix beside the metrics (`eval::Confusion`: counts[pred * n + truth], training ids).
        let cpath = dir.join("confusion.json");
        std::fs::write(&cpath, serde_json::to_string(&conf)?).with_context(|| format!("writing {}", cpath.display()))?;
        let tail = trained.log.iter().rev().take(20).map(|l| l.loss).sum::<f64>() / trained.log.len().clamp(1, 20) as f64;
        Ok(RowMetrics {
            scores: conf.scores(),
            sparse_points,
            propagated_points,
            weak_points,
            training_points,
            final_loss: tail,
            steps: tcfg.steps,
            sparse_per_class,
            propagated_per_class,
            quality,
            intervals: Some(intervals),
            curve,
            run: String::new(),
        })
    })?;
    if outcome.reused {
        (env.note)(&format!("{}: row `{}`: reusing run {}", exp.target, row.name, outcome.key));
    }
    let mut metrics = outcome.metrics;
    metrics.run = outcome.key.clone();
    let needs_counts = metrics.sparse_per_class.is_empty();
    let needs_quality = metrics.quality.is_none() && learning.teacher.is_none();
    if needs_counts || needs_quality {
        // Runs finished before these were recorded: count them once from the same (deterministic) labels
        // and add them to the run's metrics. (Rows on chosen components are newer than both records.)
        if matches!((&row.labels, learning.budget), (LabelSource::Less, LabelBudget::LessShare(_))) {
            bail!("run {} of row `{}` has no label counts or quality; remove it to retrain", outcome.key, row.name);
        }
        let scans: std::rc::Rc<dyn ScanSet> = match &learning.teacher {
            Some(t) => cache.multi_scan(env, sp, &row.labels, learning.budget, t, campaign)?,
            None => cache.get(env, sp, &row.labels, learning.budget, campaign)?,
        };
        if needs_counts {
            (metrics.sparse_per_class, metrics.propagated_per_class) = per_class_counts(&*scans, classes);
        }
        if needs_quality {
            metrics.quality = Some(label_quality(sp, &*scans)?);
        }
        crate::runs::upgrade_metrics(&outcome.dir, &metrics)?;
    }
    Ok(RowOutcome { metrics, key: outcome.key, dir: outcome.dir })
}

/// A row's metrics from the finished run `from` on the same training data, its weights scored on this
/// validation split: the weights (and a LESS row's chosen components) copied into `dir`, everything measured
/// on the training labels taken from `from`, the scores and intervals new, `weights.json` saying where the
/// weights came from; with the name of the run they came from.
fn score_weights_of(
    from: &Path,
    dir: &Path,
    tcfg: &TrainConfig,
    classes: usize,
    score: &dyn Fn(&Segmenter<PolarNet>) -> Result<(crate::eval::Confusion, crate::eval::Intervals)>,
) -> Result<(RowMetrics, String)> {
    let earlier: RowMetrics = finished_metrics(from)?;
    let (cfg, model) = load_run(from, classes)?;
    // The keys match but for the data's identity; a config that differs would be a key that does not hold.
    if cfg != *tcfg {
        bail!("{}: its training settings are not this row's; remove it or retrain", from.display());
    }
    let run = take_weights(from, dir)?;
    let (conf, intervals) = score(&model)?;
    let cpath = dir.join("confusion.json");
    std::fs::write(&cpath, serde_json::to_string(&conf)?).with_context(|| format!("writing {}", cpath.display()))?;
    Ok((
        RowMetrics { scores: conf.scores(), intervals: Some(intervals), curve: None, run: String::new(), ..earlier },
        run,
    ))
}

/// The metrics of the finished run folder `from`.
fn finished_metrics<M: serde::de::DeserializeOwned>(from: &Path) -> Result<M> {
    let path = from.join("metrics.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}", path.display()))
}

/// The weights of the finished run `from` copied into the run folder `dir` ([`WEIGHT_FILES`], each under a
/// temporary name first), with `weights.json` saying where they came from; returns the name of that run.
fn take_weights(from: &Path, dir: &Path) -> Result<String> {
    for name in WEIGHT_FILES {
        let src = from.join(name);
        if src.is_file() {
            let tmp = dir.join(format!(".{name}.tmp"));
            std::fs::copy(&src, &tmp).with_context(|| format!("copying {} into {}", src.display(), dir.display()))?;
            std::fs::rename(&tmp, dir.join(name)).with_context(|| format!("writing {}", dir.join(name).display()))?;
        }
    }
    let run = from.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
    let trained_wall_s = RunStore::new(from.parent().unwrap_or(from).to_path_buf()).timings(&run).map(|t| t.wall_s);
    let wpath = dir.join(WEIGHTS_FROM_FILE);
    std::fs::write(&wpath, serde_json::to_string_pretty(&WeightsFrom { run: run.clone(), trained_wall_s })?)
        .with_context(|| format!("writing {}", wpath.display()))?;
    Ok(run)
}

/// Every row of a training experiment, in file order, with the labels (and a teacher's fused clouds) of
/// `cache`, filled as rows need them: a sweep keeps one across the seeds of its tasks, whose labels do not
/// change with the training seed.
pub fn run_rows(
    env: &RowEnv,
    sp: &Splits,
    exp: &Experiment,
    path: &Path,
    cache: &mut LabelCache,
) -> Result<Vec<RowMetrics>> {
    if exp.rows.is_empty() {
        bail!("{}: a training target needs [[rows]]", path.display());
    }
    let mut done: HashMap<String, RowOutcome> = HashMap::new();
    let mut out = Vec::new();
    let earlier = same_training_keys(env.profile, &sp.data, exp, path)?;
    for (i, row) in exp.rows.iter().enumerate() {
        cache.retain(&needs(env.profile, &sp.data, exp, path, &exp.rows[i..])?);
        let o = run_row(env, sp, exp, path, row, cache, &done, earlier[i].as_deref())?;
        out.push(o.metrics.clone());
        done.insert(row.name.clone(), o);
    }
    Ok(out)
}

/// [`run_rows`] that leaves out (as `None`) the rows whose runs are not stored, for `env.stored_only`; every
/// other error stops it.
pub fn stored_rows(
    env: &RowEnv,
    sp: &Splits,
    exp: &Experiment,
    path: &Path,
    cache: &mut LabelCache,
) -> Result<Vec<Option<RowMetrics>>> {
    let mut done: HashMap<String, RowOutcome> = HashMap::new();
    let mut out = Vec::new();
    for (i, row) in exp.rows.iter().enumerate() {
        cache.retain(&needs(env.profile, &sp.data, exp, path, &exp.rows[i..])?);
        // A row that starts from, or is chosen by, a row left out is not stored either.
        let needs =
            row.distill.iter().flat_map(|d| [&d.student, &d.teacher]).chain(row.inloop.iter().map(|m| &m.model));
        if needs.into_iter().any(|n| !done.contains_key(n)) {
            out.push(None);
            continue;
        }
        match run_row(env, sp, exp, path, row, cache, &done, None) {
            Ok(o) => {
                out.push(Some(o.metrics.clone()));
                done.insert(row.name.clone(), o);
            }
            Err(e) if e.is_not_stored() => out.push(None),
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// Under `env.stored_only`, [`NotStored`] for the run (`target`, `key`, `seed`) unless it has finished. Checked
/// before the store is asked: it would wait on the lock of a run another process trains.
fn refuse_unstored(
    env: &RowEnv,
    store: &RunStore,
    target: &str,
    key: &impl serde::Serialize,
    seed: u64,
    row: &str,
) -> Result<()> {
    if env.stored_only {
        let run = crate::runs::run_key(target, key, seed);
        if !store.is_finished(&run) {
            return Err(NotStored { row: row.to_string(), run }.into());
        }
    }
    Ok(())
}

/// The labels of a LESS row under a share of LESS's clicks: components chosen at random, or by the model of
/// the row its `inloop` names (that row's own chosen components kept when `keep`, read from its run folder).
fn choose_components(
    env: &RowEnv,
    sp: &Splits,
    cache: &mut LabelCache,
    campaign: &CampaignConfig,
    share: f64,
    inloop_model: Option<(&InLoopSpec, &RowOutcome)>,
    classes: usize,
) -> Result<(Vec<TrainScan>, Selection)> {
    let Some((m, o)) = inloop_model else {
        return cache.components(env, sp, campaign, share, Chooser::Random);
    };
    let (mcfg, model) = load_run(&o.dir, classes)?;
    let kept = if m.keep {
        let spath = o.dir.join("selection.json");
        let text = std::fs::read_to_string(&spath)
            .with_context(|| format!("reading {} (the components row `{}` labeled)", spath.display(), m.model))?;
        let sel: Selection = serde_json::from_str(&text).with_context(|| format!("parsing {}", spath.display()))?;
        let (parts, _) = cache.parts(env, sp, campaign)?;
        Some(
            inloop::from_lists(&sel.components, &parts)
                .map_err(|e| RowError::Invalid(format!("{}: {e}", spath.display())))?,
        )
    } else {
        None
    };
    cache.components(
        env,
        sp,
        campaign,
        share,
        Chooser::Model { run: &o.key, model: &model, net: &mcfg.net, score: &m.score, kept },
    )
}

/// The contrastive pre-training of an active-labeling row (run once per network, dataset and settings; the
/// supervised run starts from its weights): its run key and folder.
fn pretrain_run(
    env: &RowEnv,
    sp: &Splits,
    a: &ActiveConfig,
    tcfg: &TrainConfig,
    classes: usize,
) -> Result<(String, PathBuf)> {
    let ptrain = pretrain_config(env.profile, a, tcfg);
    let steps = ptrain.steps;
    let key = pretrain_key(&sp.data, a, &ptrain, classes);
    let store = RunStore::new(env.runs.clone());
    // The rows that start from it are not stored unless it is: never pre-train to find out.
    refuse_unstored(env, &store, PRETRAIN_TARGET, &key, ptrain.seed, "contrastive pre-training")?;
    // It reads training scans only: on data whose validation split alone changed, the stored pre-training of
    // the same training data is the one this would train (see `RowData::same_training`).
    let earlier = sp.data.same_training.map(|identity| {
        let data = RowData { identity, same_training: None, campaign: sp.data.campaign.clone(), ..sp.data };
        env.runs.join(crate::runs::run_key(PRETRAIN_TARGET, &pretrain_key(&data, a, &ptrain, classes), ptrain.seed))
    });
    let earlier = earlier.filter(|d| has_weights(d));
    let o = store.get_or_run(PRETRAIN_TARGET, &key, ptrain.seed, |dir| -> Result<PretrainMetrics> {
        if let Some(from) = &earlier {
            let m: PretrainMetrics = finished_metrics(from)?;
            let run = take_weights(from, dir)?;
            (env.note)(&format!("pre-training: took the weights of run {run} (the same training data)"));
            return Ok(m);
        }
        let train = sp.train()?;
        let read = |s: usize, i: usize| -> std::result::Result<Vec<[f32; 4]>, TrainError> {
            Ok(train[s].read_scan(i)?.points)
        };
        let src = PairSource { poses: train.iter().map(|s| s.poses.as_slice()).collect(), read: &read };
        let pb = (env.progress)(0, "contrastive pre-training");
        let p = crate::active::pretrain(&src, classes, &ptrain, &a.contrastive, steps, dir, &pb)?;
        pb.finish_and_clear();
        let mean = |l: &[crate::train::StepLog], f: fn(&crate::train::StepLog) -> f64| {
            l.iter().map(f).sum::<f64>() / l.len().max(1) as f64
        };
        let n = p.log.len();
        Ok(PretrainMetrics {
            steps,
            first_loss: mean(&p.log[..n.min(20)], |e| e.loss),
            final_loss: mean(&p.log[n.saturating_sub(20)..], |e| e.loss),
            mean_pairs: mean(&p.log, |e| e.points as f64),
        })
    })?;
    if o.reused {
        (env.note)(&format!("pre-training: reusing run {}", o.key));
    }
    Ok((o.key, o.dir))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::DataSource;
    use crate::sim::SimConfig;

    fn repo(rel: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
    }

    fn no_data() -> std::result::Result<Dataset, Box<dyn std::error::Error + Send + Sync>> {
        Err("the rows must not read the data".into())
    }

    /// The run keys of a shipped experiment file's rows on `profile`, its synthetic dataset identified as
    /// `reproduce` identifies it (the simulator config's hash), at seed offset `seed`.
    pub(super) fn keys(rel: &str, profile: RunProfile, seed: u64) -> Vec<(String, String)> {
        let path = repo(rel);
        let exp = Experiment::load(&path).unwrap().with_seed(&path, profile, seed, true).unwrap();
        let d = &exp.datasets[0];
        let DataSource::Synthetic { flavour, edition } = d.data else { panic!("{rel}: synthetic data") };
        let sim = SimConfig::preset_edition(flavour, profile, edition.unwrap_or(crate::sim::SIM_VERSION)).unwrap();
        let identity = format!("synthetic:{}", sim.hash());
        let data = RowData {
            name: &d.name,
            identity: &identity,
            space: sim.label_space(),
            campaign: d.campaign.clone().unwrap_or_default(),
            open: &no_data,
            same_training: None,
        };
        let k = run_keys(profile, &data, &exp, &path).unwrap();
        exp.rows.iter().map(|r| r.name.clone()).zip(k).collect()
    }

    fn key_of(keys: &[(String, String)], row: &str) -> String {
        keys.iter().find(|(n, _)| n == row).unwrap_or_else(|| panic!("no row `{row}`")).1.clone()
    }

    #[test]
    fn a_row_two_files_declare_alike_is_one_run() {
        for profile in [RunProfile::Quick, RunProfile::Default] {
            let t4 = keys("ablations/table4.toml", profile, 0);
            let t7 = keys("experiments/table7.toml", profile, 0);
            let t2 = keys("experiments/table2.toml", profile, 0);
            let f2 = keys("experiments/fig2.toml", profile, 0);
            let single = key_of(&t4, "+ prototypes");
            assert_eq!(single, key_of(&t7, "single-scan (before)"));
            assert_eq!(single, key_of(&t2, "LESS 0.1%, single-scan"));
            assert_eq!(key_of(&t4, "multi-scan teacher"), key_of(&t7, "multi-scan teacher"));
            // The fine-tune's key holds its student's and teacher's, so it is shared only because they are.
            assert_eq!(key_of(&t4, "+ multi-scan distillation"), key_of(&t7, "single-scan (after)"));
            assert_eq!(key_of(&t4, "+ multi-scan distillation"), key_of(&t2, "ours, LESS 0.1%"));
            assert_eq!(key_of(&f2, "100% labels"), key_of(&t2, "ours, 100% labels"));
            // Rows that differ in one term are different runs.
            assert_ne!(key_of(&t4, "+ weak"), key_of(&t4, "+ propagated"));
        }
    }

    #[test]
    fn every_seed_offset_is_its_own_run_and_offset_zero_is_the_file() {
        let path = repo("ablations/table4.toml");
        let exp = Experiment::load(&path).unwrap();
        let s0 = keys("ablations/table4.toml", RunProfile::Default, 0);
        let s1 = keys("ablations/table4.toml", RunProfile::Default, 1);
        let s2 = keys("ablations/table4.toml", RunProfile::Default, 2);
        assert_eq!(s0.len(), exp.rows.len());
        let mut all: Vec<&String> = s0.iter().chain(&s1).chain(&s2).map(|(_, k)| k).collect();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 3 * exp.rows.len(), "24 distinct runs");
        // The same file and seed give the same keys.
        assert_eq!(s1, keys("ablations/table4.toml", RunProfile::Default, 1));
    }

    #[test]
    fn the_committed_learning_curve_runs_are_found_by_their_keys() {
        // reports/runs holds the curve's finished runs: a change to how keys are made would orphan them.
        for (name, key) in keys("experiments/curve.toml", RunProfile::Default, 0) {
            let metrics = repo("reports/runs").join(&key).join("metrics.json");
            assert!(metrics.is_file(), "row `{name}`: {} missing", metrics.display());
        }
    }

    #[test]
    fn stored_only_rows_read_no_data_and_leave_out_what_is_not_stored() {
        // Table 6 has a model in the loop, which starts from a contrastive pre-training: not trained either.
        for file in ["ablations/table4.toml", "experiments/table6.toml"] {
            stored_only_file(file);
        }
    }

    fn stored_only_file(file: &str) {
        let path = repo(file);
        let exp = Experiment::load(&path).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let notes = std::cell::RefCell::new(Vec::<String>::new());
        let note = |l: &str| notes.borrow_mut().push(l.to_string());
        let env = RowEnv {
            profile: RunProfile::Quick,
            runs: dir.path().join("runs"),
            stored_only: true,
            progress: &|_, _| indicatif::ProgressBar::hidden(),
            note: &note,
        };
        let sim =
            SimConfig::preset_edition(crate::sim::Flavour::Kitti, RunProfile::Quick, crate::sim::SIM_VERSION).unwrap();
        let data = RowData {
            name: "SemanticKITTI-like",
            identity: "synthetic:test",
            space: sim.label_space(),
            campaign: CampaignConfig::default(),
            open: &no_data,
            same_training: None,
        };
        let rows = stored_rows(&env, &Splits::new(data), &exp, &path, &mut LabelCache::default()).unwrap();
        assert_eq!(rows.len(), exp.rows.len());
        assert!(rows.iter().all(Option::is_none), "{file}");
        assert!(notes.borrow().is_empty(), "{file}: {:?}", notes.borrow());
        assert!(
            !dir.path().join("runs").exists() || std::fs::read_dir(dir.path().join("runs")).unwrap().next().is_none(),
            "{file}: a run was begun"
        );
        // Without stored_only the same rows need the data, and say which.
        let env = RowEnv { stored_only: false, ..env };
        let data = RowData {
            name: "SemanticKITTI-like",
            identity: "synthetic:test",
            space: sim.label_space(),
            campaign: CampaignConfig::default(),
            open: &no_data,
            same_training: None,
        };
        let err = run_rows(&env, &Splits::new(data), &exp, &path, &mut LabelCache::default()).unwrap_err();
        assert!(format!("{err}").contains("must not read the data"), "{err}");
    }

    #[test]
    fn label_sets_are_kept_only_while_a_later_row_reads_them() {
        let path = repo("ablations/table4.toml");
        let exp = Experiment::load(&path).unwrap();
        let sim = SimConfig::preset_edition(crate::sim::Flavour::Kitti, RunProfile::Default, crate::sim::SIM_VERSION)
            .unwrap();
        let data = RowData {
            name: "SemanticKITTI-like",
            identity: "synthetic:test",
            space: sim.label_space(),
            campaign: exp.datasets[0].campaign.clone().unwrap(),
            open: &no_data,
            same_training: None,
        };
        let sources = |from: usize| -> Vec<(LabelSource, bool)> {
            let mut v: Vec<_> = needs(RunProfile::Default, &data, &exp, &path, &exp.rows[from..])
                .unwrap()
                .into_iter()
                .map(|n| (n.source, n.teacher.is_some()))
                .collect();
            v.dedup();
            v.sort_by_key(|(s, t)| (format!("{s:?}"), *t));
            v.dedup();
            v
        };
        // Before the first row: random points, LESS's labels and the teacher's fused clouds of them.
        assert_eq!(
            sources(0),
            vec![(LabelSource::Less, false), (LabelSource::Less, true), (LabelSource::RandomPoints, false)]
        );
        // After it, random points are read by no later row; the distillation row (last) still reads the
        // teacher's clouds, though it is not a teacher itself.
        assert_eq!(sources(1), vec![(LabelSource::Less, false), (LabelSource::Less, true)]);
        assert_eq!(sources(exp.rows.len() - 1), vec![(LabelSource::Less, false), (LabelSource::Less, true)]);
        assert!(needs(RunProfile::Default, &data, &exp, &path, &[]).unwrap().is_empty());
    }

    #[test]
    fn a_context_names_what_failed_and_keeps_the_cause() {
        let e: Result<()> = Err(RowError::Invalid("bad".into())).with_context(|| "row `x`");
        let e = e.unwrap_err();
        assert_eq!(e.to_string(), "row `x`");
        assert_eq!(std::error::Error::source(&e).unwrap().to_string(), "bad");
        assert!(!e.is_not_stored());
        let n: Result<()> = Err(NotStored { row: "r".into(), run: "k".into() }).with_context(|| "target");
        assert!(n.unwrap_err().is_not_stored());
    }
}
