//! The training targets' common runner (Fig. 2, Table 4): label the training sequences once per label
//! source, train one network per row of the experiment file in its own run folder (checkpoints inside, so an
//! interrupted training resumes; a finished row is never retrained), and score it on the validation sequences.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use less_core::active::{ActiveConfig, ContrastiveConfig, PairSource, SelectionConfig};
use less_core::annotate::Clicks;
use less_core::campaign::{random_scan_plan, run_less, run_policy, run_selected, scan_sizes, Budget, CampaignConfig};
use less_core::classes::semantic;
use less_core::dataset::{DatasetError, Sequence};
use less_core::eval::Scores;
use less_core::experiment::{Experiment, InLoopSpec, LabelSource, RowSpec};
use less_core::inloop::{self, Choice, Part, ScoreConfig, Uncertainty};
use less_core::labels::{derive, LabelQuality, TrainingLabels};
use less_core::runs::RunStore;
use less_core::distill::{multi_scan, ScanRef, TeacherConfig};
use less_core::nn::model::{PolarNet, PolarNetConfig, Segmenter};
use less_core::learning::{LabelBudget, Learning};
use less_core::train::{load_run, predict_points, train_with, FusedScans, ScanSet, Start, Teacher, TrainConfig, TrainScan};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::Resolved;
use crate::{progress, Ctx};

/// What a trained row measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RowMetrics {
    pub scores: Scores,
    /// Points with a sparse (clicked or, for dense labels, ground-truth) label.
    pub sparse_points: u64,
    pub propagated_points: u64,
    pub weak_points: u64,
    pub training_points: u64,
    /// Mean loss of the last 20 steps.
    pub final_loss: f64,
    pub steps: usize,
    /// Sparse and propagated labels per class (index = training id; 0 unused).
    #[serde(default)]
    pub sparse_per_class: Vec<u64>,
    #[serde(default)]
    pub propagated_per_class: Vec<u64>,
    /// The training labels against the ground truth (single-scan rows; none for multi-scan rows).
    #[serde(default)]
    pub quality: Option<less_core::labels::LabelQuality>,
    /// 95% percentile bootstrap intervals of every class IoU and of mIoU over the validation scans
    /// ([`less_core::eval::bootstrap_iou`], 2000 resamples, seed 0). Runs trained before it have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intervals: Option<less_core::eval::Intervals>,
    /// The learning curve of a row with `eval_at`: its evaluations as it trained, the last at its end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curve: Option<Curve>,
    /// The run folder's name (its key), filled when the run is loaded; for `predict --run`.
    #[serde(skip)]
    pub run: String,
}

impl RowMetrics {
    pub fn sparse_share(&self) -> f64 {
        self.sparse_points as f64 / self.training_points.max(1) as f64
    }

    /// A share of the row's label quality (`f`, e.g. correct propagated labels) in percent; none for rows
    /// without a quality record or with nothing to share.
    pub fn quality_percent(&self, f: impl Fn(&LabelQuality) -> Option<f64>) -> Option<f64> {
        self.quality.as_ref().and_then(f).map(|v| 100.0 * v)
    }
}

/// A row's learning curve: its evaluations after the `eval_at` shares of its steps, and the wall time of the
/// training segments between them (evaluation excluded).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub points: Vec<CurvePoint>,
    pub segments: Vec<CurveSegment>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: usize,
    pub scores: Scores,
    pub intervals: less_core::eval::Intervals,
}

/// Steps trained in one uninterrupted call and the seconds it took.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveSegment {
    pub steps: usize,
    pub seconds: f64,
}

const CURVE_FILE: &str = "curve.json";

impl Curve {
    fn load(dir: &Path) -> Result<Curve> {
        let path = dir.join(CURVE_FILE);
        if !path.is_file() {
            return Ok(Curve::default());
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {} (delete it to evaluate the run's curve again)", path.display()))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(CURVE_FILE);
        let tmp = dir.join(format!("{CURVE_FILE}.tmp"));
        std::fs::write(&tmp, serde_json::to_string_pretty(self)?).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
    }

    /// Mean wall seconds per training step over the recorded segments. A segment killed before its end is
    /// not recorded, and the steps it had checkpointed are counted in no segment, so the mean over what was
    /// recorded stands in for those steps.
    pub fn seconds_per_step(&self) -> f64 {
        let (steps, s) = self.segments.iter().fold((0usize, 0.0), |(n, t), g| (n + g.steps, t + g.seconds));
        s / steps.max(1) as f64
    }

    /// Wall seconds per step of the fastest recorded segment of at least 10 steps (the mean when there is
    /// none): other work on the same cores only ever slows a segment, so the fastest is the closest to the
    /// run's own cost on an idle machine.
    pub fn fastest_seconds_per_step(&self) -> f64 {
        self.segments
            .iter()
            .filter(|g| g.steps >= 10)
            .map(|g| g.seconds / g.steps as f64)
            .reduce(f64::min)
            .unwrap_or_else(|| self.seconds_per_step())
    }
}

/// The note every report over trained rows carries on the quick profile.
pub fn quick_note(ctx: &Ctx) -> Vec<String> {
    if ctx.profile == less_core::sim::Profile::Quick {
        vec!["The quick profile is a smoke test: its numbers say nothing about the method.".into()]
    } else {
        vec![]
    }
}

/// A row's identity in the run store: everything its numbers depend on. (Fields that are absent for
/// single-scan rows are left out of the key, so adding them did not change the keys of earlier runs.)
#[derive(Serialize)]
pub struct RowKey<'a> {
    pub dataset: &'a str,
    pub identity: &'a str,
    pub labels: LabelSource,
    pub budget: LabelBudget,
    pub campaign: &'a CampaignConfig,
    pub train: &'a TrainConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub teacher: Option<&'a TeacherConfig>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distill: Option<DistillKey>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub active: Option<ActiveKey<'a>>,
    /// How the partition policies trim an overshoot of the budget: by whole components since session 4
    /// (single clicks before; those runs are not reused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub partition_trim: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inloop: Option<InLoopKey<'a>>,
    /// Every k-th validation scan scored (absent: all).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<std::num::NonZeroUsize>,
}

/// A model-in-the-loop row's inputs beyond a plain row: the run of the model that chose its components.
#[derive(Serialize)]
pub struct InLoopKey<'a> {
    pub model: String,
    pub keep: bool,
    pub score: &'a ScoreConfig,
}

/// Which components a LESS row under a `less-share` budget labels, as recorded in its run folder
/// (`selection.json`; a later model-in-the-loop round keeps them).
#[derive(Serialize, Deserialize)]
pub struct Selection {
    /// Clicks allowed: the share of LESS's clicks over the training set.
    pub budget: usize,
    pub clicks: usize,
    /// Clicks of the components kept from the model row's round.
    pub kept_clicks: usize,
    /// "random" or the model row's run key.
    pub chooser: String,
    /// Per sub-sequence of the training set (sequence by sequence), the labeled component ids.
    pub components: Vec<Vec<u32>>,
}

/// Who chooses the components of a `less-share` LESS row.
pub enum Chooser<'a> {
    /// Seeded uniform worths: LESS at a smaller budget.
    Random,
    /// A trained model's uncertainty and predicted rarity, keeping `kept` (an earlier round's components).
    Model { run: &'a str, model: &'a Segmenter<PolarNet>, net: &'a PolarNetConfig, score: &'a ScoreConfig, kept: Option<Vec<Vec<bool>>> },
}

/// An active-labeling row's inputs beyond a plain row: its pre-training run and how it selects.
#[derive(Serialize)]
pub struct ActiveKey<'a> {
    pub pretrain: String,
    pub selection: &'a SelectionConfig,
    pub fine_tune: bool,
}

/// The run-store identity of a contrastive pre-training: the network (from `train`, whose `steps` are the
/// pre-training's) and the pre-training settings.
#[derive(Serialize)]
struct PretrainKey<'a> {
    dataset: &'a str,
    identity: &'a str,
    classes: usize,
    train: &'a TrainConfig,
    contrastive: &'a ContrastiveConfig,
}

/// What a pre-training measured.
#[derive(Serialize, Deserialize)]
struct PretrainMetrics {
    steps: usize,
    /// Mean InfoNCE of the first and the last 20 steps.
    first_loss: f64,
    final_loss: f64,
    mean_pairs: f64,
}

/// The run store's target name for contrastive pre-trainings.
pub const PRETRAIN_TARGET: &str = "pretrain";

/// A distillation row's inputs: the run keys of its student and teacher.
#[derive(Serialize)]
pub struct DistillKey {
    pub student: String,
    pub teacher: String,
    pub temperature: f64,
}

/// A finished row: its metrics and its run folder.
pub struct RowOutcome {
    pub metrics: RowMetrics,
    pub key: String,
    pub dir: std::path::PathBuf,
}

/// The run store's target name for trained rows (shared by every training target, so the same row declared
/// by two experiment files is trained once).
pub const RUN_TARGET: &str = "train";

/// Training scans per label source, labelled once per invocation.
#[derive(Default)]
pub struct LabelCache {
    /// By (source, budget, campaign).
    scans: HashMap<(LabelSource, String, String), std::rc::Rc<Vec<TrainScan>>>,
    /// Multi-scan clouds (teacher inputs), per (label source, budget, teacher config, campaign).
    multi: HashMap<(LabelSource, String, String, String), std::rc::Rc<FusedScans>>,
    /// Clicks LESS spent per training sequence and sub-sequence (the `less-clicks` budget), per campaign.
    less_clicks: HashMap<String, Vec<Vec<usize>>>,
    /// LESS's pre-segmented sub-sequences of the training set (components and clicks), per campaign.
    parts: HashMap<String, std::rc::Rc<Vec<Part>>>,
}

fn truth_of(seq: &Sequence, i: usize, lut: &[u8]) -> Result<(Vec<[f32; 4]>, Vec<u8>), DatasetError> {
    let s = seq.read_scan(i)?;
    let t = s.labels.as_deref().unwrap_or(&[]).iter().map(|&w| lut[semantic(w) as usize]).collect();
    Ok((s.points, t))
}

/// The training and validation sequences of a dataset, opened the first time a run reads a scan: rows whose
/// runs are all stored are reported without the data (and without generating the synthetic benchmark).
pub struct Splits<'a> {
    r: &'a Resolved,
    pub space: less_core::LabelSpace,
    opened: std::cell::OnceCell<Opened>,
}

struct Opened {
    train: Vec<Sequence>,
    val: Vec<Sequence>,
}

impl Splits<'_> {
    fn opened(&self) -> Result<&Opened> {
        if self.opened.get().is_none() {
            let ds = self.r.open()?;
            // Training and validation need ground truth: a split sequence that is missing or unlabelled is an error.
            let pick = |ids: &[String], split: &str| -> Result<Vec<Sequence>> {
                ds.labelled_sequences(ids).with_context(|| format!("{}: the {split} sequences", self.r.name))
            };
            let (train, val) = (pick(&ds.info.train, "training")?, pick(&ds.info.val, "validation")?);
            if train.is_empty() || val.is_empty() {
                bail!("{}: needs training and validation sequences", self.r.name);
            }
            let _ = self.opened.set(Opened { train, val });
        }
        Ok(self.opened.get().expect("set above"))
    }

    pub fn train(&self) -> Result<&[Sequence]> {
        Ok(&self.opened()?.train)
    }

    pub fn val(&self) -> Result<&[Sequence]> {
        Ok(&self.opened()?.val)
    }
}

pub fn splits(r: &Resolved) -> Result<Splits<'_>> {
    Ok(Splits { r, space: r.declared()?.space, opened: std::cell::OnceCell::new() })
}

/// The training scans of one annotated sub-sequence, labels derived from its clicks (and, for LESS and the
/// partition policies, from its components: weak and propagated labels; point and scan policies have none).
/// Returns how many scans it added.
fn push_labelled(out: &mut Vec<TrainScan>, seq: &Sequence, a: &less_core::campaign::Annotated) -> Result<usize> {
    let comp = a.components.as_ref().map(|c| (c.id.as_slice(), c.len()));
    let labels = derive(&a.cloud, comp, &a.clicks);
    let n = labels.len();
    for l in labels {
        out.push(TrainScan::new(seq.read_scan(l.scan)?.points, l));
    }
    Ok(n)
}

impl LabelCache {
    /// LESS labels of every training scan, and the clicks LESS spent per sub-sequence.
    fn less(&mut self, sp: &Splits, cfg: &CampaignConfig) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (LabelSource::Less, String::new(), serde_json::to_string(cfg)?);
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let space = sp.space;
        let pb = progress(0, "labelling (LESS)");
        let mut out = Vec::new();
        let mut clicks = Vec::new();
        let mut parts = Vec::new();
        for (si, seq) in sp.train()?.iter().enumerate() {
            let mut per_seq = Vec::new();
            run_less::<anyhow::Error>(seq, space, cfg, &pb, |a| {
                per_seq.push(a.clicks.len());
                push_labelled(&mut out, seq, &a)?;
                parts.push(Part::from_annotated(si, &a).expect("LESS has components"));
                Ok(())
            })?;
            clicks.push(per_seq);
        }
        pb.finish_and_clear();
        self.less_clicks.insert(key.2.clone(), clicks);
        self.parts.insert(key.2.clone(), std::rc::Rc::new(parts));
        let rc = std::rc::Rc::new(out);
        self.scans.insert(key, rc.clone());
        Ok(rc)
    }

    /// The clicks a budgeted policy may spend per training sequence and sub-sequence.
    fn budgets(&mut self, sp: &Splits, budget: LabelBudget, cfg: &CampaignConfig) -> Result<Vec<Vec<usize>>> {
        Ok(match budget {
            LabelBudget::Share(share) => sp
                .train()?
                .iter()
                .map(|seq| {
                    let sizes = scan_sizes(seq)?;
                    Ok(less_core::fuse::subsequences(seq.len(), cfg.fused_scans)
                        .into_iter()
                        .map(|r| (share * sizes[r].iter().sum::<usize>() as f64).round() as usize)
                        .collect())
                })
                .collect::<Result<_>>()?,
            LabelBudget::LessClicks => {
                let key = serde_json::to_string(cfg)?;
                if !self.less_clicks.contains_key(&key) {
                    self.less(sp, cfg)?;
                }
                self.less_clicks[&key].clone()
            }
            LabelBudget::LessShare(f) => self
                .budgets(sp, LabelBudget::LessClicks, cfg)?
                .into_iter()
                .map(|v| v.into_iter().map(|n| (f * n as f64).round() as usize).collect())
                .collect(),
        })
    }

    /// LESS's pre-segmented training sub-sequences under `cfg` and their LESS-labelled scans (same order).
    pub fn parts(&mut self, sp: &Splits, cfg: &CampaignConfig) -> Result<(std::rc::Rc<Vec<Part>>, std::rc::Rc<Vec<TrainScan>>)> {
        let less = self.less(sp, cfg)?;
        Ok((self.parts[&serde_json::to_string(cfg)?].clone(), less))
    }

    /// LESS labels on the whole components `chooser` picks under `share` of LESS's clicks over the training
    /// set ([`inloop::choose`]), and what was picked. Not cached: each row chooses once, inside its run.
    pub fn components(&mut self, sp: &Splits, cfg: &CampaignConfig, share: f64, chooser: Chooser<'_>) -> Result<(Vec<TrainScan>, Selection)> {
        let (parts, less) = self.parts(sp, cfg)?;
        let costs: Vec<Vec<u32>> = parts.iter().map(|p| p.costs()).collect();
        let total: usize = parts.iter().map(|p| p.clicks.len()).sum();
        let budget = (share * total as f64).round() as usize;
        // The LESS scans follow the parts: part j's scans are the next `scan_ids.len()` of them.
        let mut first = Vec::with_capacity(parts.len());
        let mut at = 0;
        for p in parts.iter() {
            first.push(at);
            at += p.scan_ids.len();
        }
        if at != less.len() {
            bail!("{} LESS scans for {at} scans in the sub-sequences", less.len());
        }
        let (worths, kept, chooser_name) = match chooser {
            Chooser::Random => (inloop::random_worths(&parts, less_core::campaign::subsequence_seed(cfg.seed, "random-components", 0)), None, "random".to_string()),
            Chooser::Model { run, model, net, score, kept } => {
                let classes = sp.space.num_classes();
                let pb = progress(parts.len() as u64, "model in the loop: predicting the training scans");
                let mut unc = Vec::with_capacity(parts.len());
                let mut counts = vec![0u64; classes + 1];
                for (j, p) in parts.iter().enumerate() {
                    let mut u = Uncertainty::default();
                    for s in &less[first[j]..first[j] + p.scan_ids.len()] {
                        u.extend_from_log_probs(&less_core::train::log_probs_points(model, net, &s.points)?, classes);
                    }
                    if u.entropy.len() != p.ids.len() {
                        bail!("sub-sequence {j}: {} predictions for {} fused points", u.entropy.len(), p.ids.len());
                    }
                    inloop::predicted_counts(p, &u, &mut counts);
                    unc.push(u);
                    pb.inc(1);
                }
                pb.finish_and_clear();
                let rarity = inloop::rarity(&counts);
                let worths = parts.iter().zip(&unc).map(|(p, u)| inloop::worths(p, u, &rarity, score)).collect();
                (worths, kept, run.to_string())
            }
        };
        let Choice { chosen, clicks, kept_clicks } = inloop::choose(&costs, &worths, kept.as_deref(), budget);
        let mut out = Vec::with_capacity(less.len());
        for (j, p) in parts.iter().enumerate() {
            for (k, l) in p.labels(&chosen[j]).into_iter().enumerate() {
                out.push(TrainScan::new(less[first[j] + k].points.clone(), l));
            }
        }
        Ok((out, Selection { budget, clicks, kept_clicks, chooser: chooser_name, components: inloop::to_lists(&chosen) }))
    }

    /// The training scans labelled by active selection: on every sub-sequence, the points that
    /// [`less_core::active::select`] picks from the features of the pre-trained `model`, at `budget`.
    pub fn active(
        &mut self,
        sp: &Splits,
        budget: LabelBudget,
        cfg: &CampaignConfig,
        (pretrain, model, net): (&str, &Segmenter<PolarNet>, &PolarNetConfig),
        selection: &SelectionConfig,
    ) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (LabelSource::Active, format!("{budget:?} {pretrain} {}", serde_json::to_string(selection)?), serde_json::to_string(cfg)?);
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let budgets = self.budgets(sp, budget, cfg)?;
        let space = sp.space;
        let pb = progress(0, "active selection (features, k-means)");
        let d = net.projection;
        let mut out = Vec::new();
        for (seq, budgets) in sp.train()?.iter().zip(&budgets) {
            let select = |cloud: &less_core::fuse::FusedCloud, truth: &[u8], budget: usize, key: u64| -> Result<Clicks> {
                let mut x = vec![0f32; cloud.len() * d];
                for k in 0..cloud.n_scans() {
                    let f = less_core::active::features(model, net, &seq.read_scan(cloud.scan_ids[k])?.points)?;
                    for i in cloud.scan_slice(k) {
                        let j = cloud.index[i] as usize;
                        x[i * d..(i + 1) * d].copy_from_slice(&f[j * d..(j + 1) * d]);
                    }
                }
                let eligible: Vec<u32> = (0..cloud.len() as u32).filter(|&i| truth[i as usize] != 0).collect();
                let picked = less_core::active::select(&x, d, &eligible, budget, selection, key)?;
                Ok(Clicks::sorted(picked.iter().map(|&i| (i, truth[i as usize])).collect()))
            };
            run_selected::<anyhow::Error>(seq, space, cfg, budgets, &pb, select, |a| {
                push_labelled(&mut out, seq, &a)?;
                Ok(())
            })?;
        }
        pb.finish_and_clear();
        let rc = std::rc::Rc::new(out);
        self.scans.insert(key, rc.clone());
        Ok(rc)
    }

    /// The training scans with the labels of `source` under `budget`.
    pub fn get(&mut self, sp: &Splits, source: LabelSource, budget: LabelBudget, cfg: &CampaignConfig) -> Result<std::rc::Rc<Vec<TrainScan>>> {
        let key = (source, format!("{budget:?}"), serde_json::to_string(cfg)?);
        if source == LabelSource::Less {
            if let LabelBudget::LessShare(_) = budget.normalized() {
                bail!("LESS under a share of its clicks labels chosen components: LabelCache::components");
            }
            return self.less(sp, cfg);
        }
        if source == LabelSource::Active {
            bail!("active labels need a pre-trained model: LabelCache::active");
        }
        if let Some(s) = self.scans.get(&key) {
            return Ok(s.clone());
        }
        let space = sp.space;
        let lut = space.lut();
        let total_scans: usize = sp.train()?.iter().map(|s| s.len()).sum();
        let pb = progress(total_scans as u64, &format!("labelling ({source:?})"));
        let mut out = Vec::new();
        match source.policy() {
            None => {
                for seq in sp.train()? {
                    for i in 0..seq.len() {
                        let (points, t) = truth_of(seq, i, &lut)?;
                        let n = t.len();
                        out.push(TrainScan::new(points, TrainingLabels { scan: i, sparse: t, weak: vec![0; n], propagated: vec![0; n] }));
                        pb.inc(1);
                    }
                }
            }
            Some(policy) => {
                let budgets = self.budgets(sp, budget, cfg)?;
                let total: usize = budgets.iter().flatten().sum();
                let plan = random_scan_plan(sp.train()?, total, cfg.seed)?;
                for (seq, budgets) in sp.train()?.iter().zip(&budgets) {
                    let budget = Budget { per_subsequence: budgets, scan_plan: &plan };
                    run_policy::<anyhow::Error>(seq, space, cfg, &policy, budget, &indicatif::ProgressBar::hidden(), |a| {
                        let n = push_labelled(&mut out, seq, &a)?;
                        pb.inc(n as u64);
                        Ok(())
                    })?;
                }
            }
        }
        pb.finish_and_clear();
        let rc = std::rc::Rc::new(out);
        self.scans.insert(key, rc.clone());
        Ok(rc)
    }
}

impl LabelCache {
    /// The teacher's training clouds: every labelled training scan (LESS or dense labels) fused with its
    /// neighbours in time, labels travelling with their points, in the order of [`LabelCache::get`]'s scans
    /// (each cloud keeps only the other scans' points beside the shared single scans: [`FusedScans`]).
    pub fn multi_scan(&mut self, sp: &Splits, source: LabelSource, budget: LabelBudget, tcfg: &TeacherConfig, cfg: &CampaignConfig) -> Result<std::rc::Rc<FusedScans>> {
        if !matches!(source, LabelSource::Less | LabelSource::Dense) {
            bail!("multi-scan (teacher) rows need labels = \"less\" or \"dense\" (every training scan labelled), not {source:?}");
        }
        let key = (source, format!("{budget:?}"), serde_json::to_string(tcfg)?, serde_json::to_string(cfg)?);
        if let Some(m) = self.multi.get(&key) {
            return Ok(m.clone());
        }
        let singles = self.get(sp, source, budget, cfg)?;
        let pb = progress(singles.len() as u64, "fusing teacher inputs");
        let mut others = Vec::with_capacity(singles.len());
        let mut start = 0;
        for seq in sp.train()? {
            // The scans of a sequence are contiguous and in scan order.
            let own = singles.get(start..start + seq.len()).with_context(|| format!("sequence {}: fewer labelled scans than the sequence holds", seq.id))?;
            if own.iter().enumerate().any(|(i, s)| s.labels.scan != i) {
                bail!("sequence {}: {source:?} labels are not in scan order", seq.id);
            }
            let fused: Vec<TrainScan> = (0..seq.len())
                .into_par_iter()
                .map(|t| {
                    let m = multi_scan(&seq.poses, &seq.times, t, |k| ScanRef { points: &own[k].points, labels: Some(&own[k].labels) }, tcfg);
                    pb.inc(1);
                    TrainScan::others_of(m, t)
                })
                .collect();
            others.extend(fused);
            start += seq.len();
        }
        pb.finish_and_clear();
        let rc = std::rc::Rc::new(FusedScans::new(singles, others)?);
        self.multi.insert(key, rc.clone());
        Ok(rc)
    }
}

/// The validation scans as the teacher sees them: each fused with its neighbours (no labels), the ground truth
/// of the centre scan for its first points.
fn validation_multi(sp: &Splits, tcfg: &TeacherConfig, every: usize) -> Result<Vec<(Vec<[f32; 5]>, usize, Vec<u8>)>> {
    let lut = sp.space.lut();
    let mut out = Vec::new();
    for seq in sp.val()? {
        // Only the scans the scored clouds fuse are read: all 2,000 of a default validation drive would hold
        // about 4 GB beside the teacher's training set.
        let mut scans: Vec<Option<(Vec<[f32; 4]>, Vec<u8>)>> = (0..seq.len()).map(|_| None).collect();
        for t in (0..seq.len()).step_by(every) {
            for k in less_core::distill::neighbours(&seq.times, t, tcfg) {
                if scans[k].is_none() {
                    scans[k] = Some(truth_of(seq, k, &lut)?);
                }
            }
        }
        let read = |k: usize| scans[k].as_ref().expect("every neighbour of a scored scan is read");
        let fused: Vec<_> = (0..seq.len())
            .into_par_iter()
            .filter(|t| t % every == 0)
            .map(|t| {
                let m = multi_scan(&seq.poses, &seq.times, t, |k| ScanRef { points: &read(k).0, labels: None }, tcfg);
                (m.points, m.center, read(t).1.clone())
            })
            .collect();
        out.extend(fused);
    }
    Ok(out)
}

/// Every `every`-th validation scan of each sequence with its ground truth (training ids).
fn validation(sp: &Splits, every: usize) -> Result<Vec<(Vec<[f32; 4]>, Vec<u8>)>> {
    let lut = sp.space.lut();
    let mut val = Vec::new();
    for seq in sp.val()? {
        for i in (0..seq.len()).step_by(every) {
            val.push(truth_of(seq, i, &lut)?);
        }
    }
    Ok(val)
}

/// Sparse and propagated labels per training id (index 0, the ignore class, left 0).
fn per_class_counts(scans: &dyn ScanSet, classes: usize) -> (Vec<u64>, Vec<u64>) {
    let (mut sparse, mut prop) = (vec![0u64; classes + 1], vec![0u64; classes + 1]);
    for j in 0..scans.len() {
        let s = scans.scan(j);
        for i in 0..s.points.len() {
            sparse[s.labels.sparse[i] as usize] += 1;
            prop[s.labels.propagated[i] as usize] += 1;
        }
    }
    sparse[0] = 0;
    prop[0] = 0;
    (sparse, prop)
}

/// The training scans' labels against their ground truth. Single-scan label sets hold every scan of every
/// training sequence, sequence by sequence in scan order, so the scan numbers restart where a sequence does.
fn label_quality(sp: &Splits, scans: &dyn ScanSet) -> Result<LabelQuality> {
    let lut = sp.space.lut();
    let mut q = LabelQuality::default();
    let (mut s, mut prev): (usize, Option<usize>) = (0, None);
    for j in 0..scans.len() {
        let t = scans.scan(j);
        if prev.is_some_and(|p| t.labels.scan <= p) {
            s += 1;
        }
        prev = Some(t.labels.scan);
        let seq = sp.train()?.get(s).with_context(|| "label quality: more label sequences than training sequences")?;
        let (_, truth) = truth_of(seq, t.labels.scan, &lut)?;
        if truth.len() != t.labels.sparse.len() {
            bail!("sequence {} scan {}: {} labels for {} ground-truth points", seq.id, t.labels.scan, t.labels.sparse.len(), truth.len());
        }
        q.add(&t.labels, &truth);
    }
    Ok(q)
}

/// Train and score one row (reusing its finished run when there is one); `done` holds the rows above it.
/// A row `reproduce --stored` needs whose run has not finished: it is left out, never trained.
#[derive(Debug)]
pub struct NotStored {
    pub row: String,
    pub run: String,
}

impl std::fmt::Display for NotStored {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "row `{}`: run {} is not stored (--stored never trains)", self.row, self.run)
    }
}

impl std::error::Error for NotStored {}

pub fn run_row(
    ctx: &Ctx,
    r: &Resolved,
    sp: &Splits,
    exp: &Experiment,
    path: &Path,
    row: &RowSpec,
    cache: &mut LabelCache,
    done: &HashMap<String, RowOutcome>,
) -> Result<RowOutcome> {
    let mut learning: Learning = exp.row_learning(path, row, ctx.profile)?;
    learning.budget = learning.budget.normalized();
    let mut tcfg = learning.train.clone();
    tcfg.steps = learning.steps_for(ctx.profile);
    let campaign = exp.row_campaign(path, row, &r.campaign.clone().unwrap_or_default())?;
    let above = |name: &str| done.get(name).with_context(|| format!("row `{}` needs row `{name}` above it", row.name));
    let distill = match &row.distill {
        Some(d) => Some((d, above(&d.student)?, above(&d.teacher)?)),
        None => None,
    };
    let space = sp.space;
    let classes = space.num_classes();
    let pretrained = match &learning.active {
        Some(a) => Some(pretrain_run(ctx, r, sp, a, &tcfg, classes)?),
        None => None,
    };
    let inloop_model = match &row.inloop {
        Some(m) => Some((m, above(&m.model)?)),
        None => None,
    };
    let key = RowKey {
        inloop: inloop_model.map(|(m, o)| InLoopKey { model: o.key.clone(), keep: m.keep, score: &m.score }),
        partition_trim: matches!(row.labels, LabelSource::UniformGrid | LabelSource::Geometric).then_some("whole-components"),
        active: learning.active.as_ref().zip(pretrained.as_ref()).map(|(a, (k, _))| ActiveKey {
            pretrain: k.clone(),
            selection: &a.selection,
            fine_tune: a.fine_tune,
        }),
        dataset: &r.name,
        identity: &r.identity,
        labels: row.labels,
        budget: learning.budget,
        campaign: &campaign,
        train: &tcfg,
        teacher: learning.teacher.as_ref(),
        distill: distill.map(|(d, s, t)| DistillKey { student: s.key.clone(), teacher: t.key.clone(), temperature: d.temperature }),
        eval_every: learning.eval_every,
    };
    let store = RunStore::new(ctx.out.join("runs"));
    if ctx.stored_only {
        // Checked before the store is asked: it would wait on the lock of a run another process trains.
        let run = less_core::runs::run_key(RUN_TARGET, &key, tcfg.seed);
        if !ctx.out.join("runs").join(&run).join("metrics.json").is_file() {
            return Err(NotStored { row: row.name.clone(), run }.into());
        }
    }
    let outcome = store.get_or_run(RUN_TARGET, &key, tcfg.seed, |dir| -> Result<RowMetrics> {
        let scans: std::rc::Rc<dyn ScanSet> = match &learning.teacher {
            Some(t) => cache.multi_scan(sp, row.labels, learning.budget, t, &campaign).with_context(|| format!("row `{}`", row.name))?,
            None => match (&learning.active, &pretrained) {
                (Some(a), Some((pkey, pdir))) => {
                    let (pcfg, model) = load_run(pdir, classes)?;
                    cache.active(sp, learning.budget, &campaign, (pkey, &model, &pcfg.net), &a.selection)?
                }
                _ => match (row.labels, learning.budget) {
                    (LabelSource::Less, LabelBudget::LessShare(share)) => {
                        let (scans, selection) = choose_components(sp, cache, &campaign, share, inloop_model, classes)?;
                        let spath = dir.join("selection.json");
                        std::fs::write(&spath, serde_json::to_string(&selection)?).with_context(|| format!("writing {}", spath.display()))?;
                        eprintln!(
                            "{}: row `{}`: {} of {} clicks on chosen components ({} kept), chosen by {}",
                            exp.target, row.name, selection.clicks, selection.budget, selection.kept_clicks, selection.chooser
                        );
                        std::rc::Rc::new(scans)
                    }
                    _ => cache.get(sp, row.labels, learning.budget, &campaign)?,
                },
            },
        };
        let count = |f: &dyn Fn(&TrainingLabels, usize) -> bool| -> u64 {
            (0..scans.len()).map(|j| { let s = scans.scan(j); (0..s.points.len()).filter(|&i| f(&s.labels, i)).count() as u64 }).sum()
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
        let pb = progress(0, &format!("training `{}`", row.name));
        // Where training starts: fresh, from the pre-trained network (active labeling fine-tunes it, CSC's
        // protocol, unless told otherwise), or from the student with its teacher (distillation).
        let teacher = match distill {
            None => None,
            Some((d, _, teacher)) => {
                let tl = exp.row_learning(path, exp.rows.iter().find(|r| r.name == d.teacher).expect("checked at parse"), ctx.profile)?;
                let tc = tl.teacher.as_ref().expect("checked at parse");
                let teacher_row = exp.rows.iter().find(|r| r.name == d.teacher).expect("checked at parse");
                // The teacher's extra points are matched to the student's scans by position in the list: both
                // must be the same labelled scans.
                if row.labels != teacher_row.labels {
                    bail!("row `{}`: a distillation row needs the teacher's labels ({:?}), not {:?}", row.name, teacher_row.labels, row.labels);
                }
                let fused = cache.multi_scan(sp, teacher_row.labels, tl.budget, tc, &campaign)?;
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
        // Each scored validation scan's confusion, then their sum, and the intervals over the scans.
        let every = learning.eval_every.map_or(1, |k| k.get());
        let score = |model: &Segmenter<PolarNet>| -> Result<(less_core::eval::Confusion, less_core::eval::Intervals)> {
            let per_scan: Vec<less_core::eval::Confusion> = match &learning.teacher {
                None => validation(sp, every)?
                    .iter()
                    .map(|(pts, truth)| {
                        let mut c = less_core::eval::Confusion::new(classes);
                        c.add(&predict_points(model, &tcfg.net, pts)?, truth);
                        Ok(c)
                    })
                    .collect::<Result<_>>()?,
                Some(t) => validation_multi(sp, t, every)?
                    .iter()
                    .map(|(pts, center, truth)| {
                        let batch = tcfg.net.batch(&[pts], &candle_core::Device::Cpu)?;
                        let pred = model.predict(&batch)?;
                        let mut c = less_core::eval::Confusion::new(classes);
                        c.add(&pred[..*center], truth);
                        Ok(c)
                    })
                    .collect::<Result<_>>()?,
            };
            let mut conf = less_core::eval::Confusion::new(classes);
            per_scan.iter().for_each(|c| conf.merge(c));
            let counts: Vec<less_core::eval::ScanCounts> = per_scan.iter().map(less_core::eval::ScanCounts::of).collect();
            Ok((conf, less_core::eval::bootstrap_iou(&counts, less_core::eval::BOOTSTRAP_RESAMPLES, 0, 0.95)))
        };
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
            let done = less_core::checkpoint::checkpoint_log(dir)?.map_or(0, |(step, _)| step);
            let t0 = std::time::Instant::now();
            let t = train_with(&*scans, classes, &tcfg, dir, until, &start, &pb)?;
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
        eprintln!("{}: row `{}`: reusing run {}", exp.target, row.name, outcome.key);
    }
    let mut metrics = outcome.metrics;
    metrics.run = outcome.key.clone();
    let needs_counts = metrics.sparse_per_class.is_empty();
    let needs_quality = metrics.quality.is_none() && learning.teacher.is_none();
    if needs_counts || needs_quality {
        // Runs finished before these were recorded: count them once from the same (deterministic) labels
        // and add them to the run's metrics. (Rows on chosen components are newer than both records.)
        if matches!((row.labels, learning.budget), (LabelSource::Less, LabelBudget::LessShare(_))) {
            bail!("run {} of row `{}` has no label counts or quality; remove it to retrain", outcome.key, row.name);
        }
        let scans: std::rc::Rc<dyn ScanSet> = match &learning.teacher {
            Some(t) => cache.multi_scan(sp, row.labels, learning.budget, t, &campaign)?,
            None => cache.get(sp, row.labels, learning.budget, &campaign)?,
        };
        if needs_counts {
            (metrics.sparse_per_class, metrics.propagated_per_class) = per_class_counts(&*scans, classes);
        }
        if needs_quality {
            metrics.quality = Some(label_quality(sp, &*scans)?);
        }
        less_core::runs::upgrade_metrics(&outcome.dir, &metrics)?;
    }
    Ok(RowOutcome { metrics, key: outcome.key, dir: outcome.dir })
}

/// The labels of a LESS row under a share of LESS's clicks: components chosen at random, or by the model of
/// the row its `inloop` names (that row's own chosen components kept when `keep`, read from its run folder).
fn choose_components(
    sp: &Splits,
    cache: &mut LabelCache,
    campaign: &CampaignConfig,
    share: f64,
    inloop_model: Option<(&InLoopSpec, &RowOutcome)>,
    classes: usize,
) -> Result<(Vec<TrainScan>, Selection)> {
    let Some((m, o)) = inloop_model else {
        return cache.components(sp, campaign, share, Chooser::Random);
    };
    let (mcfg, model) = load_run(&o.dir, classes)?;
    let kept = if m.keep {
        let spath = o.dir.join("selection.json");
        let text = std::fs::read_to_string(&spath).with_context(|| format!("reading {} (the components row `{}` labeled)", spath.display(), m.model))?;
        let sel: Selection = serde_json::from_str(&text).with_context(|| format!("parsing {}", spath.display()))?;
        let (parts, _) = cache.parts(sp, campaign)?;
        Some(inloop::from_lists(&sel.components, &parts).map_err(|e| anyhow::anyhow!("{}: {e}", spath.display()))?)
    } else {
        None
    };
    cache.components(sp, campaign, share, Chooser::Model { run: &o.key, model: &model, net: &mcfg.net, score: &m.score, kept })
}

/// The contrastive pre-training of an active-labeling row (run once per network, dataset and settings; the
/// supervised run starts from its weights): its run key and folder.
fn pretrain_run(ctx: &Ctx, r: &Resolved, sp: &Splits, a: &ActiveConfig, tcfg: &TrainConfig, classes: usize) -> Result<(String, std::path::PathBuf)> {
    let steps = a.steps.get(ctx.profile);
    let ptrain = TrainConfig { steps, ..tcfg.clone() };
    let key = PretrainKey { dataset: &r.name, identity: &r.identity, classes, train: &ptrain, contrastive: &a.contrastive };
    let store = RunStore::new(ctx.out.join("runs"));
    let o = store.get_or_run(PRETRAIN_TARGET, &key, ptrain.seed, |dir| -> Result<PretrainMetrics> {
        let train = sp.train()?;
        let read = |s: usize, i: usize| -> Result<Vec<[f32; 4]>, less_core::train::TrainError> { Ok(train[s].read_scan(i)?.points) };
        let src = PairSource { poses: train.iter().map(|s| s.poses.as_slice()).collect(), read: &read };
        let pb = progress(0, "contrastive pre-training");
        let p = less_core::active::pretrain(&src, classes, &ptrain, &a.contrastive, steps, dir, &pb)?;
        pb.finish_and_clear();
        let mean = |l: &[less_core::train::StepLog], f: fn(&less_core::train::StepLog) -> f64| l.iter().map(f).sum::<f64>() / l.len().max(1) as f64;
        let n = p.log.len();
        Ok(PretrainMetrics {
            steps,
            first_loss: mean(&p.log[..n.min(20)], |e| e.loss),
            final_loss: mean(&p.log[n.saturating_sub(20)..], |e| e.loss),
            mean_pairs: mean(&p.log, |e| e.points as f64),
        })
    })?;
    if o.reused {
        eprintln!("pre-training: reusing run {}", o.key);
    }
    Ok((o.key, o.dir))
}

/// A training target's experiment file (`FOLDER/TARGET.toml`) and the one dataset it is measured on.
pub fn load_single(ctx: &Ctx, folder: &str, target: &str) -> Result<(std::path::PathBuf, Experiment, Resolved)> {
    let path = ctx.experiment_file(folder, target);
    let exp = Experiment::load(&path)?;
    let r = load_single_resolved(ctx, &exp, &path)?;
    Ok((path, exp, r))
}

/// The one dataset a training experiment is measured on.
pub fn load_single_resolved(ctx: &Ctx, exp: &Experiment, path: &Path) -> Result<Resolved> {
    let mut resolved = crate::data::resolve(exp, ctx)?;
    if resolved.len() != 1 {
        bail!("{}: {} is measured on one dataset", path.display(), exp.target);
    }
    Ok(resolved.pop().expect("one dataset"))
}

/// The meta block of a report over trained rows: profile, commit, dataset, and per row its label counts,
/// steps, final loss, mIoU and run (auxiliary rows, absent from the tables, included).
pub fn rows_meta(ctx: &Ctx, exp: &Experiment, path: &Path, rows: &[RowMetrics], r: &Resolved) -> Result<std::collections::BTreeMap<String, String>> {
    let mut meta = target_meta(ctx, exp, path, r)?;
    for (row, m) in exp.rows.iter().zip(rows) {
        meta.insert(
            format!("row: {}", row.name),
            format!(
                "{} sparse, {} propagated, {} weak of {} training points; {} steps; final loss {:.3}; mIoU {:.1}{}; run {}",
                m.sparse_points,
                m.propagated_points,
                m.weak_points,
                m.training_points,
                m.steps,
                m.final_loss,
                100.0 * m.scores.miou,
                m.intervals.as_ref().map(|ci| format!(" over {} validation scans", ci.scans)).unwrap_or_default(),
                m.run
            ),
        );
    }
    Ok(meta)
}

/// Supplement S.1's training settings, as a report names them beside the recipe its rows trained with.
pub const PAPER_RECIPE: &str =
    "Adam, lr 1e-3 decayed to 1e-4; weighted cross-entropy; batch 12 single scans (8 multi-scan), every point of each scan";

/// The meta every training target's report opens with: profile, commit, dataset and `training recipe`, what
/// every row of `exp` starts from on `ctx.profile` (a row's own `set` may change it, as the fine-tunes' lr
/// 1e-4 does) beside supplement S.1's settings, so a reader sees each deviation from the paper in the report.
pub fn target_meta(ctx: &Ctx, exp: &Experiment, path: &Path, r: &Resolved) -> Result<std::collections::BTreeMap<String, String>> {
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("profile".into(), ctx.profile.name().to_string());
    meta.insert("commit".into(), crate::data::commit());
    meta.insert("dataset".into(), crate::data::describe(r));
    if let Some(l) = exp.base_learning(path, ctx.profile)? {
        meta.insert("training recipe".into(), format!("{} (supplement S.1: {PAPER_RECIPE})", l.train.recipe_summary()));
    }
    Ok(meta)
}

/// [`run_rows`] that leaves out (as `None`) the rows whose runs are not stored, under `reproduce --stored`;
/// every other error stops it.
pub fn stored_rows(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path) -> Result<Vec<Option<RowMetrics>>> {
    let sp = splits(r)?;
    let mut cache = LabelCache::default();
    let mut done: HashMap<String, RowOutcome> = HashMap::new();
    let mut out = Vec::new();
    for row in &exp.rows {
        match run_row(ctx, r, &sp, exp, path, row, &mut cache, &done) {
            Ok(o) => {
                out.push(Some(o.metrics.clone()));
                done.insert(row.name.clone(), o);
            }
            Err(e) if e.downcast_ref::<NotStored>().is_some() => out.push(None),
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// Seeds a training target trains every row with: `--seeds`, else the file's `seeds` on the default and
/// full profiles (the quick profile is a smoke test of one seed unless `--seeds` asks), else one.
pub fn seeds_for(ctx: &Ctx, exp: &Experiment) -> u32 {
    match ctx.seeds {
        Some(n) => n,
        None if ctx.profile == less_core::sim::Profile::Quick => 1,
        None => exp.seeds.map_or(1, |s| s.get()),
    }
}

/// Every row of `exp` trained on seed offsets `0..seeds` ([`Experiment::with_seed`]: each offset moves every
/// row's training and campaign seeds, so the clicks are drawn anew): per seed, the rows' metrics in file
/// order. Offset 0 is the file as written, and a run of any offset is keyed like every other run, so runs
/// are shared with other targets and with `sweep`, and reused.
pub fn run_seeds(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path, seeds: u32) -> Result<Vec<Vec<RowMetrics>>> {
    (0..seeds as u64)
        .map(|s| {
            if seeds > 1 {
                eprintln!("{}: seed +{s} of {seeds}", exp.target);
            }
            run_rows(ctx, r, &exp.with_seed(path, ctx.profile, s, true)?, path)
        })
        .collect()
}

/// A seeded target's meta: how many seeds, and per row its run of each seed (`runs: <row>`, seed order).
pub fn seed_runs_meta(meta: &mut std::collections::BTreeMap<String, String>, exp: &Experiment, per_seed: &[Vec<RowMetrics>]) {
    meta.insert("seeds".into(), per_seed.len().to_string());
    for (k, row) in exp.rows.iter().enumerate() {
        let runs: Vec<&str> = per_seed.iter().filter_map(|rows| rows.get(k)).map(|m| m.run.as_str()).collect();
        meta.insert(format!("runs: {}", row.name), runs.join(" "));
    }
}

/// Row `k`'s statistic `f` over the seeds of `per_seed` (mean, sd and 95% interval), in percent when `f`
/// gives a share.
pub fn over_seeds(per_seed: &[Vec<RowMetrics>], k: usize, f: impl Fn(&RowMetrics) -> f64) -> Option<less_core::verdict::MeanInterval> {
    let v: Vec<f64> = per_seed.iter().filter_map(|rows| rows.get(k)).map(f).filter(|v| v.is_finite()).collect();
    less_core::verdict::MeanInterval::of(&v)
}

/// The half-width of a 95% interval over seeds (none for one seed), for a table's `±` column.
pub fn half_width(m: Option<less_core::verdict::MeanInterval>) -> Option<f64> {
    m.and_then(|m| m.interval).map(|[lo, hi]| (hi - lo) / 2.0)
}

/// The claims `exp` declares about its rows (`compare`, [`less_core::verdict`]), decided over the seeds of
/// `per_seed` (per seed offset, every row's metrics in file order); claims with a `check` are the label
/// targets' and are skipped here.
pub fn compare_claims(exp: &Experiment, per_seed: &[Vec<RowMetrics>], space: less_core::LabelSpace) -> Vec<less_report::Claim> {
    use less_core::verdict::{evaluate, Metric, SeedValues, Verdict};
    exp.claims
        .iter()
        .filter_map(|c| c.compare.as_ref().map(|check| (c, check)))
        .map(|(c, check)| {
            let values = |name: &str, metric: &Metric| -> SeedValues {
                let Some(k) = exp.rows.iter().position(|r| r.name == name) else { return SeedValues::new() };
                per_seed
                    .iter()
                    .enumerate()
                    .filter_map(|(s, rows)| {
                        let m = rows.get(k)?;
                        let iou = |class: &str| -> Option<f64> { m.scores.iou.get(space.class_id(class)? as usize).copied() };
                        let v = match metric {
                            Metric::Miou => m.scores.miou,
                            Metric::Class(class) => iou(class)?,
                            Metric::Classes(classes) => {
                                let v: Vec<f64> = classes.iter().map(|c| iou(c)).collect::<Option<_>>()?;
                                v.iter().sum::<f64>() / v.len().max(1) as f64
                            }
                        };
                        Some((s as u64, 100.0 * v))
                    })
                    .collect()
            };
            let out = evaluate(check, &values);
            let mut evidence = match check.metrics().as_slice() {
                [one] => format!("{} of {}", one.label(), out.evidence(check.unit())),
                _ => out.evidence(check.unit()),
            };
            if let Some(p) = &c.paper {
                evidence.push_str(&format!("; paper: {p}"));
            }
            less_report::Claim {
                text: c.text.clone(),
                held: match out.verdict {
                    Verdict::Held => Some(true),
                    Verdict::DidNotHold => Some(false),
                    Verdict::NoClearEffect => None,
                },
                evidence,
                seeds: Some(out.seeds()),
            }
        })
        .collect()
}

/// Every row of a training experiment, in file order.
pub fn run_rows(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path) -> Result<Vec<RowMetrics>> {
    run_rows_cached(ctx, r, exp, path, &mut LabelCache::default())
}

/// [`run_rows`] with the labels (and a teacher's fused clouds) of `cache`, filled as rows need them: a sweep
/// keeps one across the seeds of its tasks, whose labels do not change with the training seed.
pub fn run_rows_cached(ctx: &Ctx, r: &Resolved, exp: &Experiment, path: &Path, cache: &mut LabelCache) -> Result<Vec<RowMetrics>> {
    if exp.rows.is_empty() {
        bail!("{}: a training target needs [[rows]]", path.display());
    }
    let sp = splits(r)?;
    let mut done: HashMap<String, RowOutcome> = HashMap::new();
    let mut out = Vec::new();
    for row in &exp.rows {
        let o = run_row(ctx, r, &sp, exp, path, row, cache, &done)?;
        out.push(o.metrics.clone());
        done.insert(row.name.clone(), o);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_is_timed_by_its_fastest_segment_of_ten_steps_or_more() {
        let seg = |steps, seconds| CurveSegment { steps, seconds };
        // 75 steps slowed by a build, 75 idle, 3 steps after a resume (too few to time), 150 idle.
        let c = Curve { points: vec![], segments: vec![seg(75, 90.0), seg(75, 45.0), seg(3, 0.3), seg(150, 96.0)] };
        assert!((c.fastest_seconds_per_step() - 0.6).abs() < 1e-12);
        assert!((c.seconds_per_step() - 231.3 / 303.0).abs() < 1e-12);
        // Only short segments: the mean stands in.
        let c = Curve { points: vec![], segments: vec![seg(2, 3.0), seg(4, 3.0)] };
        assert!((c.fastest_seconds_per_step() - 1.0).abs() < 1e-12);
    }
}
